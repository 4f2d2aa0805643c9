"""What a record says about the machine a job ran on: the CPU model and the flags that change
what it computes or how fast (bf16 matmuls, vector widths)."""

from __future__ import annotations

import functools
import platform
from typing import List

from multion.core.precision import cpu_flags

#: The CPU flags a record lists (of those the CPU has): they decide ``precision=auto`` (AMX,
#: AVX512-BF16) and the kernels torch picks.
NUMERIC_CPU_FLAGS = ("amx_bf16", "amx_tile", "avx512_bf16", "avx512f", "avx512_vnni", "avx2", "fma")


@functools.lru_cache(maxsize=1)
def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, read once; ``platform.processor()`` elsewhere)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or ""


def numeric_cpu_flags() -> List[str]:
    """Which of ``NUMERIC_CPU_FLAGS`` this CPU has, in that order (empty where none is known)."""
    have = cpu_flags()
    return [f for f in NUMERIC_CPU_FLAGS if f in have]

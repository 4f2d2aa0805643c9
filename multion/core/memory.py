"""Memory a run can still take: the host's available RAM, or a CUDA device's free memory."""

from __future__ import annotations

import os
from typing import Optional


def available_memory(device: str = "cpu") -> Optional[int]:
    """Bytes that ``device`` can still allocate: ``MemAvailable`` of ``/proc/meminfo`` for the CPU
    (free pages where there is no such file), the free memory of a CUDA device; None if unknown."""
    kind = str(device).split(":")[0]
    if kind == "cuda":
        # lazy: torch only for a CUDA device; core.memory stays light (core.files imports it)
        import torch

        if not torch.cuda.is_available():
            return None
        return int(torch.cuda.mem_get_info(torch.device(device))[0])
    if kind != "cpu":
        return None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def format_bytes(n: float) -> str:
    """``n`` bytes as a short text in binary units (``1.5 GiB``)."""
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(n) < 1024:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"

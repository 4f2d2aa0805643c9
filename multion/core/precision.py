"""Numeric precision of the networks' convolutional encoders: ``precision=auto|fp32|bf16``.

``bf16`` runs the convolutions and the linear layer of each ``ConvEncoder`` (f_o on RGB-D, f_m on
a map crop) under ``torch.autocast`` with bfloat16; everything else stays float32: the GRU (its
recurrent state stays exact), the actor and critic heads, the auxiliary heads and losses, the
advantages, the parameters and the optimizer state.  The encoders return float32 tensors, so
nothing downstream sees bfloat16.

``auto`` resolves, once per process, to ``bf16`` where the hardware computes bfloat16 natively:
a CPU with AMX (``amx_bf16``) or AVX512-BF16 (``avx512_bf16``), or a CUDA device that supports
it; elsewhere to ``fp32`` (oneDNN emulates bfloat16 on older CPUs, which is slower than fp32).
The resolved value is a runtime fact of the machine, not a config value: it is never written back
into the config (a checkpoint keeps ``auto``), and the trainer logs it as the ``precision`` tag.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from typing import Optional

import torch

PRECISIONS = ("auto", "fp32", "bf16")
"""Valid values of the ``precision`` config key."""

BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")
"""``/proc/cpuinfo`` flags that mean a CPU computes bfloat16 natively (either suffices)."""


@functools.lru_cache(maxsize=1)
def cpu_flags() -> frozenset:
    """The CPU's feature flags from ``/proc/cpuinfo`` (empty where there is none: not Linux)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def cpu_has_native_bf16() -> bool:
    """True where the CPU has AMX-BF16 or AVX512-BF16 (``MULTION_CPU_BF16=0|1`` overrides, for tests)."""
    forced = os.environ.get("MULTION_CPU_BF16")
    if forced in ("0", "1"):
        return forced == "1"
    return any(flag in cpu_flags() for flag in BF16_CPU_FLAGS)


def resolve_precision(name: str, device: torch.device) -> str:
    """``fp32`` or ``bf16`` for the ``precision`` config value ``name`` on ``device``.

    Raises ``ValueError`` naming the key and the valid values for anything else."""
    if name not in PRECISIONS:
        raise ValueError(f"precision={name!r} is invalid: valid: {', '.join(PRECISIONS)}")
    if name != "auto":
        return name
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    if device.type == "cpu":
        return "bf16" if cpu_has_native_bf16() else "fp32"
    return "fp32"


@dataclass(frozen=True)
class Precision:
    """A resolved precision: what an encoder computes in (``dtype``) and on which device type."""

    name: str = "fp32"
    """``fp32`` or ``bf16``."""
    device_type: str = "cpu"
    """``torch.autocast``'s device type (``cpu`` or ``cuda``)."""

    @property
    def dtype(self) -> Optional[torch.dtype]:
        """The autocast dtype, ``None`` for fp32 (no autocast)."""
        return torch.bfloat16 if self.name == "bf16" else None

    @classmethod
    def resolve(cls, name: str, device: torch.device) -> "Precision":
        """The ``Precision`` of config value ``name`` (``auto|fp32|bf16``) on ``device``."""
        return cls(resolve_precision(name, device), device.type)


FP32 = Precision()
"""Full precision everywhere (what an agent computes in until it is told otherwise)."""


def precision_for(name: str, device: torch.device, supported: tuple, who: str) -> Precision:
    """The ``Precision`` a component that computes in ``supported`` (e.g. ``("fp32",)``) runs in
    for the config value ``name``: ``auto`` falls back to fp32 where the machine's choice is not
    supported; an explicit unsupported value is refused naming ``who`` and what it supports."""
    resolved = Precision.resolve(name, device)
    if resolved.name in supported:
        return resolved
    if name == "auto" and "fp32" in supported:
        return Precision("fp32", device.type)
    raise ValueError(
        f"precision={name}: {who} computes in {', '.join(supported)} only; use precision="
        + (" or ".join(dict.fromkeys([*supported, "auto"])))
    )

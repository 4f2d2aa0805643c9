"""Integrity of checkpoints and weights files: a checksum of every array they hold, and finite weights.

``seal`` adds ``checksums`` to a payload before it is saved: for every tensor and numpy array in it
(the agent's and the heads' weights, the optimizer's moments, the RNG and env states), its dotted
path -> the sha256 of its dtype, shape and bytes.  ``check_seal`` recomputes them on load and
refuses a file whose bytes changed in place (a flipped byte loads silently otherwise: torch's zip
stores no checksum of a tensor's data), naming the file and the first tensor that differs.
``check_finite`` refuses weights that hold NaN or inf, naming the tensor.

A file written before seals existed has no ``checksums`` and is read as before (the committed
result weights are kept by git's own hashes).
"""

from __future__ import annotations

import hashlib
from typing import Any, Dict, Iterator, Tuple

import numpy as np
import torch

#: The key of a payload that holds its checksums.
CHECKSUMS_KEY = "checksums"


def _arrays(obj: Any, prefix: str = "") -> Iterator[Tuple[str, Any]]:
    """``(dotted path, array)`` of every tensor and numpy array in ``obj`` (dicts, lists, tuples)."""
    if torch.is_tensor(obj) or isinstance(obj, np.ndarray):
        yield prefix, obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            if prefix == "" and k == CHECKSUMS_KEY:
                continue
            yield from _arrays(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from _arrays(v, f"{prefix}[{i}]")


def array_digest(a: Any) -> str:
    """sha256 of an array's dtype, shape and bytes (a tensor's on the CPU, any dtype, bf16 too)."""
    h = hashlib.sha256()
    if torch.is_tensor(a):
        t = a.detach().cpu().contiguous()
        h.update(f"{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    else:
        arr = np.ascontiguousarray(a)
        h.update(f"{arr.dtype.str}|{arr.shape}|".encode())
        h.update(arr.tobytes() if arr.dtype != object else repr(arr.tolist()).encode())
    return h.hexdigest()


def checksums(payload: Dict[str, Any]) -> Dict[str, str]:
    """Dotted path -> ``array_digest`` of every array in ``payload`` (its own checksums left out)."""
    return {path: array_digest(a) for path, a in _arrays(payload)}


def seal(payload: Dict[str, Any]) -> Dict[str, Any]:
    """``payload`` with its ``checksums`` (the same dict, for chaining)."""
    payload[CHECKSUMS_KEY] = checksums(payload)
    return payload


def check_seal(payload: Dict[str, Any], path: str) -> None:
    """Refuse ``payload`` (read from ``path``) when an array's bytes, or the set of arrays, differ
    from its ``checksums``; a payload without checksums passes (written before seals existed)."""
    stored = payload.get(CHECKSUMS_KEY)
    if stored is None:
        return
    if not isinstance(stored, dict):
        raise ValueError(f"checkpoint {path} is damaged: its checksums are a {type(stored).__name__}, not a mapping")
    now = checksums(payload)
    changed = [p for p in now if p in stored and stored[p] != now[p]]
    missing = sorted(set(stored) - set(now))
    added = sorted(set(now) - set(stored))
    if changed or missing or added:
        what = (
            f"tensor {changed[0]} differs from its checksum"
            + (f" (and {len(changed) - 1} more)" if len(changed) > 1 else "")
            if changed
            else f"tensor {missing[0]} is missing"
            if missing
            else f"tensor {added[0]} is not in its checksums"
        )
        raise ValueError(
            f"checkpoint {path} is corrupt: {what}; its bytes changed after it was written. "
            "Use another copy or an earlier checkpoint; nothing from it was used"
        )


def check_finite(payload: Dict[str, Any], path: str, keys=("model", "aux")) -> None:
    """Refuse NaN or inf in the weights (``payload[key]`` for ``keys``), naming the first tensor."""
    for key in keys:
        for name, a in _arrays(payload.get(key) or {}, key):
            if torch.is_tensor(a) and a.is_floating_point() and not bool(torch.isfinite(a).all()):
                bad = int((~torch.isfinite(a)).sum())
                raise ValueError(
                    f"checkpoint {path} holds non-finite weights: {bad} of the {a.numel()} values of {name} "
                    "are NaN or inf (a diverged run); evaluate or resume an earlier checkpoint"
                )

"""The weights file: what a trained agent needs to act, and nothing that only training needs.

A weights file (``WEIGHTS_FORMAT``) holds the composed config, the agent's and the auxiliary heads'
weights in fp16, the env steps it was trained for and an ``info`` dict (its preset, its figures): a
few MB, where a checkpoint with the Adam moments, the RNGs and the envs mid-episode is 25 MB.
``export_weights`` writes one from a checkpoint; ``multion.train.checkpoint.load_checkpoint_file``
reads both kinds (a weights file's tensors come back fp32), so ``multion eval checkpoint=``, ``video``
and ``probe`` take either, and ``pretrained:<name>`` (``multion.pretrained``, ``resolve_weights_path``).
"""

from __future__ import annotations

import os
from typing import Any, Dict, Optional

import torch

from multion.core.files import atomic_path
from multion.pretrained import pretrained_path
from multion.train.integrity import seal

WEIGHTS_FORMAT = "multion-weights-v1"

#: Keys of a weights file, with the type each must have.
WEIGHTS_KEYS = {"config": dict, "agent_name": str, "model": dict, "aux": dict, "env_steps": int, "info": dict}


def _cast(state: Dict[str, Any], dtype: torch.dtype) -> Dict[str, Any]:
    return {k: (v.to(dtype) if torch.is_tensor(v) and v.is_floating_point() else v) for k, v in state.items()}


def weights_payload(ckpt: Dict[str, Any], info: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """A weights file's content from a checkpoint (or another weights file): fp16 tensors."""
    return {
        "format": WEIGHTS_FORMAT,
        "config": ckpt["config"],
        "agent_name": ckpt["agent_name"],
        "model": _cast(ckpt["model"], torch.float16),
        "aux": _cast(ckpt.get("aux") or {}, torch.float16),
        "env_steps": int(ckpt["env_steps"]),
        "info": dict(ckpt.get("info") or {}, **(info or {})),
    }


def export_weights(ckpt: Dict[str, Any], path: str, info: Optional[Dict[str, Any]] = None) -> str:
    """Write ``ckpt``'s weights (fp16) with its config to ``path`` (atomically); returns ``path``."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_path(path, "weights file") as tmp:
        torch.save(seal(weights_payload(ckpt, info)), tmp)
    return path


def from_weights_file(ckpt: Dict[str, Any]) -> Dict[str, Any]:
    """A loaded weights file as the fields a checkpoint reader uses (fp32 tensors, ``weights_only``)."""
    return dict(
        ckpt, model=_cast(ckpt["model"], torch.float32), aux=_cast(ckpt["aux"], torch.float32), weights_only=True
    )


def resolve_weights_path(spec: str) -> str:
    """A path for ``spec``: itself, or the package's file of ``pretrained:<name>``."""
    if isinstance(spec, str) and spec.startswith("pretrained:"):
        return pretrained_path(spec.split(":", 1)[1])
    return spec

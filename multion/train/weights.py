"""Weights without the training state: fine-tuning (``init_from``), weights files, pretrained models.

* A **weights file** (``WEIGHTS_FORMAT``) holds what a trained agent needs to act and nothing
  that only training needs: the composed config, the agent's and the auxiliary heads' weights in
  fp16, the env steps it was trained for and an ``info`` dict (its preset, its figures).  A few MB,
  where a checkpoint with the Adam moments, the RNGs and the envs mid-episode is 25 MB.
  ``export_weights`` writes one from a checkpoint; ``multion.train.checkpoint.load_checkpoint_file``
  reads both kinds (a weights file's tensors come back fp32), so ``multion eval checkpoint=``,
  ``video`` and ``probe`` take either, and ``pretrained:<name>`` (``multion.pretrained``).
* ``init_from=<checkpoint | weights file | pretrained:<name>>`` starts a training run from those
  weights only: the optimizer, the step counter and the lr / clip schedule start fresh (habitat-
  baselines' ``pretrained_weights`` with ``pretrained=True``).  ``apply_init`` checks the agent and
  every tensor's shape and names both sides when they differ; the auxiliary heads are loaded when
  the run's set of auxiliary losses is the same, else they start fresh with a warning.
"""

from __future__ import annotations

import os
import uuid
import warnings
from typing import Any, Dict, Optional

import torch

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
    tmp = f"{path}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
    try:
        torch.save(weights_payload(ckpt, info), tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def from_weights_file(ckpt: Dict[str, Any]) -> Dict[str, Any]:
    """A loaded weights file as the fields a checkpoint reader uses (fp32 tensors, ``weights_only``)."""
    return dict(
        ckpt, model=_cast(ckpt["model"], torch.float32), aux=_cast(ckpt["aux"], torch.float32), weights_only=True
    )


def resolve_weights_path(spec: str) -> str:
    """A path for ``spec``: itself, or the package's file of ``pretrained:<name>``."""
    if isinstance(spec, str) and spec.startswith("pretrained:"):
        from multion.pretrained import pretrained_path

        return pretrained_path(spec.split(":", 1)[1])
    return spec


def _shape(t: Any) -> str:
    return "x".join(str(s) for s in t.shape) if torch.is_tensor(t) else type(t).__name__


def _mismatch(have: Dict[str, Any], want: Dict[str, Any]) -> Optional[str]:
    """The first difference between two state dicts, in words; ``None`` when they fit."""
    missing = [k for k in want if k not in have]
    extra = [k for k in have if k not in want]
    if missing or extra:
        return f"tensors {', '.join(missing[:3]) or '-'} missing there, {', '.join(extra[:3]) or '-'} not in this run"
    for k, v in want.items():
        if torch.is_tensor(v) and torch.is_tensor(have[k]) and have[k].shape != v.shape:
            return f"{k} is {_shape(have[k])} there, {_shape(v)} here"
    return None


def apply_init(
    spec: str, agent: torch.nn.Module, aux_losses: torch.nn.ModuleDict, agent_name: str, obs_shapes: Dict[str, tuple]
) -> Dict[str, Any]:
    """Load the weights of ``spec`` (``init_from``) into ``agent`` (and ``aux_losses`` when the loss
    set matches); a ``ValueError`` in one line naming both sides when they do not fit.  Returns what
    was loaded (``source``, ``env_steps``, ``aux``: loaded or not)."""
    from multion.train.checkpoint import load_checkpoint_file

    try:
        src = load_checkpoint_file(spec)
    except (FileNotFoundError, ValueError) as e:
        raise type(e)(f"init_from={spec}: {e}") from None
    if src["agent_name"] != agent_name:
        raise ValueError(
            f"init_from={spec} holds agent {src['agent_name']!r}; this run trains {agent_name!r}: "
            f"give a {agent_name} checkpoint, or agent={src['agent_name']}"
        )
    theirs = observation_shapes(src["config"])
    for key, shape in obs_shapes.items():
        if key in theirs and tuple(theirs[key]) != tuple(shape):
            raise ValueError(
                f"init_from={spec} was trained on {key} observations of shape "
                f"{'x'.join(map(str, theirs[key]))}; this run's are {'x'.join(map(str, shape))}"
            )
    bad = _mismatch(src["model"], agent.state_dict())
    if bad:
        raise ValueError(
            f"init_from={spec}: its {src['agent_name']} weights do not fit this run's agent ({bad}): "
            "the agent's sizes (hidden size, map size, sensors) must be the same"
        )
    agent.load_state_dict(src["model"])
    src_aux = sorted({k.split(".", 1)[0] for k in src["aux"]})
    run_aux = sorted(aux_losses.keys())
    aux_loaded = src_aux == run_aux and _mismatch(src["aux"], aux_losses.state_dict()) is None
    if aux_loaded:
        aux_losses.load_state_dict(src["aux"])
    elif run_aux:
        warnings.warn(
            f"init_from={spec}: its auxiliary heads ({', '.join(src_aux) or 'none'}) are not this run's "
            f"({', '.join(run_aux)}): the heads start fresh",
            RuntimeWarning,
            stacklevel=2,
        )
    return {"source": spec, "env_steps": int(src["env_steps"]), "aux": aux_loaded}


def observation_shapes(cfg: Dict[str, Any]) -> Dict[str, tuple]:
    """The image size a config's agent sees (``rgb`` / ``depth``: height x width), from its renderer."""
    rend = cfg.get("renderer") or {}
    h, w = rend.get("height"), rend.get("width")
    return {"rgb": (h, w), "depth": (h, w)} if h and w else {}

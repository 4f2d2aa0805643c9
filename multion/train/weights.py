"""Fine-tuning: ``init_from=<checkpoint | weights file | pretrained:<name> | record:<folder>>``.

A training run starts from those weights only: the optimizer, the step counter and the lr / clip
schedule start fresh (habitat-baselines' ``pretrained_weights`` with ``pretrained=True``).
``apply_init`` checks the agent and every tensor's shape and names both sides when they differ; the
auxiliary heads are loaded when the run's set of auxiliary losses is the same, else they start fresh
with a warning.  The files themselves: ``multion.train.weights_file``.
"""

from __future__ import annotations

import warnings
from typing import Any, Dict

import torch

from multion.train.checkpoint import load_checkpoint_file, state_dict_mismatch


def apply_init(
    spec: str, agent: torch.nn.Module, aux_losses: torch.nn.ModuleDict, agent_name: str, obs_shapes: Dict[str, tuple]
) -> Dict[str, Any]:
    """Load the weights of ``spec`` (``init_from``) into ``agent`` (and ``aux_losses`` when the loss
    set matches); a ``ValueError`` in one line naming both sides when they do not fit.  Returns what
    was loaded (``source``, ``env_steps``, ``aux``: loaded or not)."""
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
    bad = state_dict_mismatch(src["model"], agent.state_dict())
    if bad:
        raise ValueError(
            f"init_from={spec}: its {src['agent_name']} weights do not fit this run's agent ({bad}): "
            "the agent's sizes (hidden size, map size, sensors) must be the same"
        )
    agent.load_state_dict(src["model"])
    src_aux = sorted({k.split(".", 1)[0] for k in src["aux"]})
    run_aux = sorted(aux_losses.keys())
    aux_loaded = src_aux == run_aux and state_dict_mismatch(src["aux"], aux_losses.state_dict()) is None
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

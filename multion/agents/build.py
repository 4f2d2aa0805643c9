"""Build a learned agent for an env: its registered class, its typed config, the env's
observation spaces and camera (one source of truth for the depth range and the intrinsics)."""

from __future__ import annotations

from typing import Any, Optional

from multion.agents.base import AGENTS
from multion.agents.policy import check_feature_size
from multion.core.build import check_required_sensors
from multion.core.types import CameraSpec


def build_agent(
    agent_cfg: Any,
    observation_space: Any,
    camera: Optional[CameraSpec] = None,
    required_check: bool = True,
    seed: Optional[int] = None,
):
    """The learned agent named by ``agent_cfg`` for an env with ``observation_space`` (a gymnasium
    ``Dict`` space) and ``camera`` (``env.camera``; agents that place what they see, such as
    ProjNeuralMap, take the depth range and the field of view from it)."""
    typed = AGENTS.typed(agent_cfg, where="agent")  # the registered config (as it is when already typed)
    name = typed.name
    cls = AGENTS.get(name)
    if not getattr(cls, "learned", False):
        raise ValueError(f"agent {name!r} is not a learned agent: it cannot be trained (use it with multion eval)")
    if required_check:
        check_required_sensors("agent", name, cls.required_sensors, list(observation_space.spaces))
    agent = cls(typed, observation_space, seed=seed, camera=camera)
    check_feature_size(agent, name)
    return agent

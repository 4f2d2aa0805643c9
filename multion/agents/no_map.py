"""NoMap: the map-less recurrent baseline (Marza et al. 2022, Sec. IV-B).

RGB-D through f_o (512), the current target class (embedding 32) and the previous action
(embedding 32) into a one-layer GRU (hidden 512), then the actor (4 actions) and the critic.
"""

from __future__ import annotations

from dataclasses import dataclass

from multion.agents.base import AGENTS
from multion.agents.nets import RecurrentActorCritic


@dataclass
class NoMapAgentConfig:
    name: str = "no_map"
    hidden_size: int = 512
    """Hidden size of the one-layer GRU (the reference's 512)."""
    visual_relu_last: bool = False
    """ReLU after f_o's last conv (the reference's NoMap CNN, RGBCNNOracle, has none)."""


@AGENTS.register("no_map", NoMapAgentConfig)
class NoMapAgent(RecurrentActorCritic):
    """f_o(rgb, depth) + target + previous action -> GRU -> actor, critic."""

    required_sensors = ("rgb", "depth", "target_class", "previous_action")

"""An agent in one file: NoMap plus the agent's pose (gps, compass) as a GRU input.

PYTHONPATH=examples MULTION_PLUGINS=pose_agent multion train agent=no_map_pose
"""

from dataclasses import dataclass

import torch
from torch import nn

from multion.agents.base import AGENTS
from multion.agents.nets import RecurrentActorCritic


@dataclass
class NoMapPoseConfig:
    name: str = "no_map_pose"
    hidden_size: int = 512
    """Hidden size of the GRU."""
    pose_embedding: int = 32
    """Size of the pose embedding."""


@AGENTS.register("no_map_pose", NoMapPoseConfig)
class NoMapPoseAgent(RecurrentActorCritic):
    """f_o(rgb, depth) + target + previous action + pose -> GRU -> actor, critic."""

    required_sensors = ("rgb", "depth", "target_class", "previous_action", "gps", "compass")

    def build_inputs(self, obs_shapes) -> int:  # extra modules; returns their output size
        self.pose = nn.Sequential(nn.Linear(4, self.cfg.pose_embedding), nn.ReLU())
        return self.cfg.pose_embedding

    def embed(self, obs, visual_features, state, episode_start):  # obs: (T * B, ...) tensors
        theta = obs["compass"].reshape(-1, 1)
        pose = torch.cat([obs["gps"].reshape(-1, 2), torch.cos(theta), torch.sin(theta)], dim=1)
        return self.pose(pose), {}  # (extra GRU input, extra recurrent state)

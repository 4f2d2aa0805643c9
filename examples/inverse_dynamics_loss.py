"""An action-conditioned auxiliary loss: inverse dynamics. From the features of two consecutive
steps of one episode, predict the action taken between them.

It reads what a per-step head cannot: the actions, the (T, B) time layout and the episode starts
(a pair that straddles an episode boundary is not counted).

    PYTHONPATH=examples MULTION_PLUGINS=inverse_dynamics_loss multion train 'loss/aux=[inverse_dynamics]'
"""

from dataclasses import dataclass

import torch
from torch import nn

from multion.losses.base import AUX_LOSSES, AuxLoss, masked_cross_entropy


@dataclass
class InverseDynamicsConfig:
    name: str = "inverse_dynamics"
    weight: float = 0.1
    """Weight of this loss in the total loss."""
    hidden: int = 64
    """Hidden units of the head."""


@AUX_LOSSES.register("inverse_dynamics", InverseDynamicsConfig)
class InverseDynamicsLoss(AuxLoss):
    """actions[t] from [features[t], features[t + 1]], where step t + 1 continues step t's episode."""

    def __init__(self, cfg, feature_size, num_actions):
        super().__init__(cfg, feature_size, num_actions)
        self.head = nn.Sequential(
            nn.Linear(2 * feature_size, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, num_actions)
        )

    def forward(self, batch):  # a LossBatch: features (T, B, F), actions and episode_start (T, B)
        f = batch.features
        pairs = torch.cat([f[:-1], f[1:]], -1)  # (T - 1, B, 2F)
        counted = ~batch.episode_start[1:]  # step t + 1 continues the episode of step t
        logits = self.head(pairs).flatten(0, 1)
        return masked_cross_entropy(logits, batch.actions[:-1].flatten(), counted.flatten())

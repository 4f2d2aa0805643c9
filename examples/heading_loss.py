"""An auxiliary loss in one file: predict the agent's heading (12 bins of 30 degrees) from the
policy's features, supervised by the ``compass`` sensor.

    PYTHONPATH=examples MULTION_PLUGINS=heading_loss multion train 'loss/aux=[direction,distance,observed,heading]'
"""

import math
from dataclasses import dataclass

from torch import nn

from multion.losses.base import AUX_LOSSES, AuxLoss, masked_cross_entropy


@dataclass
class HeadingLossConfig:
    name: str = "heading"
    weight: float = 0.1
    """Weight of this loss in the total loss."""
    num_bins: int = 12
    """Heading classes over the full circle."""


@AUX_LOSSES.register("heading", HeadingLossConfig)
class HeadingLoss(AuxLoss):
    """Heading bin in the episode frame (compass in [-pi, pi), left positive)."""

    required_sensors = ("compass",)

    def __init__(self, cfg, feature_size, num_actions):
        super().__init__(cfg, feature_size, num_actions)
        self.head = nn.Linear(feature_size, cfg.num_bins)

    def forward(self, batch):  # a LossBatch: (T, B) tensors; flat_*: (T * B, ...)
        angle = batch.flat_obs["compass"].reshape(-1) % (2 * math.pi)  # [0, 2 pi)
        labels = (angle / (2 * math.pi) * self.cfg.num_bins).long().clamp(max=self.cfg.num_bins - 1)
        return masked_cross_entropy(self.head(batch.flat_features), labels)  # (loss, {"loss", "accuracy", "count"})

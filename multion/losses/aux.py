"""The paper's three auxiliary losses (Marza et al. 2022, Sec. IV-C, "Teaching Agents how to Map").

Each is ONE linear layer on the GRU features, trained with cross-entropy against a label sensor
computed from the oracle egocentric map masked by what has been seen this episode:

- ``observed``  (``ObservedLoss``): has the current target been seen? 2 classes, every step.
- ``direction`` (``DirectionLoss``): direction bin of the seen target (12 bins of 30 degrees),
  only on steps where it has been observed (label >= 0).
- ``distance``  (``DistanceLoss``): distance bin (crop cells) of the seen target (36 bins for
  the 50 x 50 crop), only on observed steps.

Each config has ``weight = 0.25`` (the paper's value).  The heads are used in training only.

Initialisation (``init``): ``orthogonal`` (the default) is the reference's: each head's weight
``nn.init.orthogonal_`` with gain 1 and its bias 0 (``fc_seen`` / ``fc_direction`` /
``fc_distance`` in habitat_baselines/rl/ppo/policy.py); ``torch`` keeps ``nn.Linear``'s own
(Kaiming-uniform) initialisation, what multion used before.

Adding an auxiliary loss is one file and one decorator: ``examples/heading_loss.py`` (shown
and tested in the README) is a complete one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

import numpy as np
import torch
from torch import nn

from multion.losses.base import AUX_LOSSES, AuxLoss, Logs, LossBatch, label_vector, masked_cross_entropy

__all__ = [
    "ObservedLoss",
    "ObservedLossConfig",
    "DirectionLoss",
    "DirectionLossConfig",
    "DistanceLoss",
    "DistanceLossConfig",
]


#: Valid ``init`` values of the heads (see the module docstring).
HEAD_INITS = ("orthogonal", "torch")


class _LinearHeadLoss(AuxLoss):
    """One linear head on the features; cross-entropy on the steps ``mask`` selects."""

    label_key: str = ""
    only_observed: bool = True
    """Count only steps whose label is >= 0 (the target has been observed)."""

    def __init__(self, cfg, feature_size: int, num_actions: int = 4):
        super().__init__(cfg, feature_size, num_actions)
        init = getattr(cfg, "init", "orthogonal")
        if init not in HEAD_INITS:
            raise ValueError(f"loss.aux.{self.uuid}.init={init!r} is invalid: valid: {', '.join(HEAD_INITS)}")
        self.head = nn.Linear(self.feature_size, self.num_classes)
        if init == "orthogonal":  # the reference's heads: orthogonal weight (gain 1), zero bias
            nn.init.orthogonal_(self.head.weight)
            nn.init.zeros_(self.head.bias)

    @property
    def num_classes(self) -> int:
        return int(self.cfg.num_bins)

    def check_observation_space(self, space, key: str) -> None:
        """The head's classes must be the label sensor's (its Box runs from -1, unseen, to the last
        bin); a loss whose classes are fixed (``observed``) has nothing to configure."""
        box = space.spaces.get(self.label_key)
        if box is None or not hasattr(self.cfg, "num_bins"):
            return  # check_required_sensors names a missing sensor
        classes = int(np.max(box.high)) + 1
        if classes != self.num_classes:
            raise ValueError(
                f"{key}.num_bins={self.num_classes} is invalid: the {self.label_key} sensor gives "
                f"{classes} classes (labels 0..{classes - 1}); set {key}.num_bins={classes}"
            )

    def forward(self, batch: LossBatch) -> Tuple[torch.Tensor, Logs]:
        return self.head_loss(batch.flat_features, batch.flat_obs)

    def head_loss(self, features: torch.Tensor, obs: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, Logs]:
        """The loss on M steps: ``features`` (M, F), ``obs`` {key: (M, ...)}."""
        labels = label_vector(obs, self.label_key, features.shape[0])
        mask = labels >= 0 if self.only_observed else None
        return masked_cross_entropy(self.head(features), labels, mask)


@dataclass
class ObservedLossConfig:
    name: str = "observed"
    weight: float = 0.25
    """Weight of this loss in the total loss."""
    init: str = "orthogonal"
    """Head initialisation: orthogonal (gain 1, zero bias: the reference's) or torch (nn.Linear's default)."""


@AUX_LOSSES.register("observed", ObservedLossConfig)
class ObservedLoss(_LinearHeadLoss):
    """Has the current target been seen this episode (2 classes), on every step."""

    required_sensors = ("observed_label",)
    label_key = "observed_label"
    only_observed = False

    @property
    def num_classes(self) -> int:
        return 2


@dataclass
class DirectionLossConfig:
    name: str = "direction"
    weight: float = 0.25
    """Weight of this loss in the total loss."""
    init: str = "orthogonal"
    """Head initialisation: orthogonal (gain 1, zero bias: the reference's) or torch (nn.Linear's default)."""
    num_bins: int = 12
    """Direction classes (the oracle's ``num_direction_bins``; 12 bins of 30 degrees)."""


@AUX_LOSSES.register("direction", DirectionLossConfig)
class DirectionLoss(_LinearHeadLoss):
    """Direction bin of the seen current target, on steps where it has been observed."""

    required_sensors = ("direction_label",)
    label_key = "direction_label"


@dataclass
class DistanceLossConfig:
    name: str = "distance"
    weight: float = 0.25
    """Weight of this loss in the total loss."""
    init: str = "orthogonal"
    """Head initialisation: orthogonal (gain 1, zero bias: the reference's) or torch (nn.Linear's default)."""
    num_bins: int = 36
    """Distance classes in crop cells (36 for the 50 x 50 crop: floor(hypot(25, 25)) + 1)."""


@AUX_LOSSES.register("distance", DistanceLossConfig)
class DistanceLoss(_LinearHeadLoss):
    """Distance bin of the seen current target, on steps where it has been observed."""

    required_sensors = ("distance_label",)
    label_key = "distance_label"

"""multion.losses: the RL objective (``RL_LOSSES``) and the auxiliary losses (``AUX_LOSSES``).

May import ``multion.core`` only; never ``multion.train``, ``multion.experiments`` or ``multion.cli``.
"""

from multion.losses import aux, base, ppo  # noqa: F401  (registers the built-in losses)
from multion.losses.aux import (
    DirectionLoss,
    DirectionLossConfig,
    DistanceLoss,
    DistanceLossConfig,
    ObservedLoss,
    ObservedLossConfig,
)
from multion.losses.base import (
    AUX_LOSSES,
    RL_LOSSES,
    AuxLoss,
    LossBatch,
    RLLoss,
    label_vector,
    masked_cross_entropy,
    weight_at,
)
from multion.losses.ppo import PpoLoss, PpoLossConfig

__all__ = [
    "AUX_LOSSES",
    "RL_LOSSES",
    "AuxLoss",
    "LossBatch",
    "RLLoss",
    "weight_at",
    "label_vector",
    "masked_cross_entropy",
    "PpoLoss",
    "PpoLossConfig",
    "ObservedLoss",
    "ObservedLossConfig",
    "DirectionLoss",
    "DirectionLossConfig",
    "DistanceLoss",
    "DistanceLossConfig",
]

"""Base class and registries of the training losses (Marza et al. 2022, Sec. IV-C).

Two registries live here (docs/architecture.md, rule 1):

- ``RL_LOSSES`` (config group ``loss/rl``): the reinforcement-learning objective, one per run
  (``loss/rl=ppo``).
- ``AUX_LOSSES`` (config group ``loss/aux``, a set): auxiliary supervised heads on the policy's
  GRU features (``loss/aux=[observed,direction,distance]``); each config carries its own
  ``weight``, and each loss declares the label sensors it reads in ``required_sensors`` so a
  missing sensor is reported when the experiment is built (rule 7).

An auxiliary loss returns its *unweighted* mean loss; the trainer multiplies it by
``weight_at(loss.weight, step, aux_until_step)``, which lets one run train with the heads
and then fine-tune with PPO alone (the paper's challenge entry: 80M steps with auxiliary
losses, then 20M without, ``loss.aux_until_step=80_000_000``).
"""

from __future__ import annotations

from typing import Any, ClassVar, Dict, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from multion.core.registry import Registry

Logs = Dict[str, float]


class AuxLoss(nn.Module):
    """An auxiliary loss: a small head on the GRU features, trained with a supervised label.

    Subclasses set ``required_sensors`` (observation keys they read, i.e. registered sensor
    names) and implement ``forward``.  Heads are trained only; the agent's actions never read
    them.
    """

    required_sensors: ClassVar[Tuple[str, ...]] = ()

    def __init__(self, cfg: Any, hidden_size: int):
        super().__init__()
        self.cfg = cfg
        self.hidden_size = int(hidden_size)

    @property
    def uuid(self) -> str:
        """The registered name (config option and log prefix)."""
        return type(self).registry_name  # type: ignore[attr-defined]

    @property
    def weight(self) -> float:
        """The configured weight (``cfg.weight``); apply ``weight_at`` for the schedule."""
        return float(self.cfg.weight)

    def check_observation_space(self, space: Any, key: str) -> None:
        """Raise ``ValueError`` naming this loss's config section ``key`` (``loss.aux.direction``)
        when the labels of the env's ``space`` (a ``gymnasium.spaces.Dict``) do not fit it; called
        before the first step."""

    def forward(self, features: torch.Tensor, obs: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, Logs]:
        """Loss on M steps: ``features`` (M, H) float, ``obs`` a dict of (M, ...) tensors.

        Returns the scalar loss averaged over the counted steps (not yet weighted) and float
        logs such as ``{"loss", "accuracy", "count"}``.
        """
        raise NotImplementedError


AUX_LOSSES: Registry = Registry("auxiliary loss", group="loss/aux", base=AuxLoss, multi=True)
RL_LOSSES: Registry = Registry("rl loss", group="loss/rl")


def weight_at(weight: float, step: int, aux_until_step: Optional[int]) -> float:
    """``weight`` while ``step < aux_until_step`` (always when it is ``None``), else 0."""
    if aux_until_step is None or step < aux_until_step:
        return float(weight)
    return 0.0


def label_vector(obs: Dict[str, torch.Tensor], key: str, num_steps: int) -> torch.Tensor:
    """The (M,) int64 label ``obs[key]`` (label sensors give (M, 1)); a clear error if missing."""
    if key not in obs:
        raise KeyError(f"auxiliary loss needs the observation {key!r} (add sensor {key!r}); got {sorted(obs)}")
    label = obs[key].reshape(-1).long()
    if label.shape[0] != num_steps:
        raise ValueError(f"label {key!r} has {label.shape[0]} entries for {num_steps} feature rows")
    return label


def masked_cross_entropy(
    logits: torch.Tensor, labels: torch.Tensor, mask: Optional[torch.Tensor] = None
) -> Tuple[torch.Tensor, Logs]:
    """Cross-entropy of ``logits`` (M, C) against ``labels`` (M,) over the steps in ``mask``.

    The mean is over the counted steps only; with no counted step the loss is a zero that keeps
    the graph (``logits.sum() * 0``), so ``backward`` still works and gives zero gradients.
    Logs: ``loss``, ``accuracy`` (argmax == label on counted steps, 0 when none) and ``count``.
    """
    if mask is None:
        mask = torch.ones_like(labels, dtype=torch.bool)
    count = int(mask.sum())
    if count == 0:
        return logits.sum() * 0.0, {"loss": 0.0, "accuracy": 0.0, "count": 0.0}
    sel_logits, sel_labels = logits[mask], labels[mask]
    num_classes = logits.shape[-1]
    if int(sel_labels.min()) < 0 or int(sel_labels.max()) >= num_classes:
        raise ValueError(
            f"labels must lie in [0, {num_classes - 1}] on counted steps, got "
            f"[{int(sel_labels.min())}, {int(sel_labels.max())}]: is num_bins too small for the sensor?"
        )
    loss = F.cross_entropy(sel_logits, sel_labels)
    with torch.no_grad():
        accuracy = (sel_logits.argmax(-1) == sel_labels).float().mean()
        loss_v, acc_v = torch.stack([loss.detach(), accuracy]).tolist()
    return loss, {"loss": loss_v, "accuracy": acc_v, "count": float(count)}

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

Both kinds receive one ``LossBatch``: a minibatch of whole env sequences, T steps of B envs, with
what the policy computed on it (logits, values, features) and what the rollout stored (observations,
actions, old log-probs and values, advantages, returns, rewards, dones, episode starts).  So a loss
that needs actions, rewards or the time layout (an action-conditioned contrastive loss, inverse
dynamics, reward prediction) is a plugin like the others.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Dict, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from multion.core.registry import Registry

Logs = Dict[str, float]


@dataclass
class LossBatch:
    """One minibatch as the losses see it: T steps of B envs (whole env sequences, in order).

    Every tensor has leading dims (T, B).  ``episode_start[t, b]``: ``obs[t]`` of env b is the
    first of an episode (no step before it in this batch belongs to that episode);
    ``dones[t, b]``: the episode ended with ``actions[t]``.  ``flat`` gives any (T, B, ...) tensor
    as (T * B, ...), in the order of ``flat_features`` and ``flat_obs``.
    """

    obs: Dict[str, torch.Tensor]
    """The observations the actions were chosen on, {key: (T, B, ...)}."""
    logits: torch.Tensor
    """(T, B, A) the policy's action logits, recomputed (with gradients)."""
    values: torch.Tensor
    """(T, B) the policy's values, recomputed (with gradients)."""
    features: torch.Tensor
    """(T, B, F) the policy's features (``PolicyOutput.features``, with gradients)."""
    actions: torch.Tensor
    """(T, B) long, the actions taken."""
    old_log_probs: torch.Tensor
    """(T, B) their log-probabilities when acted."""
    old_values: torch.Tensor
    """(T, B) the values when acted."""
    advantages: torch.Tensor
    """(T, B) GAE advantages (normalised over the rollout unless ``ppo.normalize_advantage=false``)."""
    returns: torch.Tensor
    """(T, B) the value targets (advantages + old values, before normalisation)."""
    rewards: torch.Tensor
    """(T, B) the rewards of the actions."""
    dones: torch.Tensor
    """(T, B) bool: the episode ended with this step's action."""
    episode_start: torch.Tensor
    """(T, B) bool: this step's observation starts an episode."""
    clip: float
    """The current clip range (PPO's, decayed linearly)."""

    @property
    def num_steps(self) -> int:
        """T."""
        return int(self.actions.shape[0])

    @property
    def num_envs(self) -> int:
        """B."""
        return int(self.actions.shape[1])

    def flat(self, x: torch.Tensor) -> torch.Tensor:
        """(T, B, ...) -> (T * B, ...)."""
        return x.reshape(self.num_steps * self.num_envs, *x.shape[2:])

    @property
    def flat_features(self) -> torch.Tensor:
        """(T * B, F)."""
        return self.flat(self.features)

    @property
    def flat_obs(self) -> Dict[str, torch.Tensor]:
        """{key: (T * B, ...)}."""
        return {k: self.flat(v) for k, v in self.obs.items()}


class RLLoss(nn.Module):
    """The reinforcement-learning objective (one per run, ``loss/rl=<name>``).

    A subclass implements ``forward(batch) -> (loss, logs)``: the scalar loss to minimise on the
    ``LossBatch`` and float logs (logged as ``loss/<key>``).  Its config dataclass is registered
    with it; the trainer builds it as ``cls(cfg)``.
    """

    def __init__(self, cfg: Any = None):
        super().__init__()
        self.cfg = cfg

    def forward(self, batch: LossBatch) -> Tuple[torch.Tensor, Logs]:
        raise NotImplementedError


class AuxLoss(nn.Module):
    """An auxiliary loss: a small head on the policy's features, trained with a supervised label.

    Subclasses set ``required_sensors`` (observation keys they read, i.e. registered sensor
    names) and implement ``forward(batch) -> (loss, logs)`` on a ``LossBatch``.  They are built as
    ``cls(cfg, feature_size, num_actions)``: the size of the policy's features and the number of
    actions.  Heads are trained only; the agent's actions never read them.

    Logs: floats; ``count`` is how many steps the loss counted, and every log whose key ends in
    ``accuracy`` is averaged over the minibatches weighted by it (keep both or neither).
    """

    required_sensors: ClassVar[Tuple[str, ...]] = ()

    def __init__(self, cfg: Any, feature_size: int, num_actions: int = 4):
        super().__init__()
        self.cfg = cfg
        self.feature_size = int(feature_size)
        self.num_actions = int(num_actions)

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

    def forward(self, batch: LossBatch) -> Tuple[torch.Tensor, Logs]:
        """The scalar loss averaged over the counted steps (not yet weighted) and float logs such
        as ``{"loss", "accuracy", "count"}``."""
        raise NotImplementedError


AUX_LOSSES: Registry = Registry("auxiliary loss", group="loss/aux", base=AuxLoss, multi=True, required=("forward",))
RL_LOSSES: Registry = Registry("rl loss", group="loss/rl", base=RLLoss, required=("forward",))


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

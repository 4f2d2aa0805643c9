"""PPO's clipped objective (Schulman et al. 2017), as habitat-lab / openai baselines compute it.

For M steps with probability ratio ``r = exp(log pi(a|s) - log pi_old(a|s))`` and advantage
``A`` (normalised over the rollout unless ``ppo.normalize_advantage=false``):

- policy loss  = -mean(min(r A, clip(r, 1 - eps, 1 + eps) A))
- value loss   = 0.5 mean(max((V - R)^2, (V_clip - R)^2)), V_clip = V_old + clip(V - V_old, -eps, eps)
  (``clip_value_loss=False``: 0.5 mean((V - R)^2))
- total        = policy loss + value_coef * value loss - entropy_coef * entropy

``eps`` is passed to ``forward`` because it decays linearly over ``ppo.decay_steps``
(``multion.train.rollout.linear_decay``); Marza et al. 2022 use 0.2, value coef 0.5, entropy 0.01.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import torch

from multion.losses.base import RL_LOSSES, Logs, LossBatch, RLLoss


@dataclass
class PpoLossConfig:
    name: str = "ppo"
    clip: float = 0.2
    """Initial clip range of the probability ratio and of the value change (decays linearly)."""
    value_coef: float = 0.5
    """Weight of the value loss in the total loss."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus (subtracted from the total loss)."""
    clip_value_loss: bool = True
    """Clip the value prediction around the old value and take the larger squared error."""


@RL_LOSSES.register("ppo", PpoLossConfig)
class PpoLoss(RLLoss):
    """PPO's clipped surrogate + clipped value loss + entropy bonus on a batch's T * B steps."""

    def __init__(self, cfg: Optional[PpoLossConfig] = None):
        super().__init__(cfg if cfg is not None else PpoLossConfig())

    def forward(self, batch: LossBatch) -> Tuple[torch.Tensor, Logs]:
        """The objective on ``batch`` at its clip range (``objective`` on its flattened steps)."""
        f = batch.flat
        return self.objective(
            f(batch.logits),
            f(batch.values),
            f(batch.actions),
            f(batch.old_log_probs),
            f(batch.old_values),
            f(batch.advantages),
            f(batch.returns),
            batch.clip,
        )

    def objective(
        self,
        logits: torch.Tensor,
        values: torch.Tensor,
        actions: torch.Tensor,
        old_log_probs: torch.Tensor,
        old_values: torch.Tensor,
        advantages: torch.Tensor,
        returns: torch.Tensor,
        clip: Optional[float] = None,
    ) -> Tuple[torch.Tensor, Logs]:
        """Total loss and logs (policy_loss, value_loss, entropy, approx_kl, clip_fraction, total_loss).

        Args: ``logits`` (M, A); ``values``, ``actions``, ``old_log_probs``, ``old_values``,
        ``advantages``, ``returns`` (M,); ``clip`` the current clip range (``cfg.clip`` if None).
        """
        cfg = self.cfg
        eps = float(cfg.clip if clip is None else clip)
        dist = torch.distributions.Categorical(logits=logits)
        log_probs = dist.log_prob(actions.long())
        entropy = dist.entropy().mean()

        log_ratio = log_probs - old_log_probs
        ratio = torch.exp(log_ratio)
        surr1 = ratio * advantages
        surr2 = torch.clamp(ratio, 1.0 - eps, 1.0 + eps) * advantages
        policy_loss = -torch.min(surr1, surr2).mean()

        if cfg.clip_value_loss:
            values_clipped = old_values + (values - old_values).clamp(-eps, eps)
            value_loss = 0.5 * torch.max((values - returns).pow(2), (values_clipped - returns).pow(2)).mean()
        else:
            value_loss = 0.5 * (values - returns).pow(2).mean()

        total = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy

        with torch.no_grad():
            approx_kl = ((ratio - 1.0) - log_ratio).mean()
            clip_fraction = ((ratio - 1.0).abs() > eps).float().mean()
            stats = torch.stack(
                [policy_loss.detach(), value_loss.detach(), entropy.detach(), approx_kl, clip_fraction, total.detach()]
            ).tolist()
        keys = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "total_loss")
        return total, dict(zip(keys, stats))

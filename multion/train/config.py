"""The training recipe's typed configs: ``PPOConfig`` (``ppo.*``) and ``LossConfig`` (``loss.*``),
validated when they are built (the key, the bad value and what is valid).

Reference values (Marza et al. 2022's ``ppo_multinav.yaml``) are the defaults; where a default
differs from the reference, ``configs/recipe/paper.yaml`` sets the reference's value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, Optional

import numpy as np


@dataclass
class PPOConfig:
    """PPO optimisation (reference values of the paper)."""

    num_steps: int = 128
    """Rollout length per env between updates."""
    epochs: int = 2
    """Passes over each rollout."""
    num_minibatches: int = 4
    """Minibatches per epoch; each holds whole env sequences (num_envs must be divisible)."""
    lr: float = 2.5e-4
    """Adam learning rate (decays linearly to 0 over decay_steps when linear_decay)."""
    eps: float = 1e-5
    """Adam epsilon."""
    gamma: float = 0.99
    """Discount."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    max_grad_norm: float = 0.2
    """Gradient clipping (global norm)."""
    linear_decay: bool = True
    """Decay lr and the PPO clip linearly to 0 over decay_steps env steps (then hold them at 0)."""
    decay_steps: Optional[int] = None
    """Env steps over which lr and clip decay to 0 (an integer > 0); None: the run's planned steps."""
    normalize_advantage: bool = True
    """Normalise advantages to mean 0, std 1 over the rollout (all ranks'); the reference's multinav: False."""
    bootstrap_truncated: bool = False
    """At a time-limit cut add gamma * V(final observation) to the step's reward (False: no bootstrap, as the
    reference)."""
    diagnostics_every: int = 10
    """Per-loss gradient norms (diag/grad_norm/ppo, aux, aux/<name>), measured on the first minibatch
    of every N-th update (0: never). Cost: one extra backward pass per weighted aux loss on that
    minibatch (with 2 x 4 minibatches, about +2 % update time at 10). Every other diag/ key is free."""

    def __post_init__(self) -> None:
        d = self.decay_steps
        if d is not None and (isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d <= 0):
            raise ValueError(
                f"ppo.decay_steps={d!r} is invalid: valid: an integer > 0 (env steps) or null "
                "(decay over the run's planned steps)"
            )
        for key in ("linear_decay", "normalize_advantage", "bootstrap_truncated"):
            v = getattr(self, key)
            if not isinstance(v, (bool, np.bool_)):
                raise ValueError(f"ppo.{key}={v!r} is invalid: valid: true or false")
        e = self.diagnostics_every
        if isinstance(e, bool) or not isinstance(e, (int, np.integer)) or e < 0:
            raise ValueError(f"ppo.diagnostics_every={e!r} is invalid: valid: an integer >= 0 (updates; 0: never)")


@dataclass
class LossConfig:
    """The training objective: an RL loss plus a set of auxiliary losses, each with its weight."""

    rl: Any = None
    """RL loss (``loss/rl=ppo``)."""
    aux: Dict[str, Any] = field(default_factory=dict)
    """Auxiliary losses (``loss/aux=[direction,distance,observed]``; ``loss/aux=[]`` for none)."""
    aux_until_step: Optional[int] = None
    """Auxiliary weights drop to 0 from this env step on (PPO alone afterwards); None: always on."""
    aux_grad_mode: str = "joint"
    """joint: clip PPO + aux gradient together to ppo.max_grad_norm (the reference); separate: each its own clip."""
    aux_max_grad_norm: Optional[float] = None
    """aux_grad_mode=separate: clip of the summed (weighted) aux gradient; None: ppo.max_grad_norm."""
    aux_clip_every: int = 1
    """aux_grad_mode=separate: measure PPO's and the aux gradient's norms apart (two backward passes)
    on every N-th minibatch of an update, the first included, and reuse those clip factors on the
    minibatches between (one backward pass; the scaled sum clipped to the two clips' sum). 1: every
    minibatch (exact). 8 (one measure per update of 2 x 4 minibatches): update x1.3 faster, NoMap."""

    def __post_init__(self) -> None:
        from multion.train.gradients import GRAD_MODES

        if self.aux_grad_mode not in GRAD_MODES:
            raise ValueError(f"loss.aux_grad_mode={self.aux_grad_mode!r} is invalid: valid: {', '.join(GRAD_MODES)}")
        m = self.aux_max_grad_norm
        if m is not None and (
            isinstance(m, bool) or not isinstance(m, (int, float, np.integer, np.floating)) or not 0 < m < math.inf
        ):
            raise ValueError(
                f"loss.aux_max_grad_norm={m!r} is invalid: valid: a number > 0 or null (then ppo.max_grad_norm)"
            )
        e = self.aux_clip_every
        if isinstance(e, bool) or not isinstance(e, (int, np.integer)) or e < 1:
            raise ValueError(
                f"loss.aux_clip_every={e!r} is invalid: valid: an integer >= 1 (minibatches; 1: "
                "measure the clip factors on every minibatch, exact)"
            )


def planned_env_steps(total_steps: int, steps_per_update: int) -> int:
    """Where a run stops: whole updates >= ``total_steps`` (at least one)."""
    import math

    return max(1, math.ceil(int(total_steps) / steps_per_update)) * steps_per_update

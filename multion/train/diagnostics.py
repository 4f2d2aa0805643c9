"""Diagnostics of one rollout, logged under ``diag/`` every update (all cheap: sums over buffers
the rollout has already filled).

- ``diag/explained_variance``: of the value function over the rollout,
  ``1 - Var[returns - values] / Var[returns]`` (``values`` as acted, ``returns`` from GAE); 1 is a
  perfect critic, 0 one that predicts the mean, below 0 worse than that.
- ``diag/action/<found|forward|left|right>``: the share of each action among the rollout's actions.
- ``diag/wrong_found``: the share of the episodes that ended in the rollout which ended by a wrong
  FOUND (absent when none ended), and ``diag/episodes_ended`` their number.

Data-parallel runs sum the rollout's moments over all ranks (``rollout_sums`` then one
``all_reduce_sum_``), so every value is over the job's rollout, exactly.

The gradient diagnostics (``diag/grad_norm/*``, ``diag/clip_factor*``) are computed with the
update, in ``multion.train.gradients``.
"""

from __future__ import annotations

from typing import Dict

import torch

ACTION_NAMES = ("found", "forward", "left", "right")
"""The actions in id order (``multion.sim.simulator.Action``: 0 FOUND, 1 FORWARD, 2 LEFT, 3 RIGHT)."""

_N, _R, _R2, _D, _D2, _ENDED, _WRONG, _ACTIONS = range(8)


def rollout_sums(
    values: torch.Tensor, returns: torch.Tensor, actions: torch.Tensor, episodes_ended: int, wrong_found: int
) -> torch.Tensor:
    """The moments the rollout diagnostics need, as one float64 vector (summable over ranks):
    count, sums of returns and returns^2, of ``returns - values`` and its square, the episodes
    ended and those ended by a wrong FOUND, then the count of each action."""
    ret = returns.detach().double().reshape(-1)
    res = ret - values.detach().double().reshape(-1)
    counts = torch.bincount(actions.detach().reshape(-1).long().cpu(), minlength=len(ACTION_NAMES))
    head = torch.stack(
        [ret.new_tensor(float(ret.numel())), ret.sum(), (ret * ret).sum(), res.sum(), (res * res).sum()]
    ).cpu()
    return torch.cat(
        [
            head,
            torch.tensor([float(episodes_ended), float(wrong_found)], dtype=torch.float64),
            counts[: len(ACTION_NAMES)].double(),
        ]
    )


def _variance(n: float, s: float, s2: float) -> float:
    return max(0.0, (s2 - s * s / n) / n) if n > 0 else float("nan")


def rollout_diagnostics(sums: torch.Tensor) -> Dict[str, float]:
    """The ``diag/`` logs of ``rollout_sums`` (of one rank, or summed over ranks)."""
    v = sums.tolist()
    n = v[_N]
    var_ret = _variance(n, v[_R], v[_R2])
    var_res = _variance(n, v[_D], v[_D2])
    logs = {
        "diag/explained_variance": 1.0 - var_res / var_ret if var_ret > 0 else float("nan"),
        "diag/episodes_ended": v[_ENDED],
    }
    if v[_ENDED] > 0:
        logs["diag/wrong_found"] = v[_WRONG] / v[_ENDED]
    acted = sum(v[_ACTIONS:])
    for name, c in zip(ACTION_NAMES, v[_ACTIONS:]):
        logs[f"diag/action/{name}"] = c / acted if acted > 0 else float("nan")
    return logs


def explained_variance(values: torch.Tensor, returns: torch.Tensor) -> float:
    """``1 - Var[returns - values] / Var[returns]`` over all elements (NaN when Var[returns] is 0)."""
    return rollout_diagnostics(rollout_sums(values, returns, torch.zeros(1, dtype=torch.long), 0, 0))[
        "diag/explained_variance"
    ]


def action_shares(actions: torch.Tensor) -> Dict[str, float]:
    """The share of each action (``found``, ``forward``, ``left``, ``right``) among ``actions``."""
    sums = rollout_sums(torch.zeros(1), torch.zeros(1), actions, 0, 0)
    return {k.rsplit("/", 1)[1]: v for k, v in rollout_diagnostics(sums).items() if k.startswith("diag/action/")}

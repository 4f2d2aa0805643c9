"""The update's logs: one value per key, the mean over its minibatches (and over the ranks); and
what a training iteration logs and shows on the progress bar (``iteration_logs``,
``progress_postfix``).

A minibatch's ``<name>/accuracy`` is weighted by the steps it counted (its ``<name>/count``), so the
update's accuracy is over the update's labelled steps, not a mean of minibatch ratios; a key only
some minibatches log (the per-loss gradient norms, measured on one) is the mean over those that do.
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Tuple

ACCURACY = "accuracy"


def _count_key(key: str) -> str:
    return key[: -len(ACCURACY)] + "count"


class UpdateLogs:
    """Sums of the minibatches' logs, then their means (``means``)."""

    def __init__(self) -> None:
        self.sums: Dict[str, float] = {}
        self.counts: Dict[str, int] = {}

    def add(self, logs: Dict[str, float]) -> None:
        """One minibatch's logs (an accuracy needs its ``count`` key in the same logs)."""
        for k, v in logs.items():
            if k.endswith("/" + ACCURACY):
                n = logs[_count_key(k)]
                v = v * n if n > 0 else 0.0
            self.sums[k] = self.sums.get(k, 0.0) + v
            self.counts[k] = self.counts.get(k, 0) + 1

    def means(self, dist: Any = None) -> Dict[str, float]:
        """The update's value per key; ``dist`` (``reduce_means``) first averages the sums over the
        ranks, which log the same keys (the same losses, the same minibatches)."""
        sums = dist.reduce_means(self.sums) if dist is not None else dict(self.sums)
        out = {}
        for k, v in sums.items():
            if k.endswith("/" + ACCURACY):
                n = sums[_count_key(k)]
                out[k] = v / n if n > 0 else float("nan")
            else:
                out[k] = v / self.counts[k]
        return out


def iteration_logs(
    rollout: Dict[str, float],
    update: Dict[str, float],
    steps: int,
    times: Tuple[float, float, float],
    lr: float,
    clip: float,
    update_index: int,
    stage: Optional[int] = None,
) -> Dict[str, float]:
    """What one training iteration (a rollout, then an update of ``steps`` env steps) logs: the
    rollout's and the update's ``<group>/<name>`` values, the rates from ``times`` (the iteration's,
    the rollout's and the update's seconds), the learning rate, the clip range, the update's index
    and, in a chain, its stage (``train/stage``)."""
    dt, rollout_time, update_time = times
    logs = {k: v for k, v in {**rollout, **update}.items() if "/" in k}
    logs.update(
        {
            "train/fps": steps / dt,
            "train/rollout_fps": steps / rollout_time,
            "train/update_fps": steps / update_time,
            "train/lr": lr,
            "train/clip": clip,
            "train/update": update_index,
        }
    )
    if stage is not None:
        logs["train/stage"] = int(stage)
    return logs


#: The progress bar's summary of an iteration: (its label, the log key, the digits); a key the
#: iteration did not log (no episode ended yet) shows nan.
PROGRESS_FIELDS = (
    ("fps", "train/fps", 0),
    ("R", "train/reward", 2),
    ("succ", "train/success", 2),
    ("pi", "loss/policy_loss", 3),
    ("v", "loss/value_loss", 3),
    ("ev", "diag/explained_variance", 2),
    ("clipx", "diag/clip_factor", 2),
    ("wrongF", "diag/wrong_found", 2),
)


def progress_postfix(logs: Dict[str, float]) -> Dict[str, str]:
    """The progress bar's postfix of an iteration's ``logs`` (``PROGRESS_FIELDS``)."""
    return {label: f"{logs.get(key, float('nan')):.{digits}f}" for label, key, digits in PROGRESS_FIELDS}

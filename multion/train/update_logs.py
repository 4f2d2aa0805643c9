"""The update's logs: one value per key, the mean over its minibatches (and over the ranks).

A minibatch's ``<name>/accuracy`` is weighted by the steps it counted (its ``<name>/count``), so the
update's accuracy is over the update's labelled steps, not a mean of minibatch ratios; a key only
some minibatches log (the per-loss gradient norms, measured on one) is the mean over those that do.
"""

from __future__ import annotations

from typing import Any, Dict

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

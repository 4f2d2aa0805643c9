"""The standard Multi-ON metrics (Wani et al. 2020, "MultiON"; Marza et al. 2022, Sec. 4).

Success, Progress, SPL and PPL exactly as the reference code computes them, plus three plain
counters (distance to goal, episode length, collisions).  Every metric is a pure, vectorised,
read-only function of ``EpisodeStats`` (docs/architecture.md, rules 8 and 11): no loops over envs, no writes.

Definitions (k_ep = the episode's number of goals, k = goals found in order):

- ``success``  = 1 if k == k_ep (and k_ep > 0), else 0.
- ``progress`` = k / k_ep.
- ``spl``      = success · L* / max(L*, L); L* = sum of the k_ep reference legs
  (start->g1 + g1->g2 + ..., between goal positions), L = summed Euclidean step lengths.
- ``ppl``      = progress · L*_k / max(L_k, L*_k); L*_k = the first k legs, L_k = path length at
  the k-th correct FOUND (walking after it does not count); 0 when k == 0.

Division guards (one rule for both ratios): when the denominator ``max(L*, L)`` is 0 — nothing
to walk and nothing walked — the efficiency ratio is 1 (the agent was as efficient as
possible), so SPL/PPL then equal Success/Progress.  Any other case has a positive denominator,
and the ratio lies in [0, 1] (a path shorter than L*, possible because goals count as reached
within 1.5 m, is capped at 1).  An env with ``num_goals == 0`` (an unused slot) scores 0 on
every goal metric rather than dividing by zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Iterable, List, Mapping, Union

import numpy as np

from multion.metrics.base import METRICS, EpisodeStats, Metric

__all__ = [
    "SuccessMetric",
    "SuccessMetricConfig",
    "ProgressMetric",
    "ProgressMetricConfig",
    "SplMetric",
    "SplMetricConfig",
    "PplMetric",
    "PplMetricConfig",
    "DistanceToGoalMetric",
    "DistanceToGoalMetricConfig",
    "EpisodeLengthMetric",
    "EpisodeLengthMetricConfig",
    "CollisionsMetric",
    "CollisionsMetricConfig",
    "efficiency_ratio",
    "build_metrics",
    "compute_metrics",
    "summarize",
]


# -- shared helpers ---------------------------------------------------------------------------
def efficiency_ratio(optimal: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """``optimal / max(optimal, actual)`` elementwise, 1 where both are 0 (see module doc)."""
    optimal = np.asarray(optimal, np.float64)
    denom = np.maximum(optimal, np.asarray(actual, np.float64))
    safe = np.where(denom > 0, denom, 1.0)
    return np.where(denom > 0, optimal / safe, 1.0)


def _found(stats: EpisodeStats) -> np.ndarray:
    """Goals found, clipped to [0, num_goals] so that a stray value cannot exceed 100 %."""
    return np.clip(np.asarray(stats.goals_found), 0, np.asarray(stats.num_goals))


def _success(stats: EpisodeStats) -> np.ndarray:
    num = np.asarray(stats.num_goals)
    return ((num > 0) & (np.asarray(stats.goals_found) >= num)).astype(np.float64)


def _progress(stats: EpisodeStats) -> np.ndarray:
    num = np.asarray(stats.num_goals)
    return np.where(num > 0, _found(stats) / np.maximum(num, 1), 0.0).astype(np.float64)


def _reference_prefix(stats: EpisodeStats, upto: np.ndarray) -> np.ndarray:
    """(N,) sum of the first ``upto[i]`` reference legs of each env (padding never counts)."""
    ref = np.asarray(stats.reference_lengths, np.float64)
    legs = np.arange(ref.shape[1])[None, :]
    return np.where(legs < np.asarray(upto)[:, None], ref, 0.0).sum(axis=1)


# -- metrics ----------------------------------------------------------------------------------
@dataclass
class SuccessMetricConfig:
    name: str = "success"
    """Registry name (picks this metric)."""


@METRICS.register("success", SuccessMetricConfig)
class SuccessMetric(Metric):
    """1.0 where all goals were found in order within the limit, else 0."""

    def compute(self, stats: EpisodeStats) -> np.ndarray:
        return _success(stats)


@dataclass
class ProgressMetricConfig:
    name: str = "progress"
    """Registry name (picks this metric)."""


@METRICS.register("progress", ProgressMetricConfig)
class ProgressMetric(Metric):
    """Fraction of the episode's goals found in order."""

    def compute(self, stats: EpisodeStats) -> np.ndarray:
        return _progress(stats)


@dataclass
class SplMetricConfig:
    name: str = "spl"
    """Registry name (picks this metric)."""


@METRICS.register("spl", SplMetricConfig)
class SplMetric(Metric):
    """Success weighted by path length: success · L*/max(L*, L) over the whole episode."""

    def compute(self, stats: EpisodeStats) -> np.ndarray:
        optimal = _reference_prefix(stats, np.asarray(stats.num_goals))
        return _success(stats) * efficiency_ratio(optimal, stats.path_length)


@dataclass
class PplMetricConfig:
    name: str = "ppl"
    """Registry name (picks this metric)."""


@METRICS.register("ppl", PplMetricConfig)
class PplMetric(Metric):
    """Progress weighted by path length, measured up to the last correct FOUND."""

    def compute(self, stats: EpisodeStats) -> np.ndarray:
        k = _found(stats)
        optimal = _reference_prefix(stats, k)
        at_found = np.asarray(stats.path_length_at_found, np.float64)
        idx = np.clip(k - 1, 0, at_found.shape[1] - 1)[:, None]
        walked = np.take_along_axis(at_found, idx, axis=1)[:, 0]
        # k == 0: the gathered slot is NaN (never found); the value is 0 by definition.
        walked = np.where(k > 0, walked, 0.0)
        return np.where(k > 0, _progress(stats) * efficiency_ratio(optimal, walked), 0.0)


@dataclass
class DistanceToGoalMetricConfig:
    name: str = "distance_to_goal"
    """Registry name (picks this metric)."""


@METRICS.register("distance_to_goal", DistanceToGoalMetricConfig)
class DistanceToGoalMetric(Metric):
    """Geodesic distance to the current goal (to the last goal once all are found), m."""

    def compute(self, stats: EpisodeStats) -> np.ndarray:
        return np.array(stats.distance_to_goal, np.float64)


@dataclass
class EpisodeLengthMetricConfig:
    name: str = "episode_length"
    """Registry name (picks this metric)."""


@METRICS.register("episode_length", EpisodeLengthMetricConfig)
class EpisodeLengthMetric(Metric):
    """Actions taken this episode."""

    def compute(self, stats: EpisodeStats) -> np.ndarray:
        return np.array(stats.steps, np.float64)


@dataclass
class CollisionsMetricConfig:
    name: str = "collisions"
    """Registry name (picks this metric)."""


@METRICS.register("collisions", CollisionsMetricConfig)
class CollisionsMetric(Metric):
    """Blocked forward steps this episode."""

    def compute(self, stats: EpisodeStats) -> np.ndarray:
        return np.array(stats.collisions, np.float64)


# -- assembling and evaluating ----------------------------------------------------------------
def build_metrics(cfg_mapping: Any) -> Dict[str, Metric]:
    """Metrics by name from a config mapping as Hydra composes it.

    ``cfg_mapping`` maps a key to a metric config (``{"success": {"name": "success"}, ...}``; a
    DictConfig, a dict of dicts or of config dataclasses).  The config's ``name`` picks the
    metric (the key when it has none); an unknown name raises ``RegistryError`` listing the
    known ones, and a mismatching key/name is an error since the key is the log name.
    """
    if cfg_mapping is None:
        return {}
    if not isinstance(cfg_mapping, Mapping):
        raise TypeError(
            f"metrics: a mapping of metric key -> config (e.g. {{'success': {{'name': 'success'}}}}), "
            f"got {type(cfg_mapping).__name__}"
        )
    metrics: Dict[str, Metric] = {}
    for key, node in cfg_mapping.items():
        name = getattr(node, "name", None) if not isinstance(node, Mapping) else node.get("name")
        name = key if name is None else name
        if name != key:
            raise ValueError(f"metric config under key {key!r} names metric {name!r}; they must match")
        metrics[name] = METRICS.build(name, METRICS.typed(node, default=key, where=f"metrics.{key}"))
    return metrics


MetricsSpec = Union[Mapping[str, Metric], Iterable[Union[str, Metric]]]


def compute_metrics(names_or_metrics: MetricsSpec, stats: EpisodeStats) -> Dict[str, np.ndarray]:
    """``{name: (N,) float array}`` for the given metric names, ``Metric`` objects or a
    ``build_metrics`` result; a name is built with its default config."""
    if isinstance(names_or_metrics, Mapping):
        items = list(names_or_metrics.values())
    elif isinstance(names_or_metrics, (str, Metric)):
        items = [names_or_metrics]
    else:
        items = list(names_or_metrics)
    out: Dict[str, np.ndarray] = {}
    for item in items:
        metric = item if isinstance(item, Metric) else METRICS.build(item, METRICS.make_config(item))
        out[metric.uuid] = np.asarray(metric.compute(stats), np.float64)
    return out


def summarize(per_episode: List[Mapping[str, Any]]) -> Dict[str, float]:
    """Mean of each metric over episodes, for evaluation tables.

    Each entry holds one episode's final values (scalars, or arrays of several episodes, which
    count one episode per element).  Every entry must name the same metrics: a metric missing
    from some episodes would silently be averaged over a different set, so it is an error.
    """
    if not per_episode:
        return {}
    keys = set(per_episode[0])
    for i, ep in enumerate(per_episode):
        if set(ep) != keys:
            raise ValueError(
                f"episode {i} has metrics {sorted(ep)}, episode 0 has {sorted(keys)}; "
                "summarize needs the same metrics in every episode"
            )
    return {
        k: float(np.mean(np.concatenate([np.ravel(np.asarray(ep[k], np.float64)) for ep in per_episode])))
        for k in sorted(keys)
    }

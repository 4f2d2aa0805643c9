"""multion.metrics: read-only metrics of the Multi-ON task (Success, Progress, SPL, PPL, ...).

Importing the package registers every standard metric in ``METRICS``.

May import ``multion.core`` only; never the floors above.
"""

from multion.metrics import base, standard  # noqa: F401  (registers the metrics)
from multion.metrics.base import METRICS, EpisodeStats, Metric
from multion.metrics.standard import build_metrics, compute_metrics, summarize

__all__ = ["METRICS", "EpisodeStats", "Metric", "build_metrics", "compute_metrics", "summarize"]

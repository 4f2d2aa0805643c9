"""Experiment tracking: every training run is an mlflow run (docs/architecture.md, rule 1: one registry).

The package's public interface is what this module exports; its modules, one concept each:

- ``tracker``: the trackers the trainer logs a run with (``TRACKERS``, ``build_tracker``,
  ``MlflowTracker``: start or resume a run, log params / metrics / tags / artifacts, end), and
  ``check_reachable`` for a tracking server;
- ``store``: the mlflow store (URI forms, the client, mlflow's limits, bounded HTTP retries and an
  unreachable server, the experiment a run goes in, the logging calls sent to a run);
- ``readers``: runs and metric histories read back (``read_runs``, ``metric_history``) for tables,
  plots, job records and sweeps;
- ``pending``: the offline buffer of logging calls a run kept while its server was unreachable
  (the pending file) and its upload (``replay_pending``, ``python -m multion.train.tracking replay``);
- ``naming``: run names, searchable tags and the code version a run is tagged with;
- ``params``: a config as plain values and flat mlflow params (``flatten_config``).

Imports of the package go through this module; the modules import each other, never this one.
"""

from multion.train.tracking.naming import git_commit, job_run_name, run_name_of, run_tags
from multion.train.tracking.params import flatten_config
from multion.train.tracking.pending import PENDING_PREFIX, PendingFileError, replay_pending
from multion.train.tracking.readers import metric_history, read_runs
from multion.train.tracking.store import (
    EXPERIMENT_KIND,
    RUN_STATUSES,
    TrackingStoreError,
    is_remote_uri,
    log_artifacts_to_run,
    resolve_tracking_uri,
)
from multion.train.tracking.tracker import (
    TRACKERS,
    MlflowTracker,
    MlflowTrackerConfig,
    NullTracker,
    NullTrackerConfig,
    Tracker,
    build_tracker,
    check_reachable,
)

__all__ = [
    "TrackingStoreError",
    "is_remote_uri",
    "TRACKERS",
    "Tracker",
    "NullTracker",
    "NullTrackerConfig",
    "MlflowTracker",
    "MlflowTrackerConfig",
    "build_tracker",
    "check_reachable",
    "flatten_config",
    "git_commit",
    "run_tags",
    "run_name_of",
    "job_run_name",
    "EXPERIMENT_KIND",
    "resolve_tracking_uri",
    "read_runs",
    "metric_history",
    "log_artifacts_to_run",
    "replay_pending",
    "PendingFileError",
    "PENDING_PREFIX",
    "RUN_STATUSES",
]

"""Runs read back from a store: what the experiment tools (tables, plots, job records, sweeps)
read of the runs a tracker logged.

Both readers take the config's ``uri`` (``multion.train.tracking.store.resolve_tracking_uri``);
a local store folder that does not exist yet reads as empty and is not created.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from multion.train.tracking.store import DB_FILE, DEFAULT_STORE_DIR, mlflow_client, resolve_tracking_uri


def _reader(uri: str) -> Optional[Any]:
    """A client for ``uri``, or ``None`` when a local store folder does not exist yet."""
    raw = (uri or "").strip()
    if not raw or "://" not in raw:
        if not (Path(raw or DEFAULT_STORE_DIR).expanduser() / DB_FILE).exists():
            return None
    tracking_uri, _ = resolve_tracking_uri(raw)
    return mlflow_client(tracking_uri)


def read_runs(uri: str, experiment: str, filter_string: str = "") -> List[Dict[str, Any]]:
    """All runs of ``experiment`` (newest first) as dicts with keys ``run_id``, ``run_name``,
    ``status``, ``start_time``, ``end_time`` (ms), ``params``, ``tags`` and ``metrics`` (latest
    value per key).  ``filter_string`` is mlflow's search syntax (``"tags.agent = 'ppo'"``).
    A missing store or experiment gives ``[]``."""
    client = _reader(uri)
    if client is None:
        return []
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    out: List[Dict[str, Any]] = []
    token = None
    while True:
        page = client.search_runs([exp.experiment_id], filter_string=filter_string, max_results=1000, page_token=token)
        for run in page:
            out.append(
                {
                    "run_id": run.info.run_id,
                    "run_name": run.info.run_name,
                    "status": run.info.status,
                    "start_time": run.info.start_time,
                    "end_time": run.info.end_time,
                    "params": dict(run.data.params),
                    "tags": {k: v for k, v in run.data.tags.items()},
                    "metrics": dict(run.data.metrics),
                }
            )
        token = page.token
        if not token:
            break
    return out


def metric_history(uri: str, run_id: str, key: str) -> List[Tuple[int, float]]:
    """``[(step, value), ...]`` of one metric of one run, sorted by step (then log time)."""
    client = _reader(uri)
    if client is None:
        return []
    hist = client.get_metric_history(run_id, key)
    return [(m.step, m.value) for m in sorted(hist, key=lambda m: (m.step, m.timestamp))]

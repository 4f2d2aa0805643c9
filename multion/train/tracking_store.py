"""The mlflow store: its URI forms, the client, mlflow's limits, bounded HTTP retries, readers.

Part of ``multion.train.tracking`` (see its docstring for the store format and the tracking
server); the readers (``read_runs``, ``metric_history``, ``log_artifacts_to_run``) serve the
experiment tools (tables, plots).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import subprocess
import warnings
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

from multion.core.registry import config_to_dict

MAX_PARAM_VAL_LENGTH = 6000
MAX_TAG_VAL_LENGTH = 8000
MAX_PARAMS_TAGS_PER_BATCH = 100
MAX_METRICS_PER_BATCH = 1000

RUN_STATUSES = ("FINISHED", "FAILED", "KILLED")
DEFAULT_STORE_DIR = "mlruns"
DB_FILE = "mlflow.db"
ARTIFACT_DIR = "artifacts"
PENDING_PREFIX = "mlflow_pending_"
DEFAULT_PENDING_DIR = "mlflow_pending"


# -- helpers ----------------------------------------------------------------------------------
def _is_scalar(value: Any) -> bool:
    return value is None or isinstance(value, (str, bool, int, float))


def _plain(obj: Any) -> Any:
    """``obj`` as plain YAML-safe types (dicts, lists, scalars; anything else as ``str``)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = dataclasses.asdict(obj)
    elif type(obj).__module__.startswith("omegaconf"):
        obj = config_to_dict(obj) if isinstance(obj, Mapping) else list(obj)
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if _is_scalar(obj):
        return obj
    if hasattr(obj, "item") and callable(obj.item):  # numpy / torch scalars
        try:
            return obj.item()
        except (TypeError, ValueError):
            pass
    return str(obj)


def _nested(cfg: Any) -> dict:
    """A plain nested dict from a mapping, dataclass or OmegaConf node."""
    return _plain(config_to_dict(cfg))


def flatten_config(nested: Any, prefix: str = "", sep: str = ".") -> Dict[str, Any]:
    """``{"a": {"b": {"c": 1}}}`` -> ``{"a.b.c": 1}``.

    Scalars keep their type; a list (or tuple) of scalars becomes one string joined with ``","``
    (``[1, 2]`` -> ``"1,2"``, ``[]`` -> ``""``); a list holding mappings or lists is flattened by
    index (``a.0.b``).  An empty mapping is kept as ``"{}"`` so that the key still shows.
    Accepts a mapping, a dataclass instance or an OmegaConf node.
    """
    data = _nested(nested)
    out: Dict[str, Any] = {}

    def walk(value: Any, key: str) -> None:
        if isinstance(value, Mapping):
            if not value and key:
                out[key] = "{}"
            for k, v in value.items():
                walk(v, f"{key}{sep}{k}" if key else str(k))
        elif isinstance(value, (list, tuple)):
            if all(_is_scalar(v) for v in value):
                out[key] = ",".join(str(v) for v in value)
            else:
                for i, v in enumerate(value):
                    walk(v, f"{key}{sep}{i}")
        else:
            out[key] = value

    walk(data, prefix)
    return out


_GIT_COMMIT: Optional[str] = None


def git_commit() -> str:
    """HEAD sha of the git repository holding the ``multion`` sources, else ``"unknown"``.

    Falls back to the current directory's repository when the package is not in one
    (an installed wheel).  Cached per process.
    """
    global _GIT_COMMIT
    if _GIT_COMMIT is not None:
        return _GIT_COMMIT
    sha = "unknown"
    for where in (Path(__file__).resolve().parent, Path.cwd()):
        try:
            res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            continue
        if res.returncode == 0 and res.stdout.strip():
            sha = res.stdout.strip()
            break
    _GIT_COMMIT = sha
    return sha


def _multion_version() -> str:
    try:
        import multion

        return str(multion.__version__)
    except Exception:  # pragma: no cover - the package always has a version
        return "unknown"


def resolve_tracking_uri(uri: str = "") -> Tuple[str, Optional[str]]:
    """``(tracking_uri, artifact_location)`` for a config's ``uri`` (see the module doc).

    ``artifact_location`` is the root given to a newly created experiment, or ``None`` to let
    mlflow / the server decide.  Local folders are made absolute (against the current directory)
    and created.
    """
    uri = (uri or "").strip()
    if not uri or "://" not in uri:
        folder = Path(uri or DEFAULT_STORE_DIR).expanduser().resolve()
        folder.mkdir(parents=True, exist_ok=True)
        return f"sqlite:///{folder / DB_FILE}", (folder / ARTIFACT_DIR).as_uri()
    if uri.startswith("sqlite:///"):
        path, sep, query = uri[len("sqlite:///") :].partition("?")
        if path and path != ":memory:":
            db = Path(path).expanduser().resolve()  # a relative path is against the current dir
            db.parent.mkdir(parents=True, exist_ok=True)
            return f"sqlite:///{db}{sep}{query}", (db.parent / ARTIFACT_DIR).as_uri()
    return uri, None


_DB_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql")


def _client(tracking_uri: str):
    """An ``MlflowClient``; for a database store, the store is opened here.

    mlflow 3.x's SQLAlchemy models trigger SQLAlchemy's ``SADeprecationWarning`` ("The
    ``noload`` loader strategy is deprecated") when the ORM mappers are first configured; under
    ``-W error`` / ``filterwarnings = error`` that breaks every query.  The mappers are
    configured once per process, so doing it here with that warning silenced makes the store
    usable under strict warning filters.
    """
    from mlflow import MlflowClient

    if tracking_uri.split(":", 1)[0].split("+", 1)[0] not in _DB_SCHEMES:
        return MlflowClient(tracking_uri=tracking_uri)
    with warnings.catch_warnings():
        try:
            from sqlalchemy.exc import SADeprecationWarning

            warnings.simplefilter("ignore", SADeprecationWarning)
        except ImportError:  # pragma: no cover - sqlalchemy ships with mlflow
            pass
        client = MlflowClient(tracking_uri=tracking_uri)  # opens (and migrates) the store
        try:
            from sqlalchemy.orm import configure_mappers

            configure_mappers()
        except Exception:  # pragma: no cover - best effort; real errors surface on use
            pass
    return client


def _chunks(items: List[Any], size: int) -> Iterable[List[Any]]:
    for i in range(0, len(items), size):
        yield items[i : i + size]


def _to_float(value: Any) -> Optional[float]:
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


# -- a tracking server that goes away ---------------------------------------------------------
_HTTP_ENV_VARS = (
    ("http_max_retries", "MLFLOW_HTTP_REQUEST_MAX_RETRIES"),
    ("http_backoff_factor", "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR"),
    ("http_timeout_s", "MLFLOW_HTTP_REQUEST_TIMEOUT"),
)
_HTTP_DEFAULTS = {"http_max_retries": 2, "http_backoff_factor": 1, "http_timeout_s": 10}


def _is_http(tracking_uri: Optional[str]) -> bool:
    return bool(tracking_uri) and tracking_uri.split(":", 1)[0].lower() in ("http", "https")


class _DropRetryWarnings(logging.Filter):
    """Hides urllib3's "Retrying (Retry(total=...)) after connection broken" lines: the tracker
    says once, in its own words, that the server is away."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Retrying (")


_RETRY_FILTER = _DropRetryWarnings()


@contextlib.contextmanager
def _http_env(tracking_uri: Optional[str], settings: Mapping[str, Any]):
    """mlflow's ``MLFLOW_HTTP_REQUEST_*`` variables set from ``settings`` (config field name ->
    value, ``None`` = leave as is) while the block runs; nothing for a non-http URI.

    mlflow 3.18 reads these variables on every request (``mlflow.utils.rest_utils.http_request``),
    so setting them around a call is enough, and the rest of the process keeps its own values.
    """
    if not _is_http(tracking_uri):
        yield
        return
    saved: Dict[str, Optional[str]] = {}
    for field, var in _HTTP_ENV_VARS:
        value = settings.get(field)
        if value is None:
            continue
        saved[var] = os.environ.get(var)
        os.environ[var] = str(int(value))
    logger = logging.getLogger("urllib3.connectionpool")
    logger.addFilter(_RETRY_FILTER)
    try:
        yield
    finally:
        logger.removeFilter(_RETRY_FILTER)
        for var, old in saved.items():
            if old is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = old


def _unreachable(exc: BaseException) -> bool:
    """Whether ``exc`` (or an exception it was raised from) says the server could not be reached:
    connection refused / reset, a timeout, or retries used up on 5xx answers."""
    kinds: List[type] = [ConnectionError, TimeoutError]
    try:
        import requests.exceptions as rex

        kinds += [rex.ConnectionError, rex.Timeout, rex.RetryError, rex.ChunkedEncodingError]
    except ImportError:  # pragma: no cover - requests ships with mlflow
        pass
    try:
        import urllib3.exceptions as uex

        kinds += [uex.MaxRetryError, uex.NewConnectionError, uex.ProtocolError, uex.TimeoutError]
    except ImportError:  # pragma: no cover
        pass
    seen = set()
    e: Optional[BaseException] = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, tuple(kinds)):
            return True
        e = e.__cause__ or e.__context__
    return False


def _short_error(exc: BaseException) -> str:
    """The innermost cause of ``exc`` in one short line (``ConnectionRefusedError: [Errno 111] ...``)."""
    seen, e, last = set(), exc, exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        last = e
        e = e.__cause__ or e.__context__
    text = " ".join(str(last).split())
    if len(text) > 200:
        text = text[:197] + "..."
    return f"{type(last).__name__}: {text}" if text else type(last).__name__


def _reader(uri: str) -> Optional[Any]:
    """A client for ``uri``, or ``None`` when a local store folder does not exist yet."""
    raw = (uri or "").strip()
    if not raw or "://" not in raw:
        if not (Path(raw or DEFAULT_STORE_DIR).expanduser() / DB_FILE).exists():
            return None
    tracking_uri, _ = resolve_tracking_uri(raw)
    return _client(tracking_uri)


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


def log_artifacts_to_run(uri: str, run_id: str, paths: Sequence[str], artifact_path: Optional[str] = None) -> None:
    """Add files to an existing (possibly finished) run, e.g. a sweep's table to its parent run."""
    client = _client(resolve_tracking_uri(uri)[0])
    for path in paths:
        client.log_artifact(run_id, path, artifact_path)


def metric_history(uri: str, run_id: str, key: str) -> List[Tuple[int, float]]:
    """``[(step, value), ...]`` of one metric of one run, sorted by step (then log time)."""
    client = _reader(uri)
    if client is None:
        return []
    hist = client.get_metric_history(run_id, key)
    return [(m.step, m.value) for m in sorted(hist, key=lambda m: (m.step, m.timestamp))]

"""The mlflow store: where runs go, the client, mlflow's limits, a server that goes away, the
experiment a run goes in, and the logging calls sent to a run.

Store format.  mlflow 3.x refuses the plain file store (``file:///.../mlruns``: "the filesystem
tracking backend is in maintenance mode", an ``MlflowException`` unless
``MLFLOW_ALLOW_FILE_STORE=true``), so the local default is a SQLite database inside a folder
(``resolve_tracking_uri``):

    uri=""            -> ./mlruns/mlflow.db (sqlite, resolved against the current directory at
                         ``start``) with artifacts under ./mlruns/artifacts/<exp id>/<run id>/
    uri="some/dir"    -> the same layout inside that folder (a bare path, no ``scheme://``)
    uri="sqlite:///abs/path/x.db"
                      -> that database, artifacts under ``<db folder>/artifacts``
    uri="http://host:port" (or any other URI mlflow accepts)
                      -> passed through; the server decides where artifacts go

Works offline, needs no server; ``mlflow ui --backend-store-uri sqlite:///mlruns/mlflow.db``
browses it.  ``MLFLOW_TRACKING_URI`` is not consulted: the config's ``uri`` says where runs go.

One tracking server.  ``uri="http://host:5000"`` sends every job's run to an ``mlflow server``
(sqlite or another database behind it, artifacts proxied to ``--artifacts-destination``).  For an
http(s) URI mlflow's own HTTP retries are bounded (``http_env``: mlflow's ``MLFLOW_HTTP_REQUEST_*``
variables, set for the duration of each call only, from the tracker config's ``http_*`` fields,
``HTTP_DEFAULTS``); ``is_unreachable`` tells a server that cannot be reached (connection refused
or reset, timeout, 5xx after the retries) from one that answered and refused.

The logging calls.  Every call a tracker makes on its run is a plain JSON-safe dict (an *op*:
``log_batch``, ``log_artifact``, ``log_text``, ``log_dict``, ``set_terminated``, with ``run_id``
and ``uri``), sent by ``apply_op``; the same dicts are what the pending file keeps
(``multion.train.tracking.pending``).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import warnings
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from multion.core.files import is_disk_full

MAX_PARAM_VAL_LENGTH = 6000
MAX_TAG_VAL_LENGTH = 8000
MAX_PARAMS_TAGS_PER_BATCH = 100
MAX_METRICS_PER_BATCH = 1000

RUN_STATUSES = ("FINISHED", "FAILED", "KILLED")
DEFAULT_STORE_DIR = "mlruns"
DB_FILE = "mlflow.db"
ARTIFACT_DIR = "artifacts"


# -- where runs go ----------------------------------------------------------------------------
def resolve_tracking_uri(uri: str = "") -> Tuple[str, Optional[str]]:
    """``(tracking_uri, artifact_location)`` for a config's ``uri`` (see the module doc).

    ``artifact_location`` is the root given to a newly created experiment, or ``None`` to let
    mlflow / the server decide.  Local folders are made absolute (against the current directory)
    and created.
    """
    uri = (uri or "").strip()
    if not uri or "://" not in uri:
        folder = Path(uri or DEFAULT_STORE_DIR).expanduser().resolve()
        _make_store_folder(folder, uri)
        return f"sqlite:///{folder / DB_FILE}", (folder / ARTIFACT_DIR).as_uri()
    if uri.startswith("sqlite:///"):
        path, sep, query = uri[len("sqlite:///") :].partition("?")
        if path and path != ":memory:":
            db = Path(path).expanduser().resolve()  # a relative path is against the current dir
            _make_store_folder(db.parent, uri)
            return f"sqlite:///{db}{sep}{query}", (db.parent / ARTIFACT_DIR).as_uri()
    return uri, None


def _make_store_folder(folder: Path, uri: str) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        why = write_failure(e) or e.strerror or str(e)
        raise TrackingStoreError(
            f"tracking.uri={uri}: cannot make the mlflow store's folder {folder} ({why}); "
            "point tracking.uri at a folder this user can write, or use tracking=none"
        ) from None


_DB_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql")


def mlflow_client(tracking_uri: str):
    """An ``MlflowClient``; for a database store, the store is opened here.

    mlflow 3.x's SQLAlchemy models trigger SQLAlchemy's ``SADeprecationWarning`` ("The
    ``noload`` loader strategy is deprecated") when the ORM mappers are first configured; under
    ``-W error`` / ``filterwarnings = error`` that breaks every query.  The mappers are
    configured once per process, so doing it here with that warning silenced makes the store
    usable under strict warning filters.
    """
    # lazy: mlflow is heavy; tracking loads with the plugins at every command's start
    from mlflow import MlflowClient

    if tracking_uri.split(":", 1)[0].split("+", 1)[0] not in _DB_SCHEMES:
        return MlflowClient(tracking_uri=tracking_uri)
    with warnings.catch_warnings():
        try:
            # lazy: mlflow's dependency, loaded with mlflow
            from sqlalchemy.exc import SADeprecationWarning

            warnings.simplefilter("ignore", SADeprecationWarning)
        except ImportError:  # pragma: no cover - sqlalchemy ships with mlflow
            pass
        try:
            with _sqlite_init_lock(tracking_uri):
                client = MlflowClient(tracking_uri=tracking_uri)  # opens (and migrates) the store
        except Exception as e:
            unwritable = unwritable_store_error(tracking_uri, e)
            if unwritable is None:
                raise
            raise unwritable from None
        try:
            # lazy: mlflow's dependency, loaded with mlflow
            from sqlalchemy.orm import configure_mappers

            configure_mappers()
        except Exception:  # pragma: no cover - best effort; real errors surface on use
            pass
    return client


@contextlib.contextmanager
def _sqlite_init_lock(tracking_uri: str):
    """Hold an exclusive lock beside a sqlite store while it is opened: mlflow creates a new store's
    tables on open, and two processes opening one new store at once (two sweeps started together)
    would both create them ("table ... already exists")."""
    if not tracking_uri.startswith("sqlite:///"):
        yield
        return
    # lazy: POSIX only
    import fcntl

    db = Path(tracking_uri[len("sqlite:///") :].partition("?")[0])
    with open(db.with_name(f".{db.name}.lock"), "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


# -- a tracking server that goes away ---------------------------------------------------------
_HTTP_ENV_VARS = (
    ("http_max_retries", "MLFLOW_HTTP_REQUEST_MAX_RETRIES"),
    ("http_backoff_factor", "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR"),
    ("http_timeout_s", "MLFLOW_HTTP_REQUEST_TIMEOUT"),
)
HTTP_DEFAULTS = {"http_max_retries": 2, "http_backoff_factor": 1, "http_timeout_s": 10}
"""The ``http_*`` settings of ``MlflowTrackerConfig`` by default (``None`` there = mlflow's own)."""


#: URI schemes of stores on this machine: a plain path, ``file:``, ``sqlite:`` (a database file).
LOCAL_SCHEMES = ("", "file", "sqlite")


def is_remote_uri(uri: Optional[str]) -> bool:
    """Whether ``uri`` names a store elsewhere (an mlflow server, a database server), not a folder
    or a database file of this machine."""
    raw = str(uri or "").strip()
    return "://" in raw and raw.split(":", 1)[0].lower() not in LOCAL_SCHEMES


def _is_http(tracking_uri: Optional[str]) -> bool:
    return bool(tracking_uri) and tracking_uri.split(":", 1)[0].lower() in ("http", "https")


class _DropRetryWarnings(logging.Filter):
    """Hides urllib3's "Retrying (Retry(total=...)) after connection broken" lines: the tracker
    says once, in its own words, that the server is away."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Retrying (")


_RETRY_FILTER = _DropRetryWarnings()


@contextlib.contextmanager
def http_env(tracking_uri: Optional[str], settings: Mapping[str, Any]):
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


def is_unreachable(exc: BaseException) -> bool:
    """Whether ``exc`` (or an exception it was raised from) says the server could not be reached:
    connection refused / reset, a timeout, or retries used up on 5xx answers."""
    kinds: List[type] = [ConnectionError, TimeoutError]
    try:
        # lazy: mlflow's dependencies, not multion's
        import requests.exceptions as rex

        kinds += [rex.ConnectionError, rex.Timeout, rex.RetryError, rex.ChunkedEncodingError]
    except ImportError:  # pragma: no cover - requests ships with mlflow
        pass
    try:
        # lazy: mlflow's dependencies, not multion's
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


def short_error(exc: BaseException) -> str:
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


# -- the experiment ---------------------------------------------------------------------------
EXPERIMENT_KIND = ("mlflow.experimentKind", "custom_model_development")
"""The experiment tag (key, value) that makes ``mlflow ui`` open an experiment on its runs.

``mlflow ui`` (mlflow 3) opens an experiment without an ``mlflow.experimentKind`` tag in its GenAI
view; the tracker tags the experiment with this kind when it creates or opens it
(``tag_experiment_kind``), so that it opens on the runs and their metrics."""


def tag_experiment_kind(client: Any, experiment: Any) -> None:
    """Set ``EXPERIMENT_KIND`` on an mlflow experiment that has no kind, or only one the UI inferred
    (``*_inferred``, ``no_inferred_type``); a kind someone chose is kept."""
    key, value = EXPERIMENT_KIND
    kind = (experiment.tags or {}).get(key)
    if kind is None or kind.endswith("_inferred") or kind == "no_inferred_type":
        client.set_experiment_tag(experiment.experiment_id, key, value)


def get_or_create_experiment(client: Any, name: str, artifact_location: Optional[str]) -> str:
    """The id of experiment ``name`` (created with ``artifact_location`` when missing, restored
    when deleted), tagged with ``EXPERIMENT_KIND``."""
    exp = client.get_experiment_by_name(name)
    if exp is None:
        try:
            return client.create_experiment(name, artifact_location=artifact_location, tags=dict([EXPERIMENT_KIND]))
        except Exception:  # created concurrently by another process
            exp = client.get_experiment_by_name(name)
            if exp is None:
                raise
    if exp.lifecycle_stage == "deleted":
        client.restore_experiment(exp.experiment_id)
    tag_experiment_kind(client, exp)
    return exp.experiment_id


class TrackingStoreError(RuntimeError):
    """A local store failed under a run (its folder or database deleted or moved while it logged)."""


def local_store_path(tracking_uri: Optional[str]) -> Optional[Path]:
    """The folder or database file of a store on this machine (``None`` for a remote one)."""
    raw = str(tracking_uri or "")
    if is_remote_uri(raw):
        return None
    if raw.startswith("sqlite:///"):
        return Path(raw[len("sqlite:///") :].partition("?")[0])
    return Path(raw[len("file://") :] if raw.startswith("file://") else raw)


_READ_ONLY = ("readonly database", "read-only database", "read-only file system")


def write_failure(error: BaseException) -> Optional[str]:
    """``"the disk is full"`` / ``"it is read-only"`` when ``error`` (or an exception it was raised
    from) says a local store could not be written, else ``None``: a full disk as
    ``multion.core.files.is_disk_full`` tells it (sqlite's "database or disk is full" included),
    sqlite's "attempt to write a readonly database" and the OS's EROFS."""
    seen: set = set()
    e: Optional[BaseException] = error
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        text = str(e).lower()
        code = getattr(e, "errno", None) if isinstance(e, OSError) else None
        if is_disk_full(e):
            return "the disk is full"
        if code == errno.EROFS or any(t in text for t in _READ_ONLY):
            return "it is read-only"
        e = e.__cause__ or e.__context__
    return None


def unwritable_store_error(tracking_uri: Optional[str], error: BaseException) -> Optional[TrackingStoreError]:
    """The one-line error of a local store that cannot be written when a run starts (``None`` when
    ``error`` says something else): where it is, why, and what to do."""
    why = write_failure(error)
    path = local_store_path(tracking_uri)
    if why is None or path is None:
        return None
    fix = "free space there" if why == "the disk is full" else "make it writable"
    return TrackingStoreError(
        f"tracking.uri={tracking_uri}: the mlflow store cannot be written ({why}: {path.parent}); "
        f"{fix}, point tracking.uri at another folder, or use tracking=none"
    )


def store_failure(tracking_uri: Optional[str], run_id: Optional[str], error: BaseException) -> TrackingStoreError:
    """The one-line error of a local store that failed while ``run_id`` logged to it."""
    path = local_store_path(tracking_uri)
    gone = path is not None and not path.exists()
    full = write_failure(error)
    if gone:
        why = f"{path} no longer exists (deleted or moved while the run trained)"
    elif full is not None and path is not None:
        why = f"it cannot be written any more ({full}: {path.parent}; {short_error(error)})"
    else:
        why = short_error(error)
    return TrackingStoreError(f"the mlflow store {tracking_uri} failed under run {run_id}: {why}")


# -- the logging calls ------------------------------------------------------------------------
class MissingArtifact(FileNotFoundError):
    """A kept ``log_artifact`` call whose local file is gone."""


def apply_op(client: Any, op: Mapping[str, Any]) -> None:
    """Send one logging call (an op, as a tracker makes it and a pending file keeps it) to ``client``."""
    # lazy: mlflow is heavy; tracking loads with the plugins at every command's start
    from mlflow.entities import Metric, Param, RunTag

    run_id, kind = op["run_id"], op["op"]
    if kind == "log_batch":
        client.log_batch(
            run_id,
            metrics=[
                Metric(key=k, value=float(v), timestamp=int(t), step=int(st)) for k, v, t, st in op.get("metrics", [])
            ],
            params=[Param(k, v) for k, v in op.get("params", [])],
            tags=[RunTag(k, v) for k, v in op.get("tags", [])],
        )
    elif kind == "log_artifact":
        path = op["local_path"]
        if not os.path.exists(path):
            raise MissingArtifact(f"artifact {path} no longer exists")
        if os.path.isdir(path):
            client.log_artifacts(run_id, path, op.get("artifact_path"))
        else:
            client.log_artifact(run_id, path, op.get("artifact_path"))
    elif kind == "log_text":
        client.log_text(run_id, op["text"], op["artifact_file"])
    elif kind == "log_dict":
        client.log_dict(run_id, op["obj"], op["artifact_file"])
    elif kind == "set_terminated":
        client.set_terminated(run_id, status=op["status"], end_time=op.get("end_time"))
    else:
        raise ValueError(f"unknown logging call {kind!r} in a pending file")


def log_artifacts_to_run(uri: str, run_id: str, paths: Sequence[str], artifact_path: Optional[str] = None) -> None:
    """Add files to an existing (possibly finished) run, e.g. a sweep's table to its parent run."""
    client = mlflow_client(resolve_tracking_uri(uri)[0])
    for path in paths:
        client.log_artifact(run_id, path, artifact_path)


def held_steps(client: Any, run: Any) -> Dict[str, int]:
    """The last step of each metric ``run`` holds (one history read per metric key)."""
    out: Dict[str, int] = {}
    for key in run.data.metrics:
        history = client.get_metric_history(run.info.run_id, key)
        if history:
            out[str(key)] = max(int(m.step) for m in history)
    return out

"""The trackers: what the trainer logs a run with (docs/architecture.md, rule 1: one registry).

``TRACKERS`` holds the tracker plugins, picked by ``tracking=<name>``:

- ``none`` (:class:`NullTracker`): every method is a no-op; ``tracking=none`` turns tracking off.
- ``mlflow`` (:class:`MlflowTracker`): logs to an mlflow tracking store
  (``multion.train.tracking.store``: the URI forms, the client) through an explicit
  ``mlflow.MlflowClient`` and run id, never through mlflow's global "active run", so that two
  trackers (two runs) can live side by side in one process.

Logged per run: the nested config flattened to params (``flatten_config``: ``{"ppo.clip": 0.2}``),
the nested config as the artifact ``config.yaml``, tags (always ``git_commit`` and
``multion_version``), namespaced metrics (``train/reward``, ``loss/value``, ``eval/success``;
non-finite values are skipped with a warning) and any artifacts.  ``start(run_id=...)`` resumes a
run: new params are added, changed ones keep their logged value (mlflow params are immutable) and
the resumed config is then saved as ``resume/config.yaml``.

A server that goes away.  When a logging call (metrics, params, tags, artifacts, the final status)
fails because an http(s) server cannot be reached (connection refused or reset, timeout, 5xx after
the bounded retries of ``store.http_env``), training goes on: the tracker prints one line (the
URI, the error, where the calls are kept), keeps the call and every later one in memory and
appends them to the pending file ``mlflow_pending_<run id>.jsonl`` in ``pending_dir`` (default:
the run config's ``checkpoint_dir``, else ``./mlflow_pending``; ``multion.train.tracking.pending``),
and resends them, in order, on the first logging call ``retry_interval_s`` (30 s) after the last
failed try, and at ``end()``.  When they all went through the file is removed; when the server is
still away at ``end()`` the file stays and the tracker prints the command that uploads it later::

    python -m multion.train.tracking replay checkpoints/<run>/mlflow_pending_<run id>.jsonl [--uri URI]

(``replay_pending``).  Checkpoints are local files and are never affected.  The run must exist on
the server, so ``start`` itself still fails when the server cannot be reached then.

Costs (mlflow 3.18, sqlite, CPU): ``import mlflow`` 2-4 s, so it is imported lazily and
``tracking=none`` costs nothing; the first ``start`` on a *new* store runs mlflow's ~70 alembic
schema migrations (3 s idle, much longer on a loaded machine); opening an existing store ~1 s
the first time in a process, then ``start`` ~0.1 s; ``log_metrics`` one small sqlite write
(tens of milliseconds), so log once per update, not per env step.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, Optional

import yaml
from tqdm import tqdm

from multion.core.registry import Registry
from multion.train.tracking.naming import git_commit, multion_version
from multion.train.tracking.params import flatten_config, plain_config, plain_value
from multion.train.tracking.pending import (
    DEFAULT_PENDING_DIR,
    append_op,
    check_ops,
    describe_ops,
    pending_file_path,
    read_ops,
    write_ops,
)
from multion.train.tracking.store import (
    HTTP_DEFAULTS,
    MAX_METRICS_PER_BATCH,
    MAX_PARAM_VAL_LENGTH,
    MAX_PARAMS_TAGS_PER_BATCH,
    MAX_TAG_VAL_LENGTH,
    RUN_STATUSES,
    apply_op,
    get_or_create_experiment,
    held_steps,
    http_env,
    is_unreachable,
    local_store_path,
    mlflow_client,
    resolve_tracking_uri,
    short_error,
    store_failure,
    tag_experiment_kind,
    unwritable_store_error,
)


def _note(message: str) -> None:
    """One line for the user on stderr, on its own line above a running progress bar."""
    line = f"multion: {message}"
    try:
        tqdm.write(line, file=sys.stderr)
    except ImportError:  # pragma: no cover - tqdm is a dependency
        print(line, file=sys.stderr, flush=True)


def _chunks(items: List[Any], size: int) -> Iterable[List[Any]]:
    for i in range(0, len(items), size):
        yield items[i : i + size]


def _to_float(value: Any) -> Optional[float]:
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


# -- trackers ---------------------------------------------------------------------------------
class Tracker:
    """Base tracker: every method is a safe no-op (the ``none`` tracker uses it as is).

    Usage::

        tracker = build_tracker(cfg.tracking)
        with tracker:                      # ends FINISHED, or FAILED / KILLED on an exception
            tracker.start(params=cfg_dict, tags={"agent": "ppo", "seed": "0"})
            tracker.log_metrics({"train/reward": 1.0}, step=128)
    """

    registry_name = "none"

    def __init__(self, config: Any = None):
        self.config = config

    @property
    def run_id(self) -> Optional[str]:
        """Id of the current run (``None`` when not tracking)."""
        return None

    @property
    def enabled(self) -> bool:
        """Whether anything is recorded."""
        return False

    def start(
        self,
        params: Any = None,
        tags: Optional[Mapping[str, Any]] = None,
        run_name: Optional[str] = None,
        parent_run_id: Optional[str] = None,
        run_id: Optional[str] = None,
    ) -> Optional[str]:
        """Start (or with ``run_id`` resume) a run logging the nested config ``params``."""
        return None

    def log_metrics(self, metrics: Mapping[str, Any], step: int) -> None:
        """Log namespaced metrics (``train/reward``) at ``step``; non-finite values are skipped."""

    def log_artifact(self, local_path: str, artifact_path: Optional[str] = None) -> None:
        """Copy a file (or a folder's contents) into the run's artifacts."""

    def log_dict(self, obj: Any, artifact_file: str) -> None:
        """Write ``obj`` as JSON or YAML (by the extension of ``artifact_file``) into the run."""

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        """Set string tags on the run."""

    def end(self, status: str = "FINISHED") -> None:
        """End the run with ``status`` (``FINISHED``, ``FAILED`` or ``KILLED``)."""

    def __enter__(self) -> "Tracker":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.end("FINISHED")
        elif issubclass(exc_type, KeyboardInterrupt):
            self.end("KILLED")
        else:
            self.end("FAILED")


TRACKERS: Registry[Tracker] = Registry("tracker", group="tracking", base=Tracker)


@dataclass
class NullTrackerConfig:
    name: str = "none"
    """Registry name (picks the tracker that records nothing)."""


@TRACKERS.register("none", NullTrackerConfig)
class NullTracker(Tracker):
    """Records nothing: ``tracking=none``."""


@dataclass
class MlflowTrackerConfig:
    name: str = "mlflow"
    """Registry name (picks the mlflow tracker)."""
    uri: str = ""
    """Tracking URI; "" = ./mlruns (sqlite + artifacts), a bare path = that folder, else any mlflow URI."""
    experiment: str = "multion"
    """mlflow experiment name (created when missing)."""
    run_name: Optional[str] = None
    """Run name; None = the name given to start(), else mlflow's generated one."""
    pending_dir: Optional[str] = None
    """Folder of the pending file (logging calls the server did not take); None = the run config's
    checkpoint_dir, else ./mlflow_pending."""
    retry_interval_s: float = 30.0
    """While the server is unreachable, resend the kept calls at most this often (seconds; and at end())."""
    http_max_retries: Optional[int] = 2
    """http(s) URIs: mlflow's retries per request (MLFLOW_HTTP_REQUEST_MAX_RETRIES); None = mlflow's own (7)."""
    http_backoff_factor: Optional[int] = 1
    """http(s) URIs: backoff factor between those retries (MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR); None = mlflow's (2)."""
    http_timeout_s: Optional[int] = 10
    """http(s) URIs: connect / read timeout per request (MLFLOW_HTTP_REQUEST_TIMEOUT); None = mlflow's (120)."""


@TRACKERS.register("mlflow", MlflowTrackerConfig)
class MlflowTracker(Tracker):
    """Logs one run to an mlflow store through ``MlflowClient`` and an explicit run id."""

    def __init__(self, config: Optional[MlflowTrackerConfig] = None):
        super().__init__(config if config is not None else MlflowTrackerConfig())
        self._client = None
        self._run_id: Optional[str] = None
        self._ended = False
        self._warned_nonfinite: set = set()
        self.tracking_uri: Optional[str] = None
        self._held: Dict[str, int] = {}
        """The last step of each metric a resumed run already held: a resume from a checkpoint older
        than the run's last logged step (a kill between checkpoints) replays those updates, and a
        deterministic run logs the same points again; they are not sent twice."""
        self._reset_pending()

    # -- properties -------------------------------------------------------------------------
    @property
    def run_id(self) -> Optional[str]:
        return self._run_id

    @property
    def enabled(self) -> bool:
        return True

    @property
    def client(self):
        """The ``MlflowClient`` (after ``start``)."""
        return self._client

    @property
    def active(self) -> bool:
        """Started and not yet ended."""
        return self._run_id is not None and not self._ended

    @property
    def pending(self) -> List[Dict[str, Any]]:
        """Logging calls the server has not taken yet (empty while it answers)."""
        return list(self._pending)

    @property
    def pending_file(self) -> Optional[Path]:
        """Where calls the server did not take are kept (``pending_dir``/mlflow_pending_<run>.jsonl)."""
        return self._pending_file

    # -- lifecycle --------------------------------------------------------------------------
    def start(
        self,
        params: Any = None,
        tags: Optional[Mapping[str, Any]] = None,
        run_name: Optional[str] = None,
        parent_run_id: Optional[str] = None,
        run_id: Optional[str] = None,
    ) -> str:
        if self.active:
            raise RuntimeError(f"tracker already has an active run {self._run_id}; call end() first")
        cfg = self.config
        self.tracking_uri, artifact_location = resolve_tracking_uri(cfg.uri)
        self._client = mlflow_client(self.tracking_uri)
        nested = plain_config(params) if params is not None else {}
        self._reset_pending()
        try:
            with self._http():
                run_id = self._start(cfg, nested, params, tags, run_name, parent_run_id, run_id, artifact_location)
        except Exception as e:
            unwritable = unwritable_store_error(self.tracking_uri, e)
            if unwritable is not None:
                raise unwritable from None
            if not is_unreachable(e):
                raise
            raise RuntimeError(
                f"tracking.uri={self.tracking_uri}: the mlflow server does not answer "
                f"({short_error(e)}); start it, fix tracking.uri, or use tracking=none"
            ) from None
        return run_id

    def _start(self, cfg, nested, params, tags, run_name, parent_run_id, run_id, artifact_location) -> str:
        client = self._client

        all_tags = {str(k): str(v) for k, v in (tags or {}).items()}
        sha = git_commit()
        all_tags.setdefault("git_commit", sha)
        all_tags.setdefault("multion_version", multion_version())
        if sha != "unknown":
            all_tags.setdefault("mlflow.source.git.commit", sha)
        if parent_run_id:
            all_tags["mlflow.parentRunId"] = parent_run_id

        if run_id:  # resume an earlier run
            try:
                run = client.get_run(run_id)
            except Exception as e:
                if getattr(e, "error_code", None) != "RESOURCE_DOES_NOT_EXIST":
                    raise RuntimeError(f"cannot resume mlflow run {run_id!r} at {self.tracking_uri}: {e}") from e
                # A checkpoint from another store (a shared one, another machine's): its run is not
                # here, and nothing is sent anywhere but this run's own store.
                print(
                    f"mlflow run {run_id} of the checkpoint is not in {self.tracking_uri}: the resumed run "
                    "is logged there as a new run",
                    flush=True,
                )
                run_id = None
        if run_id:
            self._run_id = run.info.run_id
            self._ended = False
            self._pending_file = self._pending_path(nested)
            self._adopt_pending_file()  # checked first: a crafted file refuses the resume before anything changes
            client.update_run(self._run_id, status="RUNNING")
            self._held = held_steps(client, run)
            tag_experiment_kind(client, client.get_experiment(run.info.experiment_id))
            existing = dict(run.data.params)
            new_params = self._param_strings(nested)
            changed = sorted(k for k, v in new_params.items() if k in existing and existing[k] != v)
            if changed:
                warnings.warn(
                    f"resuming run {run_id}: params {changed[:10]}{'...' if len(changed) > 10 else ''} "
                    "differ from the logged values (mlflow params are immutable); the resumed config "
                    "is saved as resume/config.yaml",
                    RuntimeWarning,
                    stacklevel=3,
                )
            self._log_params({k: v for k, v in new_params.items() if k not in existing})
            # Keep the tags that describe the original code version; record the resuming one.
            for key in ("git_commit", "multion_version", "mlflow.source.git.commit"):
                if key in run.data.tags and key not in (tags or {}):
                    value = all_tags.pop(key, None)
                    if value not in (None, run.data.tags[key]) and not key.startswith("mlflow."):
                        all_tags[f"resumed_{key}"] = value
            all_tags["resumed"] = "true"
            self.set_tags(all_tags)
            if params is not None:
                self._log_yaml(nested, "resume/config.yaml" if changed else None)
            return self._run_id

        self._held = {}
        experiment_id = get_or_create_experiment(client, cfg.experiment, artifact_location)
        name = cfg.run_name or run_name
        run = client.create_run(experiment_id, tags=self._tag_strings(all_tags), run_name=name)
        self._run_id = run.info.run_id
        self._ended = False
        self._pending_file = self._pending_path(nested)
        self._log_params(self._param_strings(nested))
        self._log_yaml(nested, "config.yaml")
        return self._run_id

    def end(self, status: str = "FINISHED") -> None:
        if not self.active:
            return  # never started or already ended: idempotent
        status = status.upper()
        if status not in RUN_STATUSES:
            raise ValueError(f"run status must be one of {RUN_STATUSES}, got {status!r}")
        op = {"op": "set_terminated", "status": status, "end_time": int(time.time() * 1000)}
        try:
            self._call(op, force=True)
        finally:
            self._ended = True
        if self._pending and self._file_ok:
            _note(
                f"mlflow server {self.tracking_uri} still unreachable at the end of run {self._run_id} "
                f"({self._last_error}); {describe_ops(self._pending)} are kept in {self._pending_file}. "
                f"Upload them later with: python -m multion.train.tracking replay {self._pending_file}"
            )
        elif self._pending:
            _note(
                f"mlflow server {self.tracking_uri} still unreachable at the end of run {self._run_id} "
                f"({self._last_error}); {describe_ops(self._pending)} could not be written to "
                f"{self._pending_file} and are lost"
            )

    # -- logging ----------------------------------------------------------------------------
    def log_metrics(self, metrics: Mapping[str, Any], step: int) -> None:
        self._require_active()
        # lazy: mlflow is heavy; tracking loads with the plugins at every command's start
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        entities, skipped = [], []
        for key, value in metrics.items():
            val = _to_float(value)
            if val is None or not math.isfinite(val):
                skipped.append(str(key))
                continue
            if int(step) <= self._held.get(str(key), -1):
                continue  # the resumed run holds this point already
            entities.append(Metric(key=str(key), value=val, timestamp=now, step=int(step)))
        new_skipped = sorted(set(skipped) - self._warned_nonfinite)
        if new_skipped:
            self._warned_nonfinite.update(new_skipped)
            warnings.warn(
                f"skipping non-finite or non-numeric metric(s) {new_skipped} at step {step} (warned once per key)",
                RuntimeWarning,
                stacklevel=2,
            )
        for batch in _chunks(entities, MAX_METRICS_PER_BATCH):
            self._call({"op": "log_batch", "metrics": [[m.key, m.value, m.timestamp, m.step] for m in batch]})

    def log_artifact(self, local_path: str, artifact_path: Optional[str] = None) -> None:
        self._require_active()
        self._call(
            {"op": "log_artifact", "local_path": os.path.abspath(str(local_path)), "artifact_path": artifact_path}
        )

    def log_dict(self, obj: Any, artifact_file: str) -> None:
        self._require_active()
        self._call({"op": "log_dict", "obj": plain_value(obj), "artifact_file": artifact_file})

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        self._require_active()
        if not tags:
            return
        items = [[k, v] for k, v in self._tag_strings(tags).items()]
        for batch in _chunks(items, MAX_PARAMS_TAGS_PER_BATCH):
            self._call({"op": "log_batch", "tags": batch})

    # -- internals --------------------------------------------------------------------------
    def _require_active(self) -> None:
        if self._run_id is None:
            raise RuntimeError("MlflowTracker: call start() before logging")
        if self._ended:
            raise RuntimeError(f"MlflowTracker: run {self._run_id} has ended; start() a new run first")

    @staticmethod
    def _param_strings(nested: Mapping[str, Any]) -> Dict[str, str]:
        return {k: str(v)[:MAX_PARAM_VAL_LENGTH] for k, v in flatten_config(nested).items()}

    @staticmethod
    def _tag_strings(tags: Mapping[str, Any]) -> Dict[str, str]:
        return {str(k): str(v)[:MAX_TAG_VAL_LENGTH] for k, v in tags.items()}

    def _log_params(self, params: Mapping[str, str]) -> None:
        items = [[k, v] for k, v in params.items()]
        for batch in _chunks(items, MAX_PARAMS_TAGS_PER_BATCH):
            self._call({"op": "log_batch", "params": batch})

    def _log_yaml(self, nested: Mapping[str, Any], artifact_file: Optional[str]) -> None:
        if artifact_file is None:
            return
        text = yaml.safe_dump(nested, sort_keys=False, default_flow_style=False)
        self._call({"op": "log_text", "text": text, "artifact_file": artifact_file})

    # -- a server that goes away (see the module doc) ----------------------------------------
    def _reset_pending(self) -> None:
        self._pending: List[Dict[str, Any]] = []
        self._pending_file: Optional[Path] = None
        self._artifact_roots: List[str] = []
        self._last_try = 0.0
        self._last_error = ""
        self._file_ok = True

    def _http(self, **override: Any):
        cfg = self.config
        settings = {f: getattr(cfg, f, HTTP_DEFAULTS[f]) for f in HTTP_DEFAULTS}
        return http_env(self.tracking_uri, {**settings, **override})

    def _pending_path(self, nested: Mapping[str, Any]) -> Path:
        folder = self.config.pending_dir or nested.get("checkpoint_dir") or DEFAULT_PENDING_DIR
        self._artifact_roots = [nested["checkpoint_dir"]] if nested.get("checkpoint_dir") else []
        return pending_file_path(folder, self._run_id)

    def _adopt_pending_file(self) -> None:
        """On resume: the calls an earlier process of this run could not send go out first (its
        final status is dropped: the run goes on)."""
        file = self._pending_file
        if file is None or not file.is_file():
            return
        # Read as untrusted input: only this run's calls, artifacts from its own folders.
        ops, lines = read_ops(file, with_lines=True)
        roots = [file.parent] + [Path(str(d)).expanduser().resolve() for d in self._artifact_roots]
        check_ops(file, ops, lines, self._run_id, self.tracking_uri, roots)
        ops = [op for op in ops if op.get("op") != "set_terminated"]
        for op in ops:
            op["uri"] = self.tracking_uri
        self._pending = ops
        with contextlib.suppress(OSError):
            write_ops(file, ops)
        if ops:
            self._flush()
            if self._pending:
                _note(
                    f"mlflow server {self.tracking_uri}: {describe_ops(self._pending)} of an earlier "
                    f"process of run {self._run_id} are still in {file}; sent again with the next calls"
                )

    def _call(self, op: Dict[str, Any], force: bool = False) -> None:
        """Send one logging call; keep it (and every later one) while the server is unreachable."""
        op = {"run_id": self._run_id, "uri": self.tracking_uri, **op}
        if self._pending:
            self._keep(op)
            if force:
                self._flush()  # the end of the run: mlflow's retries as configured
            elif time.monotonic() - self._last_try >= float(self.config.retry_interval_s):
                self._flush(http_max_retries=0)  # one try per interval: a server still away costs ~nothing
            return
        try:
            with self._http():
                apply_op(self._client, op)
        except Exception as e:
            if not is_unreachable(e):
                if local_store_path(self.tracking_uri) is not None:
                    raise store_failure(self.tracking_uri, self._run_id, e) from None
                raise
            self._last_try = time.monotonic()
            self._last_error = short_error(e)
            self._keep(op)
            _note(
                f"mlflow server {self.tracking_uri} unreachable ({self._last_error}); training continues. "
                f"Logging calls of run {self._run_id} are kept in memory and in {self._pending_file} "
                f"and sent again every {self.config.retry_interval_s:g} s and at the end of the run"
            )

    def _keep(self, op: Dict[str, Any]) -> None:
        self._pending.append(op)
        if self._pending_file is None or not self._file_ok:
            return
        try:
            append_op(self._pending_file, op)
        except (OSError, TypeError, ValueError) as e:
            self._file_ok = False
            _note(
                f"cannot write the pending file {self._pending_file} ({short_error(e)}); "
                "the calls the server did not take are kept in memory only"
            )

    def _flush(self, **http: Any) -> None:
        """Resend the kept calls in order; stop at the first that cannot reach the server."""
        sent = 0
        try:
            with self._http(**http):
                while self._pending:
                    op = self._pending[0]
                    try:
                        apply_op(self._client, op)
                    except Exception as e:
                        if is_unreachable(e):
                            self._last_error = short_error(e)
                            return
                        # The server answered and refused it: resending cannot help.
                        _note(
                            f"mlflow server {self.tracking_uri} refused a kept {op['op']} call of run "
                            f"{self._run_id} ({short_error(e)}); dropped: {json.dumps(op)[:300]}"
                        )
                    self._pending.pop(0)
                    sent += 1
        finally:
            self._last_try = time.monotonic()
            if sent and self._pending_file is not None and self._file_ok:
                with contextlib.suppress(OSError):
                    write_ops(self._pending_file, self._pending)
        _note(f"mlflow server {self.tracking_uri} reachable again: sent the {sent} kept call(s) of run {self._run_id}")


def check_reachable(cfg: Any = None, timeout_s: float = 5.0) -> None:
    """For an mlflow tracker with an http(s) server: one quick request (no retries), so that a
    server that is down is named before a run builds anything (``RuntimeError``)."""
    if cfg is None or isinstance(cfg, str):
        return
    typed = TRACKERS.typed(cfg, where="tracking")
    uri = str(getattr(typed, "uri", "") or "")
    if typed.name != "mlflow" or uri.split(":", 1)[0].lower() not in ("http", "https"):
        return
    try:
        with http_env(uri, {"http_max_retries": 0, "http_backoff_factor": 0, "http_timeout_s": timeout_s}):
            mlflow_client(uri).search_experiments(max_results=1)
    except Exception as e:  # noqa: BLE001 - any answer but a working one
        reason = short_error(e) if is_unreachable(e) else f"{type(e).__name__}: {short_error(e)}"
        raise RuntimeError(
            f"tracking.uri={uri}: the mlflow server does not answer ({reason}); start it, "
            "fix tracking.uri, or use tracking=none"
        ) from None


def build_tracker(cfg: Any = None) -> Tracker:
    """A tracker from its config: a mapping / dataclass / OmegaConf node with ``name``, a plain
    name (``"mlflow"``), or ``None`` (the null tracker)."""
    if cfg is None:
        return NullTracker(NullTrackerConfig())
    if isinstance(cfg, str):
        return TRACKERS.build(cfg, TRACKERS.make_config(cfg))
    typed = TRACKERS.typed(cfg, where="tracking")  # as it is when already typed; else keys checked
    return TRACKERS.build(typed.name, typed)

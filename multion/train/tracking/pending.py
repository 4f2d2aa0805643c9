"""The pending file: the offline buffer of logging calls a run kept while its tracking server was
unreachable, as JSON lines (``mlflow_pending_<run id>.jsonl``: one op of
``multion.train.tracking.store.apply_op`` a line), and ``replay_pending`` which uploads them later
(``python -m multion.train.tracking replay``).

The tracker appends to the file (``append_op``) while the server is away, rewrites it with what is
still unsent after each resend (``write_ops``, which removes it when nothing is left), and on a
resume reads back the calls an earlier process of the run left there (``read_ops``, ``check_ops``).

A pending file is read as untrusted input (``check_ops``): every line must be one of the calls a
tracker writes (``log_batch``, ``log_artifact``, ``log_text``, ``log_dict``, ``set_terminated``),
with the fields of that call and nothing else, for the one run the file was written for (the run
id in its name ``mlflow_pending_<run id>.jsonl``, and in its first record) and the one tracking
URI of its first record (an http(s) server: only a server can be unreachable).  Artifacts are
uploaded only from inside the run's own folder (the file's folder, the checkpoint folder, or
``--artifact-root``), under relative artifact paths; ``mlflow.*`` tags other than the commit are
refused; a final status only ends a run the server still shows RUNNING.  Anything else refuses
the whole file, naming the line, before a single call is sent.
"""

from __future__ import annotations

import contextlib
import json
import os
import warnings
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Sequence

from multion.train.tracking.store import (
    HTTP_DEFAULTS,
    RUN_STATUSES,
    MissingArtifact,
    apply_op,
    http_env,
    mlflow_client,
    resolve_tracking_uri,
    short_error,
)

PENDING_PREFIX = "mlflow_pending_"
DEFAULT_PENDING_DIR = "mlflow_pending"
"""Folder of the pending file when the tracker config has no ``pending_dir`` and the run no
``checkpoint_dir`` (relative to the current directory)."""

#: The fields of each call a tracker writes (``run_id``, ``uri`` and ``op`` on every line).
OP_FIELDS = {
    "log_batch": {"metrics", "params", "tags"},
    "log_artifact": {"local_path", "artifact_path"},
    "log_text": {"text", "artifact_file"},
    "log_dict": {"obj", "artifact_file"},
    "set_terminated": {"status", "end_time"},
}
#: The only ``mlflow.*`` tag a tracker sets after the run was created.
ALLOWED_MLFLOW_TAGS = ("mlflow.source.git.commit",)


class PendingFileError(ValueError):
    """A pending file holds something its run's tracker never writes; nothing was sent."""


def run_id_of_pending_file(path: Path) -> str:
    """The run id in a pending file's name (``mlflow_pending_<run id>.jsonl``)."""
    name = path.name
    if not (name.startswith(PENDING_PREFIX) and name.endswith(".jsonl")) or len(name) <= len(PENDING_PREFIX) + 6:
        raise PendingFileError(f"{path}: not a pending file name (expected {PENDING_PREFIX}<run id>.jsonl)")
    run_id = name[len(PENDING_PREFIX) : -len(".jsonl")]
    if not run_id.replace("-", "").isalnum():
        raise PendingFileError(f"{path}: {run_id!r} in the file name is not an mlflow run id")
    return run_id


def pending_file_path(folder: Any, run_id: str) -> Path:
    """The pending file of run ``run_id`` in ``folder`` (made absolute): ``mlflow_pending_<run id>.jsonl``."""
    return Path(str(folder)).expanduser().resolve() / f"{PENDING_PREFIX}{run_id}.jsonl"


def _relative_artifact_path(value: Any, where: str, key: str, optional: bool) -> None:
    if value is None and optional:
        return
    if (
        not isinstance(value, str)
        or not value
        or value.startswith(("/", "\\"))
        or ":" in value
        or any(part in ("..", "") for part in value.replace("\\", "/").split("/"))
    ):
        raise PendingFileError(f"{where}: {key}={value!r} is not a relative artifact path inside the run")


def _within(path: str, roots: Sequence[Path]) -> bool:
    real = Path(os.path.realpath(path))
    return any(real == r or r in real.parents for r in roots)


def check_ops(
    file: Path,
    ops: Sequence[Mapping[str, Any]],
    lines: Sequence[int],
    run_id: str,
    uri: Optional[str],
    artifact_roots: Sequence[Path],
) -> None:
    """Refuse (``PendingFileError`` naming the line) any call that the tracker of run ``run_id``
    at ``uri`` would not have written; ``uri=None``: the first record's, which must be http(s)."""
    roots = [Path(os.path.realpath(r)) for r in artifact_roots]
    first_uri = None
    for n, op in zip(lines, ops):
        where = f"{file}:{n}"
        if not isinstance(op, dict):
            raise PendingFileError(f"{where}: a line is one JSON object, got {type(op).__name__}")
        kind = op.get("op")
        if kind not in OP_FIELDS:
            raise PendingFileError(f"{where}: op={kind!r} is not a logging call; valid: {', '.join(OP_FIELDS)}")
        extra = sorted(set(op) - OP_FIELDS[kind] - {"op", "run_id", "uri"})
        if extra:
            raise PendingFileError(f"{where}: {kind} has unexpected field(s) {', '.join(extra)}")
        if op.get("run_id") != run_id:
            raise PendingFileError(
                f"{where}: run_id={op.get('run_id')!r}, but the file is run {run_id!r}'s "
                "(its name and first record); a pending file only logs to its own run"
            )
        if first_uri is None:
            first_uri = op.get("uri")
            if uri is None and not (isinstance(first_uri, str) and first_uri.startswith(("http://", "https://"))):
                raise PendingFileError(
                    f"{where}: uri={first_uri!r} is not an mlflow server (http:// or https://); "
                    "give the store with --uri"
                )
        elif op.get("uri") != first_uri:
            raise PendingFileError(f"{where}: uri={op.get('uri')!r} differs from the file's {first_uri!r}")
        if kind == "log_batch":
            for key, arity in (("metrics", 4), ("params", 2), ("tags", 2)):
                items = op.get(key, [])
                if not isinstance(items, list) or not all(isinstance(i, list) and len(i) == arity for i in items):
                    raise PendingFileError(f"{where}: log_batch {key} must be a list of {arity}-item lists")
            for k, v, ts, st in op.get("metrics", []):
                if (
                    not isinstance(k, str)
                    or isinstance(v, bool)
                    or not isinstance(v, (int, float))
                    or not all(isinstance(x, int) and not isinstance(x, bool) for x in (ts, st))
                ):
                    raise PendingFileError(f"{where}: metric {k!r} must be [name, number, timestamp, step]")
            for k, v in op.get("params", []) + op.get("tags", []):
                if not (isinstance(k, str) and isinstance(v, str)):
                    raise PendingFileError(f"{where}: params and tags are [name, text] pairs, got {[k, v]!r}")
            for k, _ in op.get("tags", []):
                if k.startswith("mlflow.") and k not in ALLOWED_MLFLOW_TAGS:
                    raise PendingFileError(f"{where}: tag {k!r} is mlflow's own; a run's tracker never sets it later")
        elif kind == "log_artifact":
            local = op.get("local_path")
            if not isinstance(local, str) or not os.path.isabs(local):
                raise PendingFileError(f"{where}: local_path={local!r} must be an absolute path")
            if not _within(local, roots):
                raise PendingFileError(
                    f"{where}: local_path={local!r} is outside the run's folder "
                    f"({', '.join(map(str, roots))}); refused (give --artifact-root if the "
                    "run kept its checkpoints elsewhere)"
                )
            _relative_artifact_path(op.get("artifact_path"), where, "artifact_path", optional=True)
        elif kind in ("log_text", "log_dict"):
            _relative_artifact_path(op.get("artifact_file"), where, "artifact_file", optional=False)
            if kind == "log_text" and not isinstance(op.get("text"), str):
                raise PendingFileError(f"{where}: log_text text must be a string")
        else:
            if op.get("status") not in RUN_STATUSES:
                raise PendingFileError(f"{where}: status={op.get('status')!r}; valid: {', '.join(RUN_STATUSES)}")
            end = op.get("end_time")
            if end is not None and (not isinstance(end, int) or isinstance(end, bool)):
                raise PendingFileError(f"{where}: end_time={end!r} must be an integer (ms)")
            if n != lines[-1]:
                raise PendingFileError(f"{where}: set_terminated must be the file's last call")


def describe_ops(ops: Sequence[Mapping[str, Any]]) -> str:
    """``"12 calls: metrics of steps 16..192, 1 artifact, the final status"``."""
    steps = sorted({int(m[3]) for op in ops if op["op"] == "log_batch" for m in op.get("metrics", [])})
    parts = []
    if steps:
        parts.append(f"metrics of step {steps[0]}" if len(steps) == 1 else f"metrics of steps {steps[0]}..{steps[-1]}")
    n_params = sum(len(op.get("params", [])) for op in ops if op["op"] == "log_batch")
    if n_params:
        parts.append(f"{n_params} params")
    n_art = sum(op["op"] in ("log_artifact", "log_text", "log_dict") for op in ops)
    if n_art:
        parts.append(f"{n_art} artifact{'s' if n_art > 1 else ''}")
    if any(op["op"] == "set_terminated" for op in ops):
        parts.append("the final status")
    n = len(ops)
    return f"{n} call{'s' if n != 1 else ''}" + (f" ({', '.join(parts)})" if parts else "")


def write_ops(path: Path, ops: Sequence[Mapping[str, Any]]) -> None:
    """Replace ``path`` with ``ops`` as JSON lines (atomically); remove it when ``ops`` is empty."""
    if not ops:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        return
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        for op in ops:
            f.write(json.dumps(op) + "\n")
    os.replace(tmp, path)


def append_op(path: Path, op: Mapping[str, Any]) -> None:
    """Add one call at the end of the pending file ``path`` (its folder created); ``OSError``, or
    ``TypeError`` / ``ValueError`` for a call that is not JSON-safe, when it cannot."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(op) + "\n")


def read_ops(path: Path, with_lines: bool = False):
    """The calls of a pending file (and, ``with_lines``, their line numbers).  Only the last line
    may be cut short (a kill mid-write): it is skipped with a warning; a broken line before it
    refuses the file."""
    ops, numbers, bad = [], [], None
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            if bad is not None:
                raise PendingFileError(f"{path}:{bad[0]}: not JSON ({bad[1]})")
            try:
                ops.append(json.loads(line))
                numbers.append(n)
            except json.JSONDecodeError as e:
                bad = (n, e)
    if bad is not None:  # a line cut short by a kill mid-write
        warnings.warn(f"{path}:{bad[0]}: skipping a line that is not JSON ({bad[1]})", RuntimeWarning, stacklevel=3)
    return (ops, numbers) if with_lines else ops


def replay_pending(
    path: str, uri: Optional[str] = None, artifact_root: Optional[str] = None, **http: Any
) -> Dict[str, Any]:
    """Upload a pending file (the logging calls a run could not send to its server) to the run.

    ``uri`` overrides the tracking URI written in the file (the server moved); ``artifact_root``
    is a folder besides the file's own that artifacts may be uploaded from (the run's checkpoint
    folder when ``pending_dir`` put the file elsewhere); ``http`` the ``http_*`` settings of
    :class:`MlflowTrackerConfig`.  The file is checked first (``check_ops``): anything its run's
    tracker would not have written refuses the whole file (``PendingFileError``, with the line).  The calls
    are sent in order; on success
    the file is renamed ``<name>.uploaded`` (so it is not sent twice), and the result is
    ``{"run_id", "uri", "calls", "metrics", "skipped"}``.  When a call fails the calls sent so far
    are removed from the file, the rest stay, and a ``RuntimeError`` says so: run it again.
    A buffered artifact whose local file is gone is skipped with a warning.  The command line::

        python -m multion.train.tracking replay FILE [FILE ...] [--uri URI]
    """
    file = Path(path).expanduser().resolve()
    if not file.is_file():
        raise FileNotFoundError(f"pending file {file} does not exist")
    run_id = run_id_of_pending_file(file)
    ops, lines = read_ops(file, with_lines=True)
    if not ops:
        raise ValueError(f"pending file {file} holds no logging calls")
    roots = [file.parent] + ([Path(artifact_root).expanduser().resolve()] if artifact_root else [])
    check_ops(file, ops, lines, run_id, uri, roots)
    tracking_uri = resolve_tracking_uri(uri)[0] if uri else ops[0]["uri"]
    settings = {**HTTP_DEFAULTS, **http}
    client = mlflow_client(tracking_uri)
    done, skipped = 0, []
    with http_env(tracking_uri, settings):
        if ops[-1]["op"] == "set_terminated":
            try:
                status = client.get_run(run_id).info.status
            except Exception:  # noqa: BLE001 - unreachable or unknown: the first call says so below
                status = None
            if status is not None and status != "RUNNING":
                raise PendingFileError(
                    f"{file}:{lines[-1]}: set_terminated {ops[-1]['status']} of run {run_id}, "
                    f"which the server already shows {status}; refused (nothing was sent)"
                )
        for op in ops:
            try:
                apply_op(client, op)
            except MissingArtifact as e:
                warnings.warn(f"{file}: {e}; skipped", RuntimeWarning, stacklevel=2)
                skipped.append(op.get("local_path"))
            except Exception as e:
                write_ops(file, ops[done:])
                raise RuntimeError(
                    f"replay of {file} to {tracking_uri} stopped at call {done + 1} of {len(ops)} "
                    f"({op['op']} of run {op['run_id']}): {short_error(e)}. The calls sent so far are "
                    f"removed from the file; {describe_ops(ops[done:])} stay in it: run the replay again"
                ) from e
            done += 1
    os.replace(file, file.with_name(file.name + ".uploaded"))
    n_metrics = sum(len(op.get("metrics", [])) for op in ops if op["op"] == "log_batch")
    return {
        "run_id": ops[0]["run_id"],
        "uri": tracking_uri,
        "calls": len(ops),
        "metrics": n_metrics,
        "skipped": skipped,
    }

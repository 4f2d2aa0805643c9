"""The pending file: logging calls a run kept while its tracking server was unreachable, as JSON
lines, and ``replay_pending`` which uploads them later (``python -m multion.train.tracking replay``).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import warnings
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence



from multion.train.tracking_store import _HTTP_DEFAULTS, _client, _http_env, _short_error, resolve_tracking_uri

class _MissingArtifact(FileNotFoundError):
    """A buffered artifact whose local file is gone."""


def _apply_op(client: Any, op: Mapping[str, Any]) -> None:
    """Send one recorded logging call (a line of a pending file) to ``client``."""
    from mlflow.entities import Metric, Param, RunTag

    run_id, kind = op["run_id"], op["op"]
    if kind == "log_batch":
        client.log_batch(
            run_id,
            metrics=[Metric(key=k, value=float(v), timestamp=int(t), step=int(st)) for k, v, t, st in op.get("metrics", [])],
            params=[Param(k, v) for k, v in op.get("params", [])],
            tags=[RunTag(k, v) for k, v in op.get("tags", [])],
        )
    elif kind == "log_artifact":
        path = op["local_path"]
        if not os.path.exists(path):
            raise _MissingArtifact(f"artifact {path} no longer exists")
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


def _describe_ops(ops: Sequence[Mapping[str, Any]]) -> str:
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


def _write_ops(path: Path, ops: Sequence[Mapping[str, Any]]) -> None:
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


def _read_ops(path: Path) -> List[Dict[str, Any]]:
    ops = []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                ops.append(json.loads(line))
            except json.JSONDecodeError as e:  # a line cut short by a kill mid-write
                warnings.warn(f"{path}:{n}: skipping a line that is not JSON ({e})", RuntimeWarning, stacklevel=3)
    return ops


def _note(message: str) -> None:
    """One line for the user on stderr, on its own line above a running progress bar."""
    line = f"multion: {message}"
    try:
        from tqdm import tqdm

        tqdm.write(line, file=sys.stderr)
    except ImportError:  # pragma: no cover - tqdm is a dependency
        print(line, file=sys.stderr, flush=True)


def replay_pending(path: str, uri: Optional[str] = None, **http: Any) -> Dict[str, Any]:
    """Upload a pending file (the logging calls a run could not send to its server) to the run.

    ``uri`` overrides the tracking URI written in the file (the server moved); ``http`` the
    ``http_*`` settings of :class:`MlflowTrackerConfig`.  The calls are sent in order; on success
    the file is renamed ``<name>.uploaded`` (so it is not sent twice), and the result is
    ``{"run_id", "uri", "calls", "metrics", "skipped"}``.  When a call fails the calls sent so far
    are removed from the file, the rest stay, and a ``RuntimeError`` says so: run it again.
    A buffered artifact whose local file is gone is skipped with a warning.  The command line::

        python -m multion.train.tracking replay FILE [FILE ...] [--uri URI]
    """
    file = Path(path).expanduser().resolve()
    if not file.is_file():
        raise FileNotFoundError(f"pending file {file} does not exist")
    ops = _read_ops(file)
    if not ops:
        raise ValueError(f"pending file {file} holds no logging calls")
    tracking_uri = resolve_tracking_uri(uri)[0] if uri else ops[0]["uri"]
    settings = {**_HTTP_DEFAULTS, **http}
    client = _client(tracking_uri)
    done, skipped = 0, []
    with _http_env(tracking_uri, settings):
        for op in ops:
            try:
                _apply_op(client, op)
            except _MissingArtifact as e:
                warnings.warn(f"{file}: {e}; skipped", RuntimeWarning, stacklevel=2)
                skipped.append(op.get("local_path"))
            except Exception as e:
                _write_ops(file, ops[done:])
                raise RuntimeError(
                    f"replay of {file} to {tracking_uri} stopped at call {done + 1} of {len(ops)} "
                    f"({op['op']} of run {op['run_id']}): {_short_error(e)}. The calls sent so far are "
                    f"removed from the file; {_describe_ops(ops[done:])} stay in it: run the replay again"
                ) from e
            done += 1
    os.replace(file, file.with_name(file.name + ".uploaded"))
    n_metrics = sum(len(op.get("metrics", [])) for op in ops if op["op"] == "log_batch")
    return {"run_id": ops[0]["run_id"], "uri": tracking_uri, "calls": len(ops), "metrics": n_metrics,
            "skipped": skipped}

"""A sweep's directory on disk: where it is (``known_sweeps``, ``resolve_sweep``), what it holds
(``sweep.json``: ``read_info`` / ``read_sweep``; ``jobs/NNNN.json``: each job's outcome,
``read_jobs`` / ``read_job_record``) and the command line that continues it (``resume_hint``).
The modules above it read and write sweeps through these names only.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from multion.core.files import atomic_path, load_json

RESUME_KEY = "sweep_resume"
EXTEND_KEY = "sweep_extend"
DEFAULT_ROOT = "multirun"
SWEEP_FILE = "sweep.json"
JOBS_DIR = "jobs"


def read_info(d: Path) -> Optional[Dict[str, Any]]:
    try:
        return json.loads((d / SWEEP_FILE).read_text())
    except (OSError, ValueError):
        return None


def known_sweeps(root: str = DEFAULT_ROOT, extra: Sequence[Path] = ()) -> List[Tuple[Path, Dict[str, Any]]]:
    """``(directory, sweep.json)`` of every sweep under ``root`` (and ``extra``), oldest first."""
    dirs = [p.parent for p in Path(root).glob(f"*/{SWEEP_FILE}")] + [Path(e) for e in extra]
    found, seen = [], set()
    for d in dirs:
        key = os.path.abspath(d)
        info = read_info(d)
        if info is None or key in seen:
            continue
        seen.add(key)
        found.append((d, info))
    return sorted(found, key=lambda x: (x[1].get("started") or "", x[1].get("sweep_id") or "", str(x[0])))


def resolve_sweep(value: str, key: str = "sweep", root: str = DEFAULT_ROOT, extra: Sequence[Path] = ()) -> Path:
    """The directory of the sweep ``value`` names: a sweep directory, a sweep name or sweep id (the
    newest under ``root``) or ``latest`` (the newest sweep under ``root``)."""
    p = Path(value).expanduser()
    if p.is_dir():
        if not (p / SWEEP_FILE).is_file():
            raise ValueError(
                f"{key}={value}: {p} holds no {SWEEP_FILE}, so it is not a sweep directory "
                f"(valid: a sweep directory, a sweep name or id, or latest)"
            )
        return p
    sweeps = known_sweeps(root, extra)
    if value == "latest":
        matches = sweeps
    else:
        matches = [(d, i) for d, i in sweeps if value in (i.get("sweep"), i.get("sweep_id"))]
    if not matches:
        listing = ", ".join(f"{i.get('sweep')} ({i.get('sweep_id')}, {d})" for d, i in sweeps[-10:]) or "none"
        raise ValueError(
            f"{key}={value}: no sweep directory, sweep name or sweep id {value!r} (sweeps under "
            f"{os.path.abspath(root)}: {listing}); valid: a sweep directory, a sweep name or id, or latest"
        )
    return matches[-1][0]


def quote_override(path: str) -> str:
    return path if re.fullmatch(r"[\w/.:@+-]+", path) else "'" + path.replace("\\", "\\\\").replace("'", "\\'") + "'"


def command_line() -> str:
    """This invocation's command (for the ``sweep_resume=`` hint)."""
    argv = list(sys.argv)
    head = argv[0] if argv and argv[0].startswith("multion ") else "multion train"
    return " ".join([head, *(shlex.quote(a) for a in argv[1:])])


def without_resume_args(cmd: str) -> str:
    """``cmd`` less its ``sweep_resume=`` and ``sweep_extend=`` arguments."""
    keep = [a for a in shlex.split(cmd) if a.split("=", 1)[0].lstrip("+~") not in (RESUME_KEY, EXTEND_KEY)]
    return " ".join(shlex.quote(a) if i >= 2 else a for i, a in enumerate(keep))


def resume_hint(info: Dict[str, Any], sweep_dir: Any) -> str:
    cmd = info.get("command") or "multion train -m <the sweep's overrides>"
    return f"{cmd} {RESUME_KEY}={quote_override(str(sweep_dir))}"


def read_sweep(sweep_dir: Any) -> Dict[str, Any]:
    p = Path(sweep_dir) / SWEEP_FILE
    return _object(load_json(str(p), "sweep file"), p, "sweep file") if p.exists() else {}


def _object(data: Any, path: Path, what: str, keys: Sequence[str] = ()) -> Dict[str, Any]:
    """``data`` when it is a JSON object holding ``keys``; else a ``ValueError`` naming ``path``."""
    missing = [k for k in keys if not isinstance(data, dict) or k not in data]
    if not isinstance(data, dict) or missing:
        held = "a JSON object" if isinstance(data, dict) else f"a JSON {type(data).__name__}"
        lacks = f" without {', '.join(missing)}" if isinstance(data, dict) else ""
        raise ValueError(f"{what} {path} is damaged: it holds {held}{lacks}, not multion's {what}")
    return data


def read_jobs(sweep_dir: Any) -> List[Dict[str, Any]]:
    d = Path(sweep_dir) / JOBS_DIR
    if not d.is_dir():
        return []
    jobs = [_object(load_json(str(p), "sweep job record"), p, "sweep job record", ("job",)) for p in d.glob("*.json")]
    bad = next((j for j in jobs if isinstance(j["job"], bool) or not isinstance(j["job"], int)), None)
    if bad is not None:
        raise ValueError(f"a sweep job record in {d} is damaged: its job is {bad['job']!r}, not a job number")
    return sorted(jobs, key=lambda j: j["job"])


def job_record_path(sweep_dir: Any, job: int) -> Path:
    return Path(sweep_dir) / JOBS_DIR / f"{int(job):04d}.json"


def job_started_path(sweep_dir: Any, job: int) -> Path:
    """A job's mark that its process began (``prepare_job``): a job without it was never started."""
    return Path(sweep_dir) / JOBS_DIR / f"{int(job):04d}.started"


def write_json(path: Path, obj: Any, what: str) -> Path:
    """Write ``obj`` as JSON to ``path`` whole (atomically: a reader never sees half of it; a full
    disk is a ``DiskFullError`` naming ``what``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(str(path), what) as tmp:
        Path(tmp).write_text(json.dumps(obj, indent=2, default=str))
    return path


def write_job_record(sweep_dir: Any, job: int, rec: Dict[str, Any]) -> Path:
    """Write job ``job``'s record whole."""
    return write_json(job_record_path(sweep_dir, job), rec, "job record")


def read_job_record(sweep_dir: Any, job: int) -> Optional[Dict[str, Any]]:
    try:
        return json.loads(job_record_path(sweep_dir, job).read_text())
    except (OSError, ValueError):
        return None

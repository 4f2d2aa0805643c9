"""Job records: a finished training job's results as a small JSON file in the repository.

A machine can be replaced between two working stretches, and everything outside the repository
(runs, the mlflow store, checkpoints) goes with it.  With ``record_dir=<folder>`` (an ablation
sets ``docs/results/<grid>``) each finished job writes ``<folder>/<job>.json``:

- ``job`` (the record's name: the job's swept factors, as its run name), ``factors``, ``overrides``;
- ``config`` (the composed config), ``commit`` (the code's git commit), ``machine`` (the CPU,
  cores, threads, versions and the precision the networks trained in: ``precision=auto`` resolves
  per machine, so the config alone does not say), ``wall_s``;
- ``env_steps`` and, for a chain, its ``stages``;
- ``eval``: the split, the summary, the per-leg success (``multion.train.evaluate.leg_success``)
  and every episode's metrics and FOUND log;
- ``curve``: ``{metric: [[env step, value], ...]}`` of the headline training metrics
  (``CURVE_KEYS``), from the job's mlflow run (the whole run, across resumes) or, without one,
  from the job's own history;
- ``note`` (optional): how the record was made when not by the job itself;
- ``weights`` (with ``record_weights=true``): the file name of the final weights beside it
  (``multion.train.weights_file``: fp16, a few MB), from which a later job starts with ``init_from``.

A sweep skips a job whose record exists (on a fresh clone too: ``sweep_resume`` / a new run of
the same grid), and ``multion table`` / ``multion plot`` read a folder of records as they read an
mlflow sweep (``records_as_runs`` gives them the same shape).
"""

from __future__ import annotations

import json
import math
import os
import platform
import re
import shutil
from importlib.metadata import version
from typing import Any, Dict, List, Optional, Sequence, Tuple

import torch

from multion.core.files import atomic_path, load_json, read_format_json
from multion.core.machine import cpu_model, numeric_cpu_flags
from multion.experiments.sweep_progress import factor_values
from multion.train.checkpoint import load_checkpoint_file
from multion.train.evaluate import end_metric_values, leg_metric_values, leg_success
from multion.train.tracking import git_commit, job_run_name, metric_history, run_tags
from multion.train.trainer_state import CURVE_KEYS
from multion.train.weights_file import export_weights

RECORD_FORMAT = "multion-record-v1"


def record_name(factors: Dict[str, str], fallback: str = "job") -> str:
    """A record's file stem for a job with swept ``factors`` (as its run name; ``fallback`` when
    nothing is swept), with every character a file name should not hold replaced by ``_``."""
    name = job_run_name(factors) or fallback
    return re.sub(r"[^A-Za-z0-9=,.+_-]", "_", name)


def record_path(record_dir: str, name: str) -> str:
    return os.path.join(record_dir, f"{name}.json")


def _version(module: str) -> Optional[str]:
    try:
        return version(module)
    except Exception:  # noqa: BLE001 - not installed
        return None


def machine_label(machine: Dict[str, Any]) -> str:
    """A record's machine in a few words: the CPU model and, where the record lists them, whether it
    has AMX or AVX512-BF16 (the flags that make ``precision=auto`` bf16)."""
    cpu = str(machine.get("cpu") or "unknown CPU")
    flags = machine.get("cpu_flags")
    if flags is None:
        return cpu
    bf16 = [f for f in ("amx_bf16", "avx512_bf16") if f in flags]
    return f"{cpu} ({', '.join(bf16) if bf16 else 'no AMX / AVX512-BF16'})"


def machine_info(precision: Optional[str] = None) -> Dict[str, Any]:
    """The CPU, cores, torch threads and versions a job ran with (a record's ``machine``), and the
    ``precision`` its networks computed in when given (``precision=auto`` resolves per machine)."""
    info = {
        "cpu": cpu_model(),
        "cpu_flags": numeric_cpu_flags(),
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numba": _version("numba"),
    }
    if precision:
        info["precision"] = precision
    return info


def _dedupe(points: Sequence[Tuple[int, float]]) -> List[List[float]]:
    """One point per step (the last logged: a resumed run may log a step twice), rounded."""
    by_step: Dict[int, float] = {}
    for step, value in points:
        by_step[int(step)] = float(value)
    return [[s, round(v, 5)] for s, v in sorted(by_step.items()) if v == v]


def training_curve(
    history: Sequence[Dict[str, Any]], tracking: Optional[Dict[str, Any]] = None, run_id: Optional[str] = None
) -> Dict[str, List[List[float]]]:
    """``{metric: [[step, value], ...]}`` of ``CURVE_KEYS``: from the mlflow run when there is one
    (all of it, across resumes and a chain's stages), else from ``history`` (``step`` or
    ``env_steps`` of each entry)."""
    if run_id and tracking and tracking.get("name") == "mlflow":
        try:
            curve = {k: _dedupe(metric_history(tracking.get("uri") or "", run_id, k)) for k in CURVE_KEYS}
            curve = {k: v for k, v in curve.items() if v}
            if curve:
                return curve
        except Exception:  # noqa: BLE001 - a store that cannot be read: the job's own history
            pass
    out: Dict[str, List[List[float]]] = {}
    for k in CURVE_KEYS:
        pts = [(h.get("step", h.get("env_steps", 0)), h[k]) for h in history if k in h]
        if pts:
            out[k] = _dedupe(pts)
    return out


def _episodes(rows: Sequence[Dict[str, Any]]) -> List[Dict[str, Any]]:
    keep = []
    for r in rows:
        keep.append({k: (round(v, 5) if isinstance(v, float) else v) for k, v in r.items()})
    return keep


def write_record(
    record_dir: str,
    name: str,
    *,
    config: Dict[str, Any],
    result: Dict[str, Any],
    factors: Optional[Dict[str, str]] = None,
    overrides: Sequence[str] = (),
    wall_s: float = 0.0,
    checkpoint: Optional[str] = None,
    weights: bool = False,
    commit: Optional[str] = None,
    note: Optional[str] = None,
    precision: Optional[str] = None,
) -> str:
    """Write the record of a finished job (atomically); returns its path.  ``commit``: the code's
    commit when it is not this process's (a record made afterwards from a run's files).
    ``precision``: what the job's ``precision`` resolved to (``fp32`` or ``bf16``), kept in the
    record's ``machine``; left out when not known (a record made afterwards)."""
    os.makedirs(record_dir, exist_ok=True)
    ev = result.get("eval") or {}
    rec: Dict[str, Any] = {
        "format": RECORD_FORMAT,
        "job": name,
        "factors": dict(factors or {}),
        "overrides": list(overrides),
        "status": result.get("status"),
        "commit": commit or git_commit(),
        "machine": machine_info(precision),
        "wall_s": round(float(wall_s), 1),
        "env_steps": int(result.get("env_steps") or 0),
        "run_id": result.get("run_id"),
        "config": config,
        "eval": {
            "split": config.get("eval_split"),
            "episodes": len(ev.get("episodes") or []),
            "deterministic": config.get("eval_deterministic", True),
            "summary": ev.get("summary"),
            "legs": ev.get("legs") or (leg_success(ev["episodes"]) if ev.get("episodes") else None),
            "per_episode": _episodes(ev.get("episodes") or []),
        },
        "curve": training_curve(
            list(result.get("history_before") or []) + list(result.get("history") or []),
            config.get("tracking"),
            result.get("run_id"),
        ),
    }
    if result.get("parts"):  # each stretch of the run: a resumed job has more than one
        rec["parts"] = result["parts"]
    if result.get("stages"):
        rec["stages"] = result["stages"]
    if note:
        rec["note"] = note
    if weights and checkpoint:
        wname = f"{name}.weights.pt"
        export_weights(
            load_checkpoint_file(checkpoint),
            os.path.join(record_dir, wname),
            info={"record": name, "summary": ev.get("summary")},
        )
        rec["weights"] = wname
    return _write_json(record_path(record_dir, name), rec)


def _write_json(path: str, rec: Dict[str, Any]) -> str:
    """Write the record ``rec`` to ``path`` atomically, compact, numpy scalars as numbers."""
    plain = lambda o: o.item() if hasattr(o, "item") else str(o)  # numpy scalars; anything else as text
    with atomic_path(path, "job record") as tmp, open(tmp, "w", encoding="utf-8") as f:
        json.dump(rec, f, indent=None, separators=(",", ":"), default=plain)
        f.write("\n")
    return path


#: A record's fields that readers use, with the JSON type each must have (``None``: may be null).
RECORD_SCHEMA: Dict[str, Tuple[type, ...]] = {
    "job": (str,),
    "factors": (dict,),
    "status": (str, type(None)),
    "env_steps": (int,),
    "config": (dict,),
    "eval": (dict,),
    "eval.summary": (dict, type(None)),
    "eval.per_episode": (list,),
    "curve": (dict,),
}


def check_record_schema(rec: Dict[str, Any], path: str) -> Dict[str, Any]:
    """``rec`` when each field of ``RECORD_SCHEMA`` it holds has its type (``job`` must be
    there); else a ``ValueError`` naming the file, the field, its type and the one expected."""
    names = {str: "a string", dict: "an object", list: "a list", int: "an integer", type(None): "null"}
    for key, types in RECORD_SCHEMA.items():
        node: Any = rec
        parts = key.split(".")
        for part in parts:
            node = node.get(part, KeyError) if isinstance(node, dict) else KeyError
        if node is KeyError:
            if key == "job":
                raise ValueError(f"record {path} is damaged: it has no {key!r}")
            continue
        if isinstance(node, bool) or not isinstance(node, types):
            raise ValueError(
                f"record {path} is damaged: {key} is {names.get(type(node), type(node).__name__)}, expected "
                + " or ".join(names[t] for t in types)
            )
    rows = (rec.get("eval") or {}).get("per_episode") or []
    bad = next((i for i, e in enumerate(rows) if not isinstance(e, dict)), None)
    if bad is not None:
        raise ValueError(f"record {path} is damaged: eval.per_episode[{bad}] is not an object")
    return rec


def read_record(path: str) -> Dict[str, Any]:
    """One record, checked: a file that is not one, or whose fields have the wrong types, is named
    with what is wrong."""
    return check_record_schema(read_format_json(path, RECORD_FORMAT, "multion job record"), path)


def copy_record(src: str, record_dir: str, why: str, name: Optional[str] = None) -> str:
    """Copy the record ``src`` (and its weights) into ``record_dir``, as the record ``name`` (by
    default its own): a job that two grids share, such as Table 1's and Table 2's ProjNeuralMap
    without and with all three losses, is run once and recorded in both.  ``why`` says what makes the
    two jobs the same (it is appended to the record's note, after where it was copied from).
    Returns the new record's path; a record already there is never overwritten."""
    if not why.strip():
        raise ValueError("copy_record needs why= (what makes the two grids' jobs the same), for the record's note")
    rec = read_record(src)
    name = name or str(rec["job"])
    dst = record_path(record_dir, name)
    if os.path.exists(dst):
        raise ValueError(f"{dst} exists already; copy_record never overwrites a record (remove it first)")
    os.makedirs(record_dir, exist_ok=True)
    if rec.get("weights"):
        wsrc = os.path.join(os.path.dirname(src), str(rec["weights"]))
        if not os.path.isfile(wsrc):
            raise ValueError(f"record {src} names weights {wsrc}, which do not exist")
        wname = f"{name}.weights.pt"
        with atomic_path(os.path.join(record_dir, wname), "weights") as tmp:
            shutil.copyfile(wsrc, tmp)
        rec["weights"] = wname
    copied = f"Copied into {os.path.basename(os.path.normpath(record_dir))} from {src}: {why.strip()}"
    rec["note"] = f"{rec['note']} {copied}" if rec.get("note") else copied
    rec["job"] = name
    return _write_json(dst, rec)


RECORD_INIT = "record:"
"""``init_from=record:<folder>``: this job's own record in ``<folder>`` (the same name: the same swept
factors), its weights: the next stage of a grid of chains cut at a stage boundary."""


def record_init_weights(spec: str, name: str) -> str:
    """The weights file ``init_from=record:<folder>`` names for the job called ``name``; a folder
    without that record, or a record written without its weights, is named with what would do."""
    folder = spec[len(RECORD_INIT) :]
    path = record_path(folder, name)
    if not os.path.isfile(path):
        have = sorted(f[:-5] for f in os.listdir(folder) if f.endswith(".json")) if os.path.isdir(folder) else None
        where = "the folder does not exist" if have is None else f"its records: {', '.join(have) or 'none'}"
        raise ValueError(
            f"init_from={spec}: no record {path} for this job ({name!r}; {where}); run that "
            "grid's job first, or start from a file with init_from=<weights or checkpoint>"
        )
    rec = read_record(path)
    if not rec.get("weights"):
        raise ValueError(
            f"init_from={spec}: record {path} holds no weights (it was written without record_weights=true)"
        )
    weights = os.path.join(folder, str(rec["weights"]))
    if not os.path.isfile(weights):
        raise ValueError(f"init_from={spec}: record {path} names weights {weights}, which do not exist")
    return weights


def read_records(record_dir: str) -> List[Dict[str, Any]]:
    """Every record in ``record_dir`` (``*.json`` with the record format; other JSON files there,
    such as a table's, are left out; a ``*.json`` that is not JSON at all is named), sorted by name."""
    if not os.path.isdir(record_dir):
        raise ValueError(f"{record_dir}: no such folder of job records")

    out = []
    for f in sorted(os.listdir(record_dir)):
        if not f.endswith(".json"):
            continue
        data = load_json(os.path.join(record_dir, f), "JSON file")  # unreadable, not JSON: named, not skipped
        if isinstance(data, dict) and data.get("format") == RECORD_FORMAT:
            out.append(check_record_schema(data, os.path.join(record_dir, f)))  # other JSON there is left out
    if not out:
        raise ValueError(f"{record_dir}: the folder holds no job record (<job>.json files written with record_dir=)")
    return out


#: How far a record's summary may lie from the mean of its per-episode results (they are rounded
#: to 5 decimals in the record).
SUMMARY_TOLERANCE = 1e-4


def check_records(records: Sequence[Dict[str, Any]], record_dir: str) -> None:
    """Refuse, naming the record and what is wrong, records that a table would misreport: a summary
    metric that is not a finite number or that contradicts the mean of the record's own per-episode
    results, a factor whose value is NaN or empty, or records of one folder with different factor
    keys (two grids' records in one folder would share a table with blank cells)."""
    for r in records:
        name = os.path.join(record_dir, f"{r.get('job')}.json")
        ev = r.get("eval") or {}
        rows = ev.get("per_episode") or []
        for m, v in (ev.get("summary") or {}).items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"record {name}: eval.summary.{m}={v!r} is not a finite number; the record is damaged")
            vals = [e[m] for e in rows if isinstance(e, dict) and isinstance(e.get(m), (int, float))]
            if rows and len(vals) == len(rows):
                mean = sum(vals) / len(vals)
                if abs(mean - v) > SUMMARY_TOLERANCE * max(1.0, abs(v)):
                    raise ValueError(
                        f"record {name}: eval.summary.{m}={v:g}, but its {len(rows)} per-episode results average "
                        f"{mean:g}; the record was edited or damaged (rebuild it from its run, or remove it)"
                    )
        for k, v in (r.get("factors") or {}).items():
            if str(v).strip().lower() in ("", "nan", "none", "null"):
                raise ValueError(f"record {name}: factor {k}={v!r} is empty or NaN; a table cannot place it")
    keys = {}
    for r in records:
        keys.setdefault(tuple(sorted((r.get("factors") or {}).keys())), r.get("job"))
    if len(keys) > 1:
        (ka, ja), (kb, jb) = list(keys.items())[:2]
        raise ValueError(
            f"{record_dir}: its records are of different grids: {ja}.json has factors {', '.join(ka) or 'none'}, "
            f"{jb}.json has {', '.join(kb) or 'none'}; keep one grid's records per folder (join folders with ':')"
        )


def records_with_weights(record_dir: str, purpose: str) -> Tuple[List[Dict[str, Any]], List[Dict[str, Any]]]:
    """``(records with weights, all records)`` of ``record_dir``, for a tool that plays the weights
    (``purpose``: "lesion", "probe"); none with weights is a ``ValueError`` saying how to get them."""
    records = read_records(record_dir)
    todo = [r for r in records if r.get("weights")]
    if not todo:
        raise ValueError(
            f"records={record_dir}: none of its {len(records)} records holds weights (a grid writes them with "
            f"record_weights=true); there is nothing to {purpose}"
        )
    return todo, records


def runs_of_record_dirs(spec: str) -> List[Dict[str, Any]]:
    """``records_as_runs`` of one folder of records, or of several joined by ``:`` (each run then has
    the factor ``grid``: its folder's name, so that a table or plot keeps the grids apart)."""
    dirs = [d for d in spec.split(":") if d]
    runs: List[Dict[str, Any]] = []
    for d in dirs:
        records = read_records(d)
        check_records(records, d)
        found = records_as_runs(records)
        if len(dirs) > 1:
            for r in found:
                r["tags"]["factor.grid"] = os.path.basename(os.path.normpath(d))
                r["run_id"] = r["run_name"] = f"{r['tags']['factor.grid']}/{r['run_name']}"
        runs += found
    if len(dirs) > 1:
        _fill_unswept_factors(runs)
    return runs


def _fill_unswept_factors(runs: Sequence[Dict[str, Any]]) -> None:
    """Give a joined grid's run the value it had of a factor another grid sweeps and its own did not:
    the value its grid fixed (in the record's overrides, not its factors), else, for a scalar key of
    the config (``ppo.lr``), the value it ran with. A table of both grids then places the run in
    that factor's column instead of leaving the cell blank."""
    keys = {k for r in runs for k in r["tags"] if k.startswith("factor.")}
    names = [k[len("factor.") :] for k in keys]
    for r in runs:
        record = r.get("record") or {}
        given = factor_values([str(o) for o in record.get("overrides") or []], names)
        for k in keys:
            name = k[len("factor.") :]
            if k in r["tags"]:
                continue
            if name in given:
                r["tags"][k] = given[name]
                continue
            value: Any = record.get("config") or {}
            for part in name.split("."):
                value = value.get(part) if isinstance(value, dict) else None
            if isinstance(value, (int, float, str)) and not isinstance(value, bool):
                r["tags"][k] = str(value)


def is_record_dir(path: str) -> bool:
    """``path`` is a folder that holds at least one job record."""
    try:
        return bool(os.path.isdir(path) and read_records(path))
    except ValueError:
        return False


def _leg_values(record: Dict[str, Any]) -> Dict[str, float]:
    """A record's per-leg success as ``leg_<j>`` metrics and its episodes' ends as ``end_<kind>``
    shares (from its ``eval.legs``, else its episodes)."""
    ev = record.get("eval") or {}
    legs = ev.get("legs") or (leg_success(ev["per_episode"]) if ev.get("per_episode") else None)
    return {**leg_metric_values(legs), **end_metric_values(legs)} if legs and legs.get("episodes") else {}


def records_as_runs(records: Sequence[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """Records in the shape ``tracking.read_runs`` gives runs (``run_id``, ``run_name``, ``status``,
    ``tags`` with ``factor.<key>``, ``metrics`` with ``eval/<metric>``), for the table code."""
    runs = []
    for r in records:
        tags = {k: str(v) for k, v in run_tags(r.get("config") or {}).items()}
        tags.update({f"factor.{k}": str(v) for k, v in (r.get("factors") or {}).items()})
        summary = (r.get("eval") or {}).get("summary") or {}
        runs.append(
            {
                "run_id": r["job"],
                "run_name": r["job"],
                "status": r.get("status") or "FINISHED",
                "tags": tags,
                "metrics": {f"eval/{k}": v for k, v in {**summary, **_leg_values(r)}.items()},
                "start_time": 0,
                "record": r,
            }
        )
    return runs


def record_curve(record: Dict[str, Any], metric: str) -> List[Tuple[int, float]]:
    """``[(step, value), ...]`` of ``metric`` in a record's training curve (empty when it has none)."""
    return [(int(s), float(v)) for s, v in (record.get("curve") or {}).get(metric, [])]

"""The state of a sweep from its directory (``multion sweep_status``): each job's step, recent
steps/s and ETA, and the sweep's (split from ``multion.experiments.sweep_state``, which keeps the
stop / resume / requeue machinery)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

from multion.experiments.sweep_files import SWEEP_FILE, read_info, resume_hint
from multion.train.checkpoint import checkpoint_lock_holder, load_checkpoint_file
from multion.train.config import PPOConfig, TrainConfig, planned_env_steps

# -- the state of a sweep (multion sweep_status) -----------------------------------------------------
_CKPT = re.compile(r"ckpt_(\d+)\.pt")


def checkpoint_progress(path: Path) -> Optional[Dict[str, Any]]:
    """``step``, ``planned`` and ``steps_per_update`` of a checkpoint (``None``: unreadable)."""
    try:
        ckpt = load_checkpoint_file(str(path))
    except (OSError, ValueError):
        return None
    c = ckpt["config"]
    world = int(ckpt.get("world_size", 1) or 1)
    num_envs = int(ckpt.get("num_envs", c.get("num_envs", TrainConfig.num_envs)))
    spu = int((c.get("ppo") or {}).get("num_steps", PPOConfig.num_steps)) * num_envs * world
    total = int(c.get("total_steps", 0))
    return {
        "step": int(ckpt["env_steps"]),
        "planned": planned_env_steps(total, spu) if spu else total,
        "steps_per_update": spu,
        "checkpoint_every": int(c.get("checkpoint_every") or TrainConfig.checkpoint_every),
    }


def recent_rate(ckpt_dir: Path, steps_per_update: int, window: int = 5) -> Optional[float]:
    """Env steps/s over the last ``window`` intervals between periodic checkpoints (from their file
    times; an interval much longer than the others, a stop, is left out)."""
    points = sorted(
        (int(m.group(1)), p.stat().st_mtime) for p in ckpt_dir.glob("ckpt_*.pt") if (m := _CKPT.fullmatch(p.name))
    )
    points = points[-(window + 1) :]
    gaps = [(u1 - u0, t1 - t0) for (u0, t0), (u1, t1) in zip(points, points[1:]) if u1 > u0 and t1 > t0]
    if not gaps:
        return None
    per_update = sorted(dt / du for du, dt in gaps)
    median = per_update[len(per_update) // 2]
    kept = [(du, dt) for du, dt in gaps if dt / du <= 4 * median]
    steps = sum(du for du, _ in kept) * steps_per_update
    secs = sum(dt for _, dt in kept)
    return steps / secs if secs > 0 else None


def _factor_overrides(overrides: Sequence[str], factors: Sequence[str]) -> str:
    keys = set(factors)
    swept = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") in keys]
    return " ".join(swept or overrides)


def sweep_status(sweep_dir: Any, window: int = 5) -> Dict[str, Any]:
    """The state of every job of the sweep in ``sweep_dir``: ``finished``, ``running``, ``stopped``
    (with its step), ``failed`` or ``not started``, its step of its planned steps, its recent
    steps/s and ETA, and the sweep's ETA (remaining steps / the current throughput: the running
    jobs' steps/s together, else one job at a time at their mean)."""
    sweep_dir = Path(sweep_dir)
    info = read_info(sweep_dir)
    if info is None:
        raise ValueError(f"sweep={sweep_dir}: {sweep_dir / SWEEP_FILE} is missing or unreadable")
    grid = info.get("grid") or []
    records = {}
    for p in (sweep_dir / "jobs").glob("*.json"):
        try:
            rec = json.loads(p.read_text())
            records[int(rec["job"])] = rec
        except (OSError, ValueError, KeyError):
            continue
    nums = set(range(len(grid))) | set(records)
    nums |= {int(p.name) for p in sweep_dir.iterdir() if p.is_dir() and p.name.isdigit()}
    rows = []
    for num in sorted(nums):
        rec = records.get(num) or {}
        job_grid = grid[num] if num < len(grid) else []  # this job's overrides as the grid has them now
        overrides = rec.get("overrides") or job_grid
        ckpt_dir = sweep_dir / str(num) / "checkpoints"
        prog = checkpoint_progress(ckpt_dir / "latest.pt") if (ckpt_dir / "latest.pt").is_file() else None
        holder = checkpoint_lock_holder(str(ckpt_dir)) if ckpt_dir.is_dir() else None
        row: Dict[str, Any] = {
            "job": num,
            "overrides": _factor_overrides(overrides, info.get("factors") or []),
            "run_id": rec.get("run_id"),
            "step": None,
            "planned": None,
            "rate": None,
            "eta_s": None,
            "note": "",
        }
        if prog:
            row.update(step=prog["step"], planned=prog["planned"])
            target = total_steps_of(job_grid)
            if target is not None and prog["steps_per_update"]:  # the grid's budget (sweep_extend raises it)
                spu = prog["steps_per_update"]
                row["planned"] = planned_env_steps(target, spu)
        earlier = earlier_budget(rec, job_grid)
        if holder is not None:
            row["state"] = "running"
            row["note"] = f"pid {holder[0]} on {holder[1]}"
        elif rec.get("status") == "FINISHED" and not earlier:
            row["state"] = "finished"
            if prog:
                row["step"] = row["planned"] = max(prog["step"], row["planned"])
        elif earlier:  # finished a smaller budget; the sweep's extension continues it
            row["state"] = "stopped"
            row["note"] = f"finished total_steps={earlier[0]}; sweep_extend continues it to {earlier[1]}"
        elif rec.get("status") == "FAILED":
            row["state"] = "failed"
            row["note"] = str(rec.get("error", ""))[:120]
        elif prog or rec.get("status") == "STOPPED":
            row["state"] = "stopped"
            if rec.get("status") == "STOPPED":
                row["note"] = f"by {rec.get('signal') or 'a signal'}" + (" (requeued)" if rec.get("requeued") else "")
            if row["step"] is None and rec.get("step") is not None:
                row["step"] = int(rec["step"])
        else:
            row["state"] = "not started"
            row["step"] = 0
        if prog and row["state"] != "finished":
            row["rate"] = recent_rate(ckpt_dir, prog["steps_per_update"], window)
        rows.append(row)
    planned_known = [r["planned"] for r in rows if r["planned"]]
    typical = max(set(planned_known), key=planned_known.count) if planned_known else None
    for r in rows:
        if r["planned"] is None and r["state"] != "finished":
            r["planned"] = typical
    rates = [r["rate"] for r in rows if r["rate"]]
    mean_rate = sum(rates) / len(rates) if rates else None
    factors = [f for f in (info.get("factors") or []) if f not in ("seed",)]
    values = {
        r["job"]: factor_values(
            records.get(r["job"], {}).get("overrides") or (grid[r["job"]] if r["job"] < len(grid) else []), factors
        )
        for r in rows
    }
    job_seconds = 0.0
    for r in rows:
        if r["state"] == "finished" or r["planned"] is None:
            continue
        rate = r["rate"] or _similar_rate(values[r["job"]], [(values[o["job"]], o["rate"]) for o in rows if o["rate"]])
        rate = rate or mean_rate
        if rate:
            r["eta_s"] = max(0, r["planned"] - (r["step"] or 0)) / rate
            job_seconds += r["eta_s"]
    pending = [r for r in rows if r["state"] != "finished"]
    remaining = sum(max(0, (r["planned"] or 0) - (r["step"] or 0)) for r in pending)
    running = [r["rate"] for r in rows if r["state"] == "running" and r["rate"]]
    throughput = sum(running) if running else mean_rate
    # The jobs' own ETAs (a job without a rate at the rate of the jobs most like it) shared among
    # the jobs running side by side now (one at a time if none runs).
    eta = job_seconds / max(1, len(running)) if pending and mean_rate else (0.0 if not pending else None)
    return {
        "dir": str(sweep_dir),
        "info": info,
        "jobs": rows,
        "remaining_steps": remaining,
        "throughput": throughput,
        "parallel": len(running),
        "eta_s": eta,
    }


def total_steps_of(overrides: Sequence[str]) -> Optional[int]:
    """``total_steps`` set by a job's overrides (its grid entry), or None."""
    for o in overrides:
        key, _, value = o.partition("=")
        if key.lstrip("+~") == "total_steps":
            try:
                return int(float(value))
            except ValueError:
                return None
    return None


def earlier_budget(record: Mapping[str, Any], grid_overrides: Sequence[str]) -> Optional[Tuple[int, int]]:
    """``(was, now)`` when a job's record says it FINISHED with ``total_steps=was`` and the grid
    now asks for more (``sweep_extend`` raised it to ``now``): a job that still has to be continued.
    The one rule that ``sweep_status`` and the sweep's end both use; None otherwise."""
    if record.get("status") != "FINISHED":
        return None
    was, now = total_steps_of(record.get("overrides") or []), total_steps_of(grid_overrides)
    return (was, now) if was is not None and now is not None and was < now else None


def factor_values(overrides: Sequence[str], factors: Sequence[str]) -> Dict[str, str]:
    """The values ``overrides`` (``key=value``, ``+key=value``) give the keys in ``factors``."""
    out = {}
    for o in overrides:
        key, _, value = o.partition("=")
        if key.lstrip("+~") in factors:
            out[key.lstrip("+~")] = value
    return out


def _similar_rate(mine: Dict[str, str], rated: Sequence[Tuple[Dict[str, str], float]]) -> Optional[float]:
    """The mean rate of the rated jobs sharing the most (non-seed) factor values with ``mine``
    (a ProjNeuralMap job is timed by ProjNeuralMap jobs); None if none shares any."""
    best, picked = 0, []
    for vals, rate in rated:
        shared = sum(vals.get(k) == v for k, v in mine.items())
        if shared > best:
            best, picked = shared, [rate]
        elif shared == best and shared > 0:
            picked.append(rate)
    return sum(picked) / len(picked) if picked else None


def format_duration(seconds: Optional[float]) -> str:
    """``[<d>d ]h:mm:ss`` of ``seconds`` ("?" for None)."""
    if seconds is None:
        return "?"
    s = int(round(seconds))
    d, s = divmod(s, 86400)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    return (f"{d}d " if d else "") + f"{h:d}:{m:02d}:{s:02d}"


def format_status(st: Dict[str, Any]) -> str:
    info = st["info"]
    jobs = st["jobs"]
    counts: Dict[str, int] = {}
    for r in jobs:
        counts[r["state"]] = counts.get(r["state"], 0) + 1
    order = ("finished", "running", "stopped", "failed", "not started")
    lines = [
        f"sweep {info.get('sweep')!r} ({info.get('sweep_id')}) in {st['dir']}: {len(jobs)} jobs; "
        + ", ".join(f"{counts[k]} {k}" for k in order if counts.get(k)),
        f"parent mlflow run {info.get('parent_run_id') or '(tracking off)'}"
        + (f"; resumed {len(info['resumes'])} time(s)" if info.get("resumes") else ""),
        "",
    ]
    table = [("job", "state", "step", "steps/s", "ETA", "overrides", "")]
    for r in jobs:
        step = "-" if r["step"] is None else f"{r['step']}/{r['planned'] or '?'}"
        table.append(
            (
                str(r["job"]),
                r["state"],
                step,
                f"{r['rate']:.0f}" if r["rate"] else "-",
                "-" if r["state"] == "finished" else format_duration(r["eta_s"]),
                r["overrides"],
                r["note"],
            )
        )
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    for row in table:
        lines.append("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip())
    lines.append("")
    if st["remaining_steps"] == 0 and all(r["state"] == "finished" for r in jobs):
        lines.append("all jobs finished")
    else:
        how = (
            f"{st['parallel']} running job(s) at {st['throughput']:.0f} steps/s together"
            if st["parallel"]
            else f"one job at a time at {st['throughput']:.0f} steps/s"
            if st["throughput"]
            else "no steps/s yet"
        )
        lines.append(f"remaining {st['remaining_steps']} env steps; ETA {format_duration(st['eta_s'])} ({how})")
        if not any(r["state"] == "running" for r in jobs):
            lines.append(f"continue with: {resume_hint(info, st['dir'])}")
    return "\n".join(lines)

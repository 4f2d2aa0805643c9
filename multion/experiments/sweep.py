"""Sweeps (``multion train -m ...``): one parent mlflow run per sweep, one child run per job, and a
grid that survives a failed job.

Hydra runs the grid (its basic launcher in-process, or ``hydra/launcher=joblib`` in worker
processes); this module adds what a researcher needs around it:

* ``SweepCallback`` (a Hydra callback, set in ``configs/train.yaml``) opens the **parent run** when
  the multirun starts — tagged ``sweep`` (the sweep's name, ``sweep_name=`` or the ablation's
  name), ``sweep_id`` (unique per invocation, so re-running a sweep never mixes with an earlier
  one) and ``multion.role=sweep`` — and writes ``sweep.json`` into the sweep directory, where
  every job (in any process) finds the parent's id.  When the multirun ends it reads the jobs'
  results, prints which failed and why, logs ``jobs.json`` to the parent run and ends it
  ``FINISHED`` (or ``FAILED`` if a job failed, after the others have finished).
* ``job_context()`` (called by ``multion train`` in a multirun job) gives the job's parent run id,
  its tags (``sweep``, ``sweep_id``, ``job``, and one ``factor.<key>`` per swept override, e.g.
  ``factor.loss/aux=[direction,distance]``, ``factor.seed=2``) and a run name after its factors
  (``direction+distance-s2``: ``multion.train.tracking.naming.job_run_name``).
* ``multion.experiments.sweep_state.record_job()`` writes the job's outcome; a job that raises is
  recorded as failed and does not stop the grid; a job stopped by a signal is recorded ``STOPPED``
  at its step.  The sweep directory's files: ``multion.experiments.sweep_files``.
* Stops, ``sweep_resume=`` and requeue on SLURM: ``multion.experiments.sweep_state`` (a stopped
  sweep's parent run ends ``KILLED``; the same command with ``sweep_resume=<sweep>`` reopens it,
  skips the finished jobs and continues the others from their ``latest.pt``).

Hydra validates every job's config composition before launching any (an unknown group option or
key fails the whole sweep up front with the valid options).
"""

from __future__ import annotations

import atexit
import sys
import time
import uuid
from pathlib import Path
from typing import Any, Dict, List, Optional

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from multion.experiments.sweep_files import (
    JOBS_DIR,
    SWEEP_FILE,
    command_line,
    job_started_path,
    read_jobs,
    read_sweep,
    resume_hint,
    write_json,
)
from multion.train.stops import TrainingStopped
from multion.train.tracking import NullTracker, build_tracker, job_run_name


def _sweep_dir(config: DictConfig) -> Path:
    return Path(str(config.hydra.sweep.dir))


def sweep_name_of(config: DictConfig) -> str:
    """``sweep_name`` of the config, else the ablation chosen, else ``sweep``."""
    name = config.get("sweep_name")
    if name:
        return str(name)
    try:
        ablation = config.hydra.runtime.choices.get("ablation")
    except Exception:  # noqa: BLE001 - no runtime choices (not under Hydra)
        ablation = None
    return str(ablation) if ablation else "sweep"


def _swept_keys(config: DictConfig) -> List[str]:
    """The grid's factors, each once: the keys that the ablation's ``hydra.sweeper.params`` or the
    command line give several values.

    A key the ablation sweeps stays a factor when the command line narrows it to one value
    (``ablation=table2_3on agent=no_map seed=0`` runs a part of that grid): a job's factors, and so
    its run and record names, do not depend on which part of its grid a command ran."""
    args = list(config.hydra.overrides.task)
    params = config.hydra.sweeper.get("params") or {}
    args = [f"{k}={v}" for k, v in params.items()] + args
    swept: Dict[str, bool] = {}
    for o in OverridesParser.create().parse_overrides(args):
        key = o.get_key_element().lstrip("+~")  # +group=a,b: the factor is the group
        swept[key] = swept.get(key, False) or o.is_sweep_override()
    return [key for key, is_sweep in swept.items() if is_sweep]


def _grid(config: DictConfig) -> Optional[List[List[str]]]:
    """Every job's overrides, as Hydra's basic sweeper will launch them (``None`` for another sweeper)."""
    if not str(config.hydra.sweeper.get("_target_", "")).endswith("BasicSweeper"):
        return None
    params = config.hydra.sweeper.get("params") or {}
    args = [f"{k}={v}" for k, v in params.items()] + list(config.hydra.overrides.task)
    batches = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(args), None)
    return [list(job) for batch in batches for job in batch]


def _check_launcher(config: DictConfig) -> None:
    """The launcher's own values a launcher would refuse only after the sweep started (joblib's
    ``n_jobs=0``: "has no meaning"), refused naming the key."""
    launcher = config.hydra.get("launcher") or {}
    n = launcher.get("n_jobs") if hasattr(launcher, "get") else None
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n == 0):
        raise ValueError(
            f"hydra.launcher.n_jobs={n!r} is invalid; valid: the number of jobs run at once, >= 1 (or -1: one per core)"
        )


class SweepCallback(Callback):
    """Parent mlflow run of a multirun (see the module doc)."""

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = _sweep_dir(config)
        grid = _grid(config)
        try:
            self._start_sweep(config, sweep_dir, grid)
        except ValueError as e:
            # Hydra turns a callback's exception into a warning and launches the jobs anyway; a
            # SystemExit (not an Exception) stops the sweep here, and the CLI prints it as one line.
            raise SystemExit(str(e)) from None
        except Exception as e:  # noqa: BLE001 - no job runs unrecorded
            first = str(e).strip().splitlines()[0] if str(e).strip() else ""
            raise SystemExit(f"the sweep in {sweep_dir} could not start ({type(e).__name__}: {first})") from None

    def _start_sweep(self, config: DictConfig, sweep_dir: Path, grid: List[List[str]]) -> None:
        _check_launcher(config)
        # lazy: sweep_state / sweep_progress import torch (train.config); the CLI's error path imports sweep
        from multion.experiments import sweep_state

        previous = sweep_state.previous_sweep(sweep_dir, grid)  # sweep_resume=: its sweep.json, checked
        sweep_dir.mkdir(parents=True, exist_ok=True)
        (sweep_dir / JOBS_DIR).mkdir(exist_ok=True)
        name = previous["sweep"] if previous else sweep_name_of(config)
        sweep_id = previous["sweep_id"] if previous else time.strftime("%Y%m%d-%H%M%S") + "-" + uuid.uuid4().hex[:6]
        factors = _swept_keys(config)
        now = time.strftime("%Y-%m-%dT%H:%M:%S")
        info: Dict[str, Any] = {
            "sweep": name,
            "sweep_id": sweep_id,
            "factors": factors,
            "parent_run_id": None,
            "tracking": OmegaConf.to_container(config.tracking, resolve=True) if config.get("tracking") else {},
            "grid": grid,
            "started": now,
            "command": command_line(),
        }
        if previous:
            info = dict(previous, resumes=list(previous.get("resumes") or []) + [now])
        tracker = build_tracker(info["tracking"] or {"name": "none"})
        self._tracker = tracker
        if not isinstance(tracker, NullTracker):
            params = {"sweep": name, "factors": ",".join(factors), "overrides": " ".join(config.hydra.overrides.task)}
            info["parent_run_id"] = tracker.start(
                params=params,
                tags={"sweep": name, "sweep_id": sweep_id, "multion.role": "sweep"},
                run_name=f"{name}-{sweep_id}",
                run_id=(previous or {}).get("parent_run_id"),
            )
            # The run stays RUNNING while the jobs run; on_multirun_end ends it by id.
        write_json(sweep_dir / SWEEP_FILE, info, "sweep file")
        print(
            f"sweep {name!r} ({sweep_id}){' resumed' if previous else ''}: factors {factors or 'none'}; "
            f"parent mlflow run {info['parent_run_id'] or '(tracking off)'}; jobs in {sweep_dir}"
        )
        sweep_state.install_sweep_signals(sweep_dir)  # SIGTERM / Ctrl-C: the sweep stops, resumable
        # Hydra skips on_multirun_end when the launcher raises, as submitit's does when a job's
        # process ended without a result (killed at the time limit, out of memory, node failure,
        # scancel): end the sweep at exit then, so that the parent run is not left RUNNING.
        self._ended = False
        atexit.register(self._end_at_exit, config)

    def _end_at_exit(self, config: DictConfig) -> None:
        if getattr(self, "_ended", True):
            return
        try:
            self.on_multirun_end(config)
        except SystemExit as e:
            print(e, file=sys.stderr)

    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        # lazy: imports torch (see _start_sweep)
        from multion.experiments import sweep_state

        sweep_state.job_ended(config)  # a job stopped outside training: recorded STOPPED (and requeued)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        # lazy: imports torch (see _start_sweep)
        from multion.experiments import sweep_state

        self._ended = True
        sweep_state.restore_sweep_signals()
        signum = sweep_state.stop_signal()
        sweep_dir = _sweep_dir(config)
        info = read_sweep(sweep_dir)
        jobs = read_jobs(sweep_dir)
        recorded = {j["job"] for j in jobs}
        launched = (sweep_dir / ".submitit").exists() or any(
            job_started_path(sweep_dir, n).exists() for n in range(len(info.get("grid") or []))
        )
        for num, overrides in enumerate(info.get("grid") or []):
            if num not in recorded and signum is not None:  # the sweep stopped before it
                jobs.append({"job": num, "overrides": overrides, "status": "NOT_STARTED", "run_id": None})
            elif num not in recorded and not launched:  # the launcher raised before starting any job
                jobs.append(
                    {
                        "job": num,
                        "overrides": overrides,
                        "status": "NOT_STARTED",
                        "run_id": None,
                        "note": "not started: the launcher stopped before starting any job (its error is above)",
                    }
                )
            elif num not in recorded:  # its process ended without writing its outcome
                jobs.append(
                    {
                        "job": num,
                        "overrides": overrides,
                        "status": "FAILED",
                        "run_id": None,
                        "error": "no result: its process ended without one (killed, out of memory, node "
                        "failure) or it had not ended when the launcher stopped; logs in "
                        f"{sweep_dir / '.submitit'}",
                    }
                )
        jobs.sort(key=lambda j: j["job"])
        # lazy: imports torch (see _start_sweep)
        from multion.experiments.sweep_progress import earlier_budget

        grid = info.get("grid") or []
        for j in jobs:  # finished before sweep_extend raised its total_steps, and not continued yet
            earlier = earlier_budget(j, grid[j["job"]]) if j["job"] < len(grid) else None
            if earlier:
                j.update(
                    status="NOT_STARTED", note=f"finished total_steps={earlier[0]}; not yet continued to {earlier[1]}"
                )
        failed = [j for j in jobs if j["status"] != "FINISHED"]
        stopped = [j for j in failed if j["status"] in ("STOPPED", "NOT_STARTED")]
        print(
            f"\nsweep {info.get('sweep')!r} ({info.get('sweep_id')}): {len(jobs) - len(failed)} of {len(jobs)} "
            f"jobs finished"
        )
        for j in failed:
            what = {
                "STOPPED": f"stopped at step {j.get('step', '?')} by {j.get('signal') or 'a signal'}",
                "NOT_STARTED": j.get("note") or "not started",
            }.get(j["status"]) or j.get("error", "?")
            print(f"  {j['status']} job {j['job']} [{' '.join(j['overrides'])}]: {what}")
        path = write_json(sweep_dir / "jobs.json", jobs, "sweep summary")
        tracker = getattr(self, "_tracker", None)
        if info.get("parent_run_id") and tracker is not None and tracker.active:
            if not stopped:  # one summary per run of the sweep that ran to its end (a resume: the next step)
                tracker.log_metrics(
                    {"sweep/jobs": len(jobs), "sweep/failed": len(failed)}, step=len(info.get("resumes") or [])
                )
            tracker.log_artifact(str(path))
            tracker.end("KILLED" if stopped else "FAILED" if failed else "FINISHED")
        hint = resume_hint(info, sweep_dir)
        if not launched and signum is None and not recorded:
            # The launcher raised before any job began (a value no job's config accepts): the CLI's
            # one line names it; a rerun hint would repeat it.
            print(
                f"sweep {info.get('sweep')!r}: none of its {len(jobs)} jobs was started; the error printed by "
                "the command stopped the launcher: fix it and run the command again"
            )
            return
        if signum is not None:
            raise TrainingStopped(
                f"sweep {info.get('sweep')!r} stopped by {sweep_state.signal_name(signum)}: "
                f"{len(jobs) - len(failed)} of {len(jobs)} jobs finished; continue with: {hint}",
                signum,
            )
        if failed:
            kind = "failed" if not stopped else "unfinished"
            raise SystemExit(
                f"sweep finished with {len(failed)} {kind} job(s): "
                + ", ".join(f"{j['job']} [{' '.join(j['overrides'])}]" for j in failed)
                + f"; rerun them (finished jobs are kept) with: {hint}"
            )


def job_context() -> Optional[Dict[str, Any]]:
    """The running multirun job's parent run id, tags and run name (``None`` outside a multirun)."""
    try:
        hc = HydraConfig.get()
        if hc.mode != RunMode.MULTIRUN:
            return None
    except Exception:  # noqa: BLE001 - not under Hydra
        return None
    info = read_sweep(hc.sweep.dir)
    factors = set(info.get("factors", []))
    overrides = list(hc.overrides.task)
    tags = {"sweep": info.get("sweep", "sweep"), "sweep_id": info.get("sweep_id", ""), "job": str(hc.job.num)}
    swept = {}
    for o in overrides:
        key, _, value = o.partition("=")
        if key.lstrip("+~") in factors:
            tags[f"factor.{key.lstrip('+~')}"] = value
            swept[key.lstrip("+~")] = value
    return {
        "parent_run_id": info.get("parent_run_id"),
        "tags": tags,
        "run_name": job_run_name(swept),  # None (nothing swept): named as a single run
        "sweep_dir": hc.sweep.dir,
        "job": int(hc.job.num),
        "overrides": overrides,
    }

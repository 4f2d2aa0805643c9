"""``multion sweep_status <sweep>``: the state of a sweep's jobs and its ETA, from its directory;
``multion sweep_drain <sweep>``: let the jobs in training finish and start no new one.

    multion sweep_status latest                 # the newest sweep under ./multirun
    multion sweep_status mini                   # the newest sweep named mini (sweep_name= / ablation=)
    multion sweep_status multirun/2026-12-16_10-00-00 window=10

Each job is ``finished``, ``running`` (its checkpoint folder is locked by a live run), ``stopped``
(with its step: a checkpoint, not finished), ``failed`` or ``not started``; the steps/s are those
between its recent periodic checkpoints, and the ETA is the remaining env steps at the current
throughput.  A stopped sweep continues with the printed ``sweep_resume=`` command.

``sweep_drain`` marks a running sweep (from any shell, for a sweep in another process): each job
in training runs to its end and records its result; every job that has not started yet is
recorded as not started, and the sweep ends with its ``sweep_resume=`` line. Where SIGTERM stops
the jobs in training at once (with a checkpoint), a drain loses no training and frees the machine
as soon as the running jobs are done.

The configs live in Hydra's ConfigStore (no yaml): ``sweep`` (a sweep directory, a sweep name or
id, or ``latest``), ``root`` (where names are looked up) and ``window``.
"""

from __future__ import annotations

from dataclasses import dataclass

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig


@dataclass
class SweepStatusCommandConfig:
    """``multion sweep_status <sweep>``: which jobs of a sweep finished, run, stopped or wait, and its ETA."""

    sweep: str = "latest"
    """A sweep directory, a sweep name or sweep id (the newest under ``root``), or latest."""
    root: str = "multirun"
    """Where sweeps are looked up by name (Hydra's default sweep folder, multirun/<date>_<time>)."""
    window: int = 5
    """Steps/s over the last N intervals between a job's periodic checkpoints."""


ConfigStore.instance().store(name="sweep_status_schema", node=SweepStatusCommandConfig)
ConfigStore.instance().store(
    name="sweep_status",
    node={
        "defaults": ["sweep_status_schema", "_self_"],
        "hydra": {"output_subdir": None, "run": {"dir": "."}},
    },
)


def sweep_status(cfg: DictConfig) -> None:
    """Print the state of every job of a sweep and the sweep's ETA."""
    from multion.experiments.sweep_progress import format_status
    from multion.experiments.sweep_progress import sweep_status as status_of
    from multion.experiments.sweep_state import resolve_sweep

    if int(cfg.window) < 1:
        raise ValueError(f"window={cfg.window} is invalid; valid: an integer >= 1 (checkpoint intervals)")
    sweep_dir = resolve_sweep(str(cfg.sweep), "sweep", root=str(cfg.root))
    print(format_status(status_of(sweep_dir, window=int(cfg.window))))


@dataclass
class SweepDrainCommandConfig:
    """``multion sweep_drain <sweep>``: the jobs in training finish, no new job of the sweep starts."""

    sweep: str = "latest"
    """A sweep directory, a sweep name or sweep id (the newest under ``root``), or latest."""
    root: str = "multirun"
    """Where sweeps are looked up by name."""


ConfigStore.instance().store(name="sweep_drain_schema", node=SweepDrainCommandConfig)
ConfigStore.instance().store(
    name="sweep_drain",
    node={
        "defaults": ["sweep_drain_schema", "_self_"],
        "hydra": {"output_subdir": None, "run": {"dir": "."}},
    },
)


def sweep_drain(cfg: DictConfig) -> None:
    """Mark a sweep as draining and say which jobs finish and which will not start."""
    from multion.experiments.sweep_progress import sweep_status as status_of
    from multion.experiments.sweep_state import drain_sweep, resolve_sweep

    sweep_dir = resolve_sweep(str(cfg.sweep), "sweep", root=str(cfg.root))
    jobs = status_of(sweep_dir)["jobs"]
    running = [str(j["job"]) for j in jobs if j["state"] == "running"]
    waiting = [str(j["job"]) for j in jobs if j["state"] in ("not started", "stopped")]
    if not waiting:
        print(f"sweep {sweep_dir}: no job waits to start; nothing to drain")
        return
    drain_sweep(sweep_dir)
    print(
        f"sweep {sweep_dir}: draining: "
        + (f"job(s) {', '.join(running)} in training finish; " if running else "no job is in training now; ")
        + f"job(s) {', '.join(waiting)} will not start (the sweep's end prints its sweep_resume= line)"
    )

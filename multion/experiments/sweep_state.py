"""Sweeps that survive stops and preemption: ``sweep_resume=``, requeue on SLURM, the state of a sweep.

**Resume a stopped sweep.**  ``multion train -m <the sweep's overrides> sweep_resume=<sweep>``
(``<sweep>``: its directory, its name or sweep id — the newest of that name under ``multirun/`` —
or ``latest``) reruns the sweep in its own directory (``resume_args`` turns the argument into
``hydra.sweep.dir=<dir>`` before Hydra starts).  ``SweepCallback`` then checks that the grid is
the sweep's, reopens its parent mlflow run and, at the end, closes it with the summary.  Each job
(``prepare_job``, called by ``multion train`` in a job) is skipped when it finished in an earlier
run of the sweep (its child run stays as it is), continues from its ``latest.pt`` when it has one
(the same mlflow run: the checkpoint names it, and its history goes on from the checkpoint's
step), and starts otherwise.

**Stops.**  A SIGTERM or Ctrl-C of a sweep whose jobs run in its own process (Hydra's basic
launcher): the job in training finishes its update and writes a checkpoint (``Trainer``'s stop
signals), is recorded ``STOPPED`` at its step, the jobs after it are not started, the parent run
ends ``KILLED`` and ``multion train`` exits 128 + the signal, printing the ``sweep_resume=`` line.

**Time limits and preemption (submitit: SLURM, or ``hydra/launcher=local``).**  In a submitit
job, SIGUSR2 (what SLURM sends ``signal_delay_s`` before the time limit, and at a preemption where
the cluster sets ``preempt_send_user_signal``) stops training like SIGTERM: the update finishes, a
checkpoint is written, the job is recorded ``STOPPED`` and submitit's own handler then checkpoints
the launcher's callable and requeues the job (``scontrol requeue`` on SLURM, a restart by the
local executor), within ``max_num_timeout`` timeouts (preemptions do not count).  The requeued job
is the same job of the same sweep: it continues from its ``latest.pt``.  A SIGUSR2 outside the
training loop (while the envs are built, during the final evaluation) requeues at once.

**State.**  ``multion.experiments.sweep_progress.sweep_status`` (``multion sweep_status <sweep>``)
reads the sweep directory only:
each job's record (``jobs/NNNN.json``), its checkpoints (the step of ``latest.pt``, the times of
the periodic ``ckpt_*.pt`` for the recent steps/s) and its checkpoint lock (a live run).
"""

from __future__ import annotations

import importlib.resources
import logging
import os
import re
import signal
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import yaml

from multion.experiments.sweep_files import (
    DEFAULT_ROOT,
    EXTEND_KEY,
    RESUME_KEY,
    SWEEP_FILE,
    command_line,
    job_record_path,
    job_started_path,
    known_sweeps,
    quote_override,
    read_info,
    read_job_record,
    resolve_sweep,
    resume_hint,
    without_resume_args,
    write_job_record,
)
from multion.experiments.sweep_progress import checkpoint_progress
from multion.train import stops as trainer_stops
from multion.train.checkpoint import checkpoint_lock_holder
from multion.train.stops import TrainingStopped


# -- this process's state ----------------------------------------------------------------------------
@dataclass
class SweepState:
    """What this process knows of the sweep it runs or is a job of (one instance, ``STATE``: signal
    handlers and Hydra's callbacks are per process; tests build their own)."""

    #: the sweep directory this invocation resumes (``resume_args``)
    resuming: Optional[str] = None
    #: a stop signal (SIGTERM, SIGINT) this process received: later jobs do not start
    signum: Optional[int] = None
    #: SIGUSR2 received in a submitit job: requeue after the checkpoint
    requeue: Optional[int] = None
    #: submitit's SignalHandler of this job process
    submitit: Any = None
    #: (job number, start time) of the job in progress here
    job: Optional[Tuple[int, float]] = None
    #: the sweep process's signal handlers before ``SweepCallback``'s
    old_handlers: Dict[int, Any] = field(default_factory=dict)
    #: the sweep's directory, in the sweep's process
    sweep_dir: Optional[str] = None
    #: ``sweep_extend=true``: finished jobs continue to a larger total_steps
    extend: bool = False

    def note_signal(self, signum: int) -> None:
        """A stop signal reached this process (a ``StopHooks`` listener): SIGUSR2 in a submitit job
        asks for a requeue, any other signal stops the sweep."""
        if signum == getattr(signal, "SIGUSR2", None) and self.submitit is not None:
            self.requeue = signum
        else:
            self.signum = self.signum or signum


STATE = SweepState()


def resuming() -> Optional[str]:
    return STATE.resuming


def stop_signal() -> Optional[int]:
    """The stop signal this process received during the sweep (``None``: none)."""
    return STATE.signum


def signal_name(signum: Optional[int]) -> str:
    try:
        return signal.Signals(int(signum)).name if signum else ""
    except ValueError:
        return f"signal {signum}"


def _writes_records(args: List[str]) -> bool:
    """The grid of ``args`` writes job records: ``record_dir=`` is given, or its ``ablation=`` file
    sets it."""
    if any(
        a.split("=", 1)[0].lstrip("+") == "record_dir" and a.split("=", 1)[1] not in ("", "null")
        for a in args
        if "=" in a
    ):
        return True

    for a in args:
        key, _, name = a.partition("=")
        if key.lstrip("+") != "ablation" or not re.fullmatch(r"[\w-]+", name):
            continue
        try:
            text = (importlib.resources.files("multion.configs") / "ablation" / f"{name}.yaml").read_text()
            return bool((yaml.safe_load(text) or {}).get("record_dir"))
        except (OSError, ValueError, yaml.YAMLError):
            return False
    return False


def resume_args(args: List[str]) -> List[str]:
    """``multion train`` arguments with ``sweep_resume=<sweep>`` replaced by ``hydra.sweep.dir=<its
    directory>``; the directory is remembered for ``SweepCallback`` (unchanged without the key).
    ``sweep_extend=true`` (removed here, remembered) lets the resumed grid raise ``total_steps``."""
    STATE.extend = False
    ext = [a for a in args if a.split("=", 1)[0].lstrip("+") == EXTEND_KEY and "=" in a]
    if ext:
        flag = ext[-1].split("=", 1)[1].strip("'\"").lower()
        if flag not in ("true", "false"):
            raise ValueError(f"{EXTEND_KEY}={flag} is invalid: valid: true or false (with {RESUME_KEY}=)")
        STATE.extend = flag == "true"
        args = [a for a in args if a not in ext]
    mine = [a for a in args if a.split("=", 1)[0].lstrip("+") == RESUME_KEY and "=" in a]
    if not mine:
        if STATE.extend:
            raise ValueError(
                f"{EXTEND_KEY}=true continues the finished jobs of a sweep to more steps: give it "
                f"with {RESUME_KEY}=<the sweep> and a larger total_steps="
            )
        return args
    value = mine[-1].split("=", 1)[1].strip("'\"")
    if not value:
        raise ValueError(f"{RESUME_KEY}= is empty; valid: a sweep directory, a sweep name or id, or latest")
    if "-m" not in args and "--multirun" not in args:
        raise ValueError(
            f"{RESUME_KEY}={value} continues a sweep: give it with -m and the sweep's own overrides "
            f"(multion train -m <overrides> {RESUME_KEY}={value})"
        )
    given = [a.split("=", 1)[1].strip("'\"") for a in args if a.startswith("hydra.sweep.dir=")]
    extra = [Path(given[-1])] if given and (Path(given[-1]) / SWEEP_FILE).is_file() else []
    if not extra and not Path(value).expanduser().is_dir() and not known_sweeps(DEFAULT_ROOT) and _writes_records(args):
        # A fresh clone (no sweep folder at all): the grid starts in a new sweep folder, and each
        # job whose record was committed (record_dir=) is skipped there.
        print(
            f"{RESUME_KEY}={value}: no sweep folder under {os.path.abspath(DEFAULT_ROOT)} (a fresh clone?): "
            "the grid starts anew; its jobs with a record in record_dir are skipped"
        )
        return [a for a in args if a not in mine]
    sweep_dir = resolve_sweep(value, RESUME_KEY, extra=extra)
    if given and os.path.abspath(given[-1]) != os.path.abspath(sweep_dir):
        raise ValueError(
            f"{RESUME_KEY}={value} is the sweep in {sweep_dir}, but hydra.sweep.dir={given[-1]}: "
            f"drop hydra.sweep.dir or give the same directory"
        )
    STATE.resuming = os.path.abspath(sweep_dir)
    rest = [a for a in args if a not in mine and not a.startswith("hydra.sweep.dir=")]
    return rest + [f"hydra.sweep.dir={quote_override(STATE.resuming)}"]


def previous_sweep(sweep_dir: Path, grid: Optional[List[List[str]]]) -> Optional[Dict[str, Any]]:
    """The sweep.json of the sweep this invocation resumes, its grid checked against ``grid``
    (``None``: a new sweep; refused in a directory that already holds one)."""
    info = read_info(sweep_dir)
    if resuming() is None:
        if info is not None:
            raise ValueError(
                f"hydra.sweep.dir={sweep_dir} already holds sweep {info.get('sweep')!r} "
                f"({info.get('sweep_id')}): continue it with {RESUME_KEY}={sweep_dir}, or give "
                "another hydra.sweep.dir"
            )
        return None
    if info is None:
        raise ValueError(f"{RESUME_KEY}={sweep_dir}: {sweep_dir / SWEEP_FILE} is missing or unreadable")
    old = info.get("grid")
    if old is not None and grid is not None and [list(j) for j in old] != [list(j) for j in grid]:
        budget = _budget_change(old, grid)
        if budget is not None and STATE.extend:
            if not all(b > a for a, b in budget):
                raise ValueError(
                    f"{EXTEND_KEY}=true: total_steps must grow for every job (the sweep's "
                    f"{sorted({a for a, _ in budget})}, this command's {sorted({b for _, b in budget})})"
                )
            # From now on the sweep's command is this one (its new total_steps), for the resume hint.
            return dict(
                info,
                grid=[list(j) for j in grid],
                command=without_resume_args(command_line()),
                extensions=list(info.get("extensions") or [])
                + [
                    {
                        "total_steps": sorted({b for _, b in budget}),
                        "from": sorted({a for a, _ in budget}),
                        "at": time.strftime("%Y-%m-%dT%H:%M:%S"),
                    }
                ],
            )
        if budget is not None:
            raise ValueError(
                f"{RESUME_KEY}={sweep_dir}: this command changes total_steps (the sweep's "
                f"{sorted({a for a, _ in budget})}); to continue the sweep's jobs, finished ones "
                f"included, to the new total add {EXTEND_KEY}=true"
            )
        if len(old) != len(grid):
            what = f"{len(grid)} jobs, the sweep has {len(old)}"
        else:
            num = next(i for i, (a, b) in enumerate(zip(old, grid)) if list(a) != list(b))
            what = f"job {num} is [{' '.join(grid[num])}], in the sweep [{' '.join(old[num])}]"
        raise ValueError(
            f"{RESUME_KEY}={sweep_dir}: this command's grid is not the sweep's ({what}); rerun the "
            f"sweep's own command: {resume_hint(info, sweep_dir)}"
        )
    return info


def _budget_change(old: List[List[str]], new: List[List[str]]) -> Optional[List[Tuple[int, int]]]:
    """Per job ``(old total_steps, new total_steps)`` when the two grids differ only there; None
    when they differ in anything else (or in nothing)."""
    if len(old) != len(new):
        return None

    def split(job):
        rest = [o for o in job if not o.startswith("total_steps=")]
        steps = [o.split("=", 1)[1] for o in job if o.startswith("total_steps=")]
        return rest, steps

    out = []
    for a, b in zip(old, new):
        (ra, sa), (rb, sb) = split(list(a)), split(list(b))
        if ra != rb or len(sa) != 1 or len(sb) != 1:
            return None
        try:
            out.append((int(float(sa[0])), int(float(sb[0]))))
        except ValueError:
            return None
    return out if any(x != y for x, y in out) else None


# -- the sweep process: SIGTERM / Ctrl-C stop the sweep -------------------------------------------------
#: In a sweep's directory while it stops: later jobs, in any process, do not start, and a job that
#: reaches training stops after its first update (with a checkpoint). Removed when the sweep resumes.
STOP_FILE = ".stopping"
#: In a sweep's directory once ``multion sweep_drain`` marked it: the jobs in training finish, no
#: later job starts (each is recorded NOT_STARTED). Removed when the sweep ends or resumes.
DRAIN_FILE = ".draining"


def drain_sweep(sweep_dir: Any) -> None:
    """Mark the sweep in ``sweep_dir`` as draining (see ``DRAIN_FILE``)."""
    (Path(sweep_dir) / DRAIN_FILE).write_text(time.strftime("%Y-%m-%dT%H:%M:%S") + "\n")


def draining(sweep_dir: Any) -> bool:
    """Whether ``multion sweep_drain`` marked the sweep in ``sweep_dir``."""
    return (Path(sweep_dir) / DRAIN_FILE).is_file()


def _remove_marks(sweep_dir: Any) -> None:
    for name in (STOP_FILE, DRAIN_FILE):
        try:
            (Path(sweep_dir) / name).unlink()
        except OSError:
            pass


def _training_pids(sweep_dir: Path) -> List[int]:
    """This host's live processes, other than this one, that hold a job's checkpoint lock in
    ``sweep_dir`` (the jobs training now in joblib workers or local submitit processes)."""
    pids = []
    for lock_dir in sorted(sweep_dir.glob("*/checkpoints")):
        holder = checkpoint_lock_holder(str(lock_dir))
        if holder is not None and holder[1] == socket.gethostname() and holder[0] != os.getpid():
            pids.append(int(holder[0]))
    return pids


def _sweep_handler(signum, frame) -> None:  # noqa: ARG001
    """The sweep process's SIGTERM / SIGINT. The first one marks the sweep as stopping (no later
    job starts) and, where its jobs train in other processes (``hydra/launcher=joblib``, ``local``),
    passes the signal to each, so that they checkpoint and stop, and waits for them; otherwise (the
    jobs run in this process, or none trains now) it stops the job in progress at once. A second
    signal stops at once."""
    first = STATE.signum is None
    STATE.note_signal(signum)
    sweep_dir = STATE.sweep_dir
    if first and sweep_dir is not None:
        try:
            (Path(sweep_dir) / STOP_FILE).write_text(signal_name(signum) + "\n")
        except OSError:
            pass
        forwarded = []
        for pid in _training_pids(Path(sweep_dir)):
            try:
                os.kill(pid, signum)
                forwarded.append(pid)
            except OSError:
                continue
        if forwarded:
            print(
                f"sweep: {signal_name(signum)}: the jobs in training (pid {', '.join(map(str, forwarded))}) "
                "write a checkpoint and stop, no later job starts (send it again to stop at once)",
                file=sys.stderr,
                flush=True,
            )
            return
    raise KeyboardInterrupt(f"sweep stopped by {signal_name(signum)}")


def stopping_signal(sweep_dir: Any) -> Optional[int]:
    """The signal that is stopping the sweep in ``sweep_dir`` (its ``STOP_FILE``), or None."""
    try:
        name = (Path(sweep_dir) / STOP_FILE).read_text().strip()
    except OSError:
        return None
    return int(getattr(signal, name, signal.SIGTERM))


def install_sweep_signals(sweep_dir: Any = None) -> None:
    """In the sweep's process: SIGTERM / SIGINT stop the sweep (``_sweep_handler``); a job in
    training checkpoints first (``Trainer``'s stop signals). A resumed sweep's stop mark goes."""
    if sweep_dir is not None:
        STATE.sweep_dir = str(sweep_dir)
        _remove_marks(sweep_dir)
    trainer_stops.HOOKS.listen(STATE.note_signal)
    if threading.current_thread() is not threading.main_thread() or STATE.old_handlers:
        return
    for s in (signal.SIGTERM, signal.SIGINT):
        STATE.old_handlers[s] = signal.signal(s, _sweep_handler)


def restore_sweep_signals() -> None:
    """At the sweep's end: its handlers go, and so does its stop mark (the stop is recorded in the
    jobs' outcomes; a resume starts afresh)."""
    for s, old in STATE.old_handlers.items():
        signal.signal(s, old)
    STATE.old_handlers = {}
    if STATE.sweep_dir:
        _remove_marks(STATE.sweep_dir)


# -- a job: skip, resume, requeue -------------------------------------------------------------------
def prepare_job(ctx: Dict[str, Any], cfg: Any) -> bool:
    """Before a sweep's job trains: ``False`` when it finished in an earlier run of the sweep or
    the sweep is stopping (not run); else sets ``cfg.resume`` to its ``latest.pt`` if it has one,
    arms the requeue of a submitit job, and returns ``True``."""
    num = ctx["job"]
    STATE.job = None
    if STATE.signum is None:  # a stop the sweep's process marked (the jobs run in other processes)
        STATE.signum = stopping_signal(ctx["sweep_dir"])
    if STATE.signum is not None:
        print(f"job {num}: not started (the sweep is stopping: {signal_name(STATE.signum)})")
        return False
    if draining(ctx["sweep_dir"]):
        if (read_job_record(ctx["sweep_dir"], num) or {}).get("status") != "FINISHED":
            record_job(ctx, "NOT_STARTED", note="not started: the sweep was drained (multion sweep_drain)")
        print(f"job {num}: not started (the sweep is draining: its jobs in training finish, no new one starts)")
        return False
    rec = read_job_record(ctx["sweep_dir"], num)
    latest = Path(str(cfg.checkpoint_dir)) / "latest.pt"
    if rec is not None and rec.get("status") == "FINISHED":
        # Below this job's total_steps only when sweep_extend=true raised it (the sweep's process
        # refuses any other change of the grid); the flag itself lives in that process only.
        reached = (checkpoint_progress(latest) or {}).get("step") if latest.is_file() else None
        if reached is None or reached >= int(cfg.total_steps):
            print(
                f"job {num}: finished in an earlier run of this sweep (mlflow run {rec.get('run_id') or '-'}): skipped"
            )
            return False
        print(
            f"job {num}: finished at {reached} env steps; continues to total_steps={cfg.total_steps} "
            f"({EXTEND_KEY}=true)"
        )
        ppo = cfg.get("ppo") or {}
        if ppo.get("linear_decay", False) and ppo.get("decay_steps") is None:
            print(
                f"job {num}: note: ppo.linear_decay with decay_steps=null decays lr and clip over the new total, "
                "so the continued run is not the same as one run of that length (set ppo.decay_steps)"
            )
    if latest.is_file():
        cfg.resume = str(latest)
        print(f"job {num}: continues from {latest}")
    _install_job_signals(ctx["sweep_dir"])
    STATE.job = (num, time.time())
    try:
        started = job_started_path(ctx["sweep_dir"], num)
        started.parent.mkdir(parents=True, exist_ok=True)
        started.write_text(f"{os.getpid()} {time.strftime('%Y-%m-%dT%H:%M:%S')}\n")
    except OSError:
        pass  # a mark for the summary only: the job's own record says more
    return True


def _install_job_signals(sweep_dir: Any) -> None:
    trainer_stops.HOOKS.listen(STATE.note_signal)
    # A stop that came while this job set up (the sweep marked it): training stops after one update.
    trainer_stops.HOOKS.pending[:] = [lambda: stopping_signal(sweep_dir)]
    usr2 = getattr(signal, "SIGUSR2", None)
    if usr2 is None or STATE.submitit is not None:
        return
    handler = signal.getsignal(usr2)
    owner = getattr(handler, "__self__", None)
    if owner is None or not hasattr(owner, "checkpoint_and_try_requeue"):
        return  # not a submitit job
    STATE.submitit = owner
    if usr2 not in trainer_stops.HOOKS.extra_signals:
        trainer_stops.HOOKS.extra_signals.append(usr2)
    signal.signal(usr2, _usr2_outside_training)


def _usr2_outside_training(signum, frame) -> None:  # noqa: ARG001
    print(
        f"job: {signal_name(signum)} outside training (time limit or preemption): requeued now, "
        "from its last checkpoint",
        flush=True,
    )
    requeue(signum)


def requeue(signum: int) -> str:
    """Checkpoint the submitit callable and requeue this job (the process ends here); the reason
    when submitit does not requeue it (timed out ``max_num_timeout`` times)."""
    owner = STATE.submitit
    try:
        owner.checkpoint_and_try_requeue(signum)
    except SystemExit as e:  # requeued: leave now, past the commands' error handling
        code = e.code if isinstance(e.code, int) else 1
        sys.stdout.flush()
        sys.stderr.flush()
        logging.shutdown()
        os._exit(code & 0xFF)
    except Exception as e:  # noqa: BLE001 - submitit's UncompletedJobError: not requeued
        return str(e)
    return "submitit did not requeue it"


def job_outcome(status: str, error: Optional[BaseException]) -> Tuple[str, Dict[str, Any]]:
    """A job's recorded status: ``STOPPED`` (with its update, step and signal) for a stop by a signal."""
    if not isinstance(error, TrainingStopped):
        return status, {}
    extra: Dict[str, Any] = {"signal": signal_name(error.signum)}
    if error.update is not None:
        extra.update(update=int(error.update), step=int(error.env_steps))
    return "STOPPED", extra


def after_record(ctx: Dict[str, Any], rec: Dict[str, Any]) -> None:
    """After a job's outcome is written: a submitit job stopped by SIGUSR2 is requeued (and ends)."""
    if rec.get("status") != "STOPPED" or STATE.requeue is None or STATE.submitit is None:
        return
    signum = STATE.requeue
    rec["requeued"] = True
    write_job_record(ctx["sweep_dir"], ctx["job"], rec)
    print(
        f"job {ctx['job']}: {signal_name(signum)} (time limit or preemption): checkpoint written at step "
        f"{rec.get('step')}; requeued",
        flush=True,
    )
    reason = requeue(signum)
    rec["requeued"] = False
    rec["error"] = f"stopped by {signal_name(signum)} and not requeued: {reason}"
    write_job_record(ctx["sweep_dir"], ctx["job"], rec)


def job_ended(config: Any) -> None:
    """After a job (``SweepCallback.on_job_end``, with the job's config): a job that a signal stopped
    outside training (its final evaluation) wrote no outcome: it is recorded ``STOPPED``, and
    requeued in a submitit job."""
    trainer_stops.HOOKS.pending.clear()
    cur, STATE.job = STATE.job, None
    if cur is None or (STATE.signum is None and STATE.requeue is None):
        return
    num, started = cur
    sweep_dir, overrides = str(config.hydra.sweep.dir), list(config.hydra.overrides.task)
    path = job_record_path(sweep_dir, num)
    if path.is_file() and path.stat().st_mtime >= started:
        return  # recorded by the job itself
    signum = STATE.requeue or STATE.signum
    rec = {
        "job": num,
        "overrides": overrides,
        "status": "STOPPED",
        "run_id": None,
        "pid": os.getpid(),
        "signal": signal_name(signum),
        "error": f"stopped by {signal_name(signum)} outside training",
    }
    write_job_record(sweep_dir, num, rec)
    after_record({"sweep_dir": sweep_dir, "job": num}, rec)


def record_job(
    ctx: Dict[str, Any],
    status: str,
    run_id: Optional[str] = None,
    error: Optional[BaseException] = None,
    summary: Optional[Dict[str, float]] = None,
    note: Optional[str] = None,
) -> str:
    """Write a job's outcome into the sweep directory (read by ``SweepCallback.on_multirun_end``);
    returns the status recorded (a job stopped by a signal: STOPPED, whatever ``status`` said)."""
    status, stop = job_outcome(status, error)  # stopped by a signal: STOPPED, at its step
    rec: Dict[str, Any] = {
        "job": ctx["job"],
        "overrides": ctx["overrides"],
        "status": status,
        "run_id": run_id,
        "pid": os.getpid(),
        **stop,
    }
    if error is not None:
        rec["error"] = f"{type(error).__name__}: {error}"
        rec["traceback"] = "".join(traceback.format_exception(type(error), error, error.__traceback__))[-4000:]
    if summary:
        rec["summary"] = summary
    if note:
        rec["note"] = note
    write_job_record(ctx["sweep_dir"], ctx["job"], rec)
    after_record(ctx, rec)  # a submitit job stopped by its time-limit / preemption signal is requeued here
    return status

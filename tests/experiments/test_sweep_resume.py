"""Sweeps that survive stops and preemption (``multion.experiments.sweep_state``).

* A three-job grid in one process (Hydra's basic launcher), stopped by SIGTERM while its second
  job trains: job 0 finished, job 1 stopped at its step, job 2 not started, the parent run
  ``KILLED``, exit 143 with the ``sweep_resume=`` line; ``multion sweep_status`` says so; the same
  command with ``sweep_resume=`` skips job 0, continues job 1 from its ``latest.pt`` in its own
  mlflow run and starts job 2; the table and every job's loss history equal those of the same
  sweep run without a stop, and no metric step is logged twice.
* A two-job grid as submitit processes (``hydra/launcher=local``): SIGUSR2 (SLURM's time-limit /
  preemption signal) sent to a job mid-training: it writes a checkpoint, is requeued by submitit,
  and the requeued job continues from it in the same mlflow run.
* Fast checks: the argument's resolution and errors, the grid check, the status of a fake sweep.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from multion.experiments import sweep_progress
from tests.cli.test_cli import TINY
from tests.run_multion import multion_argv, multion_env, run_multion

GRID = [o for o in TINY if not o.startswith(("eval_episodes", "total_steps"))] + [
    "eval_episodes=2",
    "compare_random=false",
    "total_steps=64",
]  # 4 updates of 16 steps, a checkpoint each


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 600) -> None:
    t0 = time.time()
    while not path.exists():
        assert proc.poll() is None, f"ended before {path} appeared: " + proc.communicate()[0][-3000:]
        assert time.time() - t0 < timeout, f"no {path} after {timeout} s"
        time.sleep(0.05)


def _client(store: Path):
    from mlflow.tracking import MlflowClient

    from multion.train.tracking import resolve_tracking_uri

    return MlflowClient(tracking_uri=resolve_tracking_uri(str(store))[0])


def _sweep_runs(store: Path):
    from multion.train.tracking import read_runs

    runs = read_runs(str(store), "multion")
    parents = [r for r in runs if r["tags"].get("multion.role") == "sweep"]
    children = {int(r["tags"]["job"]): r for r in runs if r["tags"].get("mlflow.parentRunId")}
    return parents, children


def _history(client, run_id: str, key: str):
    return [
        (m.step, m.value) for m in sorted(client.get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp))
    ]


def _table_rows(store: Path, cwd: Path):
    p = run_multion(["table", "res", f"tracking.uri={store}", "log_artifact=false"], cwd)
    assert p.returncode == 0, p.stderr[-3000:]
    return [ln for ln in p.stdout.splitlines() if ln.startswith("| ")]


@pytest.mark.slow  # three sweeps of three tiny jobs: about 2 minutes on 2 busy cores
def test_sigterm_stops_a_sweep_and_sweep_resume_continues_it_exactly(tmp_path):
    args = ["train", "-m", *GRID, "seed=1,2,3", "sweep_name=res"]
    ref_store, store, sweep = tmp_path / "ref_mlruns", tmp_path / "mlruns", tmp_path / "sweep"

    # the reference: the same sweep, never stopped
    p = run_multion([*args, f"tracking.uri={ref_store}", f"hydra.sweep.dir={tmp_path / 'ref'}"], tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]

    # SIGTERM while job 1 trains (after its first checkpoint)
    run = multion_argv([*args, f"tracking.uri={store}", f"hydra.sweep.dir={sweep}"])
    proc = subprocess.Popen(
        run, cwd=tmp_path, env=multion_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    _wait_for(sweep / "1" / "checkpoints" / "ckpt_000001.pt", proc)
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=600)[0]
    assert proc.returncode == 143, out[-3000:]
    assert "stopped by SIGTERM: 1 of 3 jobs finished; continue with: multion train -m" in out
    assert f"sweep_resume={sweep}" in out and "job 2: not started (the sweep is stopping: SIGTERM)" in out
    jobs = {j["job"]: j for j in json.loads((sweep / "jobs.json").read_text())}
    assert [jobs[i]["status"] for i in range(3)] == ["FINISHED", "STOPPED", "NOT_STARTED"]
    assert jobs[1]["signal"] == "SIGTERM" and 16 <= jobs[1]["step"] < 64
    assert not (sweep / "2" / "checkpoints").exists()
    parents, before = _sweep_runs(store)
    assert [r["status"] for r in parents] == ["KILLED"] and sorted(before) == [0, 1]
    assert before[0]["status"] == "FINISHED" and before[1]["status"] == "KILLED"

    # multion sweep_status of the stopped sweep (by name, from the folder above the sweep)
    p = run_multion(["sweep_status", "res", f"root={tmp_path}"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    lines = {ln.split()[0]: ln for ln in p.stdout.splitlines() if ln[:1].isdigit()}
    assert lines["0"].split()[1:3] == ["finished", "64/64"], p.stdout
    assert lines["1"].split()[1:3] == ["stopped", f"{jobs[1]['step']}/64"], p.stdout
    assert lines["2"].split()[1:4] == ["not", "started", "0/64"], p.stdout
    assert "1 finished, 1 stopped, 1 not started" in p.stdout and "ETA" in p.stdout
    assert "continue with: multion train -m" in p.stdout and "sweep_resume=" in p.stdout

    # the same command with sweep_resume=: job 0 skipped, job 1 continued, job 2 started
    p = run_multion([*args, f"tracking.uri={store}", f"sweep_resume={sweep}"], tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "job 0: finished in an earlier run of this sweep" in p.stdout
    assert "job 1: continues from" in p.stdout and "3 of 3 jobs finished" in p.stdout
    parents, after = _sweep_runs(store)
    assert len(parents) == 1 and parents[0]["status"] == "FINISHED"
    assert parents[0]["metrics"]["sweep/jobs"] == 3 and parents[0]["metrics"]["sweep/failed"] == 0
    assert sorted(after) == [0, 1, 2] and all(r["status"] == "FINISHED" for r in after.values())
    assert after[0]["run_id"] == before[0]["run_id"] and after[1]["run_id"] == before[1]["run_id"]

    # the same results as the sweep that never stopped, and no step logged twice
    assert _table_rows(store, tmp_path) == _table_rows(ref_store, tmp_path)
    _, ref = _sweep_runs(ref_store)
    client, ref_client = _client(store), _client(ref_store)
    for job in range(3):
        for key in ("loss/total", "train/update", "eval/success"):
            got = _history(client, after[job]["run_id"], key)
            assert len({s for s, _ in got}) == len(got), (job, key, got)
            assert got == _history(ref_client, ref[job]["run_id"], key), (job, key)
        assert [s for s, _ in _history(client, after[job]["run_id"], "loss/total")] == [16, 32, 48, 64]

    # resuming it again: nothing left to run
    p = run_multion([*args, f"tracking.uri={store}", "sweep_resume=res"], tmp_path)
    assert p.returncode != 0 and "no sweep directory, sweep name or sweep id 'res'" in p.stderr  # not under ./multirun
    p = run_multion(["sweep_status", str(sweep)], tmp_path)
    assert "all jobs finished" in p.stdout and "3 finished" in p.stdout


@pytest.mark.slow  # a sweep in two joblib workers, stopped and resumed: about 1.5 minutes
def test_sigterm_to_a_joblib_sweep_checkpoints_its_workers_jobs(tmp_path):
    """hydra/launcher=joblib: the jobs train in worker processes. SIGTERM to the sweep's process
    only: it passes the signal to the jobs in training, which write a checkpoint at the step they
    reached and stop (before, joblib killed them: the steps after their last periodic checkpoint
    were trained and logged again); the third job does not start. Resumed, every job logs each
    update once."""
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    grid = [o for o in GRID if not o.startswith(("total_steps", "checkpoint_every"))] + [
        "total_steps=800",
        "checkpoint_every=3",
        "keep_checkpoints=null",  # ckpt_000003.pt, which the test waits for, stays (3 would prune it)
    ]
    args = ["train", "-m", *grid, "seed=1,2,3", "sweep_name=res"]
    store, sweep = tmp_path / "mlruns", tmp_path / "sweep"
    joblib = ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]
    run = multion_argv([*args, *joblib, f"tracking.uri={store}", f"hydra.sweep.dir={sweep}"])
    proc = subprocess.Popen(
        run, cwd=tmp_path, env=multion_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    for num in (0, 1):  # both jobs train (their first periodic checkpoint, at update 3)
        _wait_for(sweep / str(num) / "checkpoints" / "ckpt_000003.pt", proc)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=600)[0]
    assert proc.returncode == 143, out[-3000:]
    assert "write a checkpoint and stop" in out and "job 2: not started (the sweep is stopping: SIGTERM)" in out
    assert re.search(r"job [01] stopped: ", out) and "failed: TrainingStopped" not in out, out[-3000:]
    jobs = {j["job"]: j for j in json.loads((sweep / "jobs.json").read_text())}
    assert [jobs[i]["status"] for i in range(3)] == ["STOPPED", "STOPPED", "NOT_STARTED"], jobs
    from multion.train.checkpoint import load_checkpoint_file

    for num in (0, 1):
        ckpt = load_checkpoint_file(str(sweep / str(num) / "checkpoints" / "latest.pt"))
        assert 48 <= ckpt["env_steps"] == jobs[num]["step"] < 800  # the stop's own checkpoint
    assert not (sweep / ".stopping").exists()

    p = run_multion([*args, *joblib, f"tracking.uri={store}", f"sweep_resume={sweep}"], tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "3 of 3 jobs finished" in p.stdout
    _, after = _sweep_runs(store)
    client = _client(store)
    for job in range(3):  # every update logged once: nothing lost at the stop, nothing trained twice
        got = _history(client, after[job]["run_id"], "loss/total")
        assert [s for s, _ in got] == list(range(16, 801, 16)), (job, got)
        assert after[job]["status"] == "FINISHED"
    # (that a resumed job equals the unstopped one is the in-process test's: the same resume path)


def test_a_repeated_stop_signal_is_the_same_stop_and_a_pending_stop_counts():
    """A second SIGTERM within REPEAT_WINDOW_S of the first (Ctrl-C reaching every process, and the
    sweep passing it on) does not stop at once; a later one does. A stop asked for before training
    (HOOKS.pending) is received at install."""
    from multion.train import stops

    s = stops.StopSignals(enabled=False)
    s._handle(signal.SIGTERM, None)
    assert s.signum == signal.SIGTERM
    s._handle(signal.SIGINT, None)  # at once after: the same stop
    s._first_at -= stops.REPEAT_WINDOW_S + 0.1
    with pytest.raises(KeyboardInterrupt):
        s._handle(signal.SIGTERM, None)
    hooks = stops.StopHooks()
    hooks.pending[:] = [lambda: None, lambda: int(signal.SIGTERM)]
    s = stops.StopSignals(enabled=True, hooks=hooks)
    try:
        s.install()
        assert s.signum == signal.SIGTERM
    finally:
        s.restore()


@pytest.mark.slow  # two submitit processes and a requeue: about 1.5 minutes on 2 busy cores
def test_usr2_in_a_submitit_job_checkpoints_requeues_and_continues(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    store, sweep = tmp_path / "mlruns", tmp_path / "sweep"
    run = multion_argv(
        [
            "train",
            "-m",
            *GRID,
            "seed=1,2",
            "sweep_name=preempt",
            f"tracking.uri={store}",
            f"hydra.sweep.dir={sweep}",
            "hydra/launcher=local",
        ]
    )
    proc = subprocess.Popen(
        run, cwd=tmp_path, env=multion_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    ckpts = sweep / "0" / "checkpoints"
    _wait_for(ckpts / "ckpt_000001.pt", proc)
    pid = int((ckpts / ".multion.lock").read_text().split()[0])  # the job's submitit process
    os.kill(pid, signal.SIGUSR2)  # what SLURM sends signal_delay_s before the time limit
    out = proc.communicate(timeout=600)[0]
    assert proc.returncode == 0, out[-3000:]
    assert "2 of 2 jobs finished" in out
    jobs = json.loads((sweep / "jobs.json").read_text())
    assert [j["status"] for j in jobs] == ["FINISHED", "FINISHED"]
    assert jobs[0]["pid"] != pid  # finished by the requeued process
    logs = "".join(p.read_text() for p in sweep.glob(".submitit/*/*_log.*"))
    assert "(time limit or preemption): checkpoint written at step" in logs and "Requeued job" in logs
    assert "job 0: continues from" in logs

    parents, children = _sweep_runs(store)
    assert len(parents) == 1 and parents[0]["status"] == "FINISHED"
    assert sorted(children) == [0, 1] and all(c["status"] == "FINISHED" for c in children.values())
    assert children[0]["tags"].get("resumed") == "true"  # the same mlflow run, reopened
    client = _client(store)
    for job in (0, 1):
        steps = [s for s, _ in _history(client, children[job]["run_id"], "loss/total")]
        assert steps == [16, 32, 48, 64], (job, steps)
    assert len(_history(client, children[0]["run_id"], "eval/success")) == 1


# -- fast checks -------------------------------------------------------------------------------------
@pytest.fixture
def state(monkeypatch):
    from multion.experiments import sweep_state

    monkeypatch.setattr(sweep_state, "STATE", sweep_state.SweepState())
    return sweep_state


def _fake_sweep(root: Path, name: str, sweep_id: str, started: str, grid=None) -> Path:
    d = root / sweep_id
    (d / "jobs").mkdir(parents=True)
    info = {
        "sweep": name,
        "sweep_id": sweep_id,
        "started": started,
        "factors": ["seed"],
        "parent_run_id": None,
        "grid": grid or [["seed=1"], ["seed=2"]],
        "command": f"multion train -m seed=1,2 sweep_name={name}",
    }
    (d / "sweep.json").write_text(json.dumps(info))
    return d


def test_sweep_resume_argument_names_a_sweep(tmp_path, monkeypatch, state):
    monkeypatch.chdir(tmp_path)
    old = _fake_sweep(tmp_path / "multirun", "mini", "id-1", "2026-01-01T00:00:00")
    new = _fake_sweep(tmp_path / "multirun", "mini", "id-2", "2026-01-02T00:00:00")
    other = _fake_sweep(tmp_path / "multirun", "other", "id-3", "2026-01-01T12:00:00")
    assert state.resume_args(["-m", "seed=1,2"]) == ["-m", "seed=1,2"] and state.resuming() is None
    for value, want in [("mini", new), ("id-1", old), ("latest", new), (str(other), other)]:
        out = state.resume_args(["-m", "seed=1,2", f"sweep_resume={value}"])
        assert out == ["-m", "seed=1,2", f"hydra.sweep.dir={want}"] and state.resuming() == str(want.resolve())
    out = state.resume_args(["-m", "seed=1,2", f"hydra.sweep.dir={old}", f"sweep_resume={old}"])
    assert out == ["-m", "seed=1,2", f"hydra.sweep.dir={old}"]

    with pytest.raises(
        ValueError,
        match=r"sweep_resume=nosuch: no sweep directory, sweep name or sweep id 'nosuch'.*"
        r"mini \(id-2, .*valid: a sweep directory, a sweep name or id, or latest",
    ):
        state.resume_args(["-m", "sweep_resume=nosuch"])
    with pytest.raises(ValueError, match="give it with -m and the sweep's own overrides"):
        state.resume_args(["seed=1", "sweep_resume=mini"])
    with pytest.raises(ValueError, match=f"sweep_resume={tmp_path}: .* holds no sweep.json"):
        state.resume_args(["-m", f"sweep_resume={tmp_path}"])
    with pytest.raises(ValueError, match=f"but hydra.sweep.dir={other}: drop hydra.sweep.dir or give the same"):
        state.resume_args(["-m", f"hydra.sweep.dir={other}", "sweep_resume=mini"])
    with pytest.raises(ValueError, match="sweep_resume= is empty"):
        state.resume_args(["-m", "sweep_resume="])


def test_a_used_sweep_dir_and_another_grid_are_refused(tmp_path, state):
    d = _fake_sweep(tmp_path, "mini", "id-1", "2026-01-01T00:00:00")
    with pytest.raises(
        ValueError,
        match=f"hydra.sweep.dir={d} already holds sweep 'mini' \\(id-1\\): continue it "
        f"with sweep_resume={d}, or give another hydra.sweep.dir",
    ):
        state.previous_sweep(d, [["seed=1"], ["seed=2"]])
    assert state.previous_sweep(tmp_path / "fresh", [["seed=1"]]) is None
    state.STATE.resuming = str(d)
    assert state.previous_sweep(d, [["seed=1"], ["seed=2"]])["sweep_id"] == "id-1"
    with pytest.raises(
        ValueError,
        match=r"grid is not the sweep's \(job 1 is \[seed=3\], in the sweep \[seed=2\]\); "
        r"rerun the sweep's own command: multion train -m seed=1,2 sweep_name=mini "
        f"sweep_resume={d}",
    ):
        state.previous_sweep(d, [["seed=1"], ["seed=3"]])
    with pytest.raises(ValueError, match=r"\(3 jobs, the sweep has 2\)"):
        state.previous_sweep(d, [["seed=1"], ["seed=2"], ["seed=3"]])


def _fake_checkpoint(folder: Path, update: int, t: float, latest: bool = False, total: int = 160) -> None:
    import torch

    from multion.train.checkpoint import CHECKPOINT_FORMAT

    folder.mkdir(parents=True, exist_ok=True)
    ckpt = {
        "format": CHECKPOINT_FORMAT,
        "agent_name": "no_map",
        "model": {},
        "aux": {},
        "optimizer": {},
        "update": update,
        "env_steps": 16 * update,
        "rng": {},
        "env": {},
        "storage": {},
        "windows": {},
        "world_size": 1,
        "num_envs": 2,
        "config": {"agent": {"name": "no_map"}, "ppo": {"num_steps": 8}, "num_envs": 2, "total_steps": total},
    }
    for name in [f"ckpt_{update:06d}.pt"] + (["latest.pt"] if latest else []):
        torch.save(ckpt, folder / name)
        os.utime(folder / name, (t, t))


def test_sweep_status_of_a_stopped_sweep(tmp_path, state):
    d = _fake_sweep(
        tmp_path,
        "mini",
        "id-1",
        "2026-01-01T00:00:00",
        grid=[["seed=1"], ["seed=2"], ["seed=3"], ["seed=4"], ["seed=5"]],
    )
    now = time.time()
    _fake_checkpoint(d / "0" / "checkpoints", 10, now - 100, latest=True)  # finished: 160 of 160 steps
    (d / "jobs" / "0000.json").write_text(
        json.dumps({"job": 0, "overrides": ["seed=1"], "status": "FINISHED", "run_id": "r0"})
    )
    for u in range(1, 5):  # stopped at update 4: 8 s per update, then a long gap before the last (a stop)
        _fake_checkpoint(d / "1" / "checkpoints", u, now - 1000 + 8 * u + (500 if u == 4 else 0), latest=u == 4)
    (d / "jobs" / "0001.json").write_text(
        json.dumps({"job": 1, "overrides": ["seed=2"], "status": "STOPPED", "signal": "SIGTERM", "step": 64})
    )
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        for u in (1, 2, 3):  # running: 4 s per update
            _fake_checkpoint(d / "2" / "checkpoints", u, now - 12 + 4 * u, latest=u == 3)
        (d / "2" / "checkpoints" / ".multion.lock").write_text(f"{sleeper.pid} {os.uname().nodename}\n")
        (d / "jobs" / "0003.json").write_text(
            json.dumps({"job": 3, "overrides": ["seed=4"], "status": "FAILED", "error": "ValueError: bad"})
        )
        st = sweep_progress.sweep_status(d)
        text = sweep_progress.format_status(st)
    finally:
        sleeper.kill()
    rows = {r["job"]: r for r in st["jobs"]}
    assert [rows[i]["state"] for i in range(5)] == ["finished", "stopped", "running", "failed", "not started"]
    assert (rows[0]["step"], rows[1]["step"], rows[2]["step"], rows[4]["step"]) == (160, 64, 48, 0)
    assert rows[1]["rate"] == pytest.approx(2.0) and rows[2]["rate"] == pytest.approx(4.0)  # 16 steps / 8 s, / 4 s
    assert rows[2]["eta_s"] == pytest.approx((160 - 48) / 4.0)
    assert rows[4]["planned"] == 160 and rows[4]["eta_s"] == pytest.approx(160 / 3.0)  # at the jobs' mean rate
    assert st["remaining_steps"] == 96 + 112 + 160 + 160 and st["throughput"] == pytest.approx(4.0)
    assert "5 jobs; 1 finished, 1 running, 1 stopped, 1 failed, 1 not started" in text
    assert "by SIGTERM" in text and "ValueError: bad" in text and "1 running job(s) at 4 steps/s" in text
    assert "continue with" not in text  # a job still runs


def test_sweep_status_during_an_extension(tmp_path, state):
    """sweep_extend=true raised the grid's total_steps from 160 to 320: a job that finished the 160
    and waits is not finished (it is stopped at 160 of 320, with a note), one training again is
    running although its record from the first budget says FINISHED, one at 320 is finished."""
    grid = [["seed=1", "total_steps=320"], ["seed=2", "total_steps=320"], ["seed=3", "total_steps=320"]]
    d = _fake_sweep(tmp_path, "ext", "id-3", "2026-01-01T00:00:00", grid=grid)
    now = time.time()
    for job in range(3):  # jobs 0 and 1 recorded at the first budget; job 2 continued to 320 and recorded again
        overrides = grid[job] if job == 2 else [grid[job][0], "total_steps=160"]
        rec = {"job": job, "overrides": overrides, "status": "FINISHED", "run_id": f"r{job}"}
        (d / "jobs" / f"{job:04d}.json").write_text(json.dumps(rec))
    _fake_checkpoint(d / "0" / "checkpoints", 10, now - 100, latest=True)  # 160 steps, the first budget
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        for u in (11, 12):  # training on to 320: 4 s per update
            _fake_checkpoint(d / "1" / "checkpoints", u, now - 12 + 4 * u - 44, latest=u == 12, total=320)
        (d / "1" / "checkpoints" / ".multion.lock").write_text(f"{sleeper.pid} {os.uname().nodename}\n")
        _fake_checkpoint(d / "2" / "checkpoints", 20, now - 50, latest=True, total=320)
        st = sweep_progress.sweep_status(d)
        text = sweep_progress.format_status(st)
    finally:
        sleeper.kill()
    rows = {r["job"]: r for r in st["jobs"]}
    assert [rows[i]["state"] for i in range(3)] == ["stopped", "running", "finished"]
    assert [(rows[i]["step"], rows[i]["planned"]) for i in range(3)] == [(160, 320), (192, 320), (320, 320)]
    assert rows[0]["note"] == "finished total_steps=160; sweep_extend continues it to 320"
    assert rows[1]["rate"] == pytest.approx(4.0)
    assert st["remaining_steps"] == 160 + 128 and "all jobs finished" not in text


def test_the_end_of_a_sweep_counts_a_job_of_an_earlier_budget_as_unfinished(tmp_path, monkeypatch, state):
    """An extension (total_steps 32 -> 64) that ended before job 0 was continued: job 0's record
    from the first budget says FINISHED, but the sweep's summary counts it as not finished."""
    from omegaconf import OmegaConf

    from multion.experiments.sweep import SweepCallback

    monkeypatch.setattr(state.STATE, "signum", None)
    grid = [["seed=1", "total_steps=64"], ["seed=2", "total_steps=64"]]
    d = _fake_sweep(tmp_path, "ext", "id-4", "2026-01-01T00:00:00", grid=grid)
    for job, steps in ((0, 32), (1, 64)):
        rec = {"job": job, "overrides": [grid[job][0], f"total_steps={steps}"], "status": "FINISHED", "run_id": None}
        (d / "jobs" / f"{job:04d}.json").write_text(json.dumps(rec))
    cb = SweepCallback()
    with pytest.raises(SystemExit, match=r"1 unfinished job\(s\): 0 \[seed=1 total_steps=32\]"):
        cb.on_multirun_end(OmegaConf.create({"hydra": {"sweep": {"dir": str(d)}}}))
    jobs = json.loads((d / "jobs.json").read_text())
    assert [j["status"] for j in jobs] == ["NOT_STARTED", "FINISHED"]
    assert jobs[0]["note"] == "finished total_steps=32; not yet continued to 64"


def test_sweep_status_times_a_waiting_job_by_the_jobs_most_like_it(tmp_path, state):
    """A ProjNeuralMap job that has not started is timed at the ProjNeuralMap jobs' rate, not the
    mean over all jobs; the sweep's ETA is the jobs' own ETAs shared by the jobs running now."""
    grid = [["seed=1", "agent=fast"], ["seed=1", "agent=slow"], ["seed=2", "agent=fast"], ["seed=2", "agent=slow"]]
    d = _fake_sweep(tmp_path, "mix", "id-9", "2026-01-01T00:00:00", grid=grid)
    info = json.loads((d / "sweep.json").read_text())
    info["factors"] = ["seed", "agent"]
    (d / "sweep.json").write_text(json.dumps(info))
    now = time.time()
    for job, per_update in ((0, 2.0), (1, 8.0)):  # stopped: 16 steps per update -> 8 and 2 steps/s
        for u in range(1, 4):
            _fake_checkpoint(d / str(job) / "checkpoints", u, now - 100 + per_update * u, latest=u == 3)
        (d / "jobs" / f"{job:04d}.json").write_text(
            json.dumps({"job": job, "overrides": grid[job], "status": "STOPPED", "step": 48})
        )
    st = sweep_progress.sweep_status(d)
    rows = {r["job"]: r for r in st["jobs"]}
    assert rows[0]["rate"] == pytest.approx(8.0) and rows[1]["rate"] == pytest.approx(2.0)
    assert rows[2]["eta_s"] == pytest.approx(160 / 8.0) and rows[3]["eta_s"] == pytest.approx(160 / 2.0)
    # none runs: one job at a time, the sum of the four ETAs
    assert st["eta_s"] == pytest.approx(112 / 8.0 + 112 / 2.0 + 160 / 8.0 + 160 / 2.0)


def test_slurm_launcher_requeues_by_default_and_the_commands_know_sweep_status():
    from multion.cli.main import COMMANDS
    from tests.experiments.test_submitit import _compose_hydra

    lc = _compose_hydra(["hydra/launcher=slurm"]).hydra.launcher
    assert lc.max_num_timeout == 3 and lc.signal_delay_s == 120
    assert COMMANDS["sweep_status"][:2] == ("multion.cli.sweep_commands", "sweep_status")


def test_cli_errors_name_the_key(tmp_path):
    p = run_multion(["train", "-m", "seed=1,2", "sweep_resume=nosuch", "tracking=none"], tmp_path)
    assert p.returncode == 1 and p.stderr.startswith("multion train: sweep_resume=nosuch: no sweep directory")
    p = run_multion(["sweep_status", "latest"], tmp_path)
    assert p.returncode == 1 and "sweep=latest: no sweep directory, sweep name or sweep id 'latest'" in p.stderr


@pytest.mark.slow  # two tiny two-job sweeps and an extension: about 1.5 minutes
def test_sweep_extend_continues_finished_jobs_to_a_larger_budget(tmp_path):
    """A finished sweep continued with sweep_extend=true and a larger total_steps: each job goes on
    from its latest.pt in its own mlflow run, and (constant lr and clip) ends as the same sweep run
    to that budget at once, each step logged once. Without the flag the budget change is refused."""
    base = [o for o in GRID if not o.startswith("total_steps")] + ["ppo.linear_decay=false"]
    args = ["train", "-m", *base, "seed=1,2", "sweep_name=res"]
    store, ref_store, sweep = tmp_path / "mlruns", tmp_path / "ref_mlruns", tmp_path / "sweep"
    p = run_multion([*args, "total_steps=32", f"tracking.uri={store}", f"hydra.sweep.dir={sweep}"], tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    _, before = _sweep_runs(store)
    p = run_multion([*args, "total_steps=64", f"tracking.uri={store}", f"sweep_resume={sweep}"], tmp_path)
    assert p.returncode != 0 and "changes total_steps (the sweep's [32]); to continue" in p.stderr + p.stdout
    assert "add sweep_extend=true" in p.stderr + p.stdout
    p = run_multion(
        [*args, "total_steps=16", f"tracking.uri={store}", f"sweep_resume={sweep}", "sweep_extend=true"], tmp_path
    )
    assert p.returncode != 0 and "total_steps must grow for every job" in p.stderr + p.stdout
    p = run_multion(
        [*args, "total_steps=64", f"tracking.uri={store}", f"sweep_resume={sweep}", "sweep_extend=true"], tmp_path
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "job 0: finished at 32 env steps; continues to total_steps=64" in p.stdout
    info = json.loads((sweep / "sweep.json").read_text())
    assert info["extensions"][0]["total_steps"] == [64] and all("total_steps=64" in j for j in info["grid"])
    # a stop of the extension prints a resume line with the new budget (the old one would be refused)
    assert "total_steps=64" in info["command"] and "sweep_resume" not in info["command"], info["command"]
    p = run_multion(
        [*args, "total_steps=64", f"tracking.uri={ref_store}", f"hydra.sweep.dir={tmp_path / 'ref'}"], tmp_path
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    _, after = _sweep_runs(store)
    _, ref = _sweep_runs(ref_store)
    client, ref_client = _client(store), _client(ref_store)
    for job in (0, 1):
        assert after[job]["run_id"] == before[job]["run_id"] and after[job]["status"] == "FINISHED"
        got = _history(client, after[job]["run_id"], "loss/total")
        assert [s for s, _ in got] == [16, 32, 48, 64]
        assert got == _history(ref_client, ref[job]["run_id"], "loss/total"), job
        assert after[job]["metrics"]["eval/success"] == ref[job]["metrics"]["eval/success"]
    assert _table_rows(store, tmp_path) == _table_rows(ref_store, tmp_path)


@pytest.mark.slow  # one tiny job of 60 updates and a drain: about 40 s
def test_sweep_drain_lets_the_job_in_training_finish_and_starts_no_other(tmp_path):
    """multion sweep_drain from another shell while job 0 trains: job 0 runs to its end (finished,
    not stopped), job 1 never starts and is recorded as not started with the reason, the sweep
    ends with its resume line, and the mark goes with it."""
    base = [o for o in GRID if not o.startswith(("total_steps", "checkpoint_every"))]
    args = ["train", "-m", *base, "total_steps=960", "checkpoint_every=5", "seed=1,2", "tracking=none"]
    sweep = tmp_path / "sweep"
    run = multion_argv([*args, f"hydra.sweep.dir={sweep}"])
    proc = subprocess.Popen(
        run, cwd=tmp_path, env=multion_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    _wait_for(sweep / "0" / "checkpoints" / "latest.pt", proc)  # at update 5 of 60
    # the training is held while the drain looks, so that a fast machine cannot finish job 0 (and
    # end its lock) before the drain starts up: the drain must find job 0 in training
    os.kill(proc.pid, signal.SIGSTOP)
    try:
        p = run_multion(["sweep_drain", str(sweep)], tmp_path)
    finally:
        os.kill(proc.pid, signal.SIGCONT)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "draining: job(s) 0 in training finish; job(s) 1 will not start" in p.stdout, p.stdout
    out = proc.communicate(timeout=600)[0]
    assert proc.returncode != 0, out[-3000:]
    assert "1 of 2 jobs finished" in out and "job 1: not started (the sweep is draining" in out
    assert "NOT_STARTED job 1 [" in out and "not started: the sweep was drained (multion sweep_drain)" in out
    assert f"sweep_resume={sweep}" in out
    jobs = {j["job"]: j for j in json.loads((sweep / "jobs.json").read_text())}
    assert (jobs[0]["status"], jobs[1]["status"]) == ("FINISHED", "NOT_STARTED")
    assert sweep_progress.checkpoint_progress(sweep / "0" / "checkpoints" / "latest.pt")["step"] == 960
    assert not (sweep / "1" / "checkpoints").exists() and not (sweep / ".draining").exists()


def test_a_stop_is_recorded_from_the_exceptions_fields_not_its_text():
    import signal

    from multion.experiments.sweep_state import job_outcome
    from multion.train.stops import TrainingStopped

    e = TrainingStopped("any words at all", signal.SIGTERM, update=3, env_steps=48, checkpoint="c.pt")
    assert (e.exit_code, e.signum, e.checkpoint) == (128 + signal.SIGTERM, signal.SIGTERM, "c.pt")
    assert job_outcome("FAILED", e) == ("STOPPED", {"signal": "SIGTERM", "update": 3, "step": 48})
    assert job_outcome("FAILED", TrainingStopped("a sweep's stop", signal.SIGINT)) == ("STOPPED", {"signal": "SIGINT"})
    assert job_outcome("FAILED", ValueError("x")) == ("FAILED", {})

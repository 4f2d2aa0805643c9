"""Stops and concurrent runs: SIGTERM of a one-process run (checkpoint written, mlflow run KILLED,
exit 128 + 15, resume continues exactly), one run per checkpoint folder (a live holder refuses, a
dead one's lock is taken over), keep_checkpoints."""

from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys

import pytest

from multion.train.checkpoint import LOCK_FILE
from multion.train.stops import TrainingStopped
from multion.train.trainer import Trainer
from tests.train.test_trainer import losses, tiny_cfg


def test_sigterm_checkpoints_ends_killed_and_resumes_exactly(tmp_path):
    from multion.train.tracking import MlflowTracker, MlflowTrackerConfig, read_runs

    full = Trainer(tiny_cfg(tmp_path / "full")).train()["history"]  # 4 updates
    cfg = tiny_cfg(tmp_path / "cut", checkpoint_every=3)  # the stop's checkpoint is its own
    store = str(tmp_path / "mlruns")
    tr = Trainer(copy.deepcopy(cfg), tracker=MlflowTracker(MlflowTrackerConfig(uri=store, experiment="stops")))
    update_policy = tr.update_policy

    def signalled(clip):
        if tr.update == 1:  # SIGTERM arrives during the second update
            os.kill(os.getpid(), signal.SIGTERM)
        return update_policy(clip)

    tr.update_policy = signalled
    with pytest.raises(TrainingStopped, match=r"stopped by SIGTERM after update 2 .*resume=.*ckpt_000002.pt") as e:
        tr.train()
    assert e.value.exit_code == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers restored
    ckpt = os.path.join(cfg["checkpoint_dir"], "ckpt_000002.pt")
    assert os.path.isfile(ckpt) and not os.path.exists(os.path.join(cfg["checkpoint_dir"], LOCK_FILE))
    assert [r["status"] for r in read_runs(store, "stops")] == ["KILLED"]
    res = Trainer(copy.deepcopy(cfg)).train(resume=ckpt)
    rest = res["history"]
    assert [h["env_steps"] for h in rest] == [36, 48]
    assert losses(rest) == losses(full[2:])
    # the curve before the resume comes from the checkpoint: a record without mlflow keeps all of it
    from multion.experiments.records import training_curve

    assert [p["step"] for p in res["history_before"]] == [12, 24]
    whole = training_curve(res["history_before"] + rest)
    assert whole == training_curve(full) and [s for s, _ in whole["train/reward"]] == [12, 24, 36, 48]
    # where and how each stretch ran: the checkpoint's part (0 -> 24), then this process's (24 -> 48)
    parts = res["parts"]
    assert [(p["from_step"], p["to_step"]) for p in parts] == [(0, 24), (24, 48)]
    assert all(p["precision"] == "fp32" and p["threads"] >= 1 and p["wall_s"] >= 0 and "cpu" in p for p in parts)


def test_a_stop_during_the_final_evaluation_names_the_finished_checkpoint(tmp_path):
    """SIGTERM while the trained agent is evaluated: the message says training finished and how to
    evaluate it (not "interrupted (Ctrl-C)"); that resume trains nothing and evaluates."""
    cfg = tiny_cfg(tmp_path, total_steps=24, eval_episodes=2, eval_envs=1)
    tr = Trainer(copy.deepcopy(cfg))
    evaluate_final = tr.evaluate_final

    def signalled():
        os.kill(os.getpid(), signal.SIGTERM)
        return evaluate_final()

    tr.evaluate_final = signalled
    with pytest.raises(
        TrainingStopped,
        match=r"training finished \(24 env steps; checkpoint .*final evaluation was "
        r"stopped by SIGTERM; evaluate it with: multion train resume=.*ckpt_000002.pt",
    ) as e:
        tr.train()
    assert e.value.exit_code == 128 + signal.SIGTERM and e.value.checkpoint.endswith("ckpt_000002.pt")
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    again = Trainer(copy.deepcopy(cfg)).train(resume=e.value.checkpoint)
    assert again["history"] == [] and again["status"] == "FINISHED"
    assert len(again["eval"]["episodes"]) == 2


def test_an_exception_ends_the_run_failed(tmp_path, monkeypatch):
    from multion.train.tracking import MlflowTracker, MlflowTrackerConfig, read_runs

    store = str(tmp_path / "mlruns")
    tr = Trainer(tiny_cfg(tmp_path), tracker=MlflowTracker(MlflowTrackerConfig(uri=store, experiment="fail")))
    monkeypatch.setattr(tr, "collect_rollout", lambda: (_ for _ in ()).throw(OSError("disk gone")))
    with pytest.raises(OSError, match="disk gone"):
        tr.train()
    assert [r["status"] for r in read_runs(store, "fail")] == ["FAILED"]


def test_one_run_per_checkpoint_folder(tmp_path):
    cfg = tiny_cfg(tmp_path, total_steps=12)
    folder = cfg["checkpoint_dir"]
    os.makedirs(folder)
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        with open(os.path.join(folder, LOCK_FILE), "w") as f:
            f.write(f"{holder.pid} {os.uname().nodename}\n")
        with pytest.raises(RuntimeError, match=rf"checkpoint_dir=.* is in use by another run \(pid {holder.pid} "):
            Trainer(copy.deepcopy(cfg)).train()
    finally:
        holder.kill()
        holder.wait()
    # The holder died: its lock is stale and the next run takes it over (and removes it at the end).
    res = Trainer(copy.deepcopy(cfg)).train()
    assert res["status"] == "FINISHED" and not os.path.exists(os.path.join(folder, LOCK_FILE))
    assert not [f for f in os.listdir(folder) if f.endswith(".tmp")]


def test_keep_checkpoints_keeps_the_newest(tmp_path):
    cfg = tiny_cfg(tmp_path, checkpoint_every=1, keep_checkpoints=2)
    Trainer(cfg).train()
    assert sorted(os.listdir(cfg["checkpoint_dir"])) == ["ckpt_000003.pt", "ckpt_000004.pt", "latest.pt"]

"""Training: smoke runs of every agent x aux loss, seeded determinism, exact resume, bad input."""

import copy
import os

import numpy as np
import pytest
import torch

from multion.train.trainer import Trainer, load_checkpoint_file

ALL_SENSORS = ["rgb", "depth", "target_class", "previous_action", "gps", "compass", "oracle_map",
               "oracle_ego_map", "observed_label", "direction_label", "distance_label"]


def tiny_cfg(tmp_path, agent="no_map", aux=("direction", "distance", "observed"), **over):
    cfg = {
        "scene": {"name": "procedural", "min_rooms": 2, "max_rooms": 2, "min_area": 30.0, "max_area": 40.0,
                  "num_train_scenes": 2, "num_val_scenes": 1},
        "renderer": {"name": "open3d", "width": 64, "height": 64},
        "sensors": {k: {"name": k} for k in ALL_SENSORS},
        "metrics": {k: {"name": k} for k in ["success", "progress", "spl", "ppl"]},
        "dataset": {"num_episodes": 6, "num_goals": 1, "max_distance": 6.0},
        "task": {"max_steps": 12},
        "agent": {"name": agent, "hidden_size": 32},
        "loss": {"rl": {"name": "ppo"}, "aux": {a: {"name": a} for a in aux}, "aux_until_step": None},
        "ppo": {"num_steps": 6, "epochs": 2, "num_minibatches": 2},
        "tracking": {"name": "none"},
        "num_envs": 2,
        "total_steps": 48,
        "seed": 0,
        "threads": 1,
        "checkpoint_dir": str(tmp_path / "ckpt"),
        "checkpoint_every": 2,
        "eval_episodes": 0,
        "progress": False,
    }
    cfg.update(over)
    return cfg


def losses(history):
    return [(h["loss/policy_loss"], h["loss/value_loss"], h["loss/entropy"]) for h in history]


@pytest.mark.parametrize("agent", ["no_map", "proj_neural_map", "oracle_map", "oracle_ego_map"])
def test_smoke_every_agent_with_all_aux(tmp_path, agent):
    res = Trainer(tiny_cfg(tmp_path, agent, total_steps=24)).train()
    assert res["status"] == "FINISHED" and len(res["history"]) == 2
    h = res["history"][-1]
    for name in ["direction", "distance", "observed"]:
        assert f"aux/{name}/loss" in h and np.isfinite(h[f"aux/{name}/loss"])
    assert os.path.isfile(res["checkpoint"])


@pytest.mark.parametrize("aux", [(), ("observed",), ("direction",), ("distance",)])
def test_smoke_each_aux_loss(tmp_path, aux):
    res = Trainer(tiny_cfg(tmp_path, aux=aux, total_steps=12)).train()
    keys = {k.split("/")[1] for k in res["history"][-1] if k.startswith("aux/")}
    assert keys == set(aux)


def test_same_seed_same_losses(tmp_path):
    a = Trainer(tiny_cfg(tmp_path / "a", total_steps=36)).train()["history"]
    b = Trainer(tiny_cfg(tmp_path / "b", total_steps=36)).train()["history"]
    assert losses(a) == losses(b)
    c = Trainer(tiny_cfg(tmp_path / "c", total_steps=36, seed=1)).train()["history"]
    assert losses(a) != losses(c)


def test_resume_reproduces_uninterrupted_run(tmp_path):
    full = Trainer(tiny_cfg(tmp_path / "full")).train()["history"]  # 4 updates
    cfg = tiny_cfg(tmp_path / "cut")
    first = Trainer(cfg).train(stop_after_updates=2)  # "killed" after the checkpoint of update 2
    assert first["status"] == "KILLED"
    ckpt = os.path.join(cfg["checkpoint_dir"], "ckpt_000002.pt")
    rest = Trainer(copy.deepcopy(cfg)).train(resume=ckpt)["history"]
    assert [h["env_steps"] for h in rest] == [36, 48]
    assert losses(first["history"]) == losses(full[:2])
    assert losses(rest) == losses(full[2:])
    assert [h["train/lr"] for h in rest] == [h["train/lr"] for h in full[2:]]


def test_aux_schedule_turns_losses_off(tmp_path):
    hist = Trainer(tiny_cfg(tmp_path, total_steps=36, loss={
        "rl": {"name": "ppo"}, "aux": {"direction": {"name": "direction"}}, "aux_until_step": 24})).train()["history"]
    weights = [h["aux/direction/weight"] for h in hist]
    assert weights == [0.25, 0.25, 0.0]


def test_missing_sensor_is_reported_before_any_step(tmp_path):
    cfg = tiny_cfg(tmp_path, "proj_neural_map")
    cfg["sensors"] = {k: {"name": k} for k in ["rgb", "depth", "target_class", "previous_action",
                                                 "observed_label", "direction_label", "distance_label"]}
    with pytest.raises(ValueError, match=r"agent 'proj_neural_map' needs sensor\(s\) \['gps', 'compass'\]"):
        Trainer(cfg)
    cfg = tiny_cfg(tmp_path)
    del cfg["sensors"]["direction_label"]
    with pytest.raises(ValueError, match="auxiliary loss 'direction' needs sensor.*direction_label"):
        Trainer(cfg)


def test_bad_checkpoints(tmp_path):
    res = Trainer(tiny_cfg(tmp_path, total_steps=12)).train()
    with pytest.raises(ValueError, match="holds agent 'no_map', this run trains 'oracle_map'"):
        Trainer(tiny_cfg(tmp_path / "o", "oracle_map")).train(resume=res["checkpoint"])
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="corrupt"):
        load_checkpoint_file(str(bad))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint_file(str(tmp_path / "missing.pt"))


def test_nan_loss_stops_and_keeps_last_checkpoint(tmp_path, monkeypatch):
    t = Trainer(tiny_cfg(tmp_path))
    calls = {"n": 0}
    orig = t.rl_loss.forward

    def poisoned(*a, **k):
        calls["n"] += 1
        total, logs = orig(*a, **k)
        return (total * float("nan") if calls["n"] > 8 else total), logs  # update 3 of 4

    monkeypatch.setattr(t.rl_loss, "forward", poisoned)
    with pytest.raises(SystemExit, match="non-finite loss at update 2.*Last good checkpoint kept: .*ckpt_000002.pt"):
        t.train()
    ck = load_checkpoint_file(os.path.join(tiny_cfg(tmp_path)["checkpoint_dir"], "latest.pt"))
    assert ck["update"] == 2


@pytest.mark.parametrize("flag", [True, False])
def test_final_evaluation_acts_by_argmax_or_samples_as_configured(tmp_path, monkeypatch, flag):
    import multion.train.trainer as trainer_mod

    seen = []
    real = trainer_mod.PolicyActor

    def recording(*a, **kw):
        actor = real(*a, **kw)
        seen.append(actor.deterministic)
        return actor

    monkeypatch.setattr(trainer_mod, "PolicyActor", recording)
    result = Trainer(tiny_cfg(tmp_path, eval_episodes=2, eval_envs=1, eval_deterministic=flag)).train()
    assert seen == [flag] and len(result["eval"]["episodes"]) == 2

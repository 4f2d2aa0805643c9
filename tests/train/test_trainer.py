"""Training: smoke runs of every agent x aux loss, seeded determinism, exact resume, bad input."""

import copy
import os

import numpy as np
import pytest
import torch

from multion.train.checkpoint import load_checkpoint_file
from multion.train.trainer import Trainer

ALL_SENSORS = [
    "rgb",
    "depth",
    "target_class",
    "previous_action",
    "gps",
    "compass",
    "oracle_map",
    "oracle_ego_map",
    "observed_label",
    "direction_label",
    "distance_label",
]


def tiny_cfg(tmp_path, agent="no_map", aux=("direction", "distance", "observed"), **over):
    cfg = {
        "scene": {
            "name": "procedural",
            "min_rooms": 2,
            "max_rooms": 2,
            "min_area": 30.0,
            "max_area": 40.0,
            "num_train_scenes": 2,
            "num_val_scenes": 1,
        },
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
        # the same numbers on every machine (auto is bf16 only where the CPU has AMX / AVX512-BF16);
        # tests/train/test_precision.py covers bf16
        "precision": "fp32",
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
    hist = Trainer(
        tiny_cfg(
            tmp_path,
            total_steps=36,
            loss={"rl": {"name": "ppo"}, "aux": {"direction": {"name": "direction"}}, "aux_until_step": 24},
        )
    ).train()["history"]
    weights = [h["aux/direction/weight"] for h in hist]
    assert weights == [0.25, 0.25, 0.0]


def test_missing_sensor_is_reported_before_any_step(tmp_path):
    cfg = tiny_cfg(tmp_path, "proj_neural_map")
    cfg["sensors"] = {
        k: {"name": k}
        for k in [
            "rgb",
            "depth",
            "target_class",
            "previous_action",
            "observed_label",
            "direction_label",
            "distance_label",
        ]
    }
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
    import signal

    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with pytest.raises(SystemExit, match="non-finite loss at update 2.*Last good checkpoint kept: .*ckpt_000002.pt"):
        t.train()
    ck = load_checkpoint_file(os.path.join(tiny_cfg(tmp_path)["checkpoint_dir"], "latest.pt"))
    assert ck["update"] == 2
    # the stop handlers are gone again (a later SIGTERM is not caught by a finished run)
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


@pytest.mark.parametrize("flag", [True, False])
def test_final_evaluation_acts_by_argmax_or_samples_as_configured(tmp_path, monkeypatch, flag):
    import multion.train.acting as acting  # the final evaluation (evaluate_trainer) builds its actor from here

    seen = []
    real = acting.PolicyActor

    def recording(*a, **kw):
        actor = real(*a, **kw)
        seen.append(actor.deterministic)
        return actor

    monkeypatch.setattr(acting, "PolicyActor", recording)
    result = Trainer(tiny_cfg(tmp_path, eval_episodes=2, eval_envs=1, eval_deterministic=flag)).train()
    assert seen == [flag] and len(result["eval"]["episodes"]) == 2


# -- the PPO options (decay horizon, advantage normalisation, bootstrap at truncation) -------
PPO = {"num_steps": 6, "epochs": 2, "num_minibatches": 2}


def test_decay_steps_sets_the_horizon_of_lr_and_clip(tmp_path):
    # 4 updates of 12 steps; decay over 96 steps: halfway at the end; over 24: 0 from update 3 on
    hist = Trainer(tiny_cfg(tmp_path / "a", ppo=dict(PPO, decay_steps=96))).train()["history"]
    assert [h["train/lr"] for h in hist] == pytest.approx([2.5e-4 * (1 - s / 96) for s in (0, 12, 24, 36)])
    assert [h["train/clip"] for h in hist] == pytest.approx([0.2 * (1 - s / 96) for s in (0, 12, 24, 36)])
    hist = Trainer(tiny_cfg(tmp_path / "b", ppo=dict(PPO, decay_steps=24))).train()["history"]
    assert [h["train/lr"] for h in hist] == pytest.approx([2.5e-4, 1.25e-4, 0.0, 0.0])
    # null: the run's planned steps (48), as before the option existed
    hist = Trainer(tiny_cfg(tmp_path / "c", ppo=dict(PPO, decay_steps=None))).train()["history"]
    assert [h["train/lr"] for h in hist] == pytest.approx([2.5e-4 * (1 - s / 48) for s in (0, 12, 24, 36)])


@pytest.mark.parametrize(
    "over, match",
    [
        ({"decay_steps": 0}, r"ppo.decay_steps=0 is invalid; valid: null or an integer >= 1"),
        ({"decay_steps": -5}, r"ppo.decay_steps=-5 is invalid"),
        ({"decay_steps": 1.5}, r"ppo.decay_steps=1.5 is invalid"),
        ({"decay_steps": True}, r"ppo.decay_steps=True is invalid"),
        ({"normalize_advantage": "no"}, r"ppo.normalize_advantage='no' is invalid; valid: true or false"),
        ({"bootstrap_truncated": 1}, r"ppo.bootstrap_truncated=1 is invalid; valid: true or false"),
    ],
)
def test_bad_ppo_options_are_named(over, match):
    from multion.train.config import PPOConfig

    with pytest.raises(ValueError, match=match):
        PPOConfig(**over)


@pytest.mark.parametrize("normalize", [True, False])
def test_normalize_advantage_option_reaches_the_minibatches(tmp_path, monkeypatch, normalize):
    t = Trainer(tiny_cfg(tmp_path, ppo=dict(PPO, normalize_advantage=normalize), total_steps=24))
    raw = []
    orig = t.minibatch_terms

    def spy(mb, clip, step):
        raw.append(torch.equal(mb["advantages"], t.storage.advantages.index_select(1, mb["env_indices"])))
        return orig(mb, clip, step)

    monkeypatch.setattr(t, "minibatch_terms", spy)
    t.train()
    assert len(raw) == 2 * 2 * 2 and all(r == (not normalize) for r in raw)


@pytest.mark.parametrize("agent", ["no_map", "proj_neural_map"])
def test_bootstrap_truncated_adds_gamma_times_the_value_of_the_final_observation(tmp_path, monkeypatch, agent):
    """Against the same run without the option: only the truncated steps' rewards differ, by
    gamma * V(final obs) computed per env from the recurrent state before that env's reset."""
    from multion.train.rollout import select_state

    over = dict(task={"max_steps": 3}, ppo=dict(PPO, num_steps=12))  # many time-limit cuts
    on = Trainer(tiny_cfg(tmp_path / "on", agent, **dict(over, ppo=dict(over["ppo"], bootstrap_truncated=True))))
    states, steps = [], []
    act, step = on.agent.act, on.env.step

    def record_act(*a, **k):
        out = act(*a, **k)
        states.append({k_: v.clone() for k_, v in out[3].items()})
        return out

    def record_step(actions):
        out = step(actions)
        steps.append((out[2].copy(), out[3].copy(), copy.deepcopy(out[4].get("final_obs"))))
        return out

    monkeypatch.setattr(on.agent, "act", record_act)
    monkeypatch.setattr(on.env, "step", record_step)

    def first_rollout(tr):
        obs, _ = tr.env.reset(seed=tr.rank_seed)
        tr.storage.set_first(obs, torch.ones(tr.num_envs, dtype=torch.bool))
        tr.collect_rollout()

    first_rollout(on)  # each trainer seeds the global RNGs when built: one after the other
    off = Trainer(tiny_cfg(tmp_path / "off", agent, **over))
    first_rollout(off)
    a, b = on.storage, off.storage
    assert torch.equal(a.actions, b.actions) and torch.equal(a.dones, b.dones)  # the same rollout
    cuts = 0
    gamma = on.ppo.gamma
    for t, (term, trunc, final_obs) in enumerate(steps[: on.ppo.num_steps]):
        for i in range(on.num_envs):
            diff = float(a.rewards[t, i] - b.rewards[t, i])
            if trunc[i] and not term[i]:
                assert bool(a.dones[t, i])  # still cut for GAE
                obs = {
                    k: torch.as_tensor(np.asarray(v[i : i + 1]))[None].to(a.obs[k].dtype) for k, v in final_obs.items()
                }
                with torch.no_grad():
                    value = on.agent(
                        obs,
                        select_state(states[t], torch.tensor([i]), on.storage.batch_dims),
                        torch.zeros(1, 1, dtype=torch.bool),
                    ).value
                assert diff == pytest.approx(gamma * float(value), abs=1e-5)
                cuts += 1
            else:
                assert diff == 0.0
    assert cuts >= 2


def test_reference_ppo_options_resume_exactly(tmp_path):
    over = dict(
        task={"max_steps": 3}, ppo=dict(PPO, decay_steps=96, normalize_advantage=False, bootstrap_truncated=True)
    )
    full = Trainer(tiny_cfg(tmp_path / "full", **over)).train()["history"]
    cfg = tiny_cfg(tmp_path / "cut", **over)
    first = Trainer(cfg).train(stop_after_updates=2)
    rest = Trainer(copy.deepcopy(cfg)).train(resume=os.path.join(cfg["checkpoint_dir"], "ckpt_000002.pt"))["history"]
    assert losses(first["history"]) + losses(rest) == losses(full)
    assert (
        [h["train/lr"] for h in rest]
        == [h["train/lr"] for h in full[2:]]
        == pytest.approx([2.5e-4 * (1 - 24 / 96), 2.5e-4 * (1 - 36 / 96)])
    )


# -- diagnostics (diag/*) and the options of the "learning at CPU scale" review ------------------
class RecordingTracker:
    """A tracker that keeps what the trainer sends it."""

    run_id = None

    def __init__(self):
        self.metrics, self.started = [], {}

    def start(self, **kw):
        self.started = kw

    def log_metrics(self, metrics, step):
        self.metrics.append((step, dict(metrics)))

    def log_artifact(self, *a, **k):
        pass

    def end(self, status="FINISHED"):
        self.status = status


CHEAP_DIAG = {
    "diag/explained_variance",
    "diag/episodes_ended",
    "diag/action/found",
    "diag/action/forward",
    "diag/action/left",
    "diag/action/right",
    "diag/grad_norm/total",
    "diag/clip_factor",
    "diag/clip_factor_aux",
}
PER_LOSS = {
    "diag/grad_norm/ppo",
    "diag/grad_norm/aux",
    "diag/grad_norm/aux/direction",
    "diag/grad_norm/aux/distance",
    "diag/grad_norm/aux/observed",
}


def test_diagnostics_are_logged_every_update_and_per_loss_norms_every_n(tmp_path):
    tracker = RecordingTracker()
    Trainer(tiny_cfg(tmp_path, ppo=dict(PPO, diagnostics_every=2)), tracker=tracker).train()  # 4 updates
    assert tracker.started["run_name"] == "no_map-direction+distance+observed-s0"
    assert [s for s, _ in tracker.metrics] == [12, 24, 36, 48]
    for i, (_, m) in enumerate(tracker.metrics):
        assert CHEAP_DIAG <= set(m), CHEAP_DIAG - set(m)
        assert (PER_LOSS <= set(m)) == (i % 2 == 0) and (not PER_LOSS & set(m)) == (i % 2 == 1)
        assert sum(m[f"diag/action/{a}"] for a in ("found", "forward", "left", "right")) == pytest.approx(1.0)
        assert 0 < m["diag/clip_factor"] <= 1 and m["diag/grad_norm/total"] == m["loss/grad_norm"]
        assert m["diag/explained_variance"] <= 1.0
    first = tracker.metrics[0][1]  # joint: one factor for all; PPO + aux = the total (vectors, so <=)
    assert first["diag/clip_factor_aux"] == first["diag/clip_factor"]
    assert first["diag/grad_norm/total"] <= first["diag/grad_norm/ppo"] + first["diag/grad_norm/aux"] + 1e-6
    hist = Trainer(tiny_cfg(tmp_path / "off", ppo=dict(PPO, diagnostics_every=0))).train()["history"]
    assert all(CHEAP_DIAG <= set(h) and not PER_LOSS & set(h) for h in hist)


def test_aux_clip_every_measures_the_factors_on_every_nth_minibatch(tmp_path, monkeypatch):
    """2 epochs x 4 minibatches with loss.aux_clip_every=3: minibatches 0, 3 and 6 of each update
    measure (factors None), the others reuse the last measured factors; 1 always measures; per-loss
    norms only on an update's first minibatch."""
    from multion.train import trainer as trainer_mod

    seen = []
    real = trainer_mod.minibatch_gradient

    def spy(*a, **k):
        out = real(*a, **k)
        seen.append((k["factors"], k["per_loss"], out[1].get("diag/clip_factor"), out[1].get("diag/clip_factor_aux")))
        return out

    monkeypatch.setattr(trainer_mod, "minibatch_gradient", spy)
    ppo = dict(PPO, num_minibatches=2, epochs=4, diagnostics_every=2)
    loss = {
        "rl": {"name": "ppo"},
        "aux": {a: {"name": a} for a in ("direction", "distance", "observed")},
        "aux_until_step": None,
        "aux_grad_mode": "separate",
        "aux_clip_every": 3,
    }
    Trainer(tiny_cfg(tmp_path, ppo=ppo, loss=loss, total_steps=24)).train()  # 2 updates x 8 minibatches
    assert len(seen) == 16
    for u in range(2):
        mbs = seen[8 * u : 8 * u + 8]
        assert [f is None for f, *_ in mbs] == [True, False, False, True, False, False, True, False]
        assert [p for _, p, *_ in mbs] == [u == 0] + [False] * 7
        for i, (f, _, *_) in enumerate(mbs):
            if f is not None:
                src = mbs[i - i % 3]
                assert f == (src[2], src[3])
    seen.clear()
    Trainer(tiny_cfg(tmp_path / "exact", ppo=ppo, loss=dict(loss, aux_clip_every=1), total_steps=24)).train()
    assert all(f is None for f, *_ in seen)


@pytest.mark.parametrize("value", [0, -2, 1.5, True, "x"])
def test_bad_aux_clip_every_is_named(value):
    from multion.train.config import LossConfig

    with pytest.raises(ValueError, match=r"loss.aux_clip_every=.* is invalid; valid: an integer >= 1"):
        LossConfig(aux_clip_every=value)


def test_diagnostics_do_not_change_training(tmp_path):
    on = Trainer(tiny_cfg(tmp_path / "on", ppo=dict(PPO, diagnostics_every=1))).train()["history"]
    off = Trainer(tiny_cfg(tmp_path / "off", ppo=dict(PPO, diagnostics_every=0))).train()["history"]
    assert losses(on) == losses(off)


@pytest.mark.parametrize("action, share", [(0, 1.0), (1, 0.0)])
def test_wrong_found_share_and_action_shares_of_a_scripted_policy(tmp_path, action, share):
    """FOUND at every step ends every episode by a wrong FOUND at once (goals are >= 2 m away);
    FORWARD only ends them by the time limit (12 steps: in the second rollout of 6)."""
    t = Trainer(tiny_cfg(tmp_path))
    act = t.agent.act

    def scripted(*a, **k):
        actions, log_probs, values, state = act(*a, **k)
        return torch.full_like(actions, action), log_probs, values, state

    t.agent.act = scripted
    obs, _ = t.env.reset(seed=0)
    t.storage.set_first(obs, torch.ones(t.num_envs, dtype=torch.bool))
    r = t.collect_rollout()
    if action == 1:
        assert "diag/wrong_found" not in r and r["diag/episodes_ended"] == 0  # nothing ended yet
        t.storage.after_update(t._final_state)
        r = t.collect_rollout()
    assert r["diag/wrong_found"] == share and r["diag/episodes_ended"] == (12 if action == 0 else 2)
    assert r[f"diag/action/{['found', 'forward'][action]}"] == 1.0


def test_separate_aux_gradients_train_and_equal_joint_when_no_clip_binds(tmp_path):
    big = dict(PPO, max_grad_norm=1e6)
    joint = Trainer(tiny_cfg(tmp_path / "j", ppo=big, total_steps=24)).train()["history"]
    loss = {
        "rl": {"name": "ppo"},
        "aux": {a: {"name": a} for a in ("direction", "distance", "observed")},
        "aux_grad_mode": "separate",
        "aux_max_grad_norm": 1e6,
    }
    sep = Trainer(tiny_cfg(tmp_path / "s", ppo=big, total_steps=24, loss=loss)).train()["history"]
    np.testing.assert_allclose(np.array(losses(sep)), np.array(losses(joint)), rtol=1e-4, atol=1e-6)
    # binding clips: PPO's gradient scaled on its own, the aux one to its own clip (one minibatch
    # per update, so that the logged means are those of the one gradient)
    loss["aux_max_grad_norm"] = 0.01
    one = dict(PPO, epochs=1, num_minibatches=1, max_grad_norm=0.05)
    hist = Trainer(tiny_cfg(tmp_path / "b", ppo=one, total_steps=24, loss=loss)).train()["history"]
    h = hist[0]
    assert h["diag/clip_factor"] == pytest.approx(min(1.0, 0.05 / (h["diag/grad_norm/ppo"] + 1e-6)), rel=1e-5)
    assert h["diag/clip_factor_aux"] == pytest.approx(min(1.0, 0.01 / (h["diag/grad_norm/aux"] + 1e-6)), rel=1e-5)
    assert h["diag/clip_factor_aux"] < 1.0


@pytest.mark.parametrize(
    "over, match",
    [
        ({"aux_grad_mode": "split"}, r"loss.aux_grad_mode='split' is invalid; valid: joint, separate"),
        ({"aux_max_grad_norm": 0.0}, r"loss.aux_max_grad_norm=0.0 is invalid; valid: null or a number > 0"),
        ({"aux_max_grad_norm": -1}, r"loss.aux_max_grad_norm=-1 is invalid"),
        ({"aux_max_grad_norm": True}, r"loss.aux_max_grad_norm=True is invalid"),
    ],
)
def test_bad_loss_options_are_named(tmp_path, over, match):
    from multion.train.config import LossConfig

    with pytest.raises(ValueError, match=match):
        LossConfig(**over)
    with pytest.raises(ValueError, match=match):  # before anything is built
        Trainer(tiny_cfg(tmp_path, loss={"rl": {"name": "ppo"}, "aux": {}, **over}))


@pytest.mark.parametrize("value", [-1, 1.5, True, "10"])
def test_bad_diagnostics_every_is_named(value):
    from multion.train.config import PPOConfig

    with pytest.raises(ValueError, match=rf"ppo.diagnostics_every={value!r} is invalid; valid: an integer >= 0"):
        PPOConfig(diagnostics_every=value)


def test_defaults_are_the_reference_behaviour():
    """The options' own defaults are the reference's, and so is what preset=paper composes (train.yaml
    itself picks the small-budget recipe: separate clipping)."""
    from hydra import compose, initialize_config_module

    from multion.cli.main import load_plugins
    from multion.sim.task.multi_on import TaskConfig
    from multion.train.config import LossConfig

    assert (LossConfig().aux_grad_mode, LossConfig().aux_max_grad_norm, TaskConfig().wrong_found_penalty) == (
        "joint",
        None,
        0.0,
    )
    load_plugins()
    with initialize_config_module("multion.configs", version_base=None):
        cfg = compose("train", overrides=["preset=paper"])
    assert cfg.loss.aux_grad_mode == "joint" and cfg.loss.aux_max_grad_norm is None
    assert cfg.task.wrong_found_penalty == 0.0 and cfg.ppo.max_grad_norm == 0.2

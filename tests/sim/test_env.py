"""Gymnasium envs: spaces, the vector API with same-step autoreset, gymnasium.make, and the
reference agents as a consistency check of task and metrics."""

import gymnasium
import numpy as np
import pytest

import multion  # noqa: F401  (registers multion/MultiON-v0)
from multion.agents import AGENTS
from multion.sim.envs.env import make_vector_env
from multion.train.evaluate import evaluate, summarize

SMALL = {
    "scene": {"name": "procedural", "min_rooms": 2, "max_rooms": 3, "min_area": 30.0, "max_area": 45.0},
    "dataset": {"split": "val", "num_episodes": 6, "num_scenes": 2, "num_goals": 2, "max_distance": 8.0},
    "renderer": {"name": "open3d", "width": 32, "height": 32},
    "sensors": {
        k: {"name": k}
        for k in [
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
    },
    "task": {"max_steps": 40},
}


@pytest.fixture(scope="module")
def venv():
    return make_vector_env(SMALL, num_envs=3)


def test_spaces_and_observations(venv):
    obs, info = venv.reset(seed=0)
    assert set(obs) == set(SMALL["sensors"])
    for k, space in venv.single_observation_space.spaces.items():
        assert obs[k].shape == (3,) + space.shape, k
        for i in range(3):
            assert space.contains(obs[k][i]), k
    assert venv.observation_space["rgb"].shape == (3, 32, 32, 3)
    assert list(info["episode_id"]) == [venv.episodes[i].episode_id for i in range(3)]
    assert (obs["previous_action"] == 0).all()


def test_step_autoreset_same_step(venv):
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(60):
        obs, rew, term, trunc, infos = venv.step(rng.integers(1, 4, size=3))
        assert rew.shape == (3,) and rew.dtype == np.float32
        if "final_info" in infos:
            mask = infos["_final_info"]
            assert (mask == (term | trunc)).all()
            assert set(infos["final_info"]) >= {"success", "spl", "ppl", "episode_id"}
            # the env restarted: the returned obs is a first observation (no previous action)
            assert (obs["previous_action"][mask] == 0).all()
            assert (venv.task.stats.steps[mask] == 0).all()
            ended += mask.sum()
    assert ended >= 3  # 40-step limit, 60 steps: every env timed out once


def test_gymnasium_make_single_env():
    env = gymnasium.make("multion/MultiON-v0", config=SMALL, disable_env_checker=True)
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    total = 0
    for _ in range(100):
        obs, r, term, trunc, info = env.step(1)
        total += 1
        if term or trunc:
            break
    assert trunc and total == 40 and set(info["metrics"]) >= {"success", "progress", "spl", "ppl"}
    env.close()


def test_follower_solves_and_random_fails():
    cfg = dict(SMALL, task={"max_steps": 300}, sensors={"rgb": {"name": "rgb"}})
    env = make_vector_env(cfg, num_envs=3)
    follower = AGENTS.get("follower")(AGENTS.make_config("follower"))
    s = summarize(evaluate(env, follower, 6, progress=False))
    assert s["success"] == 1.0 and s["spl"] >= 0.8
    rnd = AGENTS.get("random")(AGENTS.make_config("random"), seed=0)
    s = summarize(evaluate(env, rnd, 6, progress=False))
    assert s["success"] == 0.0


def test_evaluation_plays_each_episode_once():
    cfg = dict(SMALL, sensors={"rgb": {"name": "rgb"}})
    env = make_vector_env(cfg, num_envs=4)
    rows = evaluate(env, AGENTS.get("random")(AGENTS.make_config("random"), seed=3), 6, progress=False)
    assert [r["episode_id"] for r in rows] == [e.episode_id for e in env.episodes[:6]]

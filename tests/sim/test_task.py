"""Multi-ON rules, reward and metrics on scripted trajectories worked out by hand.

Room 12 x 4 m; the agent starts at (1, 0, 2) facing +x (heading -90 deg); goals on the line
z = 2 at x = 4.5 (red), 8 (green), 11 (blue): legs 3.5, 3.5, 3.0 m, L* = 10 m.  Geodesic =
straight line here (fast marching is within a few cm of it).
"""

import numpy as np
import pytest

from multion.metrics import build_metrics, compute_metrics
from multion.sim.episodes.episode import Episode, heading_to_quaternion
from multion.sim.render import RENDERERS
from multion.sim.scene import GoalObject
from multion.sim.simulator import Simulator
from multion.sim.task.multi_on import MultiONTask, TaskConfig
from multion.sim.task.oracle import OracleMapConfig
from tests.sim.world_fixtures import room_scene

F, FWD, L, R = 0, 1, 2, 3
METRICS = build_metrics({k: {"name": k} for k in ["success", "progress", "spl", "ppl", "episode_length", "collisions"]})


@pytest.fixture(scope="module")
def sim():
    return Simulator(
        [room_scene(12.0, 4.0)], 1, renderer=RENDERERS.typed({"name": "open3d", "width": 16, "height": 16})
    )


def episode(num_goals=3, heading=-np.pi / 2, start=(1.0, 0.0, 2.0)):
    goals = [GoalObject(0, (4.5, 0, 2)), GoalObject(1, (8.0, 0, 2)), GoalObject(2, (11.0, 0, 2))][:num_goals]
    return Episode("e0", "test/room", np.array(start), heading_to_quaternion(heading), goals, [], {})


def run(sim, actions, num_goals=3, max_steps=500, heading=-np.pi / 2, **kw):
    task = MultiONTask(TaskConfig(max_steps=max_steps, **kw), sim, None)
    task.reset_env(0, episode(num_goals, heading))
    rewards = []
    for a in actions:
        r, done = task.step([a])
        rewards.append(float(r[0]))
        if done[0]:
            break
    return task, np.array(rewards), {k: float(v[0]) for k, v in compute_metrics(METRICS, task.stats).items()}


PERFECT = [FWD] * 9 + [F] + [FWD] * 14 + [F] + [FWD] * 12 + [F]


def test_perfect_run_rewards_and_metrics(sim):
    task, rew, m = run(sim, PERFECT)
    st = task.stats
    assert st.done[0] and not st.wrong_found[0] and not st.timed_out[0]
    assert m == {"success": 1.0, "progress": 1.0, "spl": 1.0, "ppl": 1.0, "episode_length": 38.0, "collisions": 0.0}
    np.testing.assert_allclose(st.reference_lengths[0, :3], [3.5, 3.5, 3.0], atol=0.05)
    np.testing.assert_allclose(st.path_length_at_found[0, :3], [2.25, 5.75, 8.75])
    found_steps = [9, 24, 37]
    # FOUND steps: slack + 3.0 exactly (no jump when the goal switches); forward: slack + 0.25.
    np.testing.assert_allclose(rew[found_steps], 3.0 - 0.01)
    fwd = np.delete(rew, found_steps)
    np.testing.assert_allclose(fwd, 0.25 - 0.01, atol=0.03)
    # the sum telescopes: each leg's shaping = start distance - distance at FOUND
    np.testing.assert_allclose(fwd.sum() + 0.01 * len(fwd), (3.5 - 1.25) + (4.75 - 1.25) + (4.25 - 1.25), atol=0.08)


def test_wrong_found_ends_episode(sim):
    task, rew, m = run(sim, [FWD, FWD, F, FWD])
    assert task.stats.wrong_found[0] and task.stats.done[0] and len(rew) == 3
    assert m["success"] == 0 and m["progress"] == 0 and m["ppl"] == 0 and m["spl"] == 0
    assert rew[2] == pytest.approx(-0.01)  # no extra penalty (task.wrong_found_penalty=0)


def test_wrong_found_penalty_is_subtracted_on_a_wrong_found_only(sim):
    task, rew, _ = run(sim, [FWD, FWD, F], wrong_found_penalty=0.5)
    assert task.stats.wrong_found[0] and rew[2] == pytest.approx(-0.01 - 0.5)
    np.testing.assert_allclose(rew[:2], 0.25 - 0.01, atol=0.03)  # moves unchanged
    _, rew, m = run(sim, PERFECT, wrong_found_penalty=0.5)  # correct FOUNDs unchanged
    assert m["success"] == 1.0 and rew[[9, 24, 37]] == pytest.approx(3.0 - 0.01)
    assert TaskConfig().wrong_found_penalty == 0.0  # the reference: no penalty


@pytest.mark.parametrize("value", [-0.1, float("inf"), float("nan"), True, "1"])
def test_bad_wrong_found_penalty_is_named(sim, value):
    with pytest.raises(ValueError, match=r"task.wrong_found_penalty=.* is invalid: valid: a finite number >= 0"):
        MultiONTask(TaskConfig(wrong_found_penalty=value), sim, None)


def test_the_found_log_names_each_found_step_and_where_a_wrong_found_was_called(sim):
    from multion.sim.envs.env import found_log

    task, _, _ = run(sim, PERFECT)
    assert found_log(task.stats)[0] == {"end": "success", "found_steps": [10, 25, 38], "wrong_found_goal": None}
    # goal 1 (red, x=4.5) found at step 10 from x=3.25; FOUND again at once: within 1.5 m of goal 0 only
    task, _, _ = run(sim, [FWD] * 9 + [F, F])
    assert found_log(task.stats)[0] == {"end": "wrong_found", "found_steps": [10], "wrong_found_goal": 0}
    # walk on to x=7.25 (0.75 m from green, goal index 1) and FOUND before red: a later goal
    task, _, _ = run(sim, [FWD] * 25 + [F])
    assert found_log(task.stats)[0] == {"end": "wrong_found", "found_steps": [], "wrong_found_goal": 1}
    task, _, _ = run(sim, [FWD, FWD, F])  # x=1.5: 3 m from red, near no goal
    assert found_log(task.stats)[0]["wrong_found_goal"] == -1
    task, _, _ = run(sim, [L] * 5, max_steps=5)
    assert found_log(task.stats)[0] == {"end": "time_limit", "found_steps": [], "wrong_found_goal": None}


def test_found_breakdown_counts_the_ways_episodes_ended():
    from multion.train.evaluate import format_found_breakdown, found_breakdown

    rows = [
        {"episode_length": 12, "found_log": {"end": "success", "found_steps": [5, 12], "wrong_found_goal": None}},
        {"episode_length": 11, "found_log": {"end": "wrong_found", "found_steps": [10], "wrong_found_goal": 0}},
        {"episode_length": 7, "found_log": {"end": "wrong_found", "found_steps": [4], "wrong_found_goal": 0}},
        {"episode_length": 9, "found_log": {"end": "wrong_found", "found_steps": [], "wrong_found_goal": 1}},
        {"episode_length": 3, "found_log": {"end": "wrong_found", "found_steps": [], "wrong_found_goal": -1}},
        {"episode_length": 300, "found_log": {"end": "time_limit", "found_steps": [], "wrong_found_goal": None}},
    ]
    b = found_breakdown(rows)
    assert b["goals_found"] == {0: 3, 1: 2, 2: 1}
    assert b["ends"] == {
        "success": 1,
        "time_limit": 1,
        "wrong_found_at_found_goal": 2,
        "wrong_found_at_later_goal": 1,
        "wrong_found_at_no_goal": 1,
    }
    assert b["median_length"] == {0: 9.0, 1: 9.0}
    assert b["median_steps_to_wrong_found"] == 2.0  # (11 - 10, 7 - 4)
    text = format_found_breakdown(b)
    assert "wrong found at found goal 2" in text and "median 2 steps after" in text


def test_a_windowed_wrong_found_penalty_applies_only_right_after_a_correct_found(sim):
    # FOUND again straight after the first correct FOUND: penalised (window 1)
    _, rew, _ = run(sim, [FWD] * 9 + [F, F], wrong_found_penalty=0.5, wrong_found_window=1)
    assert rew[10] == pytest.approx(-0.01 - 0.5)
    # one step later than the window: not penalised
    _, rew, _ = run(sim, [FWD] * 9 + [F, L, F], wrong_found_penalty=0.5, wrong_found_window=1)
    assert rew[11] == pytest.approx(-0.01)
    _, rew, _ = run(sim, [FWD] * 9 + [F, L, F], wrong_found_penalty=0.5, wrong_found_window=2)
    assert rew[11] == pytest.approx(-0.01 - 0.5)
    # before any correct FOUND: never penalised with a window
    _, rew, _ = run(sim, [FWD, FWD, F], wrong_found_penalty=0.5, wrong_found_window=3)
    assert rew[2] == pytest.approx(-0.01)


def test_an_at_goal_only_penalty_applies_to_a_wrong_found_at_another_goal_only(sim):
    kw = dict(wrong_found_penalty=0.5, wrong_found_at_goal_only=True)
    _, rew, _ = run(sim, [FWD] * 9 + [F, F], **kw)  # again at the goal just found
    assert rew[10] == pytest.approx(-0.01 - 0.5)
    _, rew, _ = run(sim, [FWD] * 25 + [F], **kw)  # at green (a later goal) before red
    assert rew[25] == pytest.approx(-0.01 - 0.5)
    _, rew, _ = run(sim, [FWD, FWD, F], **kw)  # near no goal: no cost
    assert rew[2] == pytest.approx(-0.01)
    _, rew, m = run(sim, PERFECT, **kw)  # correct FOUNDs unchanged
    assert m["success"] == 1.0 and rew[[9, 24, 37]] == pytest.approx(3.0 - 0.01)


@pytest.mark.parametrize("value", [0, -1, 1.5, True])
def test_bad_wrong_found_window_is_named(sim, value):
    with pytest.raises(ValueError, match=r"task.wrong_found_window=.* is invalid: valid: null"):
        MultiONTask(TaskConfig(wrong_found_window=value), sim, None)


def test_ended_by_wrong_found_outlives_the_reset(sim):
    """What the trainer reads after the vector env's auto-reset cleared ``stats.wrong_found``."""
    task, _, _ = run(sim, [FWD, F])
    assert task.ended_by_wrong_found[0]
    task.reset_env(0, episode())
    assert task.ended_by_wrong_found[0] and not task.stats.wrong_found[0]
    task.step([FWD])
    assert not task.ended_by_wrong_found[0]
    for acts, kw in [(PERFECT, {}), ([FWD] * 5, {"max_steps": 5})]:  # success, time limit
        task, _, _ = run(sim, acts, **kw)
        assert task.stats.done[0] and not task.ended_by_wrong_found[0]


def test_wrong_found_after_first_goal(sim):
    task, _, m = run(sim, [FWD] * 9 + [F] + [FWD] * 3 + [F])
    # progress 1/3; PPL = 1/3 * L*_1 / max(L_1, L*_1) = 1/3 * 3.5 / max(2.25, 3.5) = 1/3
    assert m["progress"] == pytest.approx(1 / 3) and m["success"] == 0
    assert m["ppl"] == pytest.approx(1 / 3, abs=0.01)


def test_timeout_after_two_goals_and_wandering(sim):
    acts = [FWD] * 9 + [F] + [FWD] * 14 + [F] + [FWD] * 20
    task, _, m = run(sim, acts, max_steps=45)
    st = task.stats
    assert st.timed_out[0] and not st.wrong_found[0] and st.steps[0] == 45
    # path at the 2nd FOUND: 23 * 0.25 = 5.75 < L*_2 = 7 -> PPL = 2/3; the 20 steps of wandering
    # after it (path 10.75 m at the end) must not count (it would give 2/3 * 7 / 10.75).
    assert st.path_length[0] == pytest.approx(10.75)
    assert m["progress"] == pytest.approx(2 / 3) and m["ppl"] == pytest.approx(2 / 3, abs=0.01)
    assert m["spl"] == 0


def test_path_twice_optimal_one_on(sim):
    turn_around = [L] * 6
    acts = [FWD] * 9 + turn_around + [FWD] * 9 + turn_around + [FWD] * 9 + [F]
    task, _, m = run(sim, acts, num_goals=1)
    # L = 27 * 0.25 = 6.75 m against L* = 3.5 m
    assert m["success"] == 1
    assert m["spl"] == pytest.approx(3.5 / 6.75, abs=0.01)
    assert m["ppl"] == pytest.approx(3.5 / 6.75, abs=0.01)


def test_collision_does_not_move(sim):
    # facing -x from x = 1: steps to 0.75, 0.5, 0.25, then the wall (clearance 0.15 m)
    task, rew, m = run(sim, [FWD] * 5, heading=np.pi / 2)
    assert task.sim.positions[0, 0] == pytest.approx(0.25)
    assert m["collisions"] == 2 and task.stats.path_length[0] == pytest.approx(0.75)
    np.testing.assert_allclose(rew[3:], -0.01, atol=1e-9)  # blocked: only the slack


def test_previous_action_reset_and_bug_flag(sim):
    for flag, expected in [(True, 0), (False, FWD + 1)]:
        task = MultiONTask(TaskConfig(reset_previous_action=flag), sim, None)
        task.reset_env(0, episode())
        task.step([FWD])
        assert task.previous_action[0] == FWD + 1
        task.reset_env(0, episode())
        assert task.previous_action[0] == expected


def test_stepping_a_done_env_is_an_error(sim):
    task, _, _ = run(sim, [F])
    with pytest.raises(RuntimeError, match="reset them"):
        task.step([FWD])


def test_target_class_follows_goal(sim):
    task = MultiONTask(TaskConfig(), sim, OracleMapConfig())
    task.reset_env(0, episode())
    assert task.target_class[0] == 0
    for a in [FWD] * 9 + [F]:
        task.step([a])
    assert task.target_class[0] == 1


def test_stored_reference_lengths_score_the_episode(sim):
    # Stored L* legs [1.0, 2.0, 1.5] (the file's own, unlike the measured 3.5 / 3.5 / 3.0):
    # the perfect run (path 8.75 m; 2.25 and 5.75 m at the first two FOUNDs) scores
    # SPL = 4.5 / 8.75, PPL = 4.5 / 8.75 (k = 3); the reward's distance stays the field's.
    task = MultiONTask(TaskConfig(), sim, None)
    ep = episode()
    ep.reference_lengths = [1.0, 2.0, 1.5]
    task.reset_env(0, ep)
    assert task.stats.reference_lengths[0, :3].tolist() == [1.0, 2.0, 1.5]
    assert task.stats.distance_to_goal[0] == pytest.approx(3.5, abs=0.05)
    for a in PERFECT:
        task.step([a])
    m = {k: float(v[0]) for k, v in compute_metrics(METRICS, task.stats).items()}
    assert m["success"] == 1.0
    assert m["spl"] == pytest.approx(4.5 / 8.75) and m["ppl"] == pytest.approx(4.5 / 8.75)
    # none stored: measured with the goals' fields (leg 1 = the initial distance to goal 1)
    task.reset_env(0, episode())
    assert task.stats.reference_lengths[0, 0] == task.stats.distance_to_goal[0]


@pytest.mark.parametrize("lengths", [[1.0, -2.0, 1.0], [1.0, float("nan"), 1.0], [1.0, 2.0]])
def test_bad_stored_reference_lengths_are_named(sim, lengths):
    ep = episode()
    ep.reference_lengths = lengths
    with pytest.raises(ValueError, match=r"episode e0: reference_lengths=.* is invalid: valid: 3 finite numbers >= 0"):
        MultiONTask(TaskConfig(), sim, None).reset_env(0, ep)


def test_field_cache_keeps_the_recent_fields_within_its_bounds(sim):
    """The LRU cache of geodesic fields: a repeated goal is not recomputed; the count and the MiB
    bounds both evict the least recently used field."""
    points = [np.array([x, 0.0, z]) for x, z in ((1.0, 1.0), (2.0, 1.0), (3.0, 1.0), (1.0, 3.0))]
    task = MultiONTask(TaskConfig(field_cache_size=3), sim, None)
    fields = [task.field(0, p) for p in points[:3]]
    assert task.field(0, points[0]) is fields[0]  # a hit, and now the most recent
    task.field(0, points[3])  # evicts points[1], the least recently used
    assert task.field(0, points[0]) is fields[0] and task.field(0, points[2]) is fields[2]
    assert task.field(0, points[1]) is not fields[1] and len(task._cache) == 3
    one = fields[0].distances.nbytes
    task = MultiONTask(TaskConfig(field_cache_mb=2.5 * one / 2**20), sim, None)
    fields = [task.field(0, p) for p in points[:3]]
    assert len(task._cache) == 2 and task._cache_bytes == 2 * one
    assert task.field(0, points[0]) is not fields[0]  # evicted by the byte bound


@pytest.mark.parametrize("key,value", [("field_cache_size", 0), ("field_cache_mb", -1.0), ("field_cache_size", "x")])
def test_bad_field_cache_bounds_are_named(sim, key, value):
    with pytest.raises(ValueError, match=rf"task.{key}=.* is invalid: valid: a finite number >= "):
        MultiONTask(TaskConfig(**{key: value}), sim, None)

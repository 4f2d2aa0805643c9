"""The scripted frontier explorer (``multion.agents.explorer``): its frontier by hand, FOUND only
at a target it has seen, memory against the current view only, and a clear refusal without the
task's seen mask."""

from __future__ import annotations

import numpy as np
import pytest

from multion.agents import AGENTS
from multion.agents.explorer import frontier_cells
from multion.sim.envs.env import make_vector_env
from multion.sim.simulator import Action
from multion.train.evaluate import evaluate, summarize

ENV = {
    "scene": {"name": "procedural", "min_rooms": 2, "max_rooms": 3, "min_area": 30.0, "max_area": 45.0},
    "dataset": {"split": "val", "num_episodes": 8, "num_scenes": 2, "num_goals": 2, "max_distance": 6.0},
    "renderer": {"name": "open3d", "width": 16, "height": 16},
    "sensors": {"rgb": {"name": "rgb"}},
    "task": {"max_steps": 300},
}


def explorer(**cfg):
    return AGENTS.get("explorer")(AGENTS.make_config("explorer", cfg))


def test_frontier_is_the_seen_free_cells_next_to_unseen_free_ones():
    free = np.ones((4, 5), bool)
    free[:, 2] = False  # a wall down the middle column
    seen = np.zeros((4, 5), bool)
    seen[:, :2] = True  # the left room seen
    seen[0, 3] = True  # one cell of the right room
    want = np.zeros((4, 5), bool)
    want[0, 3] = True  # next to unseen free (1, 3) and (0, 4); the left room borders only the wall
    assert np.array_equal(frontier_cells(seen, free), want)
    assert not frontier_cells(np.ones((3, 3), bool), np.ones((3, 3), bool)).any()  # all seen: none


class Watching:
    """The explorer, asserting at every FOUND that a cell of the current target's class is in the
    seen mask and within reach of the current goal."""

    def __init__(self, agent):
        self.agent, self.founds = agent, 0

    def reset(self, done=None):
        self.agent.reset(done)

    def act(self, observations, task):
        actions = self.agent.act(observations, task)
        o = task.oracle
        for e in np.flatnonzero(actions == int(Action.FOUND)):
            h, w = o.coarse_shape[int(task.sim.scene_index[e])]
            assert (o.seen[e, :h, :w] & (o.objects[e, :h, :w] == task.target_class[e] + 1)).any()
            assert task.current_field(int(e)).lookup(task.sim.positions[e][None])[0] <= 1.4
            self.founds += 1
        return actions


def test_the_explorer_finds_goals_it_has_seen_and_memory_helps():
    env = make_vector_env(ENV, num_envs=4)
    watched = Watching(explorer())
    rows = evaluate(env, watched, 8, progress=False)
    with_memory = summarize(rows)
    assert watched.founds > 0 and with_memory["progress"] >= 0.5
    assert not any(r["found_log"]["wrong_found_goal"] is not None for r in rows)  # never a wrong FOUND
    env = make_vector_env(ENV, num_envs=4)
    forgetful = explorer(memory=False)
    without = summarize(evaluate(env, Watching(forgetful), 8, progress=False))
    assert env.task.oracle.seen_memory is False  # the mask holds the current view only
    assert without["progress"] <= with_memory["progress"]


def test_the_explorer_needs_the_task_seen_mask():
    from types import SimpleNamespace

    with pytest.raises(ValueError, match="agent=explorer reads the task's seen mask"):
        explorer().act({}, SimpleNamespace(oracle=None, num_envs=1))


def _played(agent, n=8):
    env = make_vector_env(ENV, num_envs=4)
    rows = evaluate(env, agent, n, progress=False)
    return [{k: r[k] for k in ("episode_id", "scene_id", "success", "progress", "episode_length")} for r in rows]


def test_a_one_step_window_is_the_current_view_and_a_long_one_the_whole_episode():
    """``memory_steps=1`` plays exactly as ``memory=False``, ``memory_steps`` above the step limit
    exactly as the whole episode's memory: the same episodes end alike, step for step."""
    assert _played(explorer(memory_steps=1)) == _played(explorer(memory=False))
    assert _played(explorer(memory_steps=ENV["task"]["max_steps"] + 1)) == _played(explorer())


def test_the_window_remembers_the_cells_of_the_last_k_views_by_hand():
    from types import SimpleNamespace

    agent = explorer(memory_steps=2)
    views = np.zeros((3, 2, 1, 3), bool)  # three steps, two envs, a 1 x 3 map
    views[0, 0, 0, 0] = views[1, 0, 0, 1] = views[2, 0, 0, 2] = True  # env 0 looks left to right
    views[:, 1, 0, 1] = True  # env 1 always sees the middle cell

    def step(seen):  # one step of the agent's clock, then its windowed mask
        agent._tick(seen.shape[0])
        return agent._windowed_seen(SimpleNamespace(seen=seen)).copy()

    got = [step(v) for v in views]
    assert got[0][0, 0].tolist() == [True, False, False]
    assert got[1][0, 0].tolist() == [True, True, False]
    assert got[2][0, 0].tolist() == [False, True, True]  # the first cell is three views old: gone
    assert all(g[1, 0].tolist() == [False, True, False] for g in got)
    agent.reset(np.array([True, False]))  # env 0's episode starts again: it remembers nothing
    got = step(np.zeros((2, 1, 3), bool))
    assert not got[0].any() and got[1, 0].tolist() == [False, True, False]


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_a_window_that_is_no_whole_number_of_steps_is_refused(bad):
    with pytest.raises(ValueError, match=r"agent.memory_steps=.*at least 1, or null"):
        explorer(memory_steps=bad)


def test_a_window_without_memory_is_refused():
    with pytest.raises(ValueError, match="memory_steps=4 with agent.memory=false"):
        explorer(memory=False, memory_steps=4)


def _facing_case(heading_deg, seen_cells):
    """The agent at the centre of cell (1, 1) of a free 3 x 3 coarse map (cell 1 m, origin 0),
    heading ``heading_deg`` (0 faces -z, i.e. row 0; +90 faces -x, i.e. column 0), with
    ``seen_cells`` seen."""
    from types import SimpleNamespace

    def coarse_cell_to_world(s, rows, cols, y=0.0):
        return np.stack([np.asarray(cols, float), np.full(len(rows), y), np.asarray(rows, float)], -1)

    oracle = SimpleNamespace(coarse_cell_to_world=coarse_cell_to_world)
    sim = SimpleNamespace(
        positions=np.array([[1.0, 0.0, 1.0]]),
        headings=np.array([np.deg2rad(heading_deg)]),
        navigation=SimpleNamespace(turn_angle=30.0),
    )
    seen = np.zeros((3, 3), bool)
    for cell in seen_cells:
        seen[cell] = True
    return oracle, sim, seen, np.ones((3, 3), bool)


def test_at_a_frontier_cell_the_explorer_turns_to_face_its_unseen_side_by_hand():
    from multion.agents.explorer import FrontierExplorer

    face = FrontierExplorer._face_unseen
    all_but_north = [(1, 1), (2, 1), (1, 0), (1, 2)]  # unseen 4-neighbour: (0, 1), straight ahead at heading 0
    for heading, want in ((0.0, None), (-90.0, Action.LEFT), (90.0, Action.RIGHT), (14.0, None), (-16.0, Action.LEFT)):
        oracle, sim, seen, free = _facing_case(heading, all_but_north)
        assert face(oracle, sim, 0, 0, 1, 1, seen, free) == (None if want is None else int(want)), heading
    # two unseen neighbours: the one needing fewer turns (west, +90, from heading +60) wins
    oracle, sim, seen, free = _facing_case(60.0, [(1, 1), (2, 1), (1, 2)])
    assert face(oracle, sim, 0, 0, 1, 1, seen, free) == int(Action.LEFT)
    oracle, sim, seen, free = _facing_case(60.0, [(1, 1), (0, 1), (2, 1), (1, 0), (1, 2)])
    assert face(oracle, sim, 0, 0, 1, 1, seen, free) is None  # every neighbour seen: nothing to face


def test_a_given_up_cell_is_remembered_as_long_as_the_explorer_remembers_by_hand():
    """A cell given up at step 5 stays given up for the episode with the whole memory, for K steps
    with ``memory_steps=K`` (steps 5, 6, 7 for K = 3), for its own step only with ``memory=False``."""
    for agent, last in ((explorer(), 10**6), (explorer(memory_steps=3), 7), (explorer(memory=False), 5)):
        agent._given_up[0] = np.full((2, 2), np.iinfo(np.int64).min // 2, np.int64)
        agent._given_up[0][1, 0] = 5
        for step in (5, 6, 7, 8, 10**6):
            agent._step = np.array([step])
            held = agent.given_up(0)
            assert held.sum() == (1 if step <= last else 0) and (held[1, 0] or step > last), (agent._window, step)


class GivingUp:
    """The explorer, asserting that its current frontier cell is never one it gave up on, and that
    it gives a cell up only when it is within a cell of it."""

    def __init__(self, agent):
        self.agent, self.given_up = agent, 0

    def reset(self, done=None):
        self.agent.reset(done)

    def act(self, observations, task):
        from multion.agents.explorer import _NEVER

        before = {e: (g != _NEVER).sum() for e, g in self.agent._given_up.items()}
        actions = self.agent.act(observations, task)
        for e, g in self.agent._given_up.items():
            if e in self.agent._goal:
                r, c, _ = self.agent._goal[e]
                assert not self.agent.given_up(e)[r, c]
            if (g != _NEVER).sum() > before.get(e, 0):
                self.given_up += 1
        return actions


def test_in_larger_houses_the_explorer_gives_up_frontier_cells_it_cannot_see_past():
    """4-7-room houses: without giving up the frontier cells whose unseen side cannot be seen from
    them, the explorer walked between two of them to the step limit in 3 of these 8 episodes."""
    env_cfg = {
        **ENV,
        "scene": {"name": "procedural", "min_rooms": 4, "max_rooms": 7, "min_area": 40.0, "max_area": 150.0},
        "dataset": {"split": "val", "num_episodes": 8, "num_goals": 3, "max_distance": 12.0},
        "task": {"max_steps": 800},
    }
    env = make_vector_env(env_cfg, num_envs=8)
    watched = GivingUp(explorer())
    rows = evaluate(env, watched, 8, progress=False)
    assert watched.given_up > 0
    assert [r["found_log"]["end"] for r in rows] == ["success"] * 8

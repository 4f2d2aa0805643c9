"""ProjNeuralMap built the way ``multion train`` builds it (composed config -> env -> agent),
writing what the env's own depth sensor sees: a wall at a known distance, goal cylinders seen
from several headings, the walls of a room in view.

The cells are computed independently from the scene's geometry: the episode frame is the start
pose (forward = the start heading, right = 90 degrees clockwise of it), global cell ``(c -
round(F / cs), c + round(R / cs))`` with ``c = map_size // 2`` (ProjNeuralMap's docstring).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from multion.agents.build import build_agent
from multion.sim.envs.env import make_vector_env
from multion.sim.scene import GoalObject
from tests.cli.test_cli import compose_cfg

OVERRIDES = [
    "agent=proj_neural_map",
    "agent.hidden_size=32",
    "scene.min_rooms=2",
    "scene.max_rooms=2",
    "scene.min_area=30",
    "scene.max_area=40",
    "scene.furniture=false",
    "scene.num_train_scenes=1",
    "dataset.num_episodes=2",
    "dataset.max_distance=3",
    "num_envs=1",
    "renderer.width=64",
    "renderer.height=64",
]


def build(*extra):
    cfg = compose_cfg("train", [*OVERRIDES, *extra])
    env = make_vector_env(cfg, num_envs=1, split="train")
    env.reset(seed=0)
    agent = build_agent(cfg.agent, env.single_observation_space, env.camera)
    return cfg, env, agent


def place(env, position, heading, start=True):
    """Put env 0's agent at ``position`` / ``heading`` (also its episode start when ``start``)
    and return the observations there, as (1, ...) tensors."""
    sim = env.sim
    if start:
        sim.set_agent(0, int(sim.scene_index[0]), position, heading)
    else:
        sim.positions[0] = position
        sim.headings[0] = heading
    obs = env.task.observe()
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in obs.items()}


def cell_of(world_xz, start_xz, start_heading, agent):
    """Global map cell (row, col) of a world (x, z) point, the episode frame at the start pose."""
    dx, dz = world_xz[0] - start_xz[0], world_xz[1] - start_xz[1]
    s, c_ = math.sin(start_heading), math.cos(start_heading)
    fwd = -s * dx - c_ * dz  # forward = (-sin t, -cos t) in (x, z)
    right = c_ * dx - s * dz  # right = (cos t, -sin t)
    c, cs = agent.map_size // 2, agent.cfg.map_cell_size
    return c - math.floor(fwd / cs + 0.5), c + math.floor(right / cs + 0.5)


def valid_cells(agent, obs):
    cells = agent.project(obs["depth"], obs["gps"], obs["compass"])[0]
    m = agent.map_size
    keep = cells < m * m
    return cells, keep, m


def west_room(env):
    """(x0, z0, x1, z1) of the largest room on the house's x = 0 side."""
    scene = env.sim.scenes[int(env.sim.scene_index[0])]
    rooms = [r for r in scene.info["rooms"] if r[0] <= 1e-9]
    return max(rooms, key=lambda r: (r[2] - r[0]) * (r[3] - r[1]))


def test_the_agent_takes_the_depth_range_and_hfov_from_the_env():
    _, env, agent = build("sensors.depth.min_depth=0.25", "sensors.depth.max_depth=7.5", "renderer.hfov=90")
    assert (agent.min_depth, agent.max_depth, agent.hfov) == (0.25, 7.5, 90.0)
    assert env.camera.hfov == 90.0 and env.camera.max_depth == 7.5


def test_an_agent_value_that_disagrees_with_the_env_is_refused_naming_both():
    cfg = compose_cfg("train", [*OVERRIDES, "agent.max_depth=10"])
    env = make_vector_env(cfg, num_envs=1, split="train")
    with pytest.raises(ValueError, match=r"agent.max_depth=10.0 disagrees with the env's sensors.depth.max_depth=5.0"):
        build_agent(cfg.agent, env.single_observation_space, env.camera)
    cfg = compose_cfg("train", [*OVERRIDES, "agent.max_depth=5.0", "agent.hfov=79"])
    build_agent(cfg.agent, env.single_observation_space, env.camera)  # agreeing values are fine


@pytest.mark.parametrize("distance", [1.6, 2.4, 4.0])
def test_a_wall_at_a_known_distance_lands_in_its_cell(distance):
    # One room of 40-50 m^2 (its short side >= 4.47 m): nothing between the agent and the wall.
    cfg, env, agent = build("scene.min_rooms=1", "scene.max_rooms=1", "scene.min_area=40", "scene.max_area=50")
    (x0, z0, x1, z1) = west_room(env)
    t = float(cfg.scene.wall_thickness)
    zc = 0.5 * (z0 + z1)
    pos = np.array([t + distance, 0.0, zc])
    heading = math.pi / 2  # forward = -x: the outer wall's inner face is `distance` ahead
    obs = place(env, pos, heading)
    raw = env.sim.last_render.depth[0]
    assert np.median(raw[20:44, 28:36]) == pytest.approx(distance, abs=1e-4)
    cells, keep, m = valid_cells(agent, obs)
    rows = (cells[keep] // m).numpy()
    c = m // 2
    expected_row = c - math.floor(distance / agent.cfg.map_cell_size + 0.5)
    assert keep.sum() >= 100  # a dense grid: hundreds of wall points, not a handful
    assert (rows == expected_row).mean() > 0.97, np.unique(rows, return_counts=True)
    # The old bug (depth read as 0-10 m from a 0.5-5 m sensor) would put it here instead:
    wrong = 10.0 * (distance - 0.5) / 4.5
    assert c - math.floor(wrong / agent.cfg.map_cell_size + 0.5) != expected_row


def test_a_goal_cylinder_seen_from_several_headings_lands_in_its_cell():
    cfg, env, agent = build()
    (x0, z0, x1, z1) = west_room(env)
    start = np.array([x0 + 0.5 * (x1 - x0), 0.0, z0 + 0.5 * (z1 - z0)])
    # Goal 2.4 m "north" (-z) of the start: the centre of cell (c - 3, c) in the episode frame.
    goal = start + np.array([0.0, 0.0, -2.4])
    env.sim.set_objects(0, [GoalObject(3, goal)])
    place(env, start, 0.0)
    expected = cell_of((goal[0], goal[2]), (start[0], start[2]), 0.0, agent)
    c = agent.map_size // 2
    assert expected == (c - 3, c)
    seen_from = 0
    for theta in [0.0, 0.6, -0.6, 2.5]:
        # stand 1.5 m from the goal, facing it (heading theta looks along (-sin t, -cos t))
        viewer = goal - 1.5 * np.array([-math.sin(theta), 0.0, -math.cos(theta)])
        if not env.sim.navgrids[0].is_navigable(viewer[None])[0]:
            continue
        obs = place(env, viewer, theta, start=False)
        cls = torch.from_numpy(env.sim.last_render.class_id[0].reshape(-1).astype(np.int64))
        on_goal = cls[agent.pixel_index] == 3
        cells, keep, m = valid_cells(agent, obs)
        hits = cells[keep & on_goal]
        assert len(hits) >= 5, f"heading {theta}: the goal is hardly projected"
        assert ((hits // m == expected[0]) & (hits % m == expected[1])).all(), (theta, hits)
        seen_from += 1
    assert seen_from >= 3


def test_the_written_map_covers_the_walls_in_view():
    """A room rendered from its middle: the cells written are wall cells of the oracle's
    occupancy map, and they cover most of the wall cells inside the field of view."""
    cfg, env, agent = build()
    (x0, z0, x1, z1) = west_room(env)
    start = np.array([x0 + 0.5 * (x1 - x0), 0.0, z0 + 0.5 * (z1 - z0)])
    heading = math.pi / 2  # facing the x = 0 wall
    obs = place(env, start, heading)
    starts = torch.ones(1, 1, dtype=torch.bool)
    with torch.no_grad():
        out = agent({k: v.unsqueeze(0) for k, v in obs.items()}, agent.initial_state(1), starts)
    written = out.state["map"][0].abs().sum(0) > 0
    rows, cols = torch.nonzero(written, as_tuple=True)
    assert len(rows) >= 4
    # Every written cell lies on the wall x in [0, t] (within one cell), seen from the start.
    cs = agent.cfg.map_cell_size
    c = agent.map_size // 2
    fwd = (c - rows).float() * cs  # metres ahead of the start = towards -x
    wall_x = start[0] - fwd.numpy()
    t = float(cfg.scene.wall_thickness)
    assert (np.abs(wall_x - t / 2) <= cs).all(), wall_x
    # ... and they span the wall inside the field of view (HFOV 79 deg at distance d).
    d = start[0] - t
    half_width = d * math.tan(math.radians(79 / 2))
    lateral = (cols - c).float().numpy() * cs
    span = lateral.max() - lateral.min()
    visible = min(z1 - z0 - 2 * t, 2 * half_width)
    assert span >= visible - 2 * cs, (span, visible)

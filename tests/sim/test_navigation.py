"""Tests of multion.sim.navigation on tiny hand-built box scenes."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import trimesh

from multion.sim.navigation import (
    NavGrid,
    NavigationConfig,
    forward_vectors,
    turn,
    validate_navigation_config,
)
from multion.sim.scene import Scene, SceneError

WALL_H = 2.5
WALL_T = 0.1


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2))


def _scene(boxes, scene_id="test/room") -> Scene:
    mesh = trimesh.util.concatenate(boxes)
    f = len(mesh.faces)
    return Scene(
        scene_id=scene_id,
        vertices=mesh.vertices,
        faces=mesh.faces,
        face_colors=np.zeros((f, 3)),
        face_patterns=np.zeros(f),
        face_pattern_scales=np.ones(f),
        floor_height=0.0,
    )


def _room(sx=4.0, sz=4.0, extra=(), floor=True):
    """Room with inner extent [-sx/2, sx/2] x [-sz/2, sz/2], floor top at y=0, four walls."""
    hx, hz, t = sx / 2, sz / 2, WALL_T
    boxes = [
        _box((-hx - t, 0, -hz - t), (-hx, WALL_H, hz + t)),
        _box((hx, 0, -hz - t), (hx + t, WALL_H, hz + t)),
        _box((-hx, 0, -hz - t), (hx, WALL_H, -hz)),
        _box((-hx, 0, hz), (hx, WALL_H, hz + t)),
    ]
    if floor:
        boxes.append(_box((-hx - t, -0.1, -hz - t), (hx + t, 0.0, hz + t)))
    return _scene(boxes + list(extra))


def _door_room():
    """8 x 4 m room split at x=0 by a wall with a 1 m doorway at z in [-0.5, 0.5]."""
    hz = 2.0
    wall = [
        _box((-WALL_T / 2, 0, -hz), (WALL_T / 2, WALL_H, -0.5)),
        _box((-WALL_T / 2, 0, 0.5), (WALL_T / 2, WALL_H, hz)),
    ]
    return _room(8.0, 4.0, extra=wall)


CFG = NavigationConfig()


@pytest.fixture(scope="module")
def empty_grid():
    return NavGrid.from_scene(_room(4.0, 4.0), CFG)


@pytest.fixture(scope="module")
def door_grid():
    return NavGrid.from_scene(_door_room(), CFG)


# -- config -----------------------------------------------------------------------------------
def test_coarse_cell_size_raises():
    with pytest.raises(ValueError, match="cell_size"):
        NavGrid.from_scene(_room(), NavigationConfig(cell_size=0.2))
    with pytest.raises(ValueError, match="turn_angle"):
        validate_navigation_config(NavigationConfig(turn_angle=180))
    with pytest.raises(ValueError, match="step_height"):
        validate_navigation_config(NavigationConfig(step_height=1.0))


# -- navigability -----------------------------------------------------------------------------
def test_room_interior_navigable_and_walls_eroded(empty_grid):
    g = empty_grid
    r = CFG.agent_radius
    assert g.is_navigable(np.array([[0, 0, 0], [1.5, 0, 1.5], [-1.7, 0, 0.0]])).all()
    # Centres closer than agent_radius to the inner wall face (x = 2) are not navigable.
    xs = np.arange(-2.3, 2.3, 0.01)
    pts = np.stack([xs, np.zeros_like(xs), np.zeros_like(xs)], -1)
    nav = g.is_navigable(pts)
    clearance = 2.0 - np.abs(xs)
    assert not nav[clearance < r].any()
    assert nav[(clearance > r + 2 * CFG.cell_size)].all()
    # Outside the room: nothing.
    assert not g.is_navigable(np.array([[2.3, 0, 0], [0, 0, -2.4], [10, 0, 10]])).any()
    # Every navigable centre keeps agent_radius of clearance to all four walls.
    rows, cols = np.nonzero(g.navigable)
    c = g.cell_to_world(rows, cols)
    assert (2.0 - np.abs(c[:, [0, 2]])).min() >= r - 1e-6
    assert np.allclose(c[:, 1], 0.0)


def test_coordinates_round_trip(empty_grid):
    g = empty_grid
    rows = np.array([0, 5, 17])
    cols = np.array([3, 9, 40])
    p = g.cell_to_world(rows, cols)
    r2, c2 = g.world_to_cell(p + 0.4 * g.cell_size)
    assert (r2 == rows).all() and (c2 == cols).all()
    # rows follow +z, columns +x
    r0, c0 = g.world_to_cell(np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1]]))
    assert c0[1] > c0[0] and r0[1] == r0[0] and r0[2] > r0[0] and c0[2] == c0[0]
    assert not g.in_bounds(np.array([-1, 0]), np.array([0, g.shape[1]])).any()


def test_furniture_box_blocks():
    g = NavGrid.from_scene(_room(extra=[_box((0.5, 0, 0.5), (1.0, 0.5, 1.0))]), CFG)
    assert not g.is_navigable(np.array([[0.75, 0, 0.75], [0.5, 0, 0.75], [0.75, 0, 1.05]])).any()
    assert g.is_navigable(np.array([[-0.75, 0, -0.75], [0.75, 0, 0.2]])).all()


def test_low_step_does_not_block():
    g = NavGrid.from_scene(_room(extra=[_box((-1, 0, -1), (1, 0.1, 1))]), CFG)
    # A 0.1 m platform is below step_height: its top counts as floor, its edge does not block.
    assert g.is_navigable(np.array([[0, 0, 0], [0.9, 0, 0.9]])).all()


def test_overhang_blocks_but_high_slab_does_not():
    table = _box((0.2, 0.7, 0.2), (1.2, 0.75, 1.2))
    g = NavGrid.from_scene(_room(extra=[table]), CFG)
    assert not g.is_navigable(np.array([[0.7, 0, 0.7], [0.3, 0, 1.1]])).any()
    assert g.is_navigable(np.array([[-0.7, 0, -0.7]])).all()
    slab = _box((-1.5, 2.0, -1.5), (1.5, 2.05, 1.5))
    g2 = NavGrid.from_scene(_room(extra=[slab]), CFG)
    assert g2.is_navigable(np.array([[0, 0, 0], [1, 0, -1], [-1.4, 0, 1.4]])).all()
    # A slab straddling the agent's head height blocks (the down ray starts inside it).
    g3 = NavGrid.from_scene(_room(extra=[_box((-0.5, 0.8, -0.5), (0.5, 0.95, 0.5))]), CFG)
    assert not g3.is_navigable(np.array([[0, 0, 0]])).any()


def test_thin_single_quad_wall_blocks():
    # A zero-thickness vertical quad across the room: vertical rays would miss it.
    v = np.array([[0.01, 0, -2.5], [0.01, 0, 2.5], [0.01, 2.5, 2.5], [0.01, 2.5, -2.5]], float)
    quad = trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]], process=False)
    g = NavGrid.from_scene(_room(extra=[quad]), CFG)
    assert not g.is_navigable(np.array([[0.0, 0, 0], [0.05, 0, 1.0], [-0.05, 0, -1.0]])).any()
    a, b = np.array([-1.0, 0, 0]), np.array([1.0, 0, 0])
    assert np.isinf(g.geodesic_distance(a, b))


def test_no_floor_raises():
    with pytest.raises(SceneError, match="test/room.*no navigable floor"):
        NavGrid.from_scene(_room(floor=False), CFG)


def test_wall_through_floor_is_blocked():
    # Walls that pierce the floor slab: a down ray from inside a wall hits the floor's top face.
    hx = 2.0
    boxes = [
        _box((-hx - 0.5, -0.1, -hx - 0.5), (hx + 0.5, 0.0, hx + 0.5)),
        _box((-0.15, -0.3, -hx), (0.15, WALL_H, hx)),
    ]
    g = NavGrid.from_scene(_scene(boxes), CFG)
    assert not g.is_navigable(np.array([[0.0, 0, 0], [0.1, 0, 1.0]])).any()
    assert g.is_navigable(np.array([[1.0, 0, 0], [-1.0, 0, 0]])).all()


def test_components(door_grid, empty_grid):
    assert empty_grid.components().max() == 1
    assert door_grid.components().max() == 1
    assert (door_grid.largest_component_mask() == door_grid.navigable).all()
    closed = NavGrid.from_scene(_room(6.0, 4.0, extra=[_box((-0.05, 0, -2), (0.05, WALL_H, 2))]), CFG)
    assert closed.components().max() == 2
    m = closed.largest_component_mask()
    assert m.sum() >= closed.navigable.sum() / 2 and m.sum() < closed.navigable.sum()


def test_sample_navigable(empty_grid):
    rng = np.random.default_rng(0)
    pts = empty_grid.sample_navigable(rng, 500)
    assert pts.shape == (500, 3)
    assert empty_grid.is_navigable(pts).all()
    mask = np.zeros(empty_grid.shape, bool)
    mask[: empty_grid.shape[0] // 2] = True
    pts = empty_grid.sample_navigable(rng, 100, mask=mask)
    r, _ = empty_grid.world_to_cell(pts)
    assert (r < empty_grid.shape[0] // 2).all()


# -- geodesics --------------------------------------------------------------------------------
def test_empty_room_geodesic_is_euclidean(empty_grid):
    g = empty_grid
    rng = np.random.default_rng(1)
    goals = g.sample_navigable(rng, 8)
    for goal in goals:
        field = g.geodesic_field(goal)
        pts = g.sample_navigable(rng, 200)
        geo = field.lookup(pts)
        euc = np.linalg.norm(pts - goal, axis=1)
        assert np.all(np.abs(geo - euc) <= g.cell_size), np.abs(geo - euc).max()
    assert field.distances.dtype == np.float32 and field.distances.shape == g.shape
    assert field.lookup(goal) <= 1e-6
    assert np.isinf(field.lookup(np.array([[2.05, 0, 0], [50, 0, 0]]))).all()


def test_geodesic_through_doorway(door_grid):
    g = door_grid
    a, b = np.array([-2.0, 0, 1.6]), np.array([2.0, 0, 1.6])
    geo = float(g.geodesic_distance(a, b))
    euc = float(np.linalg.norm(a - b))
    # Taut path: a -> around the door's upper jamb corners (x=+-0.05, z=0.5), kept the erosion
    # distance (agent_radius + one cell) away from them -> b.
    clear = CFG.agent_radius + CFG.cell_size
    c1, c2 = np.array([-0.05, 0, 0.5 - clear]), np.array([0.05, 0, 0.5 - clear])
    hand = np.linalg.norm(a - c1) + np.linalg.norm(c1 - c2) + np.linalg.norm(c2 - b)
    assert geo > euc + 0.5
    assert abs(geo - hand) <= 2 * CFG.cell_size, (geo, hand)
    # Aligned with the door: straight line through it.
    a2, b2 = np.array([-3.0, 0, 0.0]), np.array([3.0, 0, 0.0])
    assert abs(float(g.geodesic_distance(a2, b2)) - 6.0) <= CFG.cell_size
    # Vectorised lookup over several points equals per-point lookups.
    pts = np.stack([a, a2, b2])
    field = g.geodesic_field(b)
    assert np.allclose(field.lookup(pts), [field.lookup(p) for p in pts])
    # The scalar lookup gives exactly the same, off the grid included.
    rng = np.random.default_rng(0)
    more = np.concatenate([pts, rng.uniform(-8, 8, size=(200, 3))])
    assert np.array_equal(field.lookup(more), [field.lookup_xz(p[0], p[2]) for p in more])


def test_closed_room_unreachable_is_inf():
    g = NavGrid.from_scene(_room(6.0, 4.0, extra=[_box((-0.05, 0, -2), (0.05, WALL_H, 2))]), CFG)
    f = g.geodesic_field(np.array([-1.5, 0, 0]))
    assert np.isinf(f.lookup(np.array([1.5, 0, 0])))
    assert np.isfinite(f.lookup(np.array([-1.0, 0, 1.0])))
    assert np.isinf(f.distances[~g.navigable]).all()


def test_goal_off_navigable_raises(empty_grid):
    with pytest.raises(ValueError, match=r"\(2\.000, 0\.000, 0\.000\)"):
        empty_grid.geodesic_field(np.array([2.0, 0, 0]))


# -- motion -----------------------------------------------------------------------------------
def test_forward_vectors_and_turn():
    f = forward_vectors(np.array([0.0, math.pi / 2, math.pi, -math.pi / 2]))
    assert np.allclose(f, [[0, 0, -1], [-1, 0, 0], [0, 0, 1], [1, 0, 0]], atol=1e-12)
    h = turn(np.array([0.0, math.pi - 0.1, -math.pi + 0.1]), np.array([1, 1, -1]), 30.0)
    assert np.allclose(h[0], math.radians(30))
    assert np.all((h > -math.pi) & (h <= math.pi))
    assert np.allclose(h[1], math.pi - 0.1 + math.radians(30) - 2 * math.pi)
    assert np.allclose(turn(math.pi, 0, 30.0), math.pi)
    assert np.allclose(turn(math.radians(165), 1, 30.0), math.radians(-165))


def test_try_forward_free_and_blocked(empty_grid):
    g = empty_grid
    pos = np.array([[0.0, 0, 0], [0.0, 0, 0], [1.0, 0, 1.0], [0.0, 0, -1.7], [1.75, 0, 0]])
    heads = np.array([0.0, math.pi / 2, math.pi / 4, 0.0, -math.pi / 2])
    new, col = g.try_forward(pos, heads, CFG.forward_step)
    assert col.tolist() == [False, False, False, True, True]
    assert np.allclose(new[0], [0, 0, -0.25])
    assert np.allclose(new[1], [-0.25, 0, 0])
    assert np.allclose(np.linalg.norm(new[:3] - pos[:3], axis=1), 0.25)
    assert np.allclose(new[2], pos[2] + 0.25 * forward_vectors(math.pi / 4)[0])
    assert np.array_equal(new[3:], pos[3:])  # blocked: no sliding, no partial move


def test_try_forward_checks_whole_segment():
    # A thin pillar between start and end: both endpoints are navigable, the middle is not.
    pillar = _box((-0.02, 0, -0.62), (0.02, WALL_H, -0.58))
    g = NavGrid.from_scene(_room(extra=[pillar]), CFG)
    start, end = np.array([0.0, 0, 0.0]), np.array([0.0, 0, -1.2])
    assert g.is_navigable(np.stack([start, end])).all()
    new, col = g.try_forward(start[None], np.array([0.0]), 1.2)
    assert col[0] and np.array_equal(new[0], start)


def test_check_start(empty_grid):
    empty_grid.check_start(np.array([0.0, 0, 0]))
    with pytest.raises(ValueError, match=r"\(2\.050, 0\.000, 0\.500\).*nearest navigable point"):
        empty_grid.check_start(np.array([2.05, 0, 0.5]))
    with pytest.raises(ValueError, match="off the grid"):
        empty_grid.check_start(np.array([40.0, 0, 0]))


# -- timing (printed, not asserted) ------------------------------------------------------------
def test_timing_house_grid(capsys):
    # ~15 x 15 m "house": outer walls plus a few interior walls with doorways.
    # 3 x 3 rooms of 5 x 5 m, a 1 m doorway in the middle of every interior wall segment.
    walls = []
    ends = (-7.5, -5.5, -4.5, -0.5, 0.5, 4.5, 5.5, 7.5)
    for w in (-2.5, 2.5):
        for lo, hi in zip(ends[::2], ends[1::2]):
            walls.append(_box((w - 0.05, 0, lo), (w + 0.05, WALL_H, hi)))
            walls.append(_box((lo, 0, w - 0.05), (hi, WALL_H, w + 0.05)))
    scene = _room(15.0, 15.0, extra=walls)
    t0 = time.perf_counter()
    g = NavGrid.from_scene(scene, CFG)
    t1 = time.perf_counter()
    goal = g.sample_navigable(np.random.default_rng(0), 1, mask=g.largest_component_mask())[0]
    t1 = time.perf_counter()
    field = g.geodesic_field(goal)
    t2 = time.perf_counter()
    room10 = _room(10.0, 10.0)
    t3 = time.perf_counter()
    NavGrid.from_scene(room10, CFG)
    t4 = time.perf_counter()
    with capsys.disabled():
        print(
            f"\n[navigation] house grid {g.shape}: from_scene {1e3 * (t1 - t0):.0f} ms, "
            f"geodesic field {1e3 * (t2 - t1):.0f} ms; 10x10 m room from_scene {1e3 * (t4 - t3):.0f} ms"
        )
    assert g.components().max() == 1  # every room reachable through its doorway
    assert np.isfinite(field.distances[g.navigable]).all()


def test_one_wrap_angle_with_either_end_closed():
    """Headings wrap to (-pi, pi], the compass to [-pi, pi): the same values as the formulas each
    used before they shared one function, and each end where it says."""
    from multion.sim.navigation import wrap_angle

    a = np.concatenate([np.random.default_rng(0).uniform(-20, 20, 1000), [math.pi, -math.pi, 3 * math.pi, 0.0]])
    assert np.array_equal(wrap_angle(a), np.pi - np.mod(np.pi - a, 2.0 * np.pi))
    assert np.array_equal(wrap_angle(a, closed="lower"), (a + np.pi) % (2 * np.pi) - np.pi)
    assert wrap_angle(math.pi) == math.pi and wrap_angle(-math.pi) == math.pi
    assert wrap_angle(math.pi, closed="lower") == -math.pi and wrap_angle(-math.pi, closed="lower") == -math.pi
    with pytest.raises(ValueError, match=r"closed='both' is invalid; valid: upper"):
        wrap_angle(0.0, closed="both")

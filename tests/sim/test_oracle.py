"""Tests of multion.sim.task.oracle on NavGrids built directly from hand-drawn arrays (no meshes)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from multion.sim.navigation import NavGrid
from multion.sim.scene import GoalObject
from multion.sim.task.labels import direction_bin_angle, direction_labels
from multion.sim.task.oracle import (
    OCC_FREE,
    OCC_OBSTACLE,
    OCC_OUTSIDE,
    OracleMapConfig,
    OracleMaps,
    num_distance_bins,
)

CS = 0.8  # coarse cell
S = 50
C = S // 2


def _grid(h, w, fcs=0.05, walls=(), navigable_off=(), scene_id="test/room") -> NavGrid:
    """NavGrid of an h x w fine-cell room at the origin, border cells blocked; ``walls`` are
    (r0, r1, c0, c1) fine-cell slices drawn as non-free; ``navigable_off`` slices are free but
    not navigable (as erosion would leave them)."""
    free = np.ones((h, w), dtype=bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    for r0, r1, c0, c1 in walls:
        free[r0:r1, c0:c1] = False
    nav = free.copy()
    for r0, r1, c0, c1 in navigable_off:
        nav[r0:r1, c0:c1] = False
    return NavGrid(nav, origin=(0.0, 0.0), cell_size=fcs, floor_height=0.0, scene_id=scene_id, free=free)


def _pose(maps, scene, row, col):
    return maps.coarse_cell_to_world(scene, row, col)[0]


# -- config ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "key,value",
    [
        ("cell_size", 0.0),
        ("crop_size", 2),
        ("fov", 0.0),
        ("fov", 361.0),
        ("view_range", -1.0),
        ("num_direction_bins", 1),
        ("object_cells", 0),
        ("object_cells", 2),
        ("object_cells", -1),
        ("object_cells", 1.0),
        ("object_cells", True),
        ("direction_bins_centered", "yes"),
        ("see_through_walls", 1),
    ],
)
def test_config_validation_names_the_key(key, value):
    cfg = OracleMapConfig(**{key: value})
    with pytest.raises(ValueError, match=key) as err:
        OracleMaps(cfg, [_grid(40, 40)], 1)
    assert repr(value) in str(err.value)


def test_config_validation_says_what_is_valid():
    with pytest.raises(ValueError, match=r"object_cells must be an odd integer >= 1 .*1, 3, 5.*got 4"):
        OracleMaps(OracleMapConfig(object_cells=4), [_grid(40, 40)], 1)
    with pytest.raises(
        ValueError, match=r"num_direction_bins must be divisible by 4 with direction_bins_centered.*got 10"
    ):
        OracleMaps(OracleMapConfig(direction_bins_centered=True, num_direction_bins=10), [_grid(40, 40)], 1)
    OracleMaps(OracleMapConfig(object_cells=3, direction_bins_centered=True, num_direction_bins=8), [_grid(40, 40)], 1)


def test_coarse_cell_finer_than_navgrid_is_refused():
    with pytest.raises(ValueError, match="cell_size"):
        OracleMaps(OracleMapConfig(cell_size=0.04), [_grid(40, 40)], 1)


def test_num_distance_bins_covers_the_diagonal():
    assert num_distance_bins(50) == 36
    assert num_distance_bins(3) == 2
    assert num_distance_bins(51) == 36


# -- coarse map ----------------------------------------------------------------------------------
def test_occupancy_matches_hand_drawn_walls_and_uses_free_not_navigable():
    # 400 x 410 fine cells of 0.05 m: 16 x 16 fine cells per coarse cell, 25 x 26 coarse cells
    # (the last coarse column covers only 10 fine columns).
    walls = [
        (16 * 5, 16 * 6, 16 * 3, 16 * 8),  # a full coarse row of cells (5, 3..7)
        (16 * 10, 16 * 10 + 4, 16 * 2, 16 * 4),  # a quarter of cells (10, 2..3): stays free
        (16 * 12, 16 * 12 + 8, 16 * 2, 16 * 3),  # exactly half of cell (12, 2): free (>= half free)
        (16 * 14, 16 * 14 + 9, 16 * 2, 16 * 3),  # 9/16 of cell (14, 2): obstacle
        (16 * 20, 16 * 21, 16 * 25, 410),  # the partial last column, cell (20, 25)
    ]
    grid = _grid(400, 410, walls=walls, navigable_off=[(16 * 8, 16 * 9, 16 * 8, 16 * 12)])
    maps = OracleMaps(OracleMapConfig(), [grid], 1)
    occ = maps.global_maps(0)["occupancy"]
    assert occ.shape == (25, 26)
    expected = np.full((25, 26), OCC_FREE, dtype=np.uint8)
    expected[5, 3:8] = OCC_OBSTACLE
    expected[14, 2] = OCC_OBSTACLE
    expected[20, 25] = OCC_OBSTACLE
    # The blocked border of the fine grid is 1 of 16 fine rows: the border cells stay free.
    np.testing.assert_array_equal(occ, expected)
    assert maps.global_maps(0)["cell_size"] == CS
    # Coarse cell (0, 0) has its lower edges on the fine grid's lower edges.
    np.testing.assert_allclose(maps.global_maps(0)["origin"], [-0.025 + 0.4, -0.025 + 0.4])

    # Beyond the map the crop reads 0 (outside), never free or obstacle.
    maps.reset(0, 0, [], _pose(maps, 0, 1, 1), 0.0)
    crop = maps.egocentric(_pose(maps, 0, 1, 1)[None], np.zeros(1))
    assert crop["occupancy"][0, C, C] == OCC_FREE
    assert crop["occupancy"][0, C - 2, C] == OCC_OUTSIDE  # two cells ahead (-z): row -1
    assert crop["occupancy"][0, C, C - 2] == OCC_OUTSIDE  # two cells left (-x): col -1
    assert crop["occupancy"][0, C + 4, C + 2] == OCC_OBSTACLE  # behind / right: row 5, col 3, the wall
    assert crop["occupancy"][0, C + 4, C + 1] == OCC_FREE  # row 5, col 2


def test_objects_land_in_the_coarse_cell_of_their_centre():
    grid = _grid(400, 400)
    maps = OracleMaps(OracleMapConfig(), [grid], 2)
    # x = 10.1 -> col floor((10.1 + 0.025) / 0.8) = 12; z = 12.9 -> row floor(12.925 / 0.8) = 16.
    objs = [GoalObject(3, (10.1, 0.0, 12.9)), GoalObject(0, (0.5, 0.0, 0.5)), GoalObject(7, (19.9, 0.0, 0.1))]
    maps.reset(1, 0, objs, (10.0, 0.0, 10.0), 0.0)
    o = maps.global_objects(1)
    assert o[16, 12] == 4
    assert o[0, 0] == 1
    assert o[0, 24] == 8
    assert np.count_nonzero(o) == 3
    assert np.count_nonzero(maps.objects[0]) == 0  # the other env is untouched
    with pytest.raises(ValueError, match="outside the map"):
        maps.reset(0, 0, [GoalObject(1, (30.0, 0.0, 1.0))], (10.0, 0.0, 10.0), 0.0)
    # A new episode clears the previous objects.
    maps.reset(1, 0, [GoalObject(2, (0.5, 0.0, 0.5))], (10.0, 0.0, 10.0), 0.0)
    assert np.count_nonzero(maps.global_objects(1)) == 1


# -- egocentric crops ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "heading_deg,obj_cell",
    [(0.0, (8, 12)), (90.0, (12, 8)), (180.0, (16, 12)), (-90.0, (12, 16))],
)
def test_object_four_cells_ahead_is_at_the_top_of_the_crop(heading_deg, obj_cell):
    grid = _grid(200, 200, fcs=0.1)  # 20 x 20 m, 25 x 25 coarse cells
    maps = OracleMaps(OracleMapConfig(), [grid], 1)
    agent = _pose(maps, 0, 12, 12)
    obj = _pose(maps, 0, *obj_cell)
    h = math.radians(heading_deg)
    maps.reset(0, 0, [GoalObject(5, obj)], agent, h)
    crop = maps.egocentric(agent[None], np.array([h]))
    assert np.argwhere(crop["objects"][0] == 6).tolist() == [[C - 4, C]]
    # Heading 0 looks along -z: an object four cells ahead is four rows up the world grid.
    lab = maps.labels(agent[None], np.array([h]), np.array([5]))
    assert lab["observed"][0] == 1 and lab["direction"][0] == 0 and lab["distance"][0] == 4


def test_crop_rotates_with_the_heading():
    grid = _grid(200, 200, fcs=0.1)
    maps = OracleMaps(OracleMapConfig(), [grid], 1)
    agent = _pose(maps, 0, 12, 12)
    west = _pose(maps, 0, 12, 9)  # 3 cells towards -x
    north = _pose(maps, 0, 8, 12)  # 4 cells towards -z
    maps.reset(0, 0, [GoalObject(0, west), GoalObject(1, north)], agent, 0.0)
    crop0 = maps.egocentric(agent[None], np.array([0.0]))["objects"][0]
    assert np.argwhere(crop0 == 1).tolist() == [[C, C - 3]]  # heading 0: -x is on the left
    assert np.argwhere(crop0 == 2).tolist() == [[C - 4, C]]
    crop90 = maps.egocentric(agent[None], np.array([math.pi / 2]))["objects"][0]
    assert np.argwhere(crop90 == 1).tolist() == [[C - 3, C]]  # facing -x: now ahead
    assert np.argwhere(crop90 == 2).tolist() == [[C, C + 4]]  # -z is now on the right
    # Occupancy crops are heading-up too: the room's edge (20 m) is outside beyond 12.5 cells.
    occ = maps.egocentric(agent[None], np.array([0.0]))["occupancy"][0]
    assert occ[C, C] == OCC_FREE and occ[0, 0] == OCC_OUTSIDE and occ[C - 12, C] == OCC_FREE


# -- seen mask -----------------------------------------------------------------------------------
def _seen_setup(cfg=None, walls=()):
    grid = _grid(400, 400, walls=walls)  # 20 x 20 m of 0.05 m cells, coarse 25 x 25
    maps = OracleMaps(cfg or OracleMapConfig(), [grid], 1)
    agent = _pose(maps, 0, 20, 12)
    maps.reset(0, 0, [], agent, 0.0)
    return maps, agent


def _cell_at(maps, agent, ahead_m, left_m):
    p = agent + np.array([-left_m, 0.0, -ahead_m])  # heading 0: forward -z, left -x
    r, c = maps.coarse_world_to_cell(0, p[None])
    return int(r[0]), int(c[0])


def test_seen_range_and_cone():
    maps, agent = _seen_setup()
    seen = maps.global_seen(0)
    assert seen[20, 12]  # the agent's own cell
    assert seen[_cell_at(maps, agent, 5.0, 0.0)]  # 4.8 m ahead
    assert not seen[_cell_at(maps, agent, 7.0, 0.0)]  # 7.2 m ahead
    assert seen[20 - 4, 12 + 2]  # 26.6 deg off-axis, 3.6 m
    assert not seen[20 - 4, 12 + 4]  # 45 deg off-axis (outside the +-40 deg cone)
    assert not seen[20 - 4, 12 - 4]
    assert not seen[20 + 3, 12]  # behind
    assert not seen[20, 12 + 3]  # 90 deg to the right
    # A full circle sees behind too.
    maps360, _ = _seen_setup(OracleMapConfig(fov=360.0))
    assert maps360.global_seen(0)[20 + 3, 12] and maps360.global_seen(0)[20 - 4, 12 + 4]


def test_walls_block_the_view_unless_see_through_walls():
    # The agent's centre is at z = 16.375; a 0.2 m wall across the room at z in [13.875, 14.075]
    # (fine rows 278..281), i.e. 2.3..2.5 m ahead.
    walls = [(278, 282, 0, 400)]
    maps, agent = _seen_setup(walls=walls)
    seen = maps.global_seen(0)
    assert maps.global_maps(0)["occupancy"][17, 12] == OCC_FREE  # 4 of 16 fine rows are wall
    assert seen[18, 12]  # 1.6 m ahead, in front of the wall
    assert seen[17, 12]  # centre 2.4 m ahead lies inside the wall: seen from its free side
    assert not seen[16, 12]  # 3.2 m ahead: the checked segment [0, 2.8] crosses the wall
    assert not seen[14, 12]  # 4.8 m ahead
    assert not seen[15, 13]
    xray, _ = _seen_setup(OracleMapConfig(see_through_walls=True), walls=walls)
    s2 = xray.global_seen(0)
    assert s2[16, 12] and s2[14, 12] and s2[15, 13]
    # Without walls the two rules agree exactly.
    a, _ = _seen_setup()
    b, _ = _seen_setup(OracleMapConfig(see_through_walls=True))
    np.testing.assert_array_equal(a.global_seen(0), b.global_seen(0))


def test_seen_accumulates_and_resets():
    maps, agent = _seen_setup()
    ahead = maps.global_seen(0).copy()
    assert not ahead[23, 12]
    maps.update_seen(agent[None], np.array([math.pi]))  # turn around
    both = maps.global_seen(0)
    assert both[23, 12] and both[16, 12]
    assert (both | ahead).sum() == both.sum()  # nothing forgotten
    maps.reset(0, 0, [], agent, math.pi)
    fresh = maps.global_seen(0)
    assert fresh[23, 12] and not fresh[16, 12]


def test_update_seen_on_a_subset_of_envs():
    grid = _grid(400, 400)
    maps = OracleMaps(OracleMapConfig(), [grid], 2)
    agent = _pose(maps, 0, 20, 12)
    for e in range(2):
        maps.reset(e, 0, [], agent, 0.0)
    before = maps.seen[0].copy()
    maps.update_seen(agent[None], np.array([math.pi]), envs=[1])
    np.testing.assert_array_equal(maps.seen[0], before)
    assert maps.global_seen(1)[23, 12] and not maps.global_seen(0)[23, 12]


# -- labels --------------------------------------------------------------------------------------
def _label_maps(n):
    """n envs in a 44 x 44 m room (coarse 55 x 55), agent at coarse (27, 27): the 50 x 50 crop
    lies inside the map."""
    grid = _grid(220, 220, fcs=0.2)
    maps = OracleMaps(OracleMapConfig(), [grid], n)
    return maps, _pose(maps, 0, 27, 27)


def _place(maps, agent, env, targets, see_all=True):
    """Reset ``env`` with objects at crop offsets (x right, y ahead, class) for heading 0."""
    objs = [GoalObject(k, _pose(maps, 0, 27 - y, 27 + x)) for x, y, k in targets]
    maps.reset(env, 0, objs, agent, 0.0)
    if see_all:
        maps.seen[env] = True


def _labels(maps, agent, target):
    n = maps.num_envs
    return maps.labels(np.repeat(agent[None], n, 0), np.zeros(n), np.full(n, target))


def test_cardinal_directions():
    maps, agent = _label_maps(4)
    for e, (x, y) in enumerate([(0, 5), (-5, 0), (0, -5), (5, 0)]):
        _place(maps, agent, e, [(x, y, 2)])
    lab = _labels(maps, agent, 2)
    assert lab["observed"].tolist() == [1, 1, 1, 1]
    assert lab["direction"].tolist() == [0, 3, 6, 9]  # ahead, left, behind, right
    assert lab["distance"].tolist() == [5, 5, 5, 5]
    assert lab["direction"].dtype == np.int64 and lab["distance"].dtype == np.int64


def test_every_direction_bin_edge():
    # For each edge k * 30 deg (counter-clockwise from ahead), the crop cells closest to it on
    # either side (0.07 to 2.4 degrees away): just above -> bin k, just below -> bin k - 1 (mod 12).
    xs, ys = np.meshgrid(np.arange(-24, 25), np.arange(-24, 25), indexing="ij")
    phi = np.degrees(np.arctan2(-xs, ys)) % 360.0
    cases = []
    for k in range(12):
        delta = (phi - 30.0 * k + 180.0) % 360.0 - 180.0
        for sign, expect in ((1, k), (-1, (k - 1) % 12)):
            d = np.where(sign * delta > 1e-9, sign * delta, np.inf)
            i = np.unravel_index(np.argmin(d), d.shape)
            assert 0 < d[i] < 2.5, "need a cell within 2.5 degrees of the edge"
            cases.append((int(xs[i]), int(ys[i]), expect))
    maps, agent = _label_maps(len(cases))
    for e, (x, y, _) in enumerate(cases):
        _place(maps, agent, e, [(x, y, 4)])
    lab = _labels(maps, agent, 4)
    assert lab["direction"].tolist() == [exp for _, _, exp in cases]


def test_distance_bins():
    maps, agent = _label_maps(4)
    _place(maps, agent, 0, [(0, 7, 1)])
    _place(maps, agent, 1, [(-C, C, 1)])  # crop (0, 0): 35.36 cells
    _place(maps, agent, 2, [(C - 1, -(C - 1), 1)])  # crop (S - 1, S - 1): 33.9 cells
    _place(maps, agent, 3, [(3, 4, 1)])
    lab = _labels(maps, agent, 1)
    assert lab["distance"].tolist() == [7, 35, 33, 5]
    assert lab["distance"].max() < maps.num_distance_bins == 36
    assert lab["direction"].tolist()[:3] == [0, 1, 7]  # 45 deg left; 135 deg right = 225 deg
    assert lab["oracle_ego_map"][1, 0, 0] == 3  # seen, class 1: 2 + 1


def test_unseen_target_and_other_classes():
    maps, agent = _label_maps(4)
    _place(maps, agent, 0, [(0, -5, 1)], see_all=False)  # behind: never in view
    _place(maps, agent, 1, [(0, 5, 1)], see_all=False)  # ahead, 4 m: seen by reset's view
    _place(maps, agent, 2, [(0, 5, 2)])  # another class, seen
    _place(maps, agent, 3, [(0, 5, 2), (-5, 0, 1)])  # both seen: only class 1 counts
    lab = _labels(maps, agent, 1)
    assert lab["observed"].tolist() == [0, 1, 0, 1]
    assert lab["direction"].tolist() == [-1, 0, -1, 3]
    assert lab["distance"].tolist() == [-1, 5, -1, 5]
    # OracleMap sees every object, OracleEgoMap only the seen ones.
    assert lab["oracle_map"].shape == (4, S, S, 2) and lab["oracle_map"].dtype == np.uint8
    assert lab["oracle_map"][0, C + 5, C, 1] == 2 and lab["oracle_ego_map"][0, C + 5, C] == 0
    assert lab["oracle_ego_map"][1, C - 5, C] == 3  # seen, class 1: 2 + 1
    assert lab["oracle_ego_map"][1, C, C] == 1  # seen and empty (the agent's own cell)
    np.testing.assert_array_equal(lab["oracle_map"][..., 0], lab["occupancy"])
    # No target (negative class) is never observed, even though class-0 cells would match "0 + 1".
    none = maps.labels(np.repeat(agent[None], 4, 0), np.zeros(4), np.full(4, -1))
    assert none["observed"].tolist() == [0, 0, 0, 0]


def test_mean_of_the_visible_target_cells():
    maps, agent = _label_maps(2)
    _place(maps, agent, 0, [(-3, 4, 6), (3, 4, 6)])  # alone: bins 1 and 11, distance 5
    _place(maps, agent, 1, [(-3, 4, 6), (3, 4, 6), (0, -6, 6)])
    maps.seen[1, 27 + 6, 27] = False  # the third target is not seen: it does not count
    lab = _labels(maps, agent, 6)
    assert lab["direction"].tolist() == [0, 0]
    assert lab["distance"].tolist() == [4, 4]
    maps.seen[1, 27 + 6, 27] = True  # mean (0, 2/3): distance 0
    lab = _labels(maps, agent, 6)
    assert lab["direction"][1] == 0 and lab["distance"][1] == 0


# -- OracleEgoMap codes and object blocks, on a hand-built seen mask ------------------------------
# A 7 x 7 crop (c = 3) at coarse (27, 27), heading 0: crop cell (i, j) is map cell (24 + i, 24 + j).
# Objects, in goal order: A class 2 at (x, y) = (1, 2) -> crop (1, 4); B class 5 at (2, 0) ->
# crop (3, 5); C class 7 at (0, -2) -> crop (5, 3).
_SEEN7 = np.array(
    [[int(ch) for ch in row] for row in ["0011100", "0111110", "1111111", "0111110", "0011100", "0000000", "0000000"]],
    dtype=bool,
)
_OBJECTS7 = {  # expected object channel (0 none, 1 + class id)
    1: [
        [0, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 3, 0, 0],
        [0, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, 6, 0],
        [0, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, 8, 0, 0, 0],
        [0, 0, 0, 0, 0, 0, 0],
    ],
    # 3 x 3 blocks; B overwrites A at (2, 4), (2, 5); C overwrites B at (4, 4): later goals win.
    3: [
        [0, 0, 0, 3, 3, 3, 0],
        [0, 0, 0, 3, 3, 3, 0],
        [0, 0, 0, 3, 6, 6, 6],
        [0, 0, 0, 0, 6, 6, 6],
        [0, 0, 8, 8, 8, 6, 6],
        [0, 0, 8, 8, 8, 0, 0],
        [0, 0, 8, 8, 8, 0, 0],
    ],
}
_EGO7 = {  # expected oracle_ego_map: 0 never seen, 1 seen and empty, 2 + class id
    1: [
        [0, 0, 1, 1, 1, 0, 0],
        [0, 1, 1, 1, 4, 1, 0],
        [1, 1, 1, 1, 1, 1, 1],
        [0, 1, 1, 1, 1, 7, 0],
        [0, 0, 1, 1, 1, 0, 0],
        [0, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, 0, 0],
    ],
    3: [
        [0, 0, 1, 4, 4, 0, 0],
        [0, 1, 1, 4, 4, 4, 0],
        [1, 1, 1, 4, 7, 7, 7],
        [0, 1, 1, 1, 7, 7, 0],
        [0, 0, 9, 9, 9, 0, 0],
        [0, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, 0, 0],
    ],
}


def _ego7(object_cells, centered=False, targets=(2, 5, 7)):
    grid = _grid(220, 220, fcs=0.2)
    cfg = OracleMapConfig(crop_size=7, object_cells=object_cells, direction_bins_centered=centered)
    n = len(targets)
    maps = OracleMaps(cfg, [grid], n)
    agent = _pose(maps, 0, 27, 27)
    objs = [GoalObject(k, _pose(maps, 0, 27 - y, 27 + x)) for x, y, k in [(1, 2, 2), (2, 0, 5), (0, -2, 7)]]
    for e in range(n):
        maps.reset(e, 0, objs, agent, 0.0)
        maps.seen[e] = False
        maps.seen[e, 24:31, 24:31] = _SEEN7
    return maps.labels(np.repeat(agent[None], n, 0), np.zeros(n), np.array(targets))


@pytest.mark.parametrize("object_cells", [1, 3])
def test_ego_map_codes_and_object_blocks_hand_computed(object_cells):
    lab = _ego7(object_cells)
    for e in range(3):
        np.testing.assert_array_equal(lab["seen"][e], _SEEN7)
        np.testing.assert_array_equal(lab["objects"][e], _OBJECTS7[object_cells])
        np.testing.assert_array_equal(lab["oracle_map"][e, ..., 1], _OBJECTS7[object_cells])  # OracleMap: unmasked
        np.testing.assert_array_equal(lab["oracle_ego_map"][e], _EGO7[object_cells])
    assert lab["oracle_ego_map"].dtype == np.uint8


def test_ego_map_tells_unseen_from_seen_and_empty():
    # The old code gave 0 to both; the reference (mapCache + 1, then the fog mask) gives 0 / 1.
    lab = _ego7(1)
    ego, seen, objects = lab["oracle_ego_map"][0], lab["seen"][0], lab["objects"][0]
    assert ego[3, 3] == 1 and ego[2, 0] == 1  # seen, no object
    assert ego[6, 0] == 0 and ego[5, 3] == 0  # never seen (C's own cell included)
    np.testing.assert_array_equal(ego == 0, ~seen)
    np.testing.assert_array_equal(ego == 1, seen & (objects == 0))
    assert set(np.unique(ego).tolist()) == {0, 1, 4, 7}


@pytest.mark.parametrize(
    "object_cells,centered,expected",
    [
        # A: ocs 1 -> its cell (1, 4), (x, y) = (1, 2); ocs 3 -> 6 visible cells, mean (5/6, 11/3),
        # (x, y) = (2/3, 13/6). B: ocs 1 -> (2, 0); ocs 3 -> 5 visible cells, mean (2.4, 4.8),
        # (x, y) = (1.8, 0.6). C: ocs 1 -> unseen; ocs 3 -> its block's row 4, (x, y) = (0, -1).
        (1, False, {"observed": [1, 1, 0], "direction": [11, 9, -1], "distance": [2, 2, -1]}),
        (1, True, {"observed": [1, 1, 0], "direction": [7, 5, -1], "distance": [2, 2, -1]}),
        (3, False, {"observed": [1, 1, 1], "direction": [11, 9, 6], "distance": [2, 1, 1]}),
        (3, True, {"observed": [1, 1, 1], "direction": [7, 6, 2], "distance": [2, 1, 1]}),
    ],
)
def test_labels_from_the_visible_cells_of_object_blocks(object_cells, centered, expected):
    lab = _ego7(object_cells, centered)
    for key, val in expected.items():
        assert lab[key].tolist() == val, key


def test_object_blocks_on_the_global_map_clip_at_its_border_and_later_goals_win():
    grid = _grid(400, 400)  # coarse 25 x 25
    maps = OracleMaps(OracleMapConfig(object_cells=5), [grid], 1)
    objs = [
        GoalObject(0, _pose(maps, 0, 0, 1)),
        GoalObject(3, _pose(maps, 0, 3, 3)),
        GoalObject(7, _pose(maps, 0, 24, 24)),
    ]
    maps.reset(0, 0, objs, _pose(maps, 0, 12, 12), 0.0)
    expected = np.zeros((25, 25), np.uint8)
    expected[0:3, 0:4] = 1  # rows -2..2, cols -1..3 clipped to the map
    expected[1:6, 1:6] = 4  # the later goal overwrites the earlier one's overlap
    expected[22:25, 22:25] = 8
    np.testing.assert_array_equal(maps.global_objects(0), expected)


# -- direction bins: bin 0 starting ahead vs the reference's centred bins ------------------------
@pytest.mark.parametrize(
    "x,y,edge_first,centred",
    [
        (0, 5, 0, 8),  # straight ahead: an edge of the first binning (counts in 0), a centre of the reference's
        (-5, 0, 3, 11),  # left
        (0, -5, 6, 2),  # behind
        (5, 0, 9, 5),  # right
        (-1, 20, 0, 8),  # 2.9 deg left of ahead
        (1, 20, 11, 8),  # 2.9 deg right of ahead
        (-3, 3, 1, 10),  # ahead-left diagonal: on a reference edge (315 deg), counts in the upper bin
        (-3, -3, 4, 1),  # behind-left: reference 45 deg, an edge
        (3, -3, 7, 4),  # behind-right: reference 135 deg, an edge
        (3, 3, 10, 7),  # ahead-right: reference 225 deg, an edge
        (-4, -1, 3, 11),  # reference 14.04 deg (15 deg from left towards behind is the edge): floor 14 -> bin 11
        (-11, -3, 3, 0),  # reference 15.26 deg: floor 15 -> bin 0
        (0, 0, 0, 11),  # on the agent's cell: angle 0 (the reference masks it to 0 -> bin 11)
    ],
)
def test_direction_bins_hand_computed(x, y, edge_first, centred):
    for flag, expected in ((False, edge_first), (True, centred)):
        grid = _grid(220, 220, fcs=0.2)
        maps = OracleMaps(OracleMapConfig(direction_bins_centered=flag), [grid], 1)
        agent = _pose(maps, 0, 27, 27)
        _place(maps, agent, 0, [(x, y, 3)])
        assert _labels(maps, agent, 3)["direction"].tolist() == [expected], flag


def test_centred_bins_are_the_reference_formula_on_every_crop_cell():
    # The reference's crop is ours turned 180 degrees: its offsets (i - 25, j - 25) are our
    # (c - i, c - j), and its label ((floor(deg) - 15) mod 360) // 30 with deg = -atan2 of them.
    # Written here in our own frame instead: angle counter-clockwise from ahead, minus 90 degrees.
    ii, jj = np.meshgrid(np.arange(S), np.arange(S), indexing="ij")
    x, y = (jj - C).ravel(), (C - ii).ravel()
    ours = np.degrees(np.arctan2(-x, y)) % 360.0  # 0 ahead, 90 left
    expected = np.floor((np.floor(ours - 90.0) % 360.0 - 15.0) % 360.0 / 30.0).astype(int)
    expected[(x == 0) & (y == 0)] = 11
    got = direction_labels(ii.ravel(), jj.ravel(), C, 12, True)
    np.testing.assert_array_equal(got, expected)
    assert np.bincount(got, minlength=12).min() > 150  # every bin used


@pytest.mark.parametrize("centered", [False, True])
@pytest.mark.parametrize("k", [4, 8, 12])
def test_direction_bin_angle_inverts_the_labels(centered, k):
    for b in range(k):
        a = direction_bin_angle(b, k, centered)
        x, y = -20.0 * math.sin(a), 20.0 * math.cos(a)  # counter-clockwise from ahead: left is -x
        assert direction_labels(np.array([C - y]), np.array([C + x]), C, k, centered).tolist() == [b]
    assert direction_bin_angle(8, 12, True) == pytest.approx(0.0, abs=1e-12)  # the reference's ahead bin


# -- batching ------------------------------------------------------------------------------------
def _two_scenes():
    a = _grid(300, 300, walls=[(140, 146, 0, 200), (60, 200, 220, 226)], scene_id="a")
    b = _grid(260, 340, fcs=0.04, walls=[(100, 106, 80, 340)], scene_id="b")
    return [a, b]


def test_batch_matches_single_envs():
    scenes = _two_scenes()
    cfg = OracleMapConfig(crop_size=31)
    rng = np.random.default_rng(0)
    env_scene = [0, 1, 0]
    batch = OracleMaps(cfg, scenes, 3)
    singles = [OracleMaps(cfg, [scenes[s]], 1) for s in env_scene]
    targets = np.array([1, 4, 1])
    poses = []
    for e, s in enumerate(env_scene):
        objs = [GoalObject(k, scenes[s].sample_navigable(rng, 1)[0]) for k in (1, 4, 6)]
        p0 = scenes[s].sample_navigable(rng, 1)[0]
        batch.reset(e, s, objs, p0, 0.3 * e)
        singles[e].reset(0, 0, objs, p0, 0.3 * e)
        poses.append(objs)
    for step in range(6):
        pos = np.stack([scenes[s].sample_navigable(rng, 1)[0] for s in env_scene])
        head = rng.uniform(-np.pi, np.pi, 3)
        out = batch.step_outputs(pos, head, targets)
        for e in range(3):
            ref = singles[e].step_outputs(pos[e : e + 1], head[e : e + 1], targets[e : e + 1])
            for key, val in ref.items():
                np.testing.assert_array_equal(out[key][e], val[0], err_msg=f"{key} env {e} step {step}")
            np.testing.assert_array_equal(batch.global_seen(e), singles[e].global_seen(0))
    assert any(batch.global_seen(e).sum() > 10 for e in range(3))


def test_labels_before_reset_is_a_clear_error():
    maps = OracleMaps(OracleMapConfig(), _two_scenes(), 2)
    with pytest.raises(ValueError, match="reset"):
        maps.labels(np.zeros((2, 3)), np.zeros(2), np.zeros(2, dtype=int))


# -- timing --------------------------------------------------------------------------------------
def test_timing_update_seen_and_labels_16_envs():
    grid = _grid(300, 300, walls=[(150, 154, 0, 220), (0, 120, 100, 104)])  # 15 x 15 m
    n = 16
    maps = OracleMaps(OracleMapConfig(), [grid], n)
    rng = np.random.default_rng(1)
    for e in range(n):
        objs = [GoalObject(k, grid.sample_navigable(rng, 1)[0]) for k in (0, 3, 5)]
        maps.reset(e, 0, objs, grid.sample_navigable(rng, 1)[0], 0.0)
    steps = 20
    poses = [(grid.sample_navigable(rng, n), rng.uniform(-np.pi, np.pi, n)) for _ in range(steps)]
    t_seen = t_lab = 0.0
    for pos, head in poses:
        t0 = time.perf_counter()
        maps.update_seen(pos, head)
        t1 = time.perf_counter()
        maps.labels(pos, head, np.zeros(n, dtype=int))
        t2 = time.perf_counter()
        t_seen += t1 - t0
        t_lab += t2 - t1
    print(
        f"\noracle maps, N={n}, 300x300 fine grid: update_seen {1e3 * t_seen / steps:.2f} ms, "
        f"labels {1e3 * t_lab / steps:.2f} ms per step"
    )


def test_crop_kernel_equals_the_numpy_reference():
    """Crops: the jitted kernel gives exactly the vectorised numpy result on random poses in rooms
    with random walls, from off-map poses and headings of every kind (the line of sight is
    compared through the seen mask, below)."""
    rng = np.random.default_rng(7)
    walls = [
        tuple(int(v) for v in (r, r + rng.integers(2, 40), c, c + rng.integers(2, 40)))
        for r, c in rng.integers(10, 360, size=(25, 2))
    ]
    grids = [_grid(400, 400, walls=walls), _grid(300, 420, walls=walls[:10], scene_id="test/other")]
    maps = OracleMaps(OracleMapConfig(), grids, 6)
    for env in range(6):
        scene = env % 2
        objs = [
            GoalObject(int(k), _pose(maps, scene, int(rng.integers(2, 18)), int(rng.integers(2, 18))))
            for k in rng.choice(8, 3, replace=False)
        ]
        maps.reset(env, scene, objs, _pose(maps, scene, 10, 10), float(rng.uniform(-np.pi, np.pi)))
    for _ in range(20):
        pos = np.stack([_pose(maps, e % 2, int(rng.integers(-3, 30)), int(rng.integers(-3, 30))) for e in range(6)])
        pos += rng.uniform(-0.4, 0.4, size=pos.shape) * np.array([1, 0, 1])
        head = rng.uniform(-4, 4, size=6)
        maps.update_seen(pos, head)
        fast, ref = maps.egocentric(pos, head), maps.egocentric(pos, head, reference=True)
        for k in ref:
            assert fast[k].dtype == ref[k].dtype and np.array_equal(fast[k], ref[k]), k


@pytest.mark.parametrize(
    "cfg", [OracleMapConfig(), OracleMapConfig(see_through_walls=True), OracleMapConfig(fov=360.0, view_range=3.0)]
)
def test_seen_kernel_equals_the_numpy_reference(cfg):
    rng = np.random.default_rng(11)
    walls = [
        tuple(int(v) for v in (r, r + rng.integers(2, 40), c, c + rng.integers(2, 40)))
        for r, c in rng.integers(10, 360, size=(25, 2))
    ]
    grids = [_grid(400, 400, walls=walls), _grid(300, 420, walls=walls[:10], scene_id="test/other")]
    fast, ref = OracleMaps(cfg, grids, 5), OracleMaps(cfg, grids, 5)
    for env in range(5):
        for maps in (fast, ref):
            maps.reset(env, env % 2, [], _pose(maps, env % 2, 10, 10), 0.0)
    for _ in range(30):
        pos = np.stack([_pose(fast, e % 2, int(rng.integers(-2, 28)), int(rng.integers(-2, 28))) for e in range(5)])
        pos += rng.uniform(-0.4, 0.4, size=pos.shape) * np.array([1, 0, 1])
        head = rng.uniform(-4, 4, size=5)
        envs = np.sort(rng.choice(5, int(rng.integers(1, 6)), replace=False))
        fast.update_seen(pos[envs], head[envs], envs=envs)
        ref.update_seen(pos[envs], head[envs], envs=envs, reference=True)
        assert np.array_equal(fast.seen, ref.seen)
    assert fast.seen.sum() > 50  # the views did mark cells


def test_a_memoryless_seen_mask_holds_only_the_current_view():
    """``seen_memory = False`` (OracleEgoMap's map_memoryless lesion): after turning around, the mask
    is exactly the one a fresh episode starting at that pose sees; the other envs are untouched."""
    grid = _grid(400, 400)
    maps = OracleMaps(OracleMapConfig(), [grid], 2)
    agent = _pose(maps, 0, 20, 12)
    for e in range(2):
        maps.reset(e, 0, [], agent, 0.0)
    maps.seen_memory = False
    other = maps.seen[0].copy()
    maps.update_seen(agent[None], np.array([math.pi]), envs=[1])
    fresh, _ = _seen_setup()
    fresh.reset(0, 0, [], agent, math.pi)
    np.testing.assert_array_equal(maps.global_seen(1), fresh.global_seen(0))
    assert not maps.global_seen(1)[16, 12]  # what was ahead before the turn is forgotten
    np.testing.assert_array_equal(maps.seen[0], other)

"""The heightmap renderer against the open3d renderer on generated houses, ``renderer=auto``, the
refusal of mesh scenes, and an env stepped with ``renderer=heightmap``.

Equality criteria (per case, over all pixels of all views): depth within 1e-3 m on >= 99.5 % of
pixels, and every other pixel within one pixel of the reference (its depth lies in the range of
the reference's 3 x 3 neighbourhood: a silhouette edge moved by at most one pixel); semantic ids
equal on >= 99 %; RGB equal up to rounding (+-1 per channel) on >= 99 %.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from multion.sim.envs.env import make_vector_env
from multion.sim.navigation import NavGrid
from multion.sim.procedural import ProceduralSceneConfig, generate_apartment
from multion.sim.render import (
    RENDERERS,
    AutoRendererConfig,
    HeightmapRenderer,
    HeightmapRendererConfig,
    Open3DRenderer,
    Open3DRendererConfig,
    choose_renderer,
)
from multion.sim.scene import GOAL_CLASSES

SEEDS = (0, 1, 2, 3, 4, 5)
GOALS = 3


@pytest.fixture(scope="module")
def houses():
    """Six generated houses (default sizes) and their navigation grids."""
    scenes = [generate_apartment(s, ProceduralSceneConfig()) for s in SEEDS]
    return scenes, [NavGrid.from_scene(s) for s in scenes]


def poses(grids, scene_ids, n, rng, close=False):
    """n navigable agent poses in the given scenes and 3 goals each (one 0.3 m ahead if close)."""
    si = rng.choice(scene_ids, n)
    pos, opos = np.zeros((n, 3)), np.zeros((n, GOALS, 3))
    ocls = np.stack([rng.choice(len(GOAL_CLASSES), GOALS, replace=False) for _ in range(n)])
    heading = rng.uniform(-np.pi, np.pi, n)
    for i, s in enumerate(si):
        mask = grids[s].largest_component_mask()
        pos[i] = grids[s].sample_navigable(rng, 1, mask=mask)[0]
        opos[i] = grids[s].sample_navigable(rng, GOALS, mask=mask)  # near and far
        if close:
            opos[i, 0] = pos[i] + 0.3 * np.array([-np.sin(heading[i]), 0.0, -np.cos(heading[i])])
    ocls[::4, 1] = -1  # an empty slot now and then
    return si, pos, heading, opos, ocls


def agreement(ref, got):
    """Fractions of pixels that agree, and the pixels off beyond one pixel's footprint."""
    dd = np.abs(ref.depth - got.depth)
    near = dd <= 1e-3
    pad = np.pad(ref.depth, ((0, 0), (1, 1), (1, 1)), mode="edge")
    h, w = ref.depth.shape[1:]
    shifts = np.stack([pad[:, a : a + h, b : b + w] for a in range(3) for b in range(3)])
    inside = (got.depth >= shifts.min(0) - 1e-3) & (got.depth <= shifts.max(0) + 1e-3)
    rgb = np.abs(ref.rgb.astype(np.int16) - got.rgb.astype(np.int16)).max(-1) <= 1
    return {
        "depth": near.mean(),
        "beyond_one_pixel": int((~near & ~inside).sum()),
        "class_id": (ref.class_id == got.class_id).mean(),
        "object_index": (ref.object_index == got.object_index).mean(),
        "rgb": rgb.mean(),
        "rgb_exact": (ref.rgb == got.rgb).all(-1).mean(),
        "max_depth_error_m": float(dd.max()),
    }


def check(stats):
    assert stats["depth"] >= 0.995, stats
    assert stats["beyond_one_pixel"] == 0, stats
    assert stats["class_id"] >= 0.99 and stats["object_index"] >= 0.99, stats
    assert stats["rgb"] >= 0.99, stats


def pair(scenes, **cfg):
    return (
        Open3DRenderer(Open3DRendererConfig(**cfg), scenes),
        HeightmapRenderer(HeightmapRendererConfig(**cfg), scenes),
    )


# -- equality with open3d -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "case,size,hfov", [(0, 32, 60.0), (1, 64, 79.0), (2, 128, 90.0), (3, 64, 60.0), (4, 128, 79.0), (5, 32, 90.0)]
)
def test_equal_to_open3d_on_random_poses(houses, case, size, hfov):
    scenes, grids = houses
    rng = np.random.default_rng(case)
    ids = [case, (case + 1) % len(scenes)]  # two houses in one renderer: scene_index picks per view
    o3d, hm = pair(scenes, width=size, height=size, hfov=hfov)
    si, pos, th, opos, ocls = poses(grids, ids, 24, rng, close=case % 2 == 1)
    a, b = o3d.render(si, pos, th, opos, ocls), hm.render(si, pos, th, opos, ocls)
    stats = agreement(a, b)
    print(f"case {case} {size}x{size} hfov {hfov}: {stats}")
    check(stats)
    assert (b.class_id >= 0).any()  # the goals are seen (and compared)


def test_close_goals_fill_the_view_alike(houses):
    scenes, grids = houses
    rng = np.random.default_rng(7)
    o3d, hm = pair(scenes, width=64, height=48)
    si, pos, th, opos, ocls = poses(grids, [0, 1, 2], 16, rng, close=True)
    ocls[:, 0] = 2  # the close one always present
    a, b = o3d.render(si, pos, th, opos, ocls), hm.render(si, pos, th, opos, ocls)
    check(agreement(a, b))
    # the 0.3 m goal fills the middle of the views (unless a wall stands nearer)
    assert (b.object_index[:, 24, 32] == 0).mean() >= 0.75


def test_goals_change_per_call_without_rebuilding(houses):
    scenes, grids = houses
    rng = np.random.default_rng(3)
    _, hm = pair(scenes[:2], width=48, height=32)
    si, pos, th, opos, ocls = poses(grids, [0, 1], 8, rng, close=True)
    bare = hm.render(si, pos, th)
    with_goals = hm.render(si, pos, th, opos, ocls)
    assert (with_goals.class_id >= 0).any() and not (bare.class_id >= 0).any()
    again = hm.render(si, pos, th, opos, np.full_like(ocls, -1))  # all removed
    for k in ("rgb", "depth", "class_id", "object_index"):
        assert np.array_equal(getattr(again, k), getattr(bare, k)), k


def test_axis_aligned_rays_odd_sizes_and_cameras_outside(houses):
    """Rays parallel to the box slabs (odd sizes: a centre column and a level centre row, headings
    in multiples of 90 deg), and cameras outside the house and above its roof."""
    scenes, grids = houses
    o3d, hm = pair(scenes[:1], width=33, height=33, hfov=79.0)
    rng = np.random.default_rng(5)
    mask = grids[0].largest_component_mask()
    pos = grids[0].sample_navigable(rng, 8, mask=mask)
    th = np.tile([0.0, np.pi / 2, np.pi, -np.pi / 2], 2)
    lo, hi = scenes[0].bounds
    mid = (lo + hi) / 2
    outside = np.array(
        [[lo[0] - 3.0, 0.0, mid[2]], [mid[0], 0.0, hi[2] + 2.0], [mid[0], 4.0, mid[2]], [hi[0] + 1.0, 3.0, hi[2] + 1.0]]
    )
    pos = np.concatenate([pos, outside])
    th = np.concatenate([th, [-np.pi / 2, 0.0, 0.3, np.pi / 4]])
    si = np.zeros(len(pos), np.int64)
    a, b = o3d.render(si, pos, th), hm.render(si, pos, th)
    check(agreement(a, b))
    assert (b.depth[8:10] > 0).mean() > 0.3  # the outside views see the house


# -- config, auto, refusal ------------------------------------------------------------------------
def test_registered_config_checked_like_open3d(houses):
    scenes, _ = houses
    assert RENDERERS.get("heightmap") is HeightmapRenderer
    cfg = RENDERERS.make_config("heightmap", {"width": 40, "height": 24, "hfov": 90.0})
    r = RENDERERS.get("heightmap")(cfg, scenes[:1])
    assert (
        r.intrinsics() == Open3DRenderer(Open3DRendererConfig(width=40, height=24, hfov=90.0), scenes[:1]).intrinsics()
    )
    for key, value in [("width", 4), ("hfov", 170.0), ("camera_height", 0.0), ("ambient", 2.0), ("num_threads", -1)]:
        with pytest.raises(ValueError, match=f"{key}={value!r}"):
            HeightmapRenderer(HeightmapRendererConfig(**{key: value}), scenes[:1])


def test_auto_picks_heightmap_for_boxes_and_open3d_for_meshes(houses):
    scenes, _ = houses
    mesh = dataclasses.replace(scenes[1], boxes=None)  # the same house, as a mesh loaded from a file
    make = lambda sc, **kw: RENDERERS.get("auto")(RENDERERS.make_config("auto", {"width": 32, "height": 32, **kw}), sc)
    r = make(scenes[:2])
    assert isinstance(r, HeightmapRenderer) and (r.width, r.height) == (32, 32)
    assert isinstance(make([mesh]), Open3DRenderer)
    assert isinstance(make([scenes[0], mesh]), Open3DRenderer)  # one mesh scene: open3d for all
    assert isinstance(make(scenes[:1], backend="numpy"), Open3DRenderer)
    assert choose_renderer(AutoRendererConfig(device="CUDA:0"), scenes[:1]) == "open3d"
    assert choose_renderer(AutoRendererConfig(), scenes[:1]) == "heightmap"
    with pytest.raises(ValueError, match="width=4"):
        make(scenes[:1], width=4)


def test_heightmap_refuses_a_mesh_scene(houses):
    mesh = dataclasses.replace(houses[0][0], boxes=None, scene_id="meshes/house.glb")
    with pytest.raises(ValueError) as err:
        HeightmapRenderer(HeightmapRendererConfig(), [houses[0][1], mesh])
    msg = str(err.value)
    assert "\n" not in msg and "'meshes/house.glb'" in msg and "no box description" in msg
    assert "renderer=open3d" in msg and "renderer=auto" in msg


# -- an env -------------------------------------------------------------------------------------
ENV = {
    "scene": {"name": "procedural", "min_rooms": 2, "max_rooms": 3, "min_area": 30.0, "max_area": 45.0},
    "dataset": {"split": "val", "num_episodes": 3, "num_scenes": 2, "num_goals": 2, "max_distance": 8.0},
    "sensors": {
        k: {"name": k}
        for k in [
            "rgb",
            "depth",
            "semantic",
            "target_class",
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


def test_env_steps_with_heightmap_like_open3d():
    envs = {
        name: make_vector_env(dict(ENV, renderer={"name": name, "width": 32, "height": 24}), num_envs=3)
        for name in ("heightmap", "open3d")
    }
    assert isinstance(envs["heightmap"].sim.renderer, HeightmapRenderer)
    for env in envs.values():
        env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(6):
        actions = rng.integers(1, 4, size=3)
        steps = {name: env.step(actions) for name, env in envs.items()}
        a, b = steps["open3d"], steps["heightmap"]
        assert np.array_equal(a[1], b[1])  # rewards
        for k in (
            "target_class",
            "gps",
            "compass",
            "oracle_map",
            "oracle_ego_map",
            "observed_label",
            "direction_label",
            "distance_label",
        ):
            assert np.array_equal(a[0][k], b[0][k]), k
        assert (np.abs(a[0]["rgb"].astype(int) - b[0]["rgb"]).max(-1) <= 1).mean() >= 0.99
        assert (np.abs(a[0]["depth"] - b[0]["depth"]) <= 1e-3).mean() >= 0.995
        assert (a[0]["semantic"] == b[0]["semantic"]).mean() >= 0.99
    for env in envs.values():
        env.close()

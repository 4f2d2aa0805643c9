"""Tests of the batched open3d renderer on tiny box scenes built in the test."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import trimesh

from multion.sim.render import (
    RENDERERS,
    Open3DRenderer,
    Open3DRendererConfig,
    RenderOutput,
    pattern_brightness,
)
from multion.sim.scene import (
    GOAL_COLORS_U8,
    GOAL_RADIUS,
    PATTERN_CHECKER,
    PATTERN_NOISE,
    PATTERN_PLAIN,
    PATTERN_STRIPES,
    Scene,
)

CAM_H = 0.88


def box(extents, center):
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))


def make_scene(parts, scene_id="test", pattern=PATTERN_PLAIN, scale=0.5):
    """parts: list of (trimesh box, rgb colour)."""
    verts, faces, cols = [], [], []
    nv = 0
    for mesh, colour in parts:
        verts.append(np.asarray(mesh.vertices))
        faces.append(np.asarray(mesh.faces) + nv)
        cols.append(np.tile(np.asarray(colour, np.float32), (len(mesh.faces), 1)))
        nv += len(mesh.vertices)
    faces = np.concatenate(faces)
    return Scene(
        scene_id=scene_id,
        vertices=np.concatenate(verts),
        faces=faces,
        face_colors=np.concatenate(cols),
        face_patterns=np.full(len(faces), pattern, np.int8),
        face_pattern_scales=np.full(len(faces), scale, np.float32),
    )


def floor(size=200.0, colour=(0.5, 0.5, 0.5)):
    # slab whose top face is at y = 0
    return box((size, 0.2, size), (0.0, -0.1, 0.0)), colour


def wall_z(d, colour=(0.2, 0.4, 0.8), width=1000.0, height=1000.0):
    # big wall whose front face is the plane z = -d
    return box((width, height, 0.2), (0.0, 0.0, -d - 0.1)), colour


def renderer(scenes, **kw):
    return Open3DRenderer(Open3DRendererConfig(**kw), scenes)


def render1(r, pos=(0.0, 0.0, 0.0), heading=0.0, objs=None, classes=None, scene=0):
    op = None if objs is None else np.asarray([objs], np.float32)
    oc = None if classes is None else np.asarray([classes], np.int64)
    return r.render(np.array([scene]), np.asarray([pos], np.float32), np.array([heading]), op, oc)


def shade(normal, cfg=Open3DRendererConfig()):
    light = np.asarray(cfg.light_direction, np.float64)
    light /= np.linalg.norm(light)
    return cfg.ambient + (1 - cfg.ambient) * max(0.0, float(np.dot(normal, light)))


# -- config, registry, intrinsics ------------------------------------------------------------
def test_registered_and_intrinsics():
    assert RENDERERS.get("open3d") is Open3DRenderer
    cfg = RENDERERS.make_config("open3d", {"width": 32, "height": 16, "hfov": 90.0})
    r = Open3DRenderer(cfg, [make_scene([floor()])])
    fx, fy, cx, cy = r.intrinsics()
    assert (r.width, r.height, r.hfov) == (32, 16, 90.0)
    assert fx == pytest.approx(16.0) and fy == fx and (cx, cy) == (16.0, 8.0)
    out = render1(r)
    assert isinstance(out, RenderOutput)
    assert out.rgb.shape == (1, 16, 32, 3) and out.rgb.dtype == np.uint8
    assert out.depth.shape == (1, 16, 32) and out.depth.dtype == np.float32
    assert out.class_id.dtype == np.int16 and out.object_index.dtype == np.int16


def test_camera_directions_and_lighting_by_hand():
    """8 x 8 pixels at 90 degrees: fx = fy = 4, pixel centres u = (j + 0.5 - 4) / 4 and
    v = (i + 0.5 - 4) / 4; y up (the top row looks up), forward -z with a unit component. The
    heightmap renderer casts the same rays (the base's), so both backends agree pixel for pixel."""
    from multion.sim.procedural import ProceduralSceneConfig, generate_apartment
    from multion.sim.render import HeightmapRenderer

    size = {"width": 8, "height": 8, "hfov": 90.0, "light_direction": [0, 3, 4]}
    r = Open3DRenderer(RENDERERS.make_config("open3d", size), [make_scene([floor()])])
    d = r.camera_directions()
    assert d.shape == (64, 3) and d.dtype == np.float32
    c = ((np.arange(8) + 0.5 - 4) / 4).astype(np.float32)
    np.testing.assert_array_equal(d[:, 0].reshape(8, 8), np.tile(c, (8, 1)))
    np.testing.assert_array_equal(d[:, 1].reshape(8, 8), np.tile(-c[:, None], (1, 8)))
    np.testing.assert_array_equal(d[:, 2], np.full(64, -1.0, np.float32))
    light, ambient = r.lighting()
    np.testing.assert_allclose(light, [0.0, 0.6, 0.8], rtol=1e-6)
    assert ambient == np.float32(r.cfg.ambient)
    hm = HeightmapRenderer(RENDERERS.make_config("heightmap", size), [generate_apartment(0, ProceduralSceneConfig())])
    np.testing.assert_array_equal(hm.camera_directions(), d)
    np.testing.assert_array_equal(hm.lighting()[0], light)


@pytest.mark.parametrize(
    "key,value",
    [
        ("width", 4),
        ("width", 4096),
        ("height", 7),
        ("hfov", 0.0),
        ("hfov", 170.0),
        ("camera_height", 0.0),
        ("camera_height", -1.0),
    ],
)
def test_bad_config_raises_naming_key(key, value):
    with pytest.raises(ValueError) as err:
        renderer([make_scene([floor()])], **{key: value})
    assert key in str(err.value) and repr(value) in str(err.value)


def test_bad_device_raises_naming_it():
    with pytest.raises(ValueError) as err:
        renderer([make_scene([floor()])], device="TPU:0")
    assert "device" in str(err.value) and "TPU:0" in str(err.value)
    if not __import__("open3d").core.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA:0"):
            renderer([make_scene([floor()])], device="CUDA:0")


# -- depth ---------------------------------------------------------------------------------
@pytest.mark.parametrize("d", [1.0, 2.5, 7.0])
def test_wall_depth_is_z_distance_everywhere(d):
    r = renderer([make_scene([wall_z(d)])], width=48, height=32)
    out = render1(r)
    depth = out.depth[0]
    # the wall fills the view, so every pixel hits it; corners would be d / cos(angle) if this
    # were the ray length
    assert np.all(depth > 0)
    assert depth[16, 24] == pytest.approx(d, abs=1e-4)
    np.testing.assert_allclose(depth, d, atol=1e-4)
    assert np.all(out.class_id == -1) and np.all(out.object_index == -1)
    # plain surface: rgb = face colour x Lambert shading with the normal facing the camera
    expected = np.rint(np.array([0.2, 0.4, 0.8]) * shade(np.array([0.0, 0.0, 1.0])) * 255)
    assert np.all(np.abs(out.rgb[0].astype(int) - expected) <= 1)


def test_floor_depth_matches_analytic_and_sky_is_empty():
    H, W = 40, 30
    r = renderer([make_scene([floor(size=400.0)])], width=W, height=H, hfov=70.0)
    fx, fy, cx, cy = r.intrinsics()
    depth = render1(r, pos=(0.0, 0.0, 0.0)).depth[0]
    for v in range(H):
        tan_below = (v + 0.5 - cy) / fy  # tangent of the angle below the horizon
        if tan_below <= 0:
            assert np.all(depth[v] == 0), f"row {v} above the horizon should see nothing"
        elif CAM_H / tan_below < 150:
            np.testing.assert_allclose(depth[v], CAM_H / tan_below, rtol=1e-4, atol=1e-4)


def test_camera_height_is_respected():
    r = renderer([make_scene([floor()])], width=16, height=16, camera_height=1.5)
    _, fy, _, cy = r.intrinsics()
    depth = render1(r, pos=(0.0, 0.0, 0.0)).depth[0]
    assert depth[15, 8] == pytest.approx(1.5 / ((15.5 - cy) / fy), rel=1e-4)
    # the position's y (the agent's floor) lifts the camera: 0.5 + 1.5 m above this floor
    depth_up = render1(r, pos=(0.0, 0.5, 0.0)).depth[0]
    assert depth_up[15, 8] == pytest.approx(2.0 / ((15.5 - cy) / fy), rel=1e-4)


# -- goal cylinders ------------------------------------------------------------------------
def test_goal_cylinder_ahead():
    W = H = 65  # odd, so the centre pixel's ray is exactly the optical axis
    r = renderer([make_scene([floor()])], width=W, height=H)
    cls = 3
    out = render1(r, objs=[[0.0, 0.0, -3.0]], classes=[cls])
    c = H // 2
    assert out.depth[0, c, c] == pytest.approx(3.0 - GOAL_RADIUS, abs=1e-3)
    assert out.class_id[0, c, c] == cls and out.object_index[0, c, c] == 0
    expected = GOAL_COLORS_U8[cls].astype(float) * shade(np.array([0.0, 0.0, 1.0]))
    assert np.all(np.abs(out.rgb[0, c, c].astype(int) - expected) <= 2)
    # thin cylinder: columns far to the side see the floor, not the goal
    assert np.all(out.class_id[0, :, :20] == -1) and np.all(out.class_id[0, :, -20:] == -1)
    # its top is at 1.5 m, 0.62 m above the eye: the topmost rows miss it, so do sky rows
    assert out.class_id[0, 0, c] == -1
    assert (out.class_id[0] == cls).sum() > 10
    assert np.all((out.class_id[0] >= 0) == (out.object_index[0] >= 0))


def test_goal_cylinder_behind_agent_is_invisible_and_empty_slot_ignored():
    r = renderer([make_scene([floor()])], width=33, height=33)
    out = render1(r, objs=[[0.0, 0.0, 3.0]], classes=[1])
    assert np.all(out.class_id == -1)
    # slot with class -1 is empty even if its position is straight ahead
    out = render1(r, objs=[[0.0, 0.0, -3.0], [0.0, 0.0, -2.0]], classes=[-1, 5])
    assert out.class_id[0, 16, 16] == 5 and out.object_index[0, 16, 16] == 1
    assert out.depth[0, 16, 16] == pytest.approx(2.0 - GOAL_RADIUS, abs=1e-3)


def test_goal_cylinder_occluded_by_wall_and_nearer_object_wins():
    r = renderer([make_scene([floor(), wall_z(2.0)])], width=33, height=33)
    out = render1(r, objs=[[0.0, 0.0, -3.0]], classes=[2])
    assert np.all(out.class_id == -1)
    assert out.depth[0, 16, 16] == pytest.approx(2.0, abs=1e-4)
    r2 = renderer([make_scene([floor()])], width=33, height=33)
    out = render1(r2, objs=[[0.0, 0.0, -3.0], [0.0, 0.0, -1.5]], classes=[2, 6])
    assert out.class_id[0, 16, 16] == 6 and out.object_index[0, 16, 16] == 1


def test_cylinder_top_cap_seen_from_above():
    r = renderer([make_scene([floor()])], width=33, height=33, camera_height=3.0)
    # straight below the bottom row's ray: the eye is 1.5 m above the cap
    _, fy, _, cy = r.intrinsics()
    tan_below = (32.5 - cy) / fy
    z = -1.5 / tan_below
    out = render1(r, objs=[[0.0, 0.0, z]], classes=[0])
    assert out.class_id[0, 32, 16] == 0
    assert out.depth[0, 32, 16] == pytest.approx(-z, abs=1e-3)
    expected = GOAL_COLORS_U8[0].astype(float) * shade(np.array([0.0, 1.0, 0.0]))
    assert np.all(np.abs(out.rgb[0, 32, 16].astype(int) - expected) <= 2)


def test_heading_turns_left():
    r = renderer([make_scene([floor()])], width=33, height=33)
    objs, classes = [[-3.0, 0.0, 0.0]], [4]
    assert np.all(render1(r, heading=0.0, objs=objs, classes=classes).class_id == -1)
    out = render1(r, heading=math.pi / 2, objs=objs, classes=classes)
    assert out.class_id[0, 16, 16] == 4
    assert out.depth[0, 16, 16] == pytest.approx(3.0 - GOAL_RADIUS, abs=1e-3)
    # at theta = 90 deg the right vector is -z: an object ahead-and-right lands right of centre
    out = render1(r, heading=math.pi / 2, objs=[[-3.0, 0.0, -0.6]], classes=classes)
    cols = np.nonzero(out.class_id[0, 16] == 4)[0]
    assert len(cols) and cols.min() > 16
    # theta = -90 deg looks along +x
    out = render1(r, heading=-math.pi / 2, objs=[[3.0, 0.0, 0.0]], classes=classes)
    assert out.class_id[0, 16, 16] == 4
    # agent elsewhere in the scene: relative geometry is what counts
    out = render1(r, pos=(2.0, 0.0, 5.0), heading=math.pi / 2, objs=[[-1.0, 0.0, 5.0]], classes=classes)
    assert out.class_id[0, 16, 16] == 4
    assert out.depth[0, 16, 16] == pytest.approx(3.0 - GOAL_RADIUS, abs=1e-3)


@pytest.mark.parametrize("hfov", [79.0, 50.0])
@pytest.mark.parametrize("side", [-1, 1])
def test_object_at_fov_edge_lands_on_expected_column(hfov, side):
    W, H = 101, 21
    r = renderer([make_scene([floor()])], width=W, height=H, hfov=hfov)
    fx, _, cx, _ = r.intrinsics()
    phi = math.radians(hfov / 2) * 0.85  # inside the view, near its edge
    zc = 6.0
    obj = [side * zc * math.tan(phi), 0.0, -zc]
    out = render1(r, objs=[obj], classes=[7])
    row = out.class_id[0, H // 2]
    cols = np.nonzero(row == 7)[0]
    assert len(cols) > 0
    expected_col = cx + side * fx * math.tan(phi) - 0.5  # pixel index whose centre is there
    assert abs(cols.mean() - expected_col) <= 1.0
    # just outside the field of view (centre beyond the edge by more than the radius)
    phi_out = math.radians(hfov / 2) + 0.05
    obj = [side * zc * math.tan(phi_out), 0.0, -zc]
    assert np.all(render1(r, objs=[obj], classes=[7]).class_id == -1)


# -- batching --------------------------------------------------------------------------------
def two_scenes():
    a = make_scene(
        [floor(size=20.0, colour=(0.6, 0.5, 0.4)), wall_z(4.0, colour=(0.9, 0.1, 0.1), width=20.0, height=6.0)],
        scene_id="a",
        pattern=PATTERN_CHECKER,
        scale=0.5,
    )
    b = make_scene(
        [
            floor(size=12.0, colour=(0.3, 0.6, 0.3)),
            wall_z(2.5, colour=(0.1, 0.2, 0.9), width=12.0, height=6.0),
            (box((0.5, 2.0, 0.5), (1.0, 1.0, -1.5)), (0.8, 0.8, 0.1)),
        ],
        scene_id="b",
        pattern=PATTERN_NOISE,
        scale=0.3,
    )
    return [a, b]


def test_two_scenes_in_one_call_equal_each_alone():
    scenes = two_scenes()
    r = renderer(scenes, width=40, height=30)
    off = r.scene_offsets()
    assert off.shape == (2, 3) and off[0, 0] == 0.0 and np.all(off[:, 1:] == 0)
    # scene b's left edge lies at least the gap beyond scene a's right edge
    assert scenes[1].vertices[:, 0].min() + off[1, 0] >= scenes[0].vertices[:, 0].max() + 99.0
    idx = np.array([0, 1])
    pos = np.array([[0.5, 0.0, 1.0], [-0.3, 0.0, 0.5]], np.float32)
    hd = np.array([0.2, -0.3])
    objs = np.array([[[0.0, 0.0, -2.0], [1.0, 0.0, -1.0]], [[0.3, 0.0, -1.0], [0.0, 0.0, 0.0]]], np.float32)
    cls = np.array([[1, 3], [5, -1]])
    both = r.render(idx, pos, hd, objs, cls)
    assert not np.array_equal(both.rgb[0], both.rgb[1])
    for i in range(2):
        one = r.render(idx[i : i + 1], pos[i : i + 1], hd[i : i + 1], objs[i : i + 1], cls[i : i + 1])
        for key in ("rgb", "depth", "class_id", "object_index"):
            np.testing.assert_array_equal(getattr(both, key)[i], getattr(one, key)[0], err_msg=key)
        # a renderer holding only this scene (no x offset) agrees too: patterns use scene-local
        # coordinates, not the shifted ones
        alone = renderer([scenes[i]], width=40, height=30)
        solo = alone.render(np.array([0]), pos[i : i + 1], hd[i : i + 1], objs[i : i + 1], cls[i : i + 1])
        np.testing.assert_allclose(both.depth[i], solo.depth[0], atol=1e-3)
        np.testing.assert_array_equal(both.class_id[i], solo.class_id[0])
        diff = np.abs(both.rgb[i].astype(int) - solo.rgb[0].astype(int))
        assert (diff.max(-1) > 2).mean() < 0.01
    assert (both.class_id[0] == 1).any() and (both.class_id[1] == 5).any()


def test_deterministic():
    scenes = two_scenes()
    args = (
        np.array([1, 0, 1]),
        np.array([[0, 0, 0], [1, 0, 1], [0.5, 0, -0.5]], np.float32),
        np.array([0.0, 1.0, -2.0]),
        np.array([[[0, 0, -2.0]]] * 3, np.float32),
        np.array([[2], [0], [-1]]),
    )
    r = renderer(scenes)
    a, b = r.render(*args), r.render(*args)
    c = renderer(scenes).render(*args)
    for key in ("rgb", "depth", "class_id", "object_index"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
        np.testing.assert_array_equal(getattr(a, key), getattr(c, key))


def test_patterns():
    pts = np.array([[0.1, 0.0, 0.1], [0.6, 0.0, 0.1], [0.6, 0.0, 0.6], [-0.1, 0.0, 0.1]], np.float32) + [0, -1e-3, 0]
    s = np.full(4, 0.5, np.float32)
    checker = pattern_brightness(pts, np.full(4, PATTERN_CHECKER, np.int8), s)
    # y cell is -1 everywhere (just below the floor plane), so parity flips relative to xz
    np.testing.assert_allclose(checker, [0.75, 1.0, 0.75, 1.0])
    stripes = pattern_brightness(pts, np.full(4, PATTERN_STRIPES, np.int8), s)
    np.testing.assert_allclose(stripes, [1.0, 0.8, 1.0, 1.0])  # cells of x+z: 0, 1, 2, 0
    noise = pattern_brightness(
        np.random.default_rng(0).uniform(-5, 5, (500, 3)).astype(np.float32),
        np.full(500, PATTERN_NOISE, np.int8),
        np.full(500, 0.5, np.float32),
    )
    assert noise.min() >= 0.7 and noise.max() <= 1.0 and noise.std() > 0.03
    np.testing.assert_array_equal(pattern_brightness(pts, np.zeros(4, np.int8), s), 1.0)


def test_checker_floor_alternates_in_image():
    r = renderer([make_scene([floor(size=40.0)], pattern=PATTERN_CHECKER, scale=0.5)], width=64, height=64)
    rgb = render1(r).rgb[0]
    bottom = rgb[-8:].reshape(-1, 3)
    levels = np.unique(bottom[:, 0])
    # two brightness levels of the checker (1.0 and 0.75) on the same flat floor
    assert len(levels) == 2
    assert levels[0] / levels[1] == pytest.approx(0.75, abs=0.02)


# -- timing (printed, never asserted) ----------------------------------------------------------
def house():
    parts = [floor(size=12.0)]
    for x in (-6.0, 0.0, 6.0):
        parts.append((box((0.1, 2.5, 12.0), (x, 1.25, 0.0)), (0.8, 0.7, 0.6)))
    for z in (-6.0, 6.0):
        parts.append((box((12.0, 2.5, 0.1), (0.0, 1.25, z)), (0.7, 0.8, 0.6)))
    return make_scene(parts, pattern=PATTERN_CHECKER, scale=0.4)


@pytest.mark.parametrize("size", [64, 128])
def test_timing_print(size):
    n = 16
    scenes = [house(), house()]
    r = renderer(scenes, width=size, height=size)
    rng = np.random.default_rng(0)
    idx = np.arange(n) % 2
    pos = np.c_[rng.uniform(-5, 5, n), np.zeros(n), rng.uniform(-5, 5, n)].astype(np.float32)
    hd = rng.uniform(-np.pi, np.pi, n)
    objs = np.c_[rng.uniform(-5, 5, (n, 3, 1)), np.zeros((n, 3, 1)), rng.uniform(-5, 5, (n, 3, 1))].astype(np.float32)
    cls = rng.integers(0, 8, (n, 3))
    rays = r.build_rays(idx, pos, hd)
    r.render(idx, pos, hd, objs, cls)
    reps = 5
    t0 = time.perf_counter()
    for _ in range(reps):
        r.render(idx, pos, hd, objs, cls)
    t_render = (time.perf_counter() - t0) / reps
    t0 = time.perf_counter()
    for _ in range(reps):
        r.cast(rays)
    t_cast = (time.perf_counter() - t0) / reps
    print(
        f"\n{n} envs {size}x{size}: render {t_render * 1e3:.2f} ms ({n / t_render:.0f} frames/s), "
        f"raw cast_rays {t_cast * 1e3:.2f} ms ({n / t_cast:.0f} frames/s)"
    )


# -- numba kernels vs the numpy reference ------------------------------------------------------
def test_bad_backend_raises_naming_it():
    with pytest.raises(ValueError) as err:
        renderer([make_scene([floor()])], backend="cuda")
    assert "backend" in str(err.value) and "'cuda'" in str(err.value)


def assert_same_render(a: RenderOutput, b: RenderOutput, max_rgb_off: int = 5):
    np.testing.assert_allclose(a.depth, b.depth, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(a.class_id, b.class_id)
    np.testing.assert_array_equal(a.object_index, b.object_index)
    diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max(-1)
    assert diff.max() <= 255 and (diff > 1).sum() <= max_rgb_off, f"{(diff > 1).sum()} pixels off by > 1 level"


def both_backends(scenes, **kw):
    return renderer(scenes, backend="numba", **kw), renderer(scenes, backend="numpy", **kw)


def test_numba_matches_numpy_on_procedural_house_with_goals():
    from multion.sim.navigation import NavGrid, NavigationConfig
    from multion.sim.procedural import ProceduralSceneSource

    src = ProceduralSceneSource()
    scenes = [src.load(sid) for sid in src.scene_ids("val", 2)]
    grids = [NavGrid.from_scene(s, NavigationConfig()) for s in scenes]
    fast, ref = both_backends(scenes, width=48, height=40)
    rng = np.random.default_rng(3)
    n, k = 12, 8
    idx = np.arange(n) % 2
    pos = np.stack([grids[i].sample_navigable(rng, 1)[0] for i in idx]).astype(np.float32)
    hd = rng.uniform(-np.pi, np.pi, n)
    # goals: some far, some right in front of the camera (wide column spans), empty slots between
    objs = np.zeros((n, k, 3), np.float32)
    cls = np.full((n, k), -1)
    for e in range(n):
        objs[e, :4] = grids[idx[e]].sample_navigable(rng, 4)
        fwd = np.array([-np.sin(hd[e]), 0.0, -np.cos(hd[e])])
        objs[e, 5] = pos[e] + fwd * rng.uniform(0.15, 1.0)
        cls[e, [0, 2, 3, 5]] = rng.choice(8, 4, replace=False)
    a, b = fast.render(idx, pos, hd, objs, cls), ref.render(idx, pos, hd, objs, cls)
    assert (a.class_id >= 0).sum() > 100 and (a.depth > 0).all(axis=(1, 2)).any()
    assert_same_render(a, b)
    np.testing.assert_array_equal(fast.build_rays(idx, pos, hd), ref.build_rays(idx, pos, hd))
    # without objects
    assert_same_render(fast.render(idx, pos, hd), ref.render(idx, pos, hd))


@pytest.mark.parametrize("camera_height", [0.88, 2.0])
def test_numba_matches_numpy_on_box_scenes_and_caps(camera_height):
    scenes = two_scenes()
    fast, ref = both_backends(scenes, width=40, height=30, camera_height=camera_height)
    rng = np.random.default_rng(1)
    n = 10
    idx = np.arange(n) % 2
    pos = np.c_[rng.uniform(-1, 1, n), np.zeros(n), rng.uniform(-0.5, 1.5, n)].astype(np.float32)
    hd = rng.uniform(-0.8, 0.8, n)
    objs = np.c_[rng.uniform(-1.5, 1.5, (n, 3, 1)), np.zeros((n, 3, 1)), rng.uniform(-2.0, 0.5, (n, 3, 1))].astype(
        np.float32
    )
    # a goal 1 m straight ahead of env 0: from 2 m up its top cap is in view
    objs[0, 0] = pos[0] + np.array([-np.sin(hd[0]), 0.0, -np.cos(hd[0])]) * 1.0
    cls = rng.integers(-1, 8, (n, 3))
    cls[0, 0] = 4
    a, b = fast.render(idx, pos, hd, objs, cls), ref.render(idx, pos, hd, objs, cls)
    seen = a.class_id[0] == 4
    assert seen.any()
    if camera_height > 1.5:  # cap pixels are lit with the normal +y: the brightest of the goal
        cap_rgb = np.rint(GOAL_COLORS_U8[4] * shade(np.array([0.0, 1.0, 0.0])))
        assert (np.abs(a.rgb[0][seen].astype(int) - cap_rgb).max(-1) <= 1).sum() >= 3
    assert_same_render(a, b)


def test_numba_render_tolerates_reused_ray_buffer_and_batch_size_changes():
    scenes = two_scenes()
    fast, ref = both_backends(scenes, width=24, height=16)
    for n in (3, 1, 3, 5):
        idx = np.arange(n) % 2
        pos = np.c_[np.linspace(-1, 1, n), np.zeros(n), np.zeros(n)].astype(np.float32)
        hd = np.linspace(-0.5, 0.5, n)
        objs = np.tile(np.array([[[0.0, 0.0, -1.5]]], np.float32), (n, 1, 1))
        cls = np.full((n, 1), 2)
        first = fast.render(idx, pos, hd, objs, cls)
        assert_same_render(first, ref.render(idx, pos, hd, objs, cls))
        fast.render(idx[::-1].copy(), pos, hd, objs, cls)  # a later render must not alter the first
        assert_same_render(first, ref.render(idx, pos, hd, objs, cls))

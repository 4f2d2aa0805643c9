"""Tests of the procedural apartment generator and its scene source."""

import dataclasses

import numpy as np
import open3d as o3d
import pytest

from multion.sim.procedural import (
    DOOR_CLEARANCE,
    ProceduralSceneConfig,
    ProceduralSceneSource,
    generate_apartment,
    scene_seed,
)
from multion.sim.scene import PATTERN_NAMES, SCENE_SOURCES, Scene, SceneError

CFG = ProceduralSceneConfig()
SEEDS = list(range(30))


@pytest.fixture(scope="module")
def scenes():
    return [generate_apartment(s, CFG) for s in SEEDS]


def _raycaster(scene: Scene):
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(
        o3d.core.Tensor(scene.vertices, dtype=o3d.core.float32),
        o3d.core.Tensor(scene.faces.astype(np.uint32), dtype=o3d.core.uint32),
    )
    return rc


def _cast(rc, origins, dirs):
    dirs = np.asarray(dirs, np.float64)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    rays = np.concatenate([np.asarray(origins, np.float64), dirs], 1).astype(np.float32)
    out = rc.cast_rays(o3d.core.Tensor(rays))
    return out["t_hit"].numpy(), out["primitive_ids"].numpy(), dirs


def _face_normals(scene: Scene) -> np.ndarray:
    tri = scene.vertices[scene.faces].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _centers(scene):
    r = np.array(scene.info["rooms"])
    return np.stack([(r[:, 0] + r[:, 2]) / 2, (r[:, 1] + r[:, 3]) / 2], 1)


# -- determinism and seeds -------------------------------------------------------------------------
def test_same_seed_same_arrays_and_different_seeds_differ():
    a, b = generate_apartment(123, CFG), generate_apartment(123, CFG)
    for key in ("vertices", "faces", "face_colors", "face_patterns", "face_pattern_scales"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert a.info == b.info
    c = generate_apartment(124, CFG)
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)
    assert not np.array_equal(a.face_colors[: len(c.face_colors)], c.face_colors[: len(a.face_colors)])


def test_split_seeds_are_disjoint_and_checked():
    seeds = {s: {scene_seed(s, i) for i in list(range(1000)) + [999_999]} for s in ("train", "val", "test")}
    assert all(len(v) == 1001 for v in seeds.values())
    assert not seeds["train"] & seeds["val"]
    assert not seeds["train"] & seeds["test"]
    assert not seeds["val"] & seeds["test"]
    with pytest.raises(ValueError, match="train.*val.*test"):
        scene_seed("training", 0)
    for bad in (-1, 1_000_000):
        with pytest.raises(ValueError, match="range"):
            scene_seed("val", bad)


# -- plan statistics -------------------------------------------------------------------------------
def test_area_rooms_and_per_face_arrays(scenes):
    for s in scenes:
        info = s.info
        assert CFG.min_area <= info["floor_area_m2"] <= CFG.max_area
        assert CFG.min_rooms <= info["num_rooms"] <= CFG.max_rooms == 7
        assert len(info["rooms"]) == info["num_rooms"]
        rooms = np.array(info["rooms"])
        x0, z0, x1, z1 = info["footprint"]
        assert (x0, z0) == (0.0, 0.0)
        # rooms tile the footprint, are no thinner than ~2 m
        assert np.isclose(((rooms[:, 2] - rooms[:, 0]) * (rooms[:, 3] - rooms[:, 1])).sum(), (x1 - x0) * (z1 - z0))
        assert np.isclose(info["floor_area_m2"], (x1 - x0) * (z1 - z0))
        assert min((rooms[:, 2] - rooms[:, 0]).min(), (rooms[:, 3] - rooms[:, 1]).min()) >= 1.75
        assert 1.0 <= max(x1, z1) / min(x1, z1) <= 2.0 + 1e-9
        F = s.num_faces
        assert 0 < F <= 3000
        assert s.face_colors.shape == (F, 3) and s.face_patterns.shape == (F,) and s.face_pattern_scales.shape == (F,)
        assert s.face_colors.min() >= 0 and s.face_colors.max() <= 1
        assert set(np.unique(s.face_patterns)) <= set(range(len(PATTERN_NAMES)))
        assert s.face_pattern_scales.min() >= 0.2 and s.face_pattern_scales.max() <= 1.0
        assert s.faces.min() >= 0 and s.faces.max() < len(s.vertices)
        assert s.floor_height == 0.0 and info["seed"] in SEEDS
        assert info["num_doors"] >= info["num_rooms"] - 1
        b = s.bounds
        assert np.allclose(b[0, [0, 2]], 0) and np.isclose(b[1, 1], CFG.wall_height + 0.1)
    assert len({s.info["num_rooms"] for s in scenes}) > 1


def test_room_count_bounds_follow_config():
    cfg = dataclasses.replace(CFG, min_rooms=2, max_rooms=3, min_area=30, max_area=35, furniture=False)
    for seed in range(10):
        s = generate_apartment(seed, cfg)
        assert 2 <= s.info["num_rooms"] <= 3 and 30 <= s.info["floor_area_m2"] <= 35
        assert s.info["num_furniture"] == 0


# -- doors and connectivity ------------------------------------------------------------------------
def test_doors_are_open_wide_and_connect_every_room(scenes):
    for s in scenes:
        rc = _raycaster(s)
        n = s.info["num_rooms"]
        parent = list(range(n))

        def find(a):
            while parent[a] != a:
                a = parent[a]
            return a

        for (dx0, dz0, dx1, dz1), (i, j) in zip(s.info["doors"], s.info["door_rooms"]):
            width = np.hypot(dx1 - dx0, dz1 - dz0)
            assert width >= 0.9 and np.isclose(width, CFG.door_width)
            parent[find(i)] = find(j)
            along = np.array([dx1 - dx0, 0.0, dz1 - dz0]) / width
            across = np.array([-along[2], 0.0, along[0]])
            mid = np.array([(dx0 + dx1) / 2, 0.0, (dz0 + dz1) / 2])
            origins, dirs = [], []
            for y in (0.05, 1.0, 2.0):
                for off in (-(width / 2 - 0.05), 0.0, width / 2 - 0.05):
                    origins.append(mid + off * along + [0, y, 0] - 0.4 * across)
                    dirs.append(across)
            t_hit, _, _ = _cast(rc, origins, dirs)
            assert np.all(t_hit > 0.8), "doorway blocked"
            # control: the lintel above the opening is solid
            t_hit, _, _ = _cast(rc, [mid + [0, 2.3, 0] - 0.4 * across], [across])
            assert t_hit[0] < 0.8
        assert len({find(k) for k in range(n)}) == 1, "rooms not all connected by doors"


def test_paths_from_room_centres_through_doors_are_free(scenes):
    """Segments centre_i -> door -> centre_j at 0.3 m height are free (furniture included)."""
    for s in scenes:
        rc = _raycaster(s)
        c = _centers(s)
        origins, targets = [], []
        for (dx0, dz0, dx1, dz1), (i, j) in zip(s.info["doors"], s.info["door_rooms"]):
            mid = np.array([(dx0 + dx1) / 2, (dz0 + dz1) / 2])
            normal = np.array([-(dz1 - dz0), dx1 - dx0]) / np.hypot(dx1 - dx0, dz1 - dz0)
            if np.dot(c[i] - mid, normal) < 0:
                normal = -normal
            ai, aj = mid + 0.3 * normal, mid - 0.3 * normal
            for p, q in ((c[i], ai), (ai, aj), (aj, c[j])):
                origins.append([p[0], 0.3, p[1]])
                targets.append([q[0], 0.3, q[1]])
        origins, targets = np.array(origins), np.array(targets)
        t_hit, _, _ = _cast(rc, origins, targets - origins)
        assert np.all(t_hit > np.linalg.norm(targets - origins, axis=1) - 1e-4)


def test_furniture_is_clear_of_doors_and_sized(scenes):
    total = 0
    for s in scenes:
        total += s.info["num_furniture"]
        boxes = np.array(s.info["furniture_boxes"]).reshape(-1, 6)
        assert len(boxes) == s.info["num_furniture"]
        if len(boxes):
            assert np.all((boxes[:, 4] >= 0.4) & (boxes[:, 4] <= 1.0))
        for dx0, dz0, dx1, dz1 in s.info["doors"]:
            lo = np.array([min(dx0, dx1), min(dz0, dz1)]) - DOOR_CLEARANCE + 1e-6
            hi = np.array([max(dx0, dx1), max(dz0, dz1)]) + DOOR_CLEARANCE - 1e-6
            for b in boxes:
                overlap = b[0] < hi[0] and b[3] > lo[0] and b[2] < hi[1] and b[5] > lo[1]
                assert not overlap, "furniture within 0.8 m of a doorway"
    assert total > 0


# -- appearance and normals ------------------------------------------------------------------------
def test_floor_faces_point_up_and_rooms_look_different(scenes):
    for s in scenes:
        rc = _raycaster(s)
        normals = _face_normals(s)
        c = _centers(s)
        n = len(c)
        origins = np.stack([c[:, 0], np.full(n, 1.5), c[:, 1]], 1)
        t_hit, prim, _ = _cast(rc, origins, np.tile([0.0, -1.0, 0.0], (n, 1)))
        assert np.allclose(t_hit, 1.5, atol=1e-4)  # the floor, top at y = 0
        assert np.all(normals[prim, 1] > 0.999)
        floor_looks = {(tuple(np.round(s.face_colors[p], 4)), int(s.face_patterns[p])) for p in prim}
        assert len({tuple(np.round(s.face_colors[p], 4)) for p in prim}) == n, "two rooms share a floor colour"
        assert len(floor_looks) == n
        # ceiling above at wall height, facing down
        t_hit, prim, _ = _cast(rc, origins, np.tile([0.0, 1.0, 0.0], (n, 1)))
        assert np.allclose(t_hit, CFG.wall_height - 1.5, atol=1e-4) and np.all(normals[prim, 1] < -0.999)
        # every wall face facing into a room carries that room's own look
        tri = s.vertices[s.faces].astype(np.float64)
        vertical = np.abs(normals[:, 1]) < 1e-6
        probe = tri.mean(1) + 0.02 * normals
        rooms = np.array(s.info["rooms"])
        looks = {}
        for f in np.nonzero(vertical & (probe[:, 1] > 0.05) & (probe[:, 1] < CFG.wall_height - 0.05))[0]:
            x, z = probe[f, 0], probe[f, 2]
            inside = np.nonzero((x >= rooms[:, 0]) & (x < rooms[:, 2]) & (z >= rooms[:, 1]) & (z < rooms[:, 3]))[0]
            if len(inside) and tri[f, :, 1].max() > 1.05:  # a wall (taller than any furniture)
                looks.setdefault(int(inside[0]), set()).add(
                    (tuple(np.round(s.face_colors[f], 4)), int(s.face_patterns[f]), float(s.face_pattern_scales[f]))
                )
        assert sorted(looks) == list(range(n))
        assert all(len(v) == 1 for v in looks.values())
        assert len({next(iter(v))[0] for v in looks.values()}) == n, "two rooms share a wall colour"


def test_visible_faces_face_the_viewer(scenes):
    for s in scenes[:10]:
        rc = _raycaster(s)
        normals = _face_normals(s)
        c = _centers(s)
        ang = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        elev = np.array([-0.6, -0.2, 0.0, 0.3, 0.7])
        d = np.array([[np.cos(a) * np.cos(e), np.sin(e), np.sin(a) * np.cos(e)] for a in ang for e in elev])
        for cx, cz in c:
            t_hit, prim, dirs = _cast(rc, np.tile([cx, 1.2, cz], (len(d), 1)), d)
            assert np.all(np.isfinite(t_hit)), "a ray escaped the closed house"
            assert np.all(np.einsum("ij,ij->i", normals[prim], dirs) < 0), "a face points away from the room"


# -- config validation -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "key,value",
    [
        ("door_width", 0.5),
        ("min_rooms", 0),
        ("max_rooms", 2),
        ("min_area", -1.0),
        ("max_area", 10.0),
        ("wall_thickness", 0.0),
        ("wall_height", 0.5),
        ("max_furniture_per_room", -1),
        ("num_train_scenes", -1),
        ("num_test_scenes", 1.5),
    ],
)
def test_bad_config_names_the_key(key, value):
    cfg = dataclasses.replace(CFG, **{key: value})
    with pytest.raises(ValueError, match=key):
        ProceduralSceneSource(cfg)
    with pytest.raises(ValueError, match=key):
        generate_apartment(0, cfg)


def test_door_width_error_gives_range():
    with pytest.raises(ValueError, match=r"door_width.*0\.9"):
        ProceduralSceneSource(dataclasses.replace(CFG, door_width=0.8))


# -- scene source ----------------------------------------------------------------------------------
def test_registered_and_builds_from_registry():
    assert SCENE_SOURCES.get("procedural") is ProceduralSceneSource
    cfg = SCENE_SOURCES.make_config("procedural", {"num_val_scenes": 3})
    src = SCENE_SOURCES.build("procedural", cfg)
    assert src.scene_ids("val") == ["procedural/val/0", "procedural/val/1", "procedural/val/2"]
    # a plain mapping (as a composed Hydra config gives) works too, a typed one is kept as it is
    assert ProceduralSceneSource(dataclasses.asdict(cfg)).cfg == cfg
    assert ProceduralSceneSource(cfg).cfg is cfg
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['min_room'\] in the procedural scene config; valid keys"):
        ProceduralSceneSource({"min_room": 2})


def test_scene_ids_and_load():
    src = ProceduralSceneSource(dataclasses.replace(CFG, num_test_scenes=0))
    ids = src.scene_ids("train")
    assert len(ids) == 40 and ids[0] == "procedural/train/0" and ids[-1] == "procedural/train/39"
    assert src.scene_ids("val", count=2) == ["procedural/val/0", "procedural/val/1"]
    with pytest.raises(ValueError, match=r"11.*10|10.*11"):
        src.scene_ids("val", count=11)
    with pytest.raises(ValueError, match="num_test_scenes"):
        src.scene_ids("test")
    with pytest.raises(ValueError, match="train"):
        src.scene_ids("dev")
    s = src.load("procedural/val/3")
    ref = generate_apartment(scene_seed("val", 3), src.cfg)
    assert s.scene_id == "procedural/val/3"
    assert np.array_equal(s.vertices, ref.vertices) and np.array_equal(s.face_colors, ref.face_colors)
    assert not np.array_equal(src.load("procedural/train/3").face_colors[:10], s.face_colors[:10])
    for bad in ("procedural/dev/1", "procedural/train/x", "train/1", "procedural/train/1000000"):
        with pytest.raises(SceneError, match="procedural/<split>/<index>|range"):
            src.load(bad)

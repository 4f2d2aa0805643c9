"""Tests of multion.sim.episodes.episode: generation, MultiON json.gz files, scene resolution, validation."""

from __future__ import annotations

import dataclasses
import gzip
import json
import math

import numpy as np
import pytest
import trimesh

from multion.sim.episodes.episode import (
    MIN_SEPARATION,
    Episode,
    EpisodeDataset,
    EpisodeFileError,
    EpisodeGeneratorConfig,
    generate_episodes,
    heading_to_quaternion,
    quaternion_to_heading,
    resolve_scene_source,
    validate_episode,
)
from multion.sim.episodes.files import load_episodes, save_episodes
from multion.sim.navigation import NavGrid
from multion.sim.procedural import ProceduralSceneConfig, ProceduralSceneSource
from multion.sim.scene import GoalObject, Scene, SceneError, SceneSource

SMALL = ProceduralSceneConfig(min_rooms=2, max_rooms=3, min_area=30, max_area=45, num_train_scenes=3, num_val_scenes=2)
WALL_H = 2.5
WALL_T = 0.1


@pytest.fixture(scope="module")
def source():
    return ProceduralSceneSource(SMALL)


@pytest.fixture(scope="module")
def grids(source):
    cache = {}

    def get(scene_id):
        if scene_id not in cache:
            cache[scene_id] = NavGrid.from_scene(source.load(scene_id))
        return cache[scene_id]

    return get


@pytest.fixture(scope="module")
def val3(source):
    return generate_episodes(source, "val", 6, EpisodeGeneratorConfig(num_goals=3, seed=0))


def _same(a: Episode, b: Episode, exact: bool = True) -> bool:
    close = np.array_equal if exact else (lambda x, y: np.allclose(x, y, rtol=0, atol=1e-12))
    return (
        a.episode_id == b.episode_id
        and a.scene_id == b.scene_id
        and close(a.start_position, b.start_position)
        and close(a.start_rotation, b.start_rotation)
        and [g.class_id for g in a.goals] == [g.class_id for g in b.goals]
        and all(close(g.position, h.position) for g, h in zip(a.goals, b.goals))
        and close(np.array(a.reference_lengths), np.array(b.reference_lengths))
    )


# -- rotations --------------------------------------------------------------------------------
def test_heading_quaternion_round_trip():
    thetas = np.array([0.0, 0.3, -0.3, 1.5, -2.9, math.pi, 3.0])
    q = heading_to_quaternion(thetas)
    assert q.shape == (7, 4)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert np.allclose(q[:, [0, 2]], 0.0)
    back = quaternion_to_heading(q)
    assert np.allclose(back, thetas)
    # -q is the same rotation; a non-unit quaternion has the heading of its normalised self
    assert np.allclose(quaternion_to_heading(-q), thetas)
    assert quaternion_to_heading(3.7 * heading_to_quaternion(0.8)) == pytest.approx(0.8)
    # -pi wraps to +pi: the range is (-pi, pi]
    assert quaternion_to_heading(heading_to_quaternion(-math.pi)) == pytest.approx(math.pi)
    # theta = 0 looks along -z, +pi/2 along -x (turned left)
    assert quaternion_to_heading([0, 0, 0, 1]) == pytest.approx(0.0)
    with pytest.raises(ValueError, match="zero quaternion"):
        quaternion_to_heading([0, 0, 0, 0])


def test_episode_normalises_and_rejects_zero_rotation():
    ep = Episode("e", "s", [1, 0, 2], [0, 0.0802, 0, 0.2788], [GoalObject(0, [3, 0, 3])])
    assert np.linalg.norm(ep.start_rotation) == pytest.approx(1.0)
    assert ep.start_heading == pytest.approx(2 * math.atan2(0.0802, 0.2788))
    assert ep.num_goals == 1
    with pytest.raises(ValueError, match="zero quaternion"):
        Episode("e", "s", [1, 0, 2], [0, 0, 0, 0], [GoalObject(0, [3, 0, 3])])
    with pytest.raises(ValueError, match="duplicate goal class 'cylinder_red'"):
        Episode("e", "s", [1, 0, 2], [0, 0, 0, 1], [GoalObject(0, [3, 0, 3]), GoalObject(0, [4, 0, 4])])


# -- generation -------------------------------------------------------------------------------
def test_generation_is_deterministic(source, val3):
    again = generate_episodes(source, "val", 6, EpisodeGeneratorConfig(num_goals=3, seed=0))
    assert all(_same(a, b) for a, b in zip(val3, again))
    other = generate_episodes(source, "val", 6, EpisodeGeneratorConfig(num_goals=3, seed=1))
    assert not any(_same(a, b) for a, b in zip(val3, other))
    # episode i depends on (seed, split, i) only: a shorter run is a prefix
    prefix = generate_episodes(source, "val", 2, EpisodeGeneratorConfig(num_goals=3, seed=0))
    assert all(_same(a, b) for a, b in zip(val3[:2], prefix))


@pytest.mark.parametrize("k", [1, 2, 3, 5])
def test_generated_episodes_satisfy_the_task_rules(source, grids, k):
    cfg = EpisodeGeneratorConfig(num_goals=k, seed=3)
    eps = generate_episodes(source, "val", 4, cfg)
    assert [e.episode_id for e in eps] == [f"val_{i}" for i in range(4)]
    for ep in eps:
        grid = grids(ep.scene_id)
        assert ep.num_goals == k
        assert len(set(ep.goal_classes)) == k
        assert len(ep.reference_lengths) == k
        assert np.linalg.norm(ep.start_rotation) == pytest.approx(1.0)
        points = np.vstack([ep.start_position[None], ep.goal_positions])
        assert grid.is_navigable(points).all()
        labels = grid.components()
        rows, cols = grid.world_to_cell(points)
        assert len(set(labels[rows, cols].tolist())) == 1
        assert (labels[rows, cols] == labels[grid.largest_component_mask()][0]).all()
        # independent re-check of every leg: drawn in range by the previous point's field, its
        # length measured with the goal's field at the previous point (the task's direction)
        for i in range(k):
            d = float(grid.geodesic_field(points[i]).lookup(points[i + 1]))
            assert cfg.min_distance <= d <= cfg.max_distance
            assert float(grid.geodesic_field(points[i + 1]).lookup(points[i])) == ep.reference_lengths[i]
            assert d == pytest.approx(ep.reference_lengths[i], abs=grid.cell_size)
        assert ep.info["geodesic_distance"] == pytest.approx(sum(ep.reference_lengths))
        # goals are distinct things to find: apart from each other and from the start
        xz = points[:, [0, 2]]
        sep = np.linalg.norm(xz[:, None] - xz[None], axis=-1) + np.eye(k + 1) * 1e9
        assert sep.min() >= MIN_SEPARATION - 1e-9


def test_generated_episodes_validate_with_their_own_lengths(grids, val3):
    for ep in val3:
        assert validate_episode(ep, grids(ep.scene_id)) == ep.reference_lengths  # exactly


def test_generated_episodes_and_the_task_measure_the_same_lengths(source, val3):
    # One direction everywhere (the goal's field at the previous point): an episode without
    # stored lengths gets, in the task, exactly the generator's.
    from multion.sim.render import RENDERERS
    from multion.sim.simulator import Simulator
    from multion.sim.task.multi_on import MultiONTask, TaskConfig

    scene_ids = sorted({e.scene_id for e in val3})
    sim = Simulator(
        [source.load(s) for s in scene_ids], 1, renderer=RENDERERS.typed({"name": "open3d", "width": 16, "height": 16})
    )
    task = MultiONTask(TaskConfig(), sim, None)
    for ep in val3:
        bare = Episode(ep.episode_id, ep.scene_id, ep.start_position, ep.start_rotation, ep.goals, [], ep.info)
        task.reset_env(0, bare)
        assert task.stats.reference_lengths[0, : ep.num_goals].tolist() == ep.reference_lengths
        assert task.stats.distance_to_goal[0] == ep.reference_lengths[0]  # leg 1 = the initial distance


def test_an_episode_file_is_played_with_its_stored_lengths(tmp_path, grids, val3):
    from multion.sim.envs.env import make_vector_env

    stored = [[round(v + 1.0 + 0.5 * j, 3) for j, v in enumerate(ep.reference_lengths)] for ep in val3[:2]]
    eps = [
        Episode(ep.episode_id, ep.scene_id, ep.start_position, ep.start_rotation, ep.goals, lengths, {})
        for ep, lengths in zip(val3, stored)
    ]
    path = tmp_path / "stored.json.gz"
    save_episodes(str(path), eps)
    scene = {"name": "procedural", **{f.name: getattr(SMALL, f.name) for f in dataclasses.fields(SMALL)}}
    env = make_vector_env(
        {
            "scene": scene,
            "dataset": {"path": str(path), "split": "val"},
            "renderer": {"name": "open3d", "width": 16, "height": 16},
            "sensors": {"target_class": {"name": "target_class"}},
        },
        num_envs=2,
    )
    env.reset(seed=0)
    for i, ep in enumerate(val3[:2]):
        assert env.task.episodes[i].episode_id == ep.episode_id
        measured = validate_episode(ep, grids(ep.scene_id))
        assert measured != stored[i]
        assert env.task.stats.reference_lengths[i, :3].tolist() == stored[i]  # L* and L*_k: the file's
        assert env.task.stats.distance_to_goal[i] == measured[0]  # the reward's distance: the field's


def test_episodes_spread_over_scenes_and_splits_disjoint(source, val3):
    ds = EpisodeDataset(val3)
    groups = ds.by_scene()
    assert sorted(groups) == ["procedural/val/0", "procedural/val/1"]
    assert [len(v) for v in groups.values()] == [3, 3]
    assert [e.scene_id for e in val3[:2]] == ["procedural/val/0", "procedural/val/1"]
    train = generate_episodes(source, "train", 3, EpisodeGeneratorConfig(num_goals=1), num_scenes=3)
    assert {e.scene_id for e in train} == {f"procedural/train/{i}" for i in range(3)}
    assert not {e.scene_id for e in train} & set(groups)
    # different scene ids are different houses, not relabelled copies
    a, b = source.load("procedural/train/0"), source.load("procedural/val/0")
    assert a.vertices.shape != b.vertices.shape or not np.allclose(a.vertices, b.vertices)


def test_impossible_distances_raise_naming_the_scene(source):
    cfg = EpisodeGeneratorConfig(num_goals=2, min_distance=60.0, max_distance=80.0, max_tries=3)
    with pytest.raises(ValueError, match=r"procedural/val/0.*min_distance=60\.0.*max_distance=80\.0"):
        generate_episodes(source, "val", 1, cfg)


@pytest.mark.parametrize("k", [0, 9])
def test_bad_num_goals_raises(source, k):
    with pytest.raises(ValueError, match=rf"num_goals={k}.*1\.\.8"):
        generate_episodes(source, "val", 1, EpisodeGeneratorConfig(num_goals=k))


def test_split_without_scenes_raises():
    src = ProceduralSceneSource(ProceduralSceneConfig(num_test_scenes=0))
    with pytest.raises(ValueError, match="'test'"):
        generate_episodes(src, "test", 1, EpisodeGeneratorConfig())

    class Empty(SceneSource):
        def scene_ids(self, split, count=None):
            return []

    with pytest.raises(ValueError, match="split 'val' has no scenes"):
        generate_episodes(Empty(), "val", 1, EpisodeGeneratorConfig())


def test_dataset_generate_and_progress(source):
    ds = EpisodeDataset.generate(source, "val", 2, EpisodeGeneratorConfig(num_goals=2), progress=True)
    assert len(ds) == 2 and ds[1].episode_id == "val_1" and len(ds[:1]) == 1


# -- files ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["eps.json.gz", "eps.json"])
def test_save_load_round_trip(tmp_path, val3, name):
    path = tmp_path / name
    save_episodes(str(path), val3)
    back = load_episodes(str(path))
    assert len(back) == len(val3)
    assert all(_same(a, b, exact=False) for a, b in zip(val3, back))
    assert all(b.info["geodesic_distance"] == pytest.approx(a.info["geodesic_distance"]) for a, b in zip(val3, back))
    if name.endswith(".gz"):
        with gzip.open(path, "rt") as f:
            raw = json.load(f)
        assert raw["category_to_task_category_id"]["cylinder_cyan"] == 7
        assert raw["episodes"][0]["goals"][0]["object_category"].startswith("cylinder_")
        assert len(raw["episodes"][0]["info"]["reference_lengths"]) == 3
    ds = EpisodeDataset(val3)
    save_episodes(str(tmp_path / "ds.json.gz"), ds.episodes)
    assert all(_same(a, b, exact=False) for a, b in zip(val3, load_episodes(str(tmp_path / "ds.json.gz"))))


def _challenge_episode(**overrides):
    ep = {
        "episode_id": "45",
        "scene_id": "mp3d/QUCTc6BB5sX/QUCTc6BB5sX.glb",
        "start_position": [-3.7598, 0.1548, 8.7082],
        "start_rotation": [0, 0.0802, 0, 0.2788],
        "info": {"geodesic_distance": 29.87},
        "start_room": None,
        "shortest_paths": [[]],
        "goals": [
            {"object_category": c, "position": p, "radius": None, "room_id": None, "room_name": None}
            for c, p in [
                ("cylinder_red", [7.9557, 0.1548, 5.6786]),
                ("cylinder_pink", [0.6837, 0.1548, 5.5549]),
                ("cylinder_green", [-6.8564, 0.1548, 6.0397]),
            ]
        ],
    }
    ep.update(overrides)
    return ep


def _write_challenge(path, episodes):
    table = {
        f"cylinder_{c}": i for i, c in enumerate(["red", "green", "blue", "yellow", "white", "pink", "black", "cyan"])
    }
    data = {"category_to_task_category_id": table, "category_to_mp3d_category_id": table, "episodes": episodes}
    with gzip.open(path, "wt") as f:
        json.dump(data, f)
    return str(path)


def test_challenge_format_file_loads(tmp_path):
    path = _write_challenge(tmp_path / "val.json.gz", [_challenge_episode()])
    (ep,) = load_episodes(path)
    assert ep.episode_id == "45" and ep.scene_id == "mp3d/QUCTc6BB5sX/QUCTc6BB5sX.glb"
    assert np.linalg.norm(ep.start_rotation) == pytest.approx(1.0)
    q = np.array([0, 0.0802, 0, 0.2788]) / np.linalg.norm([0.0802, 0.2788])
    assert np.allclose(ep.start_rotation, q)
    assert ep.start_heading == pytest.approx(2 * math.atan2(0.0802, 0.2788))
    assert ep.goal_classes == [0, 5, 1]
    assert np.allclose(ep.goals[2].position, [-6.8564, 0.1548, 6.0397])
    assert ep.reference_lengths == [] and ep.info["geodesic_distance"] == pytest.approx(29.87)


def test_unknown_category_names_file_episode_and_value(tmp_path):
    bad = _challenge_episode()
    bad["goals"][1]["object_category"] = "cylinder_purple"
    path = _write_challenge(tmp_path / "bad.json.gz", [bad])
    with pytest.raises(EpisodeFileError) as e:
        load_episodes(path)
    msg = str(e.value)
    assert "bad.json.gz" in msg and "'45'" in msg and "cylinder_purple" in msg and "cylinder_cyan" in msg


def test_missing_keys_name_file_episode_and_key(tmp_path):
    bad = _challenge_episode()
    del bad["start_rotation"]
    path = _write_challenge(tmp_path / "nokey.json.gz", [bad])
    with pytest.raises(EpisodeFileError, match=r"nokey\.json\.gz.*start_rotation"):
        load_episodes(path)
    bad = _challenge_episode()
    del bad["goals"][0]["position"]
    path = _write_challenge(tmp_path / "nopos.json.gz", [bad])
    with pytest.raises(EpisodeFileError, match=r"nopos\.json\.gz.*'45'.*goal 0.*position"):
        load_episodes(path)
    path = tmp_path / "top.json"
    path.write_text(json.dumps({"category_to_task_category_id": {}}))
    with pytest.raises(EpisodeFileError, match=r"top\.json.*episodes"):
        load_episodes(str(path))


def test_bad_values_name_file_episode_and_value(tmp_path):
    dup = _challenge_episode()
    dup["goals"][2]["object_category"] = "cylinder_red"
    with pytest.raises(EpisodeFileError, match=r"dup\.json\.gz.*'45'.*duplicate goal class 'cylinder_red'"):
        load_episodes(_write_challenge(tmp_path / "dup.json.gz", [dup]))
    zero = _challenge_episode(start_rotation=[0, 0, 0, 0])
    with pytest.raises(EpisodeFileError, match=r"zero\.json\.gz.*'45'.*zero quaternion"):
        load_episodes(_write_challenge(tmp_path / "zero.json.gz", [zero]))
    short = _challenge_episode(start_position=[1.0, 2.0])
    with pytest.raises(EpisodeFileError, match=r"short\.json\.gz.*'45'.*start_position.*\[1\.0, 2\.0\]"):
        load_episodes(_write_challenge(tmp_path / "short.json.gz", [short]))


def test_garbage_files_raise_naming_the_file(tmp_path):
    garbage = tmp_path / "garbage.json.gz"
    garbage.write_bytes(b"this is not gzip at all")
    with pytest.raises(EpisodeFileError, match=r"garbage\.json\.gz.*gzip"):
        load_episodes(str(garbage))
    good = gzip.compress(json.dumps({"episodes": []}).encode())
    trunc = tmp_path / "trunc.json.gz"
    trunc.write_bytes(good[: len(good) // 2])
    with pytest.raises(EpisodeFileError, match=r"trunc\.json\.gz.*gzip"):
        load_episodes(str(trunc))
    notjson = tmp_path / "notjson.json.gz"
    notjson.write_bytes(gzip.compress(b"{not json"))
    with pytest.raises(EpisodeFileError, match=r"notjson\.json\.gz.*JSON"):
        load_episodes(str(notjson))
    with pytest.raises(FileNotFoundError, match=r"nowhere\.json\.gz"):
        load_episodes(str(tmp_path / "nowhere.json.gz"))


def test_an_episode_file_that_expands_past_the_bound_is_refused_reading_no_further(tmp_path, monkeypatch):
    """8 MiB of JSON in a few KiB of gzip, against a bound of 4: reading stops at the bound + 1 byte."""
    from multion.sim.episodes import files as episode_files

    bomb = tmp_path / "bomb.json.gz"
    with gzip.open(bomb, "wb", compresslevel=9) as f:
        f.write(b'{"episodes": [' + b" " * (2**20) * 8)
    assert bomb.stat().st_size < 2**20
    monkeypatch.setattr(episode_files, "MAX_EPISODE_JSON_BYTES", 4 * 2**20)  # 8 MiB of JSON: over 4
    read = []
    real = gzip.GzipFile.read
    monkeypatch.setattr(gzip.GzipFile, "read", lambda self, n=-1: read.append(n) or real(self, n))
    with pytest.raises(
        EpisodeFileError, match=r"bomb\.json\.gz holds more than 4 MiB of JSON once decompressed.*split"
    ):
        load_episodes(str(bomb))
    assert read == [4 * 2**20 + 1]
    plain = tmp_path / "plain.json"
    plain.write_bytes(b" " * (5 * 2**20))
    with pytest.raises(EpisodeFileError, match=r"plain\.json holds more than 4 MiB of JSON, the most"):
        load_episodes(str(plain))


# -- scenes -----------------------------------------------------------------------------------
def test_resolve_scene_source(tmp_path):
    with pytest.raises(SceneError) as e:
        resolve_scene_source("mp3d/QUCTc6BB5sX/QUCTc6BB5sX.glb", scenes_dir=str(tmp_path))
    msg = str(e.value)
    assert "mp3d/QUCTc6BB5sX/QUCTc6BB5sX.glb" in msg
    assert str(tmp_path / "mp3d" / "QUCTc6BB5sX" / "QUCTc6BB5sX.glb") in msg
    assert "scenes_dir=" in msg
    scene = resolve_scene_source("procedural/val/1", procedural_cfg=SMALL)
    assert scene.scene_id == "procedural/val/1"
    assert np.array_equal(scene.vertices, ProceduralSceneSource(SMALL).load("procedural/val/1").vertices)
    # a mesh file under scenes_dir resolves to a Scene keeping the episode's scene id
    (tmp_path / "mine").mkdir()
    trimesh.creation.box(extents=(4, 0.1, 4)).export(str(tmp_path / "mine" / "slab.glb"))
    mesh = resolve_scene_source("mine/slab.glb", scenes_dir=str(tmp_path))
    assert mesh.scene_id == "mine/slab.glb" and mesh.num_faces == 12


# -- validation -------------------------------------------------------------------------------
def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2))


def _closed_room(x0, x1, z0, z1):
    t = WALL_T
    return [
        _box((x0 - t, -0.1, z0 - t), (x1 + t, 0.0, z1 + t)),  # floor slab, top at y = 0
        _box((x0 - t, 0, z0 - t), (x0, WALL_H, z1 + t)),
        _box((x1, 0, z0 - t), (x1 + t, WALL_H, z1 + t)),
        _box((x0, 0, z0 - t), (x1, WALL_H, z0)),
        _box((x0, 0, z1), (x1, WALL_H, z1 + t)),
    ]


@pytest.fixture(scope="module")
def two_rooms():
    """Two closed 3 x 3 m rooms, x in [-4, -1] and [1, 4], with no floor between them."""
    mesh = trimesh.util.concatenate(_closed_room(-4, -1, -1.5, 1.5) + _closed_room(1, 4, -1.5, 1.5))
    f = len(mesh.faces)
    scene = Scene("test/two_rooms", mesh.vertices, mesh.faces, np.zeros((f, 3)), np.zeros(f), np.ones(f))
    return NavGrid.from_scene(scene)


def _ep(start, goals):
    return Episode("ep7", "test/two_rooms", start, heading_to_quaternion(0.0), [GoalObject(c, p) for c, p in goals])


def test_validate_episode_accepts_a_good_episode(two_rooms):
    ep = _ep([-3.5, 0, 0], [(0, [-1.5, 0, 0]), (3, [-3.5, 0, 1.0])])
    lengths = validate_episode(ep, two_rooms)
    assert lengths[0] == pytest.approx(2.0, abs=0.1)
    assert lengths[1] == pytest.approx(math.hypot(2.0, 1.0), abs=0.1)


def test_validate_episode_catches_goal_off_the_navigable_area(two_rooms):
    ep = _ep([-3.5, 0, 0], [(0, [-2.5, 0, 0]), (2, [0.0, 0, 0])])  # between the rooms: no floor
    with pytest.raises(
        ValueError, match=r"'ep7'.*goal 2 \(cylinder_blue at \(0\.000, 0\.000, 0\.000\)\).*not on the navigable"
    ):
        validate_episode(ep, two_rooms)
    ep = _ep([-3.5, 0, 0], [(4, [-1.0, 0, 0])])  # inside room A's wall
    with pytest.raises(ValueError, match=r"cylinder_white.*not on the navigable"):
        validate_episode(ep, two_rooms)


def test_validate_episode_catches_unreachable_goal(two_rooms):
    ep = _ep([-3.5, 0, 0], [(0, [-2.0, 0, 0]), (6, [2.5, 0, 0])])  # goal 2 in the other room
    with pytest.raises(ValueError, match=r"'ep7'.*goal 2 \(cylinder_black.*unreachable from goal 1 \(cylinder_red"):
        validate_episode(ep, two_rooms)


def test_validate_episode_catches_bad_start(two_rooms):
    ep = _ep([0.0, 0, 0], [(0, [-2.0, 0, 0])])
    with pytest.raises(ValueError, match=r"'ep7'.*start position"):
        validate_episode(ep, two_rooms)

"""Playing episode files: the scene options they record, snapping onto the navigable area,
skipped episodes, several floors, and round trips for procedural houses and y-up, z-up and
scaled meshes."""

import gzip
import json

import numpy as np
import pytest

from multion.sim.episodes.dataset import DatasetConfig, SceneMismatchError, load_dataset
from multion.sim.episodes.episode import resolve_scene_source
from multion.sim.episodes.files import load_episode_file, save_episodes
from multion.sim.navigation import NavigationConfig
from tests.sim.house_meshes import STOREY, WALL_T, house, to_z_up, write_episodes

SMALL = dict(name="procedural", min_rooms=2, max_rooms=2, min_area=30, max_area=40, num_val_scenes=1)
GEN = dict(num_episodes=3, num_goals=2, max_distance=7.0)


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    house(1).export(d / "house.glb")
    to_z_up(house(1)).export(d / "house_zup.ply")
    house(1).apply_scale(100.0).export(d / "house_cm.obj")  # centimetres
    house(2).export(d / "two.glb")
    return d


def _round_trip(tmp_path, scene_cfg, run_scene=None, nav=None):
    eps, scenes, grids = load_dataset(DatasetConfig(**GEN), scene_cfg, nav)
    path = tmp_path / "eps.json.gz"
    save_episodes(str(path), eps, scene=scene_cfg, navigation=nav or NavigationConfig())
    back, scenes2, grids2 = load_dataset(DatasetConfig(path=str(path)), run_scene, nav)
    assert [e.episode_id for e in back] == [e.episode_id for e in eps]
    for a, b in zip(eps, back):
        assert a.scene_id == b.scene_id
        assert np.allclose(a.start_position, b.start_position) and np.allclose(a.goal_positions, b.goal_positions)
        assert np.allclose(a.reference_lengths, b.reference_lengths)
    assert np.array_equal(grids[0].navigable, grids2[0].navigable)
    return path


def test_round_trip_procedural_records_its_scene_config(tmp_path):
    path = _round_trip(tmp_path, SMALL, run_scene=SMALL)
    ef = load_episode_file(str(path))
    assert ef.scene["min_rooms"] == 2 and ef.navigation["cell_size"] == 0.05
    # another procedural config is named, not reported as a start off the grid
    with pytest.raises(
        SceneMismatchError,
        match=r"scene procedural/val/0 was generated with scene.min_rooms=2 "
        r"scene.max_rooms=2 scene.min_area=30 scene.max_area=40, this run "
        r"has scene.min_rooms=4 scene.max_rooms=7",
    ):
        load_dataset(DatasetConfig(path=str(path)), None)
    # the scene counts do not change a scene: not a mismatch
    load_dataset(DatasetConfig(path=str(path)), {**SMALL, "num_val_scenes": 5})
    with pytest.raises(
        SceneMismatchError,
        match=r"made with navigation.cell_size=0.05, this run has "
        r"navigation.cell_size=0.1",
    ):
        load_dataset(DatasetConfig(path=str(path)), SMALL, NavigationConfig(cell_size=0.1))


@pytest.mark.parametrize(
    "name,options",
    [
        ("house.glb", {}),
        ("house_zup.ply", {"up_axis": "z"}),
        ("house_cm.obj", {"scale": 0.01}),
    ],
)
def test_round_trip_meshes(tmp_path, meshes, name, options):
    cfg = {"name": "mesh", "path": str(meshes / name), **options}
    # played with the options the file records, whatever the run's default scene is
    _round_trip(tmp_path, cfg, run_scene=None)
    _round_trip(tmp_path, cfg, run_scene=cfg)
    if options:  # the run's own mesh options contradicting the file's are named
        wrong = {"name": "mesh", "path": str(meshes / name)}
        key = next(iter(options))
        with pytest.raises(SceneMismatchError, match=rf"was generated with scene.{key}=.*this run has scene.{key}="):
            load_dataset(DatasetConfig(path=str(tmp_path / "eps.json.gz")), wrong)


def test_a_relative_scene_path_resolves_from_the_current_folder(tmp_path, meshes, monkeypatch):
    monkeypatch.chdir(meshes)
    cfg = {"name": "mesh", "path": "house_zup.ply", "up_axis": "z"}
    _round_trip(tmp_path, cfg)


def test_a_file_made_elsewhere_plays_with_the_run_s_mesh_options(tmp_path, meshes):
    path = write_episodes(
        tmp_path / "ext.json.gz",
        [
            {"scene_id": "house_zup.ply", "start": (1.5, 0.0, 2.5), "goals": [("cylinder_red", (6.5, 0.0, 2.5))]},
        ],
    )
    from multion.sim.floors import _REGISTRY, MeshWarning

    _REGISTRY.clear()
    with pytest.warns(MeshWarning, match=r"house_zup.ply: .*the up axis looks wrong; try scene.up_axis=z"):
        load_dataset(DatasetConfig(path=path, scenes_dir=str(meshes)), None)  # y-up: the house lies on its side
    eps, _, _ = load_dataset(
        DatasetConfig(path=path, scenes_dir=str(meshes)), {"name": "mesh", "path": "unused", "up_axis": "z"}
    )
    assert len(eps) == 1 and eps[0].reference_lengths[0] > 4.9


def test_empty_episode_file_is_named(tmp_path):
    path = tmp_path / "empty.json.gz"
    with gzip.open(path, "wt") as f:
        json.dump({"episodes": []}, f)
    with pytest.raises(ValueError, match=r"episode file .*empty.json.gz holds no episodes"):
        load_dataset(DatasetConfig(path=str(path)), None)


def test_snapping_skipping_and_strict(tmp_path, meshes, capsys):
    sid = "house.glb"
    near_wall = (WALL_T + 0.12, 0.0, 2.5)  # 12 cm from a wall: valid for a 0.1 m agent, not on the eroded grid
    path = write_episodes(
        tmp_path / "f.json.gz",
        [
            {
                "episode_id": "snapped",
                "scene_id": sid,
                "start": near_wall,
                "goals": [("cylinder_red", (6.5, 0.0, 2.5))],
                "reference_lengths": [99.0],
            },
            {
                "episode_id": "exact",
                "scene_id": sid,
                "start": (1.5, 0.0, 2.5),
                "goals": [("cylinder_red", (6.5, 0.0, 2.5))],
                "reference_lengths": [99.0],
            },
            {
                "episode_id": "outside",
                "scene_id": sid,
                "start": (1.5, 0.0, 2.5),
                "goals": [("cylinder_red", (9.0, 0.0, 2.5))],
            },
            {
                "episode_id": "floating",
                "scene_id": sid,
                "start": (1.5, 1.2, 2.5),
                "goals": [("cylinder_red", (6.5, 1.2, 2.5))],
            },
        ],
    )
    eps, _, grids = load_dataset(DatasetConfig(path=path, scenes_dir=str(meshes)), None)
    out = capsys.readouterr().out
    assert [e.episode_id for e in eps] == ["snapped", "exact"]
    snapped, exact = eps
    assert 0 < np.linalg.norm(snapped.start_position - near_wall) < 0.04 + 1e-9
    assert grids[0].is_navigable(snapped.start_position[None])[0]
    assert snapped.reference_lengths[0] != 99.0 and abs(snapped.reference_lengths[0] - 6.25) < 0.1  # measured again
    assert exact.reference_lengths == [99.0]  # nothing moved: the file's own length
    assert out.count("moved 1 of 4 points") == 1
    assert "skipped episode 'outside'" in out and "goal 1 (cylinder_red) at (9.00, 0.00, 2.50) is" in out
    assert "dataset.snap_distance=0.25" in out
    assert "skipped episode 'floating'" in out and "is on no floor" in out
    assert "playing 2 of 4 episodes (2 skipped)" in out
    # a larger snap distance takes the goal outside the house back in
    eps, _, _ = load_dataset(DatasetConfig(path=path, scenes_dir=str(meshes), snap_distance=1.5), None)
    assert "outside" in [e.episode_id for e in eps]
    with pytest.raises(
        ValueError, match=r"episode 'snapped'.*1 point\(s\) off the navigable area.*dataset.strict=true"
    ):
        load_dataset(DatasetConfig(path=path, scenes_dir=str(meshes), strict=True), None)
    with pytest.raises(ValueError, match=r"dataset.snap_distance=-1 is invalid"):
        load_dataset(DatasetConfig(path=path, scenes_dir=str(meshes), snap_distance=-1), None)


def test_episodes_on_the_upper_floor_play_there(tmp_path, meshes, capsys):
    from multion.sim.envs.env import make_vector_env

    up = STOREY + 0.07  # a navmesh point a little above the floor, as habitat writes them
    path = write_episodes(
        tmp_path / "two.json.gz",
        [
            {
                "episode_id": "ground",
                "scene_id": "two.glb",
                "start": (1.5, 0.07, 2.5),
                "goals": [("cylinder_red", (6.5, 0.07, 2.5))],
            },
            {
                "episode_id": "upstairs",
                "scene_id": "two.glb",
                "start": (1.5, up, 2.5),
                "goals": [("cylinder_red", (6.5, up, 2.5)), ("cylinder_blue", (6.5, up, 0.8))],
            },
            {
                "episode_id": "stairs",
                "scene_id": "two.glb",
                "start": (1.5, up, 2.5),
                "goals": [("cylinder_red", (6.5, 0.07, 2.5))],
            },
        ],
    )
    eps, scenes, grids = load_dataset(DatasetConfig(path=path, scenes_dir=str(meshes)), None)
    out = capsys.readouterr().out
    assert "skipped episode 'stairs'" in out and "stairs are not modelled" in out and "is on floor 0" in out
    assert [e.scene_id for e in eps] == ["two.glb", "two.glb#floor1"]
    assert [s.scene_id for s in scenes] == ["two.glb", "two.glb#floor1"]
    assert [g.floor_height for g in grids] == pytest.approx([0.0, STOREY])
    env = make_vector_env(
        {
            "dataset": {"path": path, "scenes_dir": str(meshes)},
            "num_envs": 2,
            "renderer": {"name": "open3d", "width": 16, "height": 16},
        }
    )
    env.reset(seed=0)
    eps = env.episodes
    assert env.sim.scene_index.tolist() == [0, 1]
    assert env.sim.positions[1, 1] == pytest.approx(up)  # the camera stands on the upper floor
    assert env.sim.object_positions[1, 0, 1] == pytest.approx(STOREY)  # the goals stand on it too
    assert env.task.stats.distance_to_goal[1] == pytest.approx(eps[1].reference_lengths[0], abs=1e-6)
    # written back, a floor's episodes keep the file's scene id and find their floor again
    save_episodes(str(tmp_path / "back.json.gz"), eps)
    with pytest.raises(TypeError, match=r"save_episodes: navigation= must be a config dataclass or a mapping"):
        save_episodes(str(tmp_path / "bad.json.gz"), eps, navigation={"cell_size": object()})
    assert [e.scene_id for e in load_episode_file(str(tmp_path / "back.json.gz")).episodes] == ["two.glb"] * 2
    again, _, _ = load_dataset(DatasetConfig(path=str(tmp_path / "back.json.gz"), scenes_dir=str(meshes)), None)
    assert [e.scene_id for e in again] == ["two.glb", "two.glb#floor1"]


def test_generated_on_the_upper_floor(tmp_path, meshes):
    cfg = {"name": "mesh", "path": str(meshes / "two.glb"), "floor": 1}
    eps, scenes, grids = load_dataset(DatasetConfig(**GEN), cfg)
    assert all(e.scene_id.endswith("#floor1") and e.start_position[1] == pytest.approx(STOREY) for e in eps)
    assert len(grids) == 1 and grids[0].floor_height == pytest.approx(STOREY)
    _round_trip(tmp_path, cfg, run_scene=None)


def test_challenge_like_file_without_its_scenes_still_names_the_missing_house(tmp_path):
    path = write_episodes(
        tmp_path / "val.json.gz",
        [
            {
                "scene_id": "mp3d/QUCTc6BB5sX/QUCTc6BB5sX.glb",
                "start": (0.0, 0.155, 0.0),
                "goals": [("cylinder_red", (3.0, 0.155, 0.0))],
            },
        ],
    )
    with pytest.raises(ValueError, match=r"scene 'mp3d/QUCTc6BB5sX/QUCTc6BB5sX.glb' not found.*licence"):
        load_dataset(DatasetConfig(path=path, scenes_dir=str(tmp_path)), None)


def test_a_relative_scene_id_that_climbs_out_of_the_scenes_folder_is_refused(tmp_path, meshes):
    """'../x.glb' would load a file outside dataset.scenes_dir (and the current folder), even if it
    exists: refused naming the id; the same house named inside the folder loads."""
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    ep = {"start": (0.0, 0.155, 0.0), "goals": [("cylinder_red", (3.0, 0.155, 0.0))]}
    path = write_episodes(tmp_path / "up.json.gz", [{**ep, "scene_id": f"../../{meshes.name}/house.glb"}])
    with pytest.raises(ValueError, match=r"scene '\.\./\.\./.*house.glb' is refused: a relative scene id stays"):
        load_dataset(DatasetConfig(path=path, scenes_dir=str(scenes)), None)
    with pytest.raises(ValueError, match="climbs out of it"):
        resolve_scene_source("a/../../house.glb", str(scenes))
    assert resolve_scene_source(str(meshes / "house.glb"), str(scenes)).scene_id  # absolute: the user's own file


def test_a_file_of_another_split_is_refused_unless_the_run_says_so(tmp_path):
    """Episodes on procedural/test/... scenes played as dataset.split=val would be reported as val
    results: refused naming the file, an episode, its split and both ways out."""
    small = {**SMALL, "num_test_scenes": 1}
    eps, _, _ = load_dataset(DatasetConfig(split="test", **GEN), small)
    path = tmp_path / "test_eps.json.gz"
    save_episodes(str(path), eps, scene=small, navigation=NavigationConfig())
    assert load_episode_file(str(path)).episodes[0].scene_id == "procedural/test/0"
    with pytest.raises(
        ValueError,
        match=rf"episode file {path}: episode '{eps[0].episode_id}' and 2 more plays a test scene, but "
        r"dataset.split=val; .* Set dataset.split=test, or dataset.check_split=false",
    ):
        load_dataset(DatasetConfig(path=str(path)), small)
    back, _, _ = load_dataset(DatasetConfig(path=str(path), split="test"), small)
    assert len(back) == 3
    back, _, _ = load_dataset(DatasetConfig(path=str(path), check_split=False), small)  # as it is, said so
    assert [e.scene_id for e in back] == [e.scene_id for e in eps]


def test_file_splits_reads_procedural_ids_only():
    from multion.sim.episodes.dataset import file_splits
    from multion.sim.episodes.files import EpisodeFile
    from multion.sim.procedural import procedural_split

    assert procedural_split("procedural/train/12") == "train" and procedural_split("procedural/seed/3") is None
    assert procedural_split("mp3d/abc/abc.glb") is None and procedural_split("procedural/val/x") is None

    class E:
        def __init__(self, i, sid):
            self.episode_id, self.scene_id = i, sid

    ef = EpisodeFile("f", [E(0, "procedural/val/0"), E(1, "procedural/train/2#floor1"), E(2, "house.glb")])
    assert file_splits(ef) == {"val": ["0"], "train": ["1"]}

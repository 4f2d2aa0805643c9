"""Tests of loading triangle mesh files as scenes."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from multion.sim.mesh_scene import MeshSceneConfig, MeshSceneSource, detect_floor_height, load_mesh_scene
from multion.sim.scene import PATTERN_CHECKER, PATTERN_PLAIN, SCENE_SOURCES, SceneError

T = trimesh.transformations.translation_matrix
ROOM_FACES = 5 * 12  # floor slab + 4 walls, 12 triangles per box


def box_room(colored: bool = True, offset=(0.0, 0.0, 0.0), table: bool = False) -> trimesh.Trimesh:
    """A 4 x 3 m room, y up: floor slab with its top at y = 0, four 2.5 m walls."""
    parts = [trimesh.creation.box(extents=(4, 0.1, 3), transform=T((2, -0.05, 1.5)))]
    for ext, c in [
        ((4, 2.5, 0.1), (2, 1.25, 0.05)),
        ((4, 2.5, 0.1), (2, 1.25, 2.95)),
        ((0.1, 2.5, 3), (0.05, 1.25, 1.5)),
        ((0.1, 2.5, 3), (3.95, 1.25, 1.5)),
    ]:
        parts.append(trimesh.creation.box(extents=ext, transform=T(c)))
    if table:
        parts.append(trimesh.creation.box(extents=(1, 0.05, 0.6), transform=T((1, 0.8, 1))))
    if colored:
        for i, p in enumerate(parts):
            p.visual.face_colors = [40 * i, 100, 200, 255]
    mesh = trimesh.util.concatenate(parts)
    mesh.apply_translation(offset)
    return mesh


@pytest.mark.parametrize("ext", ["glb", "obj", "ply"])
@pytest.mark.parametrize("colored", [True, False])
def test_load_box_room(tmp_path, ext, colored):
    path = tmp_path / f"room.{ext}"
    box_room(colored).export(path)
    s = load_mesh_scene(str(path))
    assert s.num_faces == ROOM_FACES
    assert np.allclose(s.bounds, [[0, -0.1, 0], [4, 2.5, 3]], atol=1e-5)
    assert abs(s.floor_height) < 1e-5
    assert s.scene_id == str(path)
    F = s.num_faces
    assert s.face_colors.shape == (F, 3) and s.face_patterns.shape == (F,) and s.face_pattern_scales.shape == (F,)
    if colored:
        assert np.all(s.face_patterns == PATTERN_PLAIN)
        assert np.allclose(s.face_colors[:, 1:], [100 / 255, 200 / 255], atol=1 / 255)
        if ext == "obj":  # OBJ keeps per-vertex colours only: face colours are vertex averages
            return
        assert np.allclose(np.unique(s.face_colors[:, 0]), np.arange(5) * 40 / 255, atol=1 / 255)
    else:
        assert np.all(s.face_patterns == PATTERN_CHECKER)
        assert np.allclose(s.face_colors, 0.7) and np.allclose(s.face_pattern_scales, 0.5)


def test_scene_graph_transforms_and_material_colour(tmp_path):
    floor = trimesh.creation.box(extents=(4, 0.1, 4))
    floor.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(baseColorFactor=[255, 0, 0, 255])
    )
    cube = trimesh.creation.box(extents=(1, 1, 1))
    scene = trimesh.Scene()
    scene.add_geometry(floor, transform=T((0, 1, 0)))
    scene.add_geometry(cube, transform=T((5, 0, 0)))
    path = tmp_path / "graph.glb"
    scene.export(path)
    s = load_mesh_scene(str(path))
    assert s.num_faces == 24
    assert np.allclose(s.bounds, [[-2, -0.5, -2], [5.5, 1.05, 2]], atol=1e-5)
    assert np.isclose(s.floor_height, 1.05, atol=1e-5)  # the large slab, not the small cube top
    red = np.all(np.isclose(s.face_colors, [1, 0, 0], atol=1e-3), axis=1)
    assert red.sum() == 12 and np.all(s.face_patterns[red] == PATTERN_PLAIN)
    assert np.all(s.face_patterns[~red] == PATTERN_CHECKER)


def test_z_up_file_is_rotated(tmp_path):
    mesh = box_room()
    # file coordinates f with (fx, fz, -fy) == room coordinates
    v = mesh.vertices
    zup = trimesh.Trimesh(np.stack([v[:, 0], -v[:, 2], v[:, 1]], 1), mesh.faces, process=False)
    path = tmp_path / "zup.ply"
    zup.export(path)
    s = load_mesh_scene(str(path), up_axis="z")
    assert np.allclose(s.bounds, [[0, -0.1, 0], [4, 2.5, 3]], atol=1e-5)
    assert abs(s.floor_height) < 1e-5
    # same point set (writers may merge duplicate vertices)
    a, b = cKDTree(s.vertices), cKDTree(mesh.vertices)
    assert a.query(mesh.vertices)[0].max() < 1e-5 and b.query(s.vertices)[0].max() < 1e-5
    # read as y-up it is another (lying) shape
    lying = load_mesh_scene(str(path), up_axis="y")
    assert not np.allclose(lying.bounds, s.bounds, atol=1e-3)


def test_scale_offset_floor_detection_and_override(tmp_path):
    path = tmp_path / "raised.glb"
    box_room(offset=(0, 1.0, 0), table=True).export(path)
    s = load_mesh_scene(str(path))
    assert np.isclose(s.floor_height, 1.0, atol=1e-5)  # the table top at 1.825 is ignored
    s2 = load_mesh_scene(str(path), scale=2.0)
    assert np.isclose(s2.floor_height, 2.0, atol=1e-5)
    assert np.allclose(s2.bounds, 2 * s.bounds, atol=1e-5)
    s3 = load_mesh_scene(str(path), floor_height=1.5)
    assert s3.floor_height == 1.5
    assert detect_floor_height(s.vertices, s.faces) == pytest.approx(1.0, abs=1e-5)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.glb"
    with pytest.raises(SceneError, match="does not exist") as e:
        load_mesh_scene(str(path))
    assert str(path.resolve()) in str(e.value)


@pytest.mark.parametrize("name,content", [("garbage.glb", b"not a glb file" * 10), ("garbage.ply", b"ply\nnonsense\n")])
def test_garbage_file(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(SceneError, match=name) as e:
        load_mesh_scene(str(path))
    assert ".glb" in str(e.value) and ".obj" in str(e.value)


@pytest.mark.parametrize("name,content", [("empty.obj", b""), ("words.obj", b"hello world\n")])
def test_empty_file(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(SceneError, match=rf"{name}.*empty|empty.*{name}"):
        load_mesh_scene(str(path))


def test_no_floor(tmp_path):
    wall = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    path = tmp_path / "wall.ply"
    wall.export(path)
    with pytest.raises(SceneError, match="no floor found in .*wall.ply"):
        load_mesh_scene(str(path))


@pytest.mark.filterwarnings("ignore:invalid value encountered in cast:RuntimeWarning")  # trimesh, exporting
def test_a_mesh_far_from_the_origin_is_refused_naming_its_coordinates(tmp_path):
    """A floor at 1e30 m (float32 cannot tell its corners apart): named as such, not "no face points up"."""
    path = tmp_path / "far.ply"
    box_room(offset=(1e30, 0.0, 0.0)).export(path)
    with pytest.raises(SceneError, match=r"far.ply has vertex coordinates up to 1e\+30 m \(scale=1.0\).*check scale"):
        load_mesh_scene(str(path))
    with pytest.raises(SceneError, match=r"up to 4e\+04 m \(scale=10000.0\)"):  # millimetres read as ...
        load_mesh_scene(_room(tmp_path), scale=1e4)


def test_a_floor_too_large_for_memory_is_refused_before_its_grid_is_built(tmp_path):
    """A 19 km floor (within the coordinate bound): its 0.05 m grid would take ~1e14 bytes to build."""
    from multion.sim.navigation import NavGrid

    v = np.array([[-9500, 0, -9500], [9500, 0, -9500], [9500, 0, 9500], [-9500, 0, 9500]], dtype=float)
    path = tmp_path / "huge.ply"
    trimesh.Trimesh(v, [[0, 2, 1], [0, 3, 2]], process=False).export(path)
    scene = load_mesh_scene(str(path))
    with pytest.raises(
        SceneError,
        match=r"huge.ply' spans 19000.0 m x 19000.0 m: .*navigation.cell_size=0.05 has "
        r"1.44e\+11 cells, about .* TiB to build, more than the .* available",
    ):
        NavGrid.from_scene(scene)


def _room(tmp_path) -> str:
    path = tmp_path / "room.ply"
    box_room().export(path)
    return str(path)


def test_bad_options(tmp_path):
    path = tmp_path / "room.glb"
    box_room().export(path)
    with pytest.raises(ValueError, match="'x'"):
        load_mesh_scene(str(path), up_axis="x")
    with pytest.raises(ValueError, match="scale"):
        load_mesh_scene(str(path), scale=0.0)
    with pytest.raises(ValueError, match="path"):
        MeshSceneSource(MeshSceneConfig())


def test_source(tmp_path):
    path = tmp_path / "room.obj"
    box_room().export(path)
    assert SCENE_SOURCES.get("mesh") is MeshSceneSource
    cfg = SCENE_SOURCES.make_config("mesh", {"path": str(path), "scale": 2.0})
    src = SCENE_SOURCES.build("mesh", cfg)
    assert src.scene_ids("train") == src.scene_ids("val") == src.scene_ids("test", count=3) == [str(path)]
    s = src.load(src.scene_ids("test")[0])
    assert s.scene_id == str(path) and np.allclose(s.bounds[1], [8, 5, 6], atol=1e-5)

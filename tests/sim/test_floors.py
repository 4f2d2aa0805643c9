"""Floor levels of meshes, the warnings for meshes that are not upright houses, clear errors for
malformed and empty files, and snapping onto the navigable grid."""

import warnings

import numpy as np
import pytest
import trimesh

from multion.sim.floors import (
    MeshWarning,
    base_scene_id,
    detect_floor_levels,
    floor_scene,
    floor_scene_id,
    level_of,
    scene_floors,
)
from multion.sim.mesh_scene import MeshSceneConfig, MeshSceneSource, load_mesh_scene
from multion.sim.navigation import NavGrid
from multion.sim.scene import SceneError
from tests.sim.house_meshes import STOREY, WALL_T, box, floating_box, house, storey, to_z_up


def _load(path, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = load_mesh_scene(str(path), **kw)
    return scene, [str(w.message) for w in caught if issubclass(w.category, MeshWarning)]


def test_two_storey_house_has_two_levels_each_with_its_grid(tmp_path):
    path = tmp_path / "two.glb"
    house(2).export(path)
    scene, warned = _load(path)
    assert warned == []
    assert np.allclose(scene_floors(scene), [0.0, STOREY], atol=1e-5) and scene.floor_height == pytest.approx(0)
    assert [h for h, _ in detect_floor_levels(scene.vertices, scene.faces)] == pytest.approx([0, STOREY], abs=1e-5)
    up = floor_scene(scene, 1)
    assert up.scene_id == f"{path}#floor1" and up.floor_height == pytest.approx(STOREY)
    assert np.shares_memory(up.vertices, scene.vertices)  # the same mesh, not a copy
    g0, g1 = NavGrid.from_scene(scene), NavGrid.from_scene(up)
    assert g1.floor_height == pytest.approx(STOREY)
    assert np.array_equal(g0.navigable, g1.navigable)  # the same plan on both storeys
    assert g1.cell_to_world([40], [40])[0, 1] == pytest.approx(STOREY)
    with pytest.raises(ValueError, match=r"floor 2 does not exist; valid: 0..1"):
        floor_scene(scene, 2)
    # the source loads the floor scene.floor= names, which the render command shows
    src = MeshSceneSource(MeshSceneConfig(path=str(path), floor=1))
    s1 = src.load(str(path))
    assert s1.floor_height == pytest.approx(STOREY) and s1.scene_id == f"{path}#floor1"
    with pytest.raises(ValueError, match=r"floor=2 is invalid .*valid: 0..1.*floor 1 at y=3.00"):
        MeshSceneSource(MeshSceneConfig(path=str(path), floor=2)).load(str(path))
    # a given floor height is the one floor
    fixed, _ = _load(path, floor_height=STOREY)
    assert scene_floors(fixed) == [STOREY]


def test_a_ceiling_slab_just_under_the_next_floor_is_no_level(tmp_path):
    """Ground floor at 0, its ceiling a slab 2.5..2.7 m, the upper floor's slab 3.0..3.1 m: the
    ceiling's top (0.3 m under the upper slab) has no headroom, so the levels are 0 and 3.1 (the
    gap rule alone took 2.7 as the level and the upper floor as a thing on it)."""
    from multion.sim.floors import LEVEL_HEADROOM
    from multion.sim.navigation import NavigationConfig

    assert LEVEL_HEADROOM == NavigationConfig().agent_height
    ground = storey(0.0)
    ceiling = box((0, 2.5, 0), (8.0, 2.7, 5.0))
    upper = [box((0, 3.0, 0), (8.0, 3.1, 5.0)), *storey(3.1)[1:]]  # its own slab, then walls
    mesh = trimesh.util.concatenate([*ground, ceiling, *upper])
    levels = [h for h, _ in detect_floor_levels(mesh.vertices, mesh.faces)]
    assert levels == pytest.approx([0.0, 3.1], abs=1e-5)
    path = tmp_path / "slabs.glb"
    mesh.export(path)
    scene, _ = _load(path)
    assert scene_floors(scene) == pytest.approx([0.0, 3.1], abs=1e-5)


def test_level_of_points_and_ids():
    floors = [0.0, 3.0]
    assert level_of(0.07, floors) == 0 and level_of(-0.2, floors) == 0 and level_of(3.1, floors) == 1
    assert level_of(2.8, floors) == 1  # a point just below a floor stands on it (navmesh noise)
    assert level_of(1.5, floors) is None and level_of(-1.0, floors) is None and level_of(4.0, floors) is None
    assert floor_scene_id("a/b.glb", 0) == "a/b.glb" and floor_scene_id("a/b.glb", 2) == "a/b.glb#floor2"
    assert base_scene_id("a/b.glb#floor2") == "a/b.glb" and base_scene_id("procedural/val/0") == "procedural/val/0"


def test_floating_box_warns_that_its_floor_is_far_above_its_lowest_point(tmp_path):
    path = tmp_path / "box.glb"
    floating_box().export(path)
    scene, warned = _load(path)
    assert scene.floor_height == pytest.approx(1.75)
    assert len(warned) == 1 and "box.glb" in warned[0] and "1.00 m above the mesh's lowest point" in warned[0]
    _, warned = _load(path, floor_height=1.75)  # the user said where the floor is
    assert warned == []


@pytest.mark.parametrize("written,read", [("y", "z"), ("z", "y")])
def test_house_on_its_side_warns_that_the_up_axis_looks_wrong(tmp_path, written, read):
    path = tmp_path / f"house_{written}.ply"
    (house(1) if written == "y" else to_z_up(house(1))).export(path)
    _, warned = _load(path, up_axis=written)
    assert warned == []
    _, warned = _load(path, up_axis=read)
    assert any(
        "faces sideways" in w and "up axis looks wrong" in w and f"scene.up_axis={written}" in w and path.name in w
        for w in warned
    ), warned


def test_small_navigable_share_warns(tmp_path):
    # a 2 x 2 m slab and a post 20 m away: the footprint is 400 m2, the navigable floor ~3 m2
    mesh = trimesh.util.concatenate([box((0, -0.1, 0), (2, 0, 2)), box((20, 0, 20), (20.1, 2.5, 20.1))])
    path = tmp_path / "slab.glb"
    mesh.export(path)
    scene, _ = _load(path)
    with pytest.warns(MeshWarning, match=r"slab.glb: the navigable area at y=0.00 m is .* % of the mesh's footprint"):
        NavGrid.from_scene(scene)


def test_malformed_ply_names_the_file_and_the_missing_property(tmp_path):
    path = tmp_path / "bad.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float a\nproperty float b\nproperty float c\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 0 1\n3 0 1 2\n"
    )
    with pytest.raises(
        SceneError,
        match=r"bad.ply: it is not a valid PLY file: its vertex element lacks the "
        r"properties x, y, z \(it has: a, b, c\)",
    ):
        load_mesh_scene(str(path))
    path.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n")
    with pytest.raises(SceneError, match=r"bad.ply: it is not a valid PLY file: its header has no 'end_header'"):
        load_mesh_scene(str(path))


@pytest.mark.parametrize(
    "content,message",
    [
        (b"", r"empty.glb is empty \(0 bytes\)"),
        (b"glTF\x02\x00\x00\x00", r"empty.glb: it is truncated"),
        (
            b"glTF\x02\x00\x00\x00\xff\xff\x00\x00" + b"\x00" * 12,
            r"empty.glb: it is truncated: its header says 65535 bytes",
        ),
    ],
)
def test_empty_or_truncated_glb_is_named(tmp_path, content, message):
    path = tmp_path / "empty.glb"
    path.write_bytes(content)
    with pytest.raises(SceneError, match=message) as e:
        load_mesh_scene(str(path))
    assert "IndexError" not in str(e.value)


def test_snap_moves_a_point_12_cm_from_a_wall_onto_the_grid(tmp_path):
    path = tmp_path / "house.glb"
    house(1).export(path)
    grid = NavGrid.from_scene(load_mesh_scene(str(path)))
    near_wall = np.array([[WALL_T + 0.12, 0.0, 2.5]])  # 12 cm from the west wall's face
    assert not grid.is_navigable(near_wall)[0]
    snapped, dist = grid.snap(near_wall)
    assert grid.is_navigable(snapped)[0] and 0 < dist[0] < 0.04 + 1e-9
    inside = np.array([[2.0, 0.0, 2.5], [-3.0, 0.0, 2.5]])  # navigable; far outside the house
    snapped, dist = grid.snap(inside)
    assert np.array_equal(snapped[0], inside[0]) and dist[0] == 0 and dist[1] > 3.0

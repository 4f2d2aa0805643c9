"""Floor levels of a mesh scene, and the checks that a mesh looks like a house standing upright.

A mesh's walkable floors are found per level: the upward-facing faces (normal y > 0.9) are
binned by height (5 cm, area-weighted); a bin holding at least 20 % of the biggest bin's area is
a floor candidate; candidates less than ``MIN_LEVEL_GAP`` above the level below belong to that
level (table tops, steps, beds), and a candidate with less than ``LEVEL_HEADROOM`` of free space
above most of its area is no level (the top of a ceiling slab just under the next floor).  Each
level then gets its own navigable grid and geodesic fields; an episode plays on the level of its
start (``level_of``), and stairs are not modelled.

In an env, the scene of level ``k > 0`` of scene ``house.glb`` is the same mesh with
``floor_height`` at that level and the id ``house.glb#floor1`` (``floor_scene_id``); an episode
file always stores the plain id (``base_scene_id``).
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from multion.sim.scene import Scene

#: A face counts as floor-like when its normal's y component exceeds this.
UP_NY = 0.9
#: Bin size (m) of the floor-height histogram.
FLOOR_BIN = 0.05
#: A height bin is a floor candidate when it holds this share of the biggest bin's area.
LEVEL_SHARE = 0.2
#: Two floor levels are at least this far apart (m); closer candidates are things on a floor.
MIN_LEVEL_GAP = 0.5
#: A surface is a floor only where nothing lies less than this (m) above it over most of its area:
#: the agent's height (``NavigationConfig.agent_height``'s default), as a navmesh requires.
LEVEL_HEADROOM = 0.88
#: Points sampled on a candidate level to measure its headroom; rays start this far (m) above it.
HEADROOM_SAMPLES = 2048
HEADROOM_LIFT = 0.02
#: A point belongs to a level when its y is within [level - POINT_BELOW, level + POINT_ABOVE].
POINT_BELOW = 0.25
POINT_ABOVE = 0.5
#: Warn when the lowest floor lies this far (m) above the mesh's lowest point.
FLOATING_WARN = 0.3
#: Warn when a floor's navigable area is less than this share of the mesh's x-z footprint.
NAVIGABLE_SHARE_WARN = 0.1

_FLOOR_SUFFIX = re.compile(r"#floor(\d+)$")


class MeshWarning(UserWarning):
    """A mesh that loads but does not look like an upright house (named in one line)."""


_REGISTRY: Dict = {}  # each message once per process (a scene may be loaded several times)


def warn(message: str) -> None:
    """Issue a one-line ``MeshWarning`` (no source line is printed with it), once per message."""
    warnings.warn_explicit(
        message, MeshWarning, filename="multion", lineno=0, module="multion.sim.floors", registry=_REGISTRY
    )


# -- geometry ---------------------------------------------------------------------------------
def _faces(vertices: np.ndarray, faces: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unit normals (F, 3), areas (F,), centroids (F, 3)) of the triangles; degenerate ones
    get a zero normal."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    normals = np.zeros_like(cross)
    ok = norm > 1e-12
    normals[ok] = cross[ok] / norm[ok, None]
    return normals, 0.5 * norm, tri.mean(1)


def detect_floor_levels(vertices: np.ndarray, faces: np.ndarray) -> List[Tuple[float, float]]:
    """``[(height, upward area m2), ...]`` of the mesh's floor levels, lowest first; empty when
    nothing faces up.

    Area-weighted histogram (5 cm bins) of the centroid y of faces whose normal has y > 0.9; a
    bin with at least 20 % of the biggest bin's area is a candidate; going up, a candidate at
    least ``MIN_LEVEL_GAP`` above the last level, with headroom over at least half of its area
    (``LEVEL_HEADROOM``, upward rays from sampled points), starts a new level, at the area-weighted
    mean height of its bin (so the lowest level is the lowest large upward surface: small steps and
    stray triangles below the floor are ignored, a table top is higher than its floor).
    """
    normals, area, centroids = _faces(vertices, faces)
    up = normals[:, 1] > UP_NY
    if not up.any():
        return []
    y, a = centroids[up, 1], area[up]
    bins = np.floor((y - y.min()) / FLOOR_BIN).astype(np.int64)
    totals = np.bincount(bins, weights=a)
    levels: List[Tuple[float, float]] = []
    caster = _UpwardCaster(vertices, faces)
    for b in np.flatnonzero(totals >= LEVEL_SHARE * totals.max()):
        sel = bins == b
        h = float(np.average(y[sel], weights=a[sel]))
        if levels and h < levels[-1][0] + MIN_LEVEL_GAP:
            continue
        if levels and caster.covered_share(np.flatnonzero(up)[sel]) > 0.5:  # the lowest is the ground
            continue  # no headroom: the top of a ceiling slab under the next floor, not a floor
        near = np.abs(y - h) <= FLOOR_BIN
        levels.append((h, float(a[near].sum())))
    return levels


class _UpwardCaster:
    """Upward rays from points sampled on a mesh's faces, against the whole mesh (open3d)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices = np.asarray(vertices, np.float64)
        self.faces = np.asarray(faces, np.int64)
        self._scene = None

    def covered_share(self, face_ids: np.ndarray, samples: int = HEADROOM_SAMPLES) -> float:
        """Area share of the faces ``face_ids`` with geometry less than ``LEVEL_HEADROOM`` above
        them (points sampled by area, a fixed seed: the same share on every run)."""
        # lazy: open3d is heavy; floors loads with the plugins at every command's start
        import open3d as o3d

        if self._scene is None:
            self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(
                o3d.core.Tensor(self.vertices.astype(np.float32)), o3d.core.Tensor(self.faces.astype(np.uint32))
            )
        tri = self.vertices[self.faces[face_ids]]  # (F, 3, 3)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        if area.sum() <= 0:
            return 0.0
        rng = np.random.default_rng(0)
        pick = rng.choice(len(face_ids), size=samples, p=area / area.sum())
        r1, r2 = rng.random(samples), rng.random(samples)
        flip = r1 + r2 > 1  # uniform on the triangle: fold the far half of the square back
        r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
        t = tri[pick]
        points = t[:, 0] + r1[:, None] * (t[:, 1] - t[:, 0]) + r2[:, None] * (t[:, 2] - t[:, 0])
        rays = np.zeros((samples, 6), np.float32)
        rays[:, :3] = points + [0.0, HEADROOM_LIFT, 0.0]
        rays[:, 4] = 1.0
        hit = self._scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        return float(np.mean(hit < LEVEL_HEADROOM - HEADROOM_LIFT))


def _largest_patch(vertices: np.ndarray, faces: np.ndarray, area: np.ndarray) -> float:
    """Area of the largest connected piece of the triangles ``faces`` (vertices closer than
    0.1 mm are one)."""
    # lazy: scipy.sparse is heavy; floors loads with the plugins at every command's start
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    used, inverse = np.unique(faces.ravel(), return_inverse=True)
    _, merged = np.unique(
        np.round(np.asarray(vertices, np.float64)[used] / 1e-4).astype(np.int64), axis=0, return_inverse=True
    )
    vid = merged.reshape(-1)[inverse].reshape(-1, 3)
    nf, nv = len(faces), int(vid.max()) + 1
    rows = np.repeat(np.arange(nf), 3)
    graph = coo_matrix((np.ones(3 * nf, np.int8), (rows, nf + vid.ravel())), shape=(nf + nv, nf + nv))
    _, labels = connected_components(graph, directed=False)
    return float(np.bincount(labels[:nf], weights=area).max())


def largest_planes(vertices: np.ndarray, faces: np.ndarray) -> Dict[str, float]:
    """Area (m2) of the largest connected flat surface facing each axis direction (+x, -x, +y,
    -y, +z, -z): faces within 26 deg of the direction, binned by their offset along it (10 cm);
    in the three biggest bins (each with its neighbours), the largest connected piece.  (Walls
    stacked storey above storey share a plane but not an edge: each counts on its own.)"""
    normals, area, centroids = _faces(vertices, faces)
    faces = np.asarray(faces)
    out: Dict[str, float] = {}
    for axis, name in enumerate("xyz"):
        for sign in (1.0, -1.0):
            key = ("+" if sign > 0 else "-") + name
            sel = np.flatnonzero(sign * normals[:, axis] > UP_NY)
            out[key] = 0.0
            if not sel.size:
                continue
            off = sign * centroids[sel, axis]
            bins = np.floor((off - off.min()) / (2 * FLOOR_BIN)).astype(np.int64)
            totals = np.bincount(bins, weights=area[sel])
            for b in np.argsort(totals)[::-1][:3]:
                if totals[b] <= out[key]:
                    break
                near = sel[np.abs(bins - b) <= 1]
                out[key] = max(out[key], _largest_patch(vertices, faces[near], area[near]))
    return out


def check_mesh(
    path: str, vertices: np.ndarray, faces: np.ndarray, floor: float, up_axis: str, floating: bool = True
) -> List[str]:
    """The warnings (one line each, also issued as ``MeshWarning``) for a mesh whose floor lies
    far above its lowest point or whose largest flat surface faces sideways (up axis wrong)."""
    messages = []
    other = "z" if up_axis == "y" else "y"
    lowest = float(np.asarray(vertices)[:, 1].min())
    if floating and floor - lowest > FLOATING_WARN:
        messages.append(
            f"mesh file {path}: the floor found at y={floor:.2f} m lies {floor - lowest:.2f} m above the "
            f"mesh's lowest point (y={lowest:.2f}): the mesh may not be a house standing on its floor; "
            f"check scene.up_axis (now {up_axis!r}) or give scene.floor_height"
        )
    planes = largest_planes(vertices, faces)
    side = max(("+x", "-x", "+z", "-z"), key=lambda k: planes[k])
    if planes[side] > planes["+y"]:
        messages.append(
            f"mesh file {path}: its largest flat surface faces sideways ({side}, {planes[side]:.1f} m2) "
            f"rather than up ({planes['+y']:.1f} m2): the up axis looks wrong; try scene.up_axis={other}"
        )
    for m in messages:
        warn(m)
    return messages


def check_navigable_share(scene: Scene, navigable_area: float) -> Optional[str]:
    """A warning (also issued) when a mesh scene's navigable area is under 10 % of its x-z
    footprint (a floor found on furniture or a roof, a mesh that is not a house); else None."""
    lo, hi = scene.bounds
    footprint = float((hi[0] - lo[0]) * (hi[2] - lo[2]))
    if footprint <= 0 or navigable_area >= NAVIGABLE_SHARE_WARN * footprint:
        return None
    msg = (
        f"mesh file {scene.info.get('path', scene.scene_id)}: the navigable area at y={scene.floor_height:.2f} m "
        f"is {navigable_area:.1f} m2, {100 * navigable_area / footprint:.0f} % of the mesh's footprint "
        f"({footprint:.1f} m2): check scene.up_axis, scene.scale and scene.floor_height"
    )
    warn(msg)
    return msg


# -- levels of a scene ------------------------------------------------------------------------
def scene_floors(scene: Scene) -> List[float]:
    """Floor heights of ``scene``'s levels, lowest first (one level unless a mesh has several)."""
    levels = scene.info.get("floor_levels")
    return [float(h) for h in levels] if levels else [float(scene.floor_height)]


def floor_scene_id(base_id: str, level: int) -> str:
    """The env's id of level ``level`` of scene ``base_id`` (``base_id`` itself for level 0)."""
    return base_id if level == 0 else f"{base_id}#floor{level}"


def base_scene_id(scene_id: str) -> str:
    """The scene id an episode file stores: ``house.glb#floor1`` -> ``house.glb``."""
    return _FLOOR_SUFFIX.sub("", str(scene_id))


def floor_scene(scene: Scene, level: int) -> Scene:
    """``scene`` with its floor at level ``level`` (the same mesh arrays) and its env id."""
    floors = scene_floors(scene)
    if not 0 <= level < len(floors):
        raise ValueError(
            f"scene {base_scene_id(scene.scene_id)!r}: floor {level} does not exist; valid: 0..{len(floors) - 1} "
            f"(floors at y = {', '.join(f'{h:.2f}' for h in floors)} m)"
        )
    return dataclasses.replace(
        scene,
        scene_id=floor_scene_id(base_scene_id(scene.scene_id), level),
        floor_height=floors[level],
        info={**scene.info, "floor": level},
    )


def level_of(y: float, floors: Sequence[float]) -> Optional[int]:
    """The level a point at height ``y`` stands on: the highest floor at most ``POINT_BELOW``
    above it, if the point is at most ``POINT_ABOVE`` above that floor; else None."""
    best = None
    for k, h in enumerate(floors):
        if h - POINT_BELOW <= y:
            best = k
    if best is None or y - floors[best] > POINT_ABOVE:
        return None
    return best


def describe_floors(floors: Sequence[float]) -> str:
    """``floor 0 at y=0.00 m, floor 1 at y=3.00 m``."""
    return ", ".join(f"floor {k} at y={h:.2f} m" for k, h in enumerate(floors))

"""Scenes from triangle mesh files (glb, gltf, obj, ply, ...), via trimesh.

A loaded file is flattened into one y-up triangle mesh in metres, with a base colour per face
taken from its visuals (vertex / face colours, texture, material base colour).  A mesh without
any colour gets a neutral grey checker, so that the agent still perceives its own motion.  The
floor height is detected from the upward-facing area unless given.  Building the navigability
grid is not done here.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any, List, Optional, Tuple

import numpy as np

from multion.core.registry import config_to_dict
from multion.sim.scene import PATTERN_CHECKER, PATTERN_PLAIN, SCENE_SOURCES, Scene, SceneError, SceneSource

#: File extensions trimesh reads as triangle meshes (the ones tested here come first).
SUPPORTED_EXTENSIONS = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off")
#: Colour of faces whose file gives none.
DEFAULT_GREY = 0.7
#: Checker period (m) on colourless meshes.
DEFAULT_CHECKER_SCALE = 0.5
#: A face counts as floor-like when its normal's y component exceeds this.
_UP_NY = 0.9
#: Bin size (m) of the floor-height histogram.
_FLOOR_BIN = 0.05


@dataclass
class MeshSceneConfig:
    """One scene loaded from a mesh file (``scene=mesh``)."""

    name: str = "mesh"
    """Registered scene source name."""
    path: str = ""
    """Mesh file to load (glb, gltf, obj, ply, ...)."""
    up_axis: str = "y"
    """Up axis of the file: ``y`` (glTF, habitat) or ``z`` (rotated to y-up)."""
    scale: float = 1.0
    """Factor from file units to metres."""
    floor_height: Optional[float] = None
    """Floor height in metres after scaling and rotation; ``None`` detects it."""


def _check_options(up_axis: str, scale: float) -> None:
    if up_axis not in ("y", "z"):
        raise ValueError(f"up_axis={up_axis!r} is invalid; valid: 'y' or 'z'")
    if not np.isfinite(float(scale)) or float(scale) <= 0:
        raise ValueError(f"scale={scale!r} is invalid; valid: a finite number > 0")


def _face_colors(mesh: Any) -> Optional[np.ndarray]:
    """(F, 3) colours in [0, 1] from ``mesh.visual``, or ``None`` when the file gives none."""
    visual = getattr(mesh, "visual", None)
    if visual is None:
        return None
    n = len(mesh.faces)
    try:
        kind = getattr(visual, "kind", None)
        if kind == "texture":
            material = getattr(visual, "material", None)
            has_image = material is not None and (
                getattr(material, "image", None) is not None or getattr(material, "baseColorTexture", None) is not None
            )
            uv = getattr(visual, "uv", None)
            if has_image and uv is not None and len(uv) == len(mesh.vertices):
                colors = visual.to_color().face_colors
            elif material is not None:
                main = getattr(material, "baseColorFactor", None)
                if main is None:
                    main = getattr(material, "main_color", None)
                if main is None:
                    return None
                main = np.asarray(main, dtype=np.float64).reshape(-1)
                colors = np.broadcast_to(main, (n, len(main)))
            else:
                return None
        elif kind in ("face", "vertex"):
            colors = visual.face_colors
        else:
            return None
    except Exception:  # an odd visual is not worth failing the scene: fall back to grey
        return None
    colors = np.asarray(colors, dtype=np.float64)
    if colors.ndim != 2 or len(colors) != n or colors.shape[1] < 3:
        return None
    colors = colors[:, :3]
    if colors.max(initial=0.0) > 1.0:  # uint8-style colours
        colors = colors / 255.0
    return np.clip(colors, 0.0, 1.0)


def detect_floor_height(vertices: np.ndarray, faces: np.ndarray) -> Optional[float]:
    """Height of the lowest large upward-facing surface, ``None`` when nothing faces up.

    Area-weighted histogram (5 cm bins) of the y of faces whose normal has y > 0.9; the floor
    is the lowest bin holding at least 20 % of the biggest bin's area (ignores small steps and
    stray triangles below the floor; a table top is higher than the floor it stands on).
    """
    tri = vertices[faces].astype(np.float64)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    area = 0.5 * norm
    ok = norm > 1e-12
    ny = np.zeros_like(norm)
    ny[ok] = cross[ok, 1] / norm[ok]
    up = ok & (ny > _UP_NY)
    if not up.any():
        return None
    y = tri[up, :, 1].mean(1)
    a = area[up]
    bins = np.floor((y - y.min()) / _FLOOR_BIN).astype(np.int64)
    totals = np.bincount(bins, weights=a)
    first = int(np.nonzero(totals >= 0.2 * totals.max())[0][0])
    sel = bins == first
    return float(np.average(y[sel], weights=a[sel]))


def _load_geometry(path: str) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
    import trimesh

    try:
        loaded = trimesh.load(path, force="scene")
    except Exception as e:  # trimesh raises many types for bad files
        raise SceneError(
            f"cannot read mesh file {path}: {type(e).__name__}: {e}. "
            f"Supported extensions: {', '.join(SUPPORTED_EXTENSIONS)}"
        ) from e
    meshes = []
    try:
        # dump() applies every node's transform; keeps per-mesh visuals (to_geometry would
        # merge them and may drop colours of mixed visual kinds)
        geoms = loaded.dump(concatenate=False) if isinstance(loaded, trimesh.Scene) else [loaded]
    except Exception as e:
        raise SceneError(f"cannot flatten the scene graph of {path}: {type(e).__name__}: {e}") from e
    for g in geoms:
        if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0:
            meshes.append(g)
    if not meshes:
        raise SceneError(f"mesh file {path} is empty: it holds no triangles")
    verts, faces, colors = [], [], []
    any_color = False
    nv = 0
    for m in meshes:
        v = np.asarray(m.vertices, dtype=np.float64)
        f = np.asarray(m.faces, dtype=np.int64)
        c = _face_colors(m)
        any_color |= c is not None
        colors.append(c if c is not None else np.full((len(f), 3), np.nan))
        verts.append(v)
        faces.append(f + nv)
        nv += len(v)
    col = np.concatenate(colors) if any_color else None
    return np.concatenate(verts), np.concatenate(faces), col


def load_mesh_scene(
    path: str,
    up_axis: str = "y",
    scale: float = 1.0,
    floor_height: Optional[float] = None,
    scene_id: Optional[str] = None,
) -> Scene:
    """Load the mesh file ``path`` as a y-up ``Scene`` in metres.

    Args:
        path: file trimesh reads (glb, gltf, obj, ply, ...).
        up_axis: ``"y"`` or ``"z"``; a z-up file is rotated by (x, y, z) -> (x, z, -y).
        scale: factor from file units to metres.
        floor_height: floor y after scaling / rotation; ``None`` detects it.
        scene_id: id stored in the scene (default: ``path``).

    Raises:
        SceneError: missing, unreadable or empty file, or no upward-facing surface.
        ValueError: bad ``up_axis`` or ``scale``.
    """
    _check_options(up_axis, scale)
    path = str(path)
    abspath = os.path.abspath(os.path.expanduser(path))
    if not os.path.isfile(abspath):
        raise SceneError(f"mesh file {path!r} does not exist (absolute path: {abspath})")
    vertices, faces, colors = _load_geometry(abspath)
    if not np.all(np.isfinite(vertices)):
        raise SceneError(f"mesh file {abspath} has non-finite vertex coordinates")
    vertices = vertices * float(scale)
    if up_axis == "z":
        vertices = np.stack([vertices[:, 0], vertices[:, 2], -vertices[:, 1]], axis=1)
    # bad indices would crash the renderer later, far from the file that caused them
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise SceneError(f"mesh file {abspath} has face indices outside its vertex array")
    detected = detect_floor_height(vertices, faces)
    if detected is None:
        raise SceneError(
            f"no floor found in {abspath}: no face points up (normal y > {_UP_NY}) "
            f"with up_axis={up_axis!r}; check up_axis or the face winding"
        )
    floor = float(floor_height) if floor_height is not None else detected

    n = len(faces)
    if colors is None:
        face_colors = np.full((n, 3), DEFAULT_GREY)
        patterns = np.full(n, PATTERN_CHECKER, dtype=np.int8)
        scales = np.full(n, DEFAULT_CHECKER_SCALE)
    else:
        missing = np.isnan(colors).any(1)
        face_colors = np.where(missing[:, None], DEFAULT_GREY, colors)
        patterns = np.where(missing, PATTERN_CHECKER, PATTERN_PLAIN).astype(np.int8)
        scales = np.where(missing, DEFAULT_CHECKER_SCALE, 1.0)
    return Scene(
        scene_id=scene_id if scene_id is not None else path,
        vertices=vertices,
        faces=faces,
        face_colors=face_colors,
        face_patterns=patterns,
        face_pattern_scales=scales,
        floor_height=floor,
        info={
            "path": abspath,
            "num_faces": n,
            "detected_floor_height": detected,
            "has_colors": colors is not None,
            "up_axis": up_axis,
            "scale": float(scale),
        },
    )


def _coerce_config(cfg: Any) -> MeshSceneConfig:
    if isinstance(cfg, MeshSceneConfig):
        return cfg
    values = config_to_dict(cfg)
    names = {f.name for f in dataclasses.fields(MeshSceneConfig)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown mesh scene config key(s) {unknown}; valid keys: {sorted(names)}")
    return MeshSceneConfig(**values)


@SCENE_SOURCES.register("mesh", MeshSceneConfig)
class MeshSceneSource(SceneSource):
    """One scene, the file ``cfg.path``, for every split."""

    def __init__(self, cfg: Any):
        self.cfg = _coerce_config(cfg)
        if not self.cfg.path:
            raise ValueError("mesh scene config: path is empty; valid: the path of a mesh file "
                             f"({', '.join(SUPPORTED_EXTENSIONS)})")
        _check_options(self.cfg.up_axis, self.cfg.scale)

    def scene_ids(self, split: str, count: Optional[int] = None) -> List[str]:
        if count is not None and count < 1:
            raise ValueError(f"count={count} is invalid; valid: None or an integer >= 1")
        return [self.cfg.path]

    def load(self, scene_id: str) -> Scene:
        return load_mesh_scene(
            scene_id,
            up_axis=self.cfg.up_axis,
            scale=self.cfg.scale,
            floor_height=self.cfg.floor_height,
            scene_id=scene_id,
        )

"""Scenes from triangle mesh files (glb, gltf, obj, ply, ...), via trimesh.

A loaded file is flattened into one y-up triangle mesh in metres, with a base colour per face
taken from its visuals (vertex / face colours, texture, material base colour).  A mesh without
any colour gets a neutral grey checker, so that the agent still perceives its own motion.  The
floor levels are detected from the upward-facing area (``multion.sim.floors``) unless a floor
height is given; the scene's ``floor_height`` is its lowest level (or ``floor=`` level) and
``info["floor_levels"]`` lists them all.  A mesh that does not look like an upright house (floor
far above its lowest point, largest flat surface facing sideways) loads with a one-line
``MeshWarning``; a malformed or empty file is a ``SceneError`` naming the file and what is wrong.
Building the navigability grid is not done here.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, List, Optional, Tuple

import numpy as np

from multion.core.build import to_dataclass
from multion.sim import floors as _floors
from multion.sim.scene import PATTERN_CHECKER, PATTERN_PLAIN, SCENE_SOURCES, Scene, SceneError, SceneSource

#: File extensions trimesh reads as triangle meshes (the ones tested here come first).
SUPPORTED_EXTENSIONS = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off")
#: Colour of faces whose file gives none.
DEFAULT_GREY = 0.7
#: Checker period (m) on colourless meshes.
DEFAULT_CHECKER_SCALE = 0.5
_UP_NY = _floors.UP_NY
#: Largest vertex coordinate (m, after scaling) a mesh may have: float32 resolves 1 mm up to here.
MAX_COORDINATE = 10_000.0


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
    """Floor height in metres after scaling and rotation; ``None`` detects the floor levels."""
    floor: int = 0
    """Floor level (0 = the lowest) that ``multion render`` shows and episodes are generated on."""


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

    The lowest of ``multion.sim.floors.detect_floor_levels``: area-weighted histogram (5 cm
    bins) of the y of faces whose normal has y > 0.9; the floor is the lowest bin holding at least
    20 % of the biggest bin's area (ignores small steps and stray triangles below the floor; a
    table top is higher than the floor it stands on).
    """
    levels = _floors.detect_floor_levels(vertices, faces)
    return levels[0][0] if levels else None


def _ply_header_problem(raw: bytes) -> Optional[str]:
    """What makes a PLY header unusable (no end_header, no vertex x / y / z), or None."""
    if not raw.startswith(b"ply"):
        return "it does not start with the line 'ply'"
    end = raw.find(b"end_header")
    if end < 0:
        return "its header has no 'end_header' line"
    element, props = None, {}
    for line in raw[:end].decode("latin-1").splitlines():
        words = line.split()
        if len(words) >= 2 and words[0] == "element":
            element = words[1]
            props[element] = []
        elif len(words) >= 2 and words[0] == "property" and element is not None:
            props[element].append(words[-1])
    if "vertex" not in props:
        return "its header declares no 'element vertex'"
    missing = [k for k in ("x", "y", "z") if k not in props["vertex"]]
    if missing:
        return (
            f"its vertex element lacks the propert{'y' if len(missing) == 1 else 'ies'} "
            f"{', '.join(missing)} (it has: {', '.join(props['vertex']) or 'none'}); vertices need x, y, z"
        )
    return None


def _check_file(path: str) -> None:
    """Refuse, naming the file and the problem, an empty file and a malformed glb / ply header
    (before trimesh, whose own errors name its internals)."""
    size = os.path.getsize(path)
    supported = f"Supported extensions: {', '.join(SUPPORTED_EXTENSIONS)}"
    if size == 0:
        raise SceneError(f"mesh file {path} is empty (0 bytes): it holds no triangles")
    ext = os.path.splitext(path)[1].lower()
    with open(path, "rb") as f:
        head = f.read(65536)
    problem = None
    if ext == ".glb":
        if not head.startswith(b"glTF"):
            problem = (
                f"it is not a binary glTF file: it does not start with the bytes 'glTF' (starts with {head[:8]!r})"
            )
        elif len(head) < 20:
            problem = f"it is truncated: {size} bytes, shorter than a glTF header and its first chunk (20 bytes)"
        else:
            declared = int.from_bytes(head[8:12], "little")
            if declared > size:
                problem = f"it is truncated: its header says {declared} bytes, the file has {size}"
    elif ext == ".ply":
        problem = _ply_header_problem(head)
        problem = f"it is not a valid PLY file: {problem}" if problem else None
    if problem:
        raise SceneError(f"cannot read mesh file {path}: {problem}. {supported}")


def _load_geometry(path: str) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
    # lazy: trimesh is heavy; mesh_scene loads with the plugins at every command's start
    import trimesh

    _check_file(path)
    ext = os.path.splitext(path)[1].lower() or "(no extension)"
    try:
        loaded = trimesh.load(path, force="scene")
    except Exception as e:  # trimesh raises many types for bad files
        raise SceneError(
            f"cannot read mesh file {path}: it is malformed or truncated for its format {ext} "
            f"(trimesh raised {type(e).__name__}: {e}). Supported extensions: {', '.join(SUPPORTED_EXTENSIONS)}"
        ) from e
    meshes = []
    try:
        # dump() applies every node's transform; keeps per-mesh visuals (to_geometry would
        # merge them and may drop colours of mixed visual kinds)
        geoms = loaded.dump(concatenate=False) if isinstance(loaded, trimesh.Scene) else [loaded]
    except Exception as e:
        raise SceneError(
            f"cannot flatten the scene graph of mesh file {path}: it is malformed "
            f"(trimesh raised {type(e).__name__}: {e})"
        ) from e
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
    floor: int = 0,
) -> Scene:
    """Load the mesh file ``path`` as a y-up ``Scene`` in metres.

    Args:
        path: file trimesh reads (glb, gltf, obj, ply, ...).
        up_axis: ``"y"`` or ``"z"``; a z-up file is rotated by (x, y, z) -> (x, z, -y).
        scale: factor from file units to metres.
        floor_height: floor y after scaling / rotation; ``None`` detects the floor levels.
        scene_id: id stored in the scene (default: ``path``; ``<id>#floor<k>`` for ``floor`` k > 0).
        floor: the level the scene's ``floor_height`` is at (0 = the lowest).

    Raises:
        SceneError: missing, unreadable or empty file, or no upward-facing surface.
        ValueError: bad ``up_axis``, ``scale`` or ``floor``.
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
    reach = float(np.abs(vertices).max(initial=0.0))
    if reach > MAX_COORDINATE:
        raise SceneError(
            f"mesh file {abspath} has vertex coordinates up to {reach:.3g} m (scale={scale}): beyond the "
            f"+-{MAX_COORDINATE:.0f} m that float32 geometry resolves to a millimetre; check scale (file units "
            "to metres) or move the mesh near the origin"
        )
    if up_axis == "z":
        vertices = np.stack([vertices[:, 0], vertices[:, 2], -vertices[:, 1]], axis=1)
    # bad indices would crash the renderer later, far from the file that caused them
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise SceneError(f"mesh file {abspath} has face indices outside its vertex array")
    levels = _floors.detect_floor_levels(vertices, faces)
    if not levels:
        raise SceneError(
            f"no floor found in {abspath}: no face points up (normal y > {_UP_NY}) "
            f"with up_axis={up_axis!r}; check up_axis or the face winding"
        )
    detected = levels[0][0]
    heights = [float(floor_height)] if floor_height is not None else [h for h, _ in levels]
    if isinstance(floor, bool) or not isinstance(floor, (int, np.integer)) or not 0 <= floor < len(heights):
        given = "" if floor_height is None else f" (floor_height={floor_height} gives one floor)"
        raise ValueError(
            f"floor={floor!r} is invalid for mesh file {abspath}: valid: 0..{len(heights) - 1}{given}; "
            f"{_floors.describe_floors(heights)}"
        )
    _floors.check_mesh(
        abspath,
        vertices,
        faces,
        detected if floor_height is None else float(floor_height),
        up_axis,
        floating=floor_height is None,
    )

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
        scene_id=_floors.floor_scene_id(scene_id if scene_id is not None else path, int(floor)),
        vertices=vertices,
        faces=faces,
        face_colors=face_colors,
        face_patterns=patterns,
        face_pattern_scales=scales,
        floor_height=heights[floor],
        info={
            "path": abspath,
            "num_faces": n,
            "detected_floor_height": detected,
            "floor_levels": heights,
            "floor": int(floor),
            "has_colors": colors is not None,
            "up_axis": up_axis,
            "scale": float(scale),
        },
    )


def _coerce_config(cfg: Any) -> MeshSceneConfig:
    return to_dataclass(MeshSceneConfig, cfg, "the mesh scene config")


@SCENE_SOURCES.register("mesh", MeshSceneConfig)
class MeshSceneSource(SceneSource):
    """One scene, the file ``cfg.path``, for every split."""

    def __init__(self, cfg: Any):
        self.cfg = _coerce_config(cfg)
        if not self.cfg.path:
            raise ValueError(
                f"mesh scene config: path is empty; valid: the path of a mesh file ({', '.join(SUPPORTED_EXTENSIONS)})"
            )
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
            floor=self.cfg.floor,
        )

"""Scenes: a static triangle mesh with per-face appearance, and the eight Multi-ON goal objects.

World frame (habitat's convention): metres, **y up**, the floor of the scene at
``Scene.floor_height``.  An agent's heading ``theta`` (radians) is a rotation about +y; at
``theta = 0`` it looks along -z, and a positive ``theta`` turns it to the left (towards -x).

Goal objects are not part of the scene mesh: they are upright cylinders that the renderer
intersects analytically, so each environment can hold its own objects and they can be added or
removed without rebuilding any acceleration structure (Marza et al. 2022, Sec. IV; the
challenge's ``cylinder_<colour>.glb`` have radius 0.10 m and length 1.50 m).

A scene built only from axis-aligned boxes (the procedural houses) also describes itself as
those boxes (``Scene.boxes``, a ``SceneBoxes``), so that a renderer can intersect boxes instead of
triangles; a mesh loaded from a file has none.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

import numpy as np

from multion.core.build import build_plugin

#: Goal classes in class-id order (the challenge's ``default.phys_scene_config.json``).
GOAL_CLASSES: tuple = ("red", "green", "blue", "yellow", "white", "pink", "black", "cyan")
#: Base colours of the challenge's cylinder meshes (sRGB, 0-255), in class-id order.
GOAL_COLORS_U8 = np.array(
    [
        [255, 0, 0],
        [0, 48, 0],
        [0, 1, 135],
        [255, 237, 0],
        [255, 255, 255],
        [247, 0, 255],
        [0, 0, 0],
        [0, 255, 255],
    ],
    dtype=np.uint8,
)
GOAL_RADIUS = 0.10
GOAL_HEIGHT = 1.50

# Surface patterns, evaluated from the hit point by the renderer (no texture images needed).
PATTERN_PLAIN = 0
PATTERN_CHECKER = 1
PATTERN_STRIPES = 2
PATTERN_NOISE = 3
PATTERN_NAMES = ("plain", "checker", "stripes", "noise")


def goal_class_id(name: str) -> int:
    """Class id of a goal given as ``"red"`` or ``"cylinder_red"``; clear error otherwise."""
    key = name[len("cylinder_") :] if name.startswith("cylinder_") else name
    if key not in GOAL_CLASSES:
        valid = ", ".join(f"cylinder_{c}" for c in GOAL_CLASSES)
        raise ValueError(f"unknown goal object category {name!r}; valid categories: {valid}")
    return GOAL_CLASSES.index(key)


@dataclass
class GoalObject:
    """One goal cylinder standing on the floor at ``position`` (x, y_floor, z)."""

    class_id: int
    position: np.ndarray

    def __post_init__(self) -> None:
        self.position = np.asarray(self.position, dtype=np.float64).reshape(3)
        if not 0 <= int(self.class_id) < len(GOAL_CLASSES):
            raise ValueError(f"goal class id {self.class_id} out of range 0..{len(GOAL_CLASSES) - 1}")
        self.class_id = int(self.class_id)

    @property
    def name(self) -> str:
        return f"cylinder_{GOAL_CLASSES[self.class_id]}"


#: Order of a box's six faces in ``SceneBoxes.triangles``: the face on the box's min / max side
#: of x, then of y, then of z (face ``f`` lies on axis ``f // 2``, on the max side when ``f % 2``).
BOX_FACES: tuple = ("-x", "+x", "-y", "+y", "-z", "+z")


@dataclass
class SceneBoxes:
    """A scene's surfaces as a union of axis-aligned boxes, beside the mesh that triangulates them.

    Box ``b`` spans ``lo[b]`` to ``hi[b]``: the very float32 coordinates of its mesh vertices, so
    that ray-box and ray-triangle intersections meet the same planes.  Each of its six faces
    (order ``BOX_FACES``) is the two mesh triangles ``triangles[b, f]``, indices into
    ``Scene.faces``; the face's colour, pattern and pattern scale are those triangles' entries of
    ``Scene.face_colors`` / ``face_patterns`` / ``face_pattern_scales``.  The two triangles of one
    face may look different (a wall face that spans two rooms shows each triangle in the colour
    of the room at its own centroid), so a renderer that must equal the mesh's tells them apart
    by the face's diagonal, the edge the two triangles share.

    Boxes may overlap or touch; the visible surface is that of their union (what a ray cast
    from outside every box meets first), which is also the mesh's.

    Attributes:
        lo: (B, 3) float32 min corners (x, y, z) in metres, scene-local.
        hi: (B, 3) float32 max corners, ``hi >= lo`` on every axis.
        triangles: (B, 6, 2) int64 mesh triangle indices of each face.
    """

    lo: np.ndarray
    hi: np.ndarray
    triangles: np.ndarray

    def __post_init__(self) -> None:
        self.lo = np.ascontiguousarray(self.lo, dtype=np.float32).reshape(-1, 3)
        self.hi = np.ascontiguousarray(self.hi, dtype=np.float32).reshape(-1, 3)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.int64).reshape(-1, 6, 2)
        if not len(self.lo) == len(self.hi) == len(self.triangles):
            raise ValueError(
                f"SceneBoxes: lo, hi and triangles must describe the same boxes, got {len(self.lo)}, "
                f"{len(self.hi)} and {len(self.triangles)} rows"
            )
        if len(self.lo) and not np.all(self.hi >= self.lo):
            b = int(np.flatnonzero(~np.all(self.hi >= self.lo, axis=1))[0])
            raise ValueError(
                f"SceneBoxes: box {b} has lo={self.lo[b].tolist()} above hi={self.hi[b].tolist()} "
                "on some axis (valid: lo <= hi on every axis)"
            )

    def __len__(self) -> int:
        return len(self.lo)


@dataclass
class Scene:
    """A static scene: triangle mesh (y up) plus per-face appearance for the renderer.

    Attributes:
        scene_id: identifier that regenerates or reloads the scene (``procedural/train/12``
            or a mesh path).
        vertices: (V, 3) float32 vertex positions in metres.
        faces: (F, 3) int32 vertex indices.
        face_colors: (F, 3) float32 base colour per face in [0, 1].
        face_patterns: (F,) int8 pattern per face (``PATTERN_*``).
        face_pattern_scales: (F,) float32 pattern period in metres.
        floor_height: y of the floor the agent walks on.
        info: free-form statistics (room count, floor area, ...), for people, not for code.
        boxes: the same surfaces as axis-aligned boxes (``SceneBoxes``) when the scene is built
            only from boxes (procedural houses); ``None`` for a mesh loaded from a file.
    """

    scene_id: str
    vertices: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray
    face_patterns: np.ndarray
    face_pattern_scales: np.ndarray
    floor_height: float = 0.0
    info: Dict[str, object] = field(default_factory=dict)
    boxes: Optional[SceneBoxes] = None

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32).reshape(-1, 3)
        n = len(self.faces)
        self.face_colors = np.ascontiguousarray(self.face_colors, dtype=np.float32).reshape(n, 3)
        self.face_patterns = np.ascontiguousarray(self.face_patterns, dtype=np.int8).reshape(n)
        self.face_pattern_scales = np.ascontiguousarray(self.face_pattern_scales, dtype=np.float32).reshape(n)
        self.floor_height = float(self.floor_height)
        if (
            self.boxes is not None
            and len(self.boxes.triangles)
            and (self.boxes.triangles.min() < 0 or self.boxes.triangles.max() >= n)
        ):
            raise ValueError(
                f"scene {self.scene_id!r}: boxes.triangles index triangles "
                f"{int(self.boxes.triangles.min())}..{int(self.boxes.triangles.max())}, "
                f"but the mesh has {n} (valid: 0..{n - 1})"
            )

    @property
    def num_faces(self) -> int:
        return len(self.faces)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounds: min row, max row."""
        return np.stack([self.vertices.min(0), self.vertices.max(0)])


class SceneError(ValueError):
    """A scene that cannot be built or loaded (names the file or value)."""


class SceneSource:
    """Base of the scene plugins: turns a scene id into a ``Scene``.

    Subclasses are registered in ``SCENE_SOURCES`` with a config dataclass and built as
    ``SCENE_SOURCES.get(cfg.name)(cfg)``.
    """

    def scene_ids(self, split: str, count: Optional[int] = None) -> List[str]:
        """The scene ids of ``split`` (``train`` / ``val`` / ``test``), at most ``count``."""
        raise NotImplementedError

    def load(self, scene_id: str) -> Scene:
        """Build or load the scene named ``scene_id``."""
        raise NotImplementedError


from multion.core.registry import Registry  # noqa: E402  (registry instance beside its base)

SCENE_SOURCES: Registry = Registry("scene source", group="scene", base=SceneSource, required=("scene_ids", "load"))


def build_scene_source(cfg: Any) -> "SceneSource":
    """The ``SceneSource`` picked by ``cfg`` (``cfg.name`` = procedural, mesh, ...)."""
    return build_plugin(SCENE_SOURCES, cfg)

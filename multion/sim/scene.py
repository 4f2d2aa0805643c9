"""Scenes: a static triangle mesh with per-face appearance, and the eight Multi-ON goal objects.

World frame (habitat's convention): metres, **y up**, the floor of the scene at
``Scene.floor_height``.  An agent's heading ``theta`` (radians) is a rotation about +y; at
``theta = 0`` it looks along -z, and a positive ``theta`` turns it to the left (towards -x).

Goal objects are not part of the scene mesh: they are upright cylinders that the renderer
intersects analytically, so each environment can hold its own objects and they can be added or
removed without rebuilding any acceleration structure (Marza et al. 2022, Sec. IV; the
challenge's ``cylinder_<colour>.glb`` have radius 0.10 m and length 1.50 m).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np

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
    """

    scene_id: str
    vertices: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray
    face_patterns: np.ndarray
    face_pattern_scales: np.ndarray
    floor_height: float = 0.0
    info: Dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32).reshape(-1, 3)
        n = len(self.faces)
        self.face_colors = np.ascontiguousarray(self.face_colors, dtype=np.float32).reshape(n, 3)
        self.face_patterns = np.ascontiguousarray(self.face_patterns, dtype=np.int8).reshape(n)
        self.face_pattern_scales = np.ascontiguousarray(self.face_pattern_scales, dtype=np.float32).reshape(n)
        self.floor_height = float(self.floor_height)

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

SCENE_SOURCES: Registry = Registry("scene source", group="scene", base=SceneSource)

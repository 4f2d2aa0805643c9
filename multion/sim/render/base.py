"""The renderer interface: ``RenderOutput``, the ``Renderer`` base and the ``RENDERERS`` registry.

Conventions (habitat's): metres, y up; heading ``theta`` about +y, ``theta = 0`` looks along -z,
forward = (-sin t, 0, -cos t), right = (cos t, 0, -sin t).  Depth is the z-distance along the
optical axis (not the ray length), 0 where nothing is hit.

May import: ``multion.core`` and ``multion.sim.scene``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np

from multion.core.registry import Registry
from multion.sim.scene import Scene


@dataclass
class RenderOutput:
    """The observations of a batch of N cameras.

    Attributes:
        rgb: (N, H, W, 3) uint8 colour image.
        depth: (N, H, W) float32 z-distance along the optical axis in metres, 0 where no hit.
        class_id: (N, H, W) int16 goal class 0..7 where a goal cylinder is seen, -1 elsewhere.
        object_index: (N, H, W) int16 slot k of the goal object seen, -1 elsewhere.
    """

    rgb: np.ndarray
    depth: np.ndarray
    class_id: np.ndarray
    object_index: np.ndarray


class Renderer:
    """Base of the renderer plugins: renders N agents' views in a batch.

    Subclasses are registered in ``RENDERERS`` with a config dataclass and built as
    ``RENDERERS.get(cfg.name)(cfg, scenes)``.
    """

    def __init__(self, cfg, scenes: List[Scene]):
        """Prepare rendering of ``scenes`` (indexed 0..len-1 by ``render``'s ``scene_index``)."""
        self.cfg = cfg
        self.scenes = list(scenes)

    @property
    def width(self) -> int:
        """Image width in pixels."""
        return int(self.cfg.width)

    @property
    def height(self) -> int:
        """Image height in pixels."""
        return int(self.cfg.height)

    @property
    def hfov(self) -> float:
        """Horizontal field of view in degrees."""
        return float(self.cfg.hfov)

    def intrinsics(self) -> Tuple[float, float, float, float]:
        """Pinhole intrinsics ``(fx, fy, cx, cy)`` in pixels (square pixels, fy = fx)."""
        fx = (self.width / 2.0) / math.tan(math.radians(self.hfov) / 2.0)
        return fx, fx, self.width / 2.0, self.height / 2.0

    def camera_directions(self) -> np.ndarray:
        """(H * W, 3) float32 ray direction of each pixel centre in the camera frame (x right, y up,
        looking along -z), row-major; the forward component is 1, so a hit's ray parameter is its
        z-depth. Every backend casts these rays, so their images agree to the bit."""
        fx, fy, cx, cy = self.intrinsics()
        u = (np.arange(self.width, dtype=np.float64) + 0.5 - cx) / fx
        v = (np.arange(self.height, dtype=np.float64) + 0.5 - cy) / fy
        uu, vv = np.meshgrid(u, v)  # (H, W)
        return np.stack([uu, -vv, -np.ones_like(uu)], -1).reshape(-1, 3).astype(np.float32)

    def lighting(self) -> Tuple[np.ndarray, np.float32]:
        """``(unit direction towards the light (3,) float32, ambient fraction)`` of the config."""
        light = np.asarray(list(self.cfg.light_direction), dtype=np.float32)
        return light / np.linalg.norm(light), np.float32(self.cfg.ambient)

    def render(
        self,
        scene_index: np.ndarray,
        positions: np.ndarray,
        headings: np.ndarray,
        object_positions: Optional[np.ndarray] = None,
        object_classes: Optional[np.ndarray] = None,
    ) -> RenderOutput:
        """Render N views.

        Args:
            scene_index: (N,) int index into the renderer's scenes.
            positions: (N, 3) agent positions (x, floor_y, z); the camera is ``camera_height``
                above.
            headings: (N,) headings in radians about +y (0 looks along -z).
            object_positions: (N, K, 3) float base centres of the goal cylinders.
            object_classes: (N, K) int goal classes, -1 for an empty slot.
        """
        raise NotImplementedError


RENDERERS: Registry = Registry("renderer", group="renderer", base=Renderer, required=("render",))

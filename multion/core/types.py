"""Shared types passed between the floors (no behaviour, no imports of multion)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional


@dataclass(frozen=True)
class CameraSpec:
    """What an agent needs to know of the env's camera to place what it sees: the renderer's
    pinhole camera and the depth sensor's range. The env builds it from its own renderer and
    ``sensors.depth`` config, so an agent never holds a second, possibly different copy."""

    width: int
    """Image width in pixels."""
    height: int
    """Image height in pixels."""
    hfov: float
    """Horizontal field of view in degrees."""
    camera_height: float
    """Camera height above the floor in metres."""
    min_depth: Optional[float] = None
    """Depth (m) that the depth sensor's 0 stands for (None: the env has no depth sensor)."""
    max_depth: Optional[float] = None
    """Depth (m) that the depth sensor's 1 stands for (None: the env has no depth sensor)."""
    depth_normalized: bool = True
    """The depth sensor returns [0, 1] over [min_depth, max_depth] (False: clipped metres)."""

    @property
    def focal(self) -> float:
        """Pinhole focal length in pixels, ``fx = fy = (W / 2) / tan(HFOV / 2)``."""
        return (self.width / 2.0) / math.tan(math.radians(self.hfov) / 2.0)

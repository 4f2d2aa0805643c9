"""Sensors: turn the batched world state into per-env observations (vectorised over envs).

Each sensor is registered in ``SENSORS`` under the name that is also its observation key and
declares its Gymnasium observation space (for one env, without the batch dimension).  Sensors
read state; they never change it.

Conventions (habitat's): depth is the z-distance along the optical axis; GPS is the agent's
position in the episode frame (origin at the start position, axes of the start heading) as
``[forward, right]`` metres; compass is the heading relative to the start heading in radians,
wrapped to [-pi, pi], positive to the left.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Optional

import numpy as np
from gymnasium import spaces
from numba import njit, prange

from multion.core.registry import Registry
from multion.sim.navigation import wrap_angle
from multion.sim.scene import GOAL_CLASSES


@dataclass
class TaskObservations:
    """What the task gives its sensors at one step (``SensorInput.task``), batched over N envs."""

    target_class: np.ndarray
    """(N,) int64: the class of each env's current goal."""
    previous_action: np.ndarray
    """(N,) int64: each env's last action (``Action``; FOUND at an episode's first step)."""
    oracle: Optional[Dict[str, np.ndarray]] = None
    """The oracle maps and labels of this step (``OracleMaps.labels``), when a sensor needs them."""


@dataclass
class SensorInput:
    """What sensors may read at one step, batched over N envs.

    ``render`` is a ``RenderOutput`` (rgb, depth, class_id, object_index); the poses are numpy
    arrays.  Task-level sensors (added by the task) read ``task``, which the task fills.
    """

    render: Any
    positions: np.ndarray  # (N, 3)
    headings: np.ndarray  # (N,)
    start_positions: np.ndarray  # (N, 3)
    start_headings: np.ndarray  # (N,)
    task: Optional[TaskObservations] = None


@dataclass
class SensorContext:
    """Static facts a sensor needs to size its space (camera resolution, ...)."""

    width: int
    height: int
    oracle: Any = None
    """The ``OracleMapConfig`` when the env has oracle maps (oracle sensors need it)."""


class Sensor:
    """Base sensor. Subclasses set their space in ``__init__`` and implement ``get``."""

    def __init__(self, cfg: Any, ctx: SensorContext):
        self.cfg = cfg
        self.ctx = ctx

    @property
    def uuid(self) -> str:
        """Observation key (the registered name)."""
        return type(self).registry_name  # type: ignore[attr-defined]

    def observation_space(self) -> spaces.Space:
        """The Gymnasium space of one env's observation."""
        raise NotImplementedError

    def get(self, inp: SensorInput) -> np.ndarray:
        """The observation for all N envs, shape (N, *space.shape)."""
        raise NotImplementedError


SENSORS: Registry = Registry("sensor", group="sensors", base=Sensor, multi=True, required=("observation_space", "get"))


@dataclass
class RgbSensorConfig:
    name: str = "rgb"


@SENSORS.register("rgb", RgbSensorConfig)
class RgbSensor(Sensor):
    """Colour image, (H, W, 3) uint8."""

    def observation_space(self) -> spaces.Space:
        return spaces.Box(0, 255, (self.ctx.height, self.ctx.width, 3), np.uint8)

    def get(self, inp: SensorInput) -> np.ndarray:
        return inp.render.rgb


@njit(parallel=True, cache=True)
def _depth_kernel(d, lo, hi, normalize):  # pragma: no cover - jitted
    """One pass: no hit (0) means "farther than anything" (the max, as a real sensor saturates),
    then clip to [lo, hi] and optionally map to [0, 1] (float32, as ``depth_reference``)."""
    out = np.empty_like(d)
    for k in prange(d.shape[0]):
        v = d[k] if d[k] > 0 else hi
        v = min(max(v, lo), hi)
        out[k] = (v - lo) / (hi - lo) if normalize else v
    return out


def depth_reference(depth: np.ndarray, lo: float, hi: float, normalize: bool) -> np.ndarray:
    """The depth sensor's transform in plain numpy (the kernel's test reference)."""
    d = np.clip(np.where(depth > 0, depth, np.float32(hi)), lo, hi).astype(np.float32)
    return ((d - np.float32(lo)) / np.float32(hi - lo)).astype(np.float32) if normalize else d


@dataclass
class DepthSensorConfig:
    name: str = "depth"
    min_depth: float = 0.5
    """Depth (m) mapped to 0 when normalising; nearer readings are clipped to it."""
    max_depth: float = 5.0
    """Depth (m) mapped to 1 when normalising; farther readings (and no hit) are clipped to it."""
    normalize: bool = True
    """Map [min_depth, max_depth] to [0, 1]; False returns clipped metres."""


@SENSORS.register("depth", DepthSensorConfig)
class DepthSensor(Sensor):
    """Depth image (H, W, 1) float32: z-distance, clipped to [min, max], optionally in [0, 1]."""

    def __init__(self, cfg: DepthSensorConfig, ctx: SensorContext):
        super().__init__(cfg, ctx)
        if not 0 <= cfg.min_depth < cfg.max_depth:
            raise ValueError(
                f"sensors.depth: need 0 <= min_depth < max_depth, got min_depth={cfg.min_depth}, "
                f"max_depth={cfg.max_depth}"
            )

    def observation_space(self) -> spaces.Space:
        lo, hi = (0.0, 1.0) if self.cfg.normalize else (self.cfg.min_depth, self.cfg.max_depth)
        return spaces.Box(lo, hi, (self.ctx.height, self.ctx.width, 1), np.float32)

    def get(self, inp: SensorInput) -> np.ndarray:
        lo, hi = self.cfg.min_depth, self.cfg.max_depth
        d = np.ascontiguousarray(inp.render.depth, dtype=np.float32)
        out = _depth_kernel(d.reshape(-1), np.float32(lo), np.float32(hi), bool(self.cfg.normalize))
        return out.reshape(d.shape + (1,))


@dataclass
class SemanticSensorConfig:
    name: str = "semantic"


@SENSORS.register("semantic", SemanticSensorConfig)
class SemanticSensor(Sensor):
    """Per-pixel goal class, (H, W, 1) uint8: 0 for background, 1 + class id for a goal."""

    def observation_space(self) -> spaces.Space:
        return spaces.Box(0, len(GOAL_CLASSES), (self.ctx.height, self.ctx.width, 1), np.uint8)

    def get(self, inp: SensorInput) -> np.ndarray:
        return (inp.render.class_id + 1).astype(np.uint8)[..., None]


def episode_frame(inp: SensorInput) -> np.ndarray:
    """Agent positions in the episode frame as (N, 2) ``[forward, right]`` metres."""
    d = inp.positions - inp.start_positions
    t0 = inp.start_headings
    # Start frame axes: forward f = (-sin t0, 0, -cos t0), right r = (cos t0, 0, -sin t0).
    fwd = -np.sin(t0) * d[:, 0] - np.cos(t0) * d[:, 2]
    right = np.cos(t0) * d[:, 0] - np.sin(t0) * d[:, 2]
    return np.stack([fwd, right], axis=1)


@dataclass
class GpsSensorConfig:
    name: str = "gps"


@SENSORS.register("gps", GpsSensorConfig)
class GpsSensor(Sensor):
    """Position in the episode frame, (2,) float32 ``[forward, right]`` metres from the start."""

    def observation_space(self) -> spaces.Space:
        return spaces.Box(-np.inf, np.inf, (2,), np.float32)

    def get(self, inp: SensorInput) -> np.ndarray:
        return episode_frame(inp).astype(np.float32)


@dataclass
class CompassSensorConfig:
    name: str = "compass"


@SENSORS.register("compass", CompassSensorConfig)
class CompassSensor(Sensor):
    """Heading relative to the start heading, (1,) float32 radians in [-pi, pi), left positive."""

    def observation_space(self) -> spaces.Space:
        return spaces.Box(-np.pi, np.pi, (1,), np.float32)

    def get(self, inp: SensorInput) -> np.ndarray:
        return wrap_angle(inp.headings - inp.start_headings, closed="lower").astype(np.float32)[:, None]


def build_sensors(sensor_cfgs: Any, ctx: SensorContext) -> Dict[str, Sensor]:
    """Sensors from ``cfg.sensors`` (a mapping name -> config; typed configs are used as they
    are, others typed once here by ``SENSORS.typed_set``), in a stable order."""
    out: Dict[str, Sensor] = {}
    for key, conf in SENSORS.typed_set(sensor_cfgs or {}, "sensors").items():
        name = getattr(conf, "name", key)
        out[name] = SENSORS.get(name)(conf, ctx)
    return out

"""Task-level sensors: current target, previous action, oracle maps and auxiliary labels.

They read what ``MultiONTask.task_observations`` puts into ``SensorInput.task``.  The oracle
sensors (``needs_oracle = True``) make the task compute the egocentric oracle crop and the
labels once per step for all envs (Marza et al. 2022, Sec. IV-C and V).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from multion.sim.scene import GOAL_CLASSES
from multion.sim.sensors import SENSORS, Sensor, SensorInput, TaskObservations
from multion.sim.task.labels import num_distance_bins
from multion.sim.task.oracle import OracleMapConfig


def _task(inp: SensorInput, sensor: str, oracle: bool = False) -> TaskObservations:
    """The task's observations of this step (the oracle's included when ``oracle``)."""
    if inp.task is None or (oracle and inp.task.oracle is None):
        what = "the oracle maps" if inp.task is not None else "the Multi-ON task's observations"
        raise RuntimeError(f"sensor {sensor!r} needs {what}: use it in a MultiON env")
    return inp.task


@dataclass
class TargetClassSensorConfig:
    name: str = "target_class"


@SENSORS.register("target_class", TargetClassSensorConfig)
class TargetClassSensor(Sensor):
    """Class id (0..7) of the current goal, (1,) int64."""

    def observation_space(self):
        return spaces.Box(0, len(GOAL_CLASSES) - 1, (1,), np.int64)

    def get(self, inp: SensorInput) -> np.ndarray:
        return np.asarray(_task(inp, self.uuid).target_class, np.int64)[:, None]


@dataclass
class PreviousActionSensorConfig:
    name: str = "previous_action"


@SENSORS.register("previous_action", PreviousActionSensorConfig)
class PreviousActionSensor(Sensor):
    """Previous action + 1, (1,) int64; 0 at episode start (no action yet)."""

    def observation_space(self):
        return spaces.Box(0, 4, (1,), np.int64)

    def get(self, inp: SensorInput) -> np.ndarray:
        return np.asarray(_task(inp, self.uuid).previous_action, np.int64)[:, None]


class OracleSensor(Sensor):
    """Base of the sensors that read the task's oracle outputs (crop size from the config)."""

    needs_oracle = True
    key = ""

    def __init__(self, cfg, ctx):
        super().__init__(cfg, ctx)
        if ctx.oracle is None:
            raise ValueError(
                f"sensor {type(self).registry_name!r} needs the oracle maps: configure `oracle` in the env"
            )
        self.oracle_cfg: OracleMapConfig = ctx.oracle

    @property
    def crop(self) -> int:
        return int(self.oracle_cfg.crop_size)

    def get(self, inp: SensorInput) -> np.ndarray:
        out = _task(inp, self.uuid, oracle=True).oracle[self.key]
        return out[..., None] if out.ndim in (1, 3) else out


@dataclass
class OracleMapSensorConfig:
    name: str = "oracle_map"


@SENSORS.register("oracle_map", OracleMapSensorConfig)
class OracleMapSensor(OracleSensor):
    """Egocentric ground-truth map, (S, S, 2) uint8: occupancy (0 out, 1 free, 2 obstacle) and
    objects (0 none, 1 + class id). OracleMap's input."""

    key = "oracle_map"

    def observation_space(self):
        return spaces.Box(0, len(GOAL_CLASSES), (self.crop, self.crop, 2), np.uint8)


@dataclass
class OracleEgoMapSensorConfig:
    name: str = "oracle_ego_map"


@SENSORS.register("oracle_ego_map", OracleEgoMapSensorConfig)
class OracleEgoMapSensor(OracleSensor):
    """Egocentric object map revealed only where seen this episode, (S, S, 1) uint8: 0 never seen,
    1 seen and no object, 2 + class id a seen object (the reference's codes). OracleEgoMap's input."""

    key = "oracle_ego_map"

    def observation_space(self):
        return spaces.Box(0, len(GOAL_CLASSES) + 1, (self.crop, self.crop, 1), np.uint8)


@dataclass
class ObservedLabelSensorConfig:
    name: str = "observed_label"


@SENSORS.register("observed_label", ObservedLabelSensorConfig)
class ObservedLabelSensor(OracleSensor):
    """1 if the current target has been seen this episode (in the crop), else 0; (1,) int64."""

    key = "observed"

    def observation_space(self):
        return spaces.Box(0, 1, (1,), np.int64)


@dataclass
class DirectionLabelSensorConfig:
    name: str = "direction_label"


@SENSORS.register("direction_label", DirectionLabelSensorConfig)
class DirectionLabelSensor(OracleSensor):
    """Direction bin of the seen target (counter-clockwise; bin 0 starting ahead, or the reference's
    centred bins with ``oracle.direction_bins_centered``), -1 if not observed; (1,) int64."""

    key = "direction"

    def observation_space(self):
        return spaces.Box(-1, self.oracle_cfg.num_direction_bins - 1, (1,), np.int64)


@dataclass
class DistanceLabelSensorConfig:
    name: str = "distance_label"


@SENSORS.register("distance_label", DistanceLabelSensorConfig)
class DistanceLabelSensor(OracleSensor):
    """Distance bin (crop cells) of the seen target, -1 if not observed; (1,) int64."""

    key = "distance"

    def observation_space(self):
        return spaces.Box(-1, num_distance_bins(self.crop) - 1, (1,), np.int64)

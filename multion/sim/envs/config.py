"""The env's configuration, typed once: ``EnvConfig.from_config`` turns a command's composed
config (a Hydra DictConfig, a dict, a checkpoint's saved config) into the dataclasses every
component of the world receives — the scene source's, the dataset's, the simulator's, the
renderer's, each sensor's and metric's, navigation, task and oracle. It is the one place where
the world's config is coerced and its keys are checked; below it nothing takes a dict.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Dict, Optional

from multion.core.build import to_dataclass
from multion.core.registry import config_to_dict

#: The parts of an env config besides its episodes (``dataset``) and ``num_envs``: what a trained
#: agent perceives and the rules it plays by (a checkpoint fixes them; ``multion eval checkpoint=``).
ENV_WORLD_KEYS = ("scene", "simulator", "renderer", "sensors", "navigation", "task", "oracle", "metrics")

DEFAULT_SENSORS = ("rgb", "depth", "target_class", "previous_action")
DEFAULT_METRICS = ("success", "progress", "spl", "ppl", "distance_to_goal", "episode_length", "collisions")


@dataclass
class EnvConfig:
    """Everything the vectorised env is built from, as typed configs."""

    scene: Any = None
    """The scene source's config (``ProceduralSceneConfig``, ``MeshSceneConfig``, ...)."""
    dataset: Any = None
    """``DatasetConfig``: episodes generated on a split or read from a file."""
    simulator: Any = None
    """The simulator's config (``BatchedSimulatorConfig`` for ``simulator=batched``)."""
    renderer: Any = None
    """The renderer's config (``renderer=auto``, ``open3d``, ``heightmap``)."""
    sensors: Dict[str, Any] = field(default_factory=dict)
    """Sensor name -> its config."""
    navigation: Any = None
    """``NavigationConfig``."""
    task: Any = None
    """``TaskConfig``: the Multi-ON rules."""
    oracle: Any = None
    """``OracleMapConfig``, or None for an env without oracle maps."""
    metrics: Dict[str, Any] = field(default_factory=dict)
    """Metric name -> its config."""
    num_envs: int = 1
    """Envs stepped together."""

    @classmethod
    def from_config(cls, config: Any = None) -> "EnvConfig":
        """The typed env config of a composed command config (unknown keys and bad values are
        refused here, naming the key)."""
        # lazy: the plugins' modules (torch, numba, the renderers); train.config and the CLI import
        # this module for its constants at startup
        from multion.metrics import METRICS
        from multion.sim.episodes.dataset import DatasetConfig
        from multion.sim.navigation import NavigationConfig
        from multion.sim.render import RENDERERS
        from multion.sim.scene import SCENE_SOURCES
        from multion.sim.sensors import SENSORS
        from multion.sim.simulator import SIMULATORS
        from multion.sim.task.multi_on import TaskConfig
        from multion.sim.task.oracle import OracleMapConfig

        if isinstance(config, EnvConfig):
            return config
        c = config_to_dict(config)
        sensors = c.get("sensors")
        metrics = c.get("metrics")
        oracle = c.get("oracle")
        return cls(
            scene=SCENE_SOURCES.typed(c.get("scene") or {}, default="procedural", where="scene"),
            dataset=to_dataclass(DatasetConfig, c.get("dataset"), "dataset"),
            simulator=SIMULATORS.typed(c.get("simulator") or {}, default="batched", where="simulator"),
            renderer=RENDERERS.typed(c.get("renderer") or {}, default="auto", where="renderer"),
            sensors=SENSORS.typed_set(
                sensors if sensors is not None else {k: {"name": k} for k in DEFAULT_SENSORS}, "sensors"
            ),
            navigation=to_dataclass(NavigationConfig, c.get("navigation"), "navigation"),
            task=to_dataclass(TaskConfig, c.get("task"), "task"),
            oracle=None if oracle is False else to_dataclass(OracleMapConfig, oracle, "oracle"),
            metrics=METRICS.typed_set(
                metrics if metrics is not None else {k: {"name": k} for k in DEFAULT_METRICS}, "metrics"
            ),
            num_envs=int(c.get("num_envs", 1) or 1),
        )

    def replace(self, **changes: Any) -> "EnvConfig":
        """A copy with ``changes`` (``dataset=...``, ``num_envs=...``)."""
        return dataclasses.replace(self, **changes)


def with_split(cfg: EnvConfig, split: Optional[str]) -> EnvConfig:
    """``cfg`` with its dataset's split replaced (when ``split`` is given)."""
    if split is None:
        return cfg
    return cfg.replace(dataset=dataclasses.replace(cfg.dataset, split=split))

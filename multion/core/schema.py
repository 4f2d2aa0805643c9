"""Typed schemas of the command configs, stored in Hydra's ConfigStore.

``configs/<command>.yaml`` starts its defaults list with ``<command>_schema`` so that every
top-level key is checked: a key that does not exist fails composition with Hydra's message.
Plugin configs (scene, renderer, sensors, ...) are stored by their registries.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from multion.sim.dataset import DatasetConfig
from multion.sim.navigation import NavigationConfig
from multion.sim.oracle import OracleMapConfig
from multion.sim.task import TaskConfig


@dataclass
class RenderCommandConfig:
    """``multion render``: a picture (RGB, depth, top-down map) of one scene."""

    scene: Any = MISSING
    """Scene source (``scene=procedural`` or ``scene=mesh scene.path=house.glb``)."""
    renderer: Any = MISSING
    """Renderer plugin and camera (resolution, HFOV)."""
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    """Navigable grid and motion."""
    split: str = "val"
    """Split whose scene is drawn (procedural scenes): train, val or test."""
    index: int = 0
    """Index of the scene within the split."""
    seed: int = 0
    """Seed placing the agent and the goal objects."""
    num_objects: int = 3
    """Goal objects placed at random navigable points (0..8)."""
    out: str = "render.png"
    """PNG to write."""


@dataclass
class EnvSchema:
    """Everything a Multi-ON env is built from (shared by eval, train, ...)."""

    scene: Any = MISSING
    """Scene source (procedural apartments by default)."""
    renderer: Any = MISSING
    """Renderer plugin and camera."""
    sensors: Dict[str, Any] = field(default_factory=dict)
    """Sensor set: ``sensors=[rgb,depth,target_class,previous_action]``."""
    metrics: Dict[str, Any] = field(default_factory=dict)
    """Metric set: ``metrics=[success,progress,spl,ppl]``."""
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    """Navigable grid and motion."""
    task: TaskConfig = field(default_factory=TaskConfig)
    """Multi-ON rules and reward."""
    oracle: OracleMapConfig = field(default_factory=OracleMapConfig)
    """Oracle top-down maps, seen mask and auxiliary labels."""
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    """Episodes: generated on procedural scenes, or read from a json.gz file."""
    num_envs: int = 4
    """Environments stepped together (one batched render per step)."""


@dataclass
class EvalCommandConfig(EnvSchema):
    """``multion eval``: run an agent over N episodes of a split and print the metric table."""

    agent: Any = MISSING
    """Agent to evaluate (``agent=follower``, ``agent=random``)."""
    seed: int = 0
    """Seed of the agent (random actions) and of the episode order."""
    out: str = "eval.json"
    """Per-episode metrics and the summary are written here."""
    progress: bool = True
    """Show progress bars."""


ConfigStore.instance().store(name="render_schema", node=RenderCommandConfig)
ConfigStore.instance().store(name="eval_schema", node=EvalCommandConfig)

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

from multion.sim.navigation import NavigationConfig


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


ConfigStore.instance().store(name="render_schema", node=RenderCommandConfig)

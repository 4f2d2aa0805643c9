"""Import every built-in plugin module so that its registry entries (and Hydra configs) exist.

Registries fill when the module defining a plugin is imported; the CLI and ``build`` call
``load_all()`` once before composing a config.  A user's plugin module is imported the same way
(``multion train +plugins=[my_pkg.my_agent]`` or a plain import before calling the API).
"""

from __future__ import annotations

import importlib
from typing import Iterable

BUILTIN_MODULES = (
    "multion.sim.procedural",
    "multion.sim.mesh_scene",
    "multion.sim.renderer",
    "multion.sim.sensors",
    "multion.sim.task_sensors",
    "multion.metrics",
    "multion.agents",
    "multion.losses",
    "multion.core.tracking",
    "multion.core.schema",
)


def load_all(extra: Iterable[str] = ()) -> None:
    """Import the built-in plugin modules and any ``extra`` module names."""
    for name in (*BUILTIN_MODULES, *extra):
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                raise ImportError(f"plugin module {name!r} not found (is it installed / on PYTHONPATH?)") from e
            raise

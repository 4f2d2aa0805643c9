"""Import every built-in plugin module so that its registry entries (and Hydra configs) exist.

Registries fill when the module defining a plugin is imported; the CLI calls ``load_all()``
once before composing a config.  A user's own plugin modules are imported the same way: list
them in the environment variable ``MULTION_PLUGINS`` (comma-separated module names, e.g.
``MULTION_PLUGINS=my_lab.my_agent multion train agent=my_agent``), or import them before
calling the Python API.
"""

from __future__ import annotations

import importlib
import os
from typing import Iterable

#: The world-level plugins (scene sources, renderers, sensors, metrics, agents, losses). The
#: floors above register their own (trackers, command schemas) when they are imported.
BUILTIN_MODULES = (
    "multion.sim.procedural",
    "multion.sim.mesh_scene",
    "multion.sim.render",
    "multion.sim.sensors",
    "multion.sim.task.sensors",
    "multion.metrics",
    "multion.agents",
    "multion.losses",
)


def load_all(extra: Iterable[str] = ()) -> None:
    """Import the built-in plugin modules, those named in ``MULTION_PLUGINS`` and ``extra``."""
    user = [m.strip() for m in os.environ.get("MULTION_PLUGINS", "").split(",") if m.strip()]
    for name in (*BUILTIN_MODULES, *user, *extra):
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                raise ImportError(f"plugin module {name!r} not found (is it installed / on PYTHONPATH?)") from e
            raise

"""``renderer=auto``: the heightmap renderer for scenes of boxes (procedural houses), the open3d
renderer otherwise (meshes loaded from files)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import List

from multion.sim.render.base import RENDERERS, Renderer
from multion.sim.render.open3d_renderer import Open3DRendererConfig, check_renderer_config
from multion.sim.scene import Scene


@dataclass
class AutoRendererConfig(Open3DRendererConfig):
    """Config of ``renderer=auto``: the open3d renderer's keys, passed on to the chosen backend
    (the heightmap renderer takes the camera keys; ``device`` and ``backend`` concern open3d)."""

    #: plugin name (selects ``AutoRenderer``)
    name: str = "auto"


def choose_renderer(cfg: AutoRendererConfig, scenes: List[Scene]) -> str:
    """``"heightmap"`` when every scene has boxes and ``cfg`` asks for nothing only open3d does
    (a device other than the CPU, the numpy reference backend); ``"open3d"`` otherwise."""
    on_cpu = str(cfg.device).upper().startswith("CPU")
    boxes = all(s.boxes is not None and len(s.boxes) for s in scenes)
    return "heightmap" if boxes and on_cpu and cfg.backend == "numba" else "open3d"


@RENDERERS.register("auto", AutoRendererConfig)
class AutoRenderer(Renderer):
    """``renderer=auto``: builds the heightmap renderer for scenes of boxes (procedural houses),
    the open3d renderer otherwise (meshes loaded from files).

    ``AutoRenderer(cfg, scenes)`` returns the chosen backend's renderer itself (a
    ``HeightmapRenderer`` or an ``Open3DRenderer``), so that nothing sits between the simulator
    and the renderer it renders with.
    """

    def __new__(cls, cfg: AutoRendererConfig, scenes: List[Scene]):
        check_renderer_config(cfg)
        name = choose_renderer(cfg, list(scenes))
        chosen = RENDERERS.config_class(name)
        keys = {f.name for f in fields(chosen)} - {"name"}
        return RENDERERS.get(name)(chosen(**{k: getattr(cfg, k) for k in keys}), scenes)

    def render(self, *args, **kwargs):  # pragma: no cover - no AutoRenderer instance exists
        """Never called: ``AutoRenderer(...)`` is the chosen backend's renderer, which renders."""
        raise TypeError("AutoRenderer is a factory: AutoRenderer(cfg, scenes) returns the chosen backend's renderer")

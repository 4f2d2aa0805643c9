"""Renderers: the interface (``base``), shared shading kernels (``shading``) and the backends
(``open3d_renderer``: triangle meshes; ``heightmap``: scenes of axis-aligned boxes, the same
images faster, its kernels in ``box_kernels``; ``auto``: heightmap where every scene has boxes, open3d otherwise), each
registered in ``RENDERERS`` by name.

May import: ``multion.core`` and ``multion.sim.scene``.
"""

from multion.sim.render.auto import AutoRenderer, AutoRendererConfig, choose_renderer
from multion.sim.render.base import RENDERERS, Renderer, RenderOutput
from multion.sim.render.heightmap import HeightmapRenderer, HeightmapRendererConfig
from multion.sim.render.open3d_renderer import SCENE_GAP, Open3DRenderer, Open3DRendererConfig
from multion.sim.render.shading import pattern_brightness

__all__ = [
    "RENDERERS",
    "AutoRenderer",
    "AutoRendererConfig",
    "HeightmapRenderer",
    "HeightmapRendererConfig",
    "choose_renderer",
    "SCENE_GAP",
    "Open3DRenderer",
    "Open3DRendererConfig",
    "RenderOutput",
    "Renderer",
    "pattern_brightness",
]

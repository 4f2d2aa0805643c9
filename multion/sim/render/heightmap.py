"""The heightmap renderer: ray casting of scenes built from axis-aligned boxes over a 2-D plan grid.

A procedural house is a union of axis-aligned boxes (``Scene.boxes``: floor and ceiling slabs,
walls with doorways and lintels, furniture).  Every camera ray's horizontal direction depends on
its image column only, so one 2-D walk over the plan serves a whole column: a DDA over the cells
of the x-z plane (each cell lists the boxes that overlap it) meets each box once, its x / z slab
interval is computed once per column, and only the rows whose ray can cross the box's y range
(a contiguous band of rows) test its y slab.  The nearest entry over all boxes is the first hit
of their union; the walk stops when no untested box can be nearer than every row's hit.

**Reference equivalence.**  This renders what ``Open3DRenderer`` (``renderer=open3d``) renders
for the same scene, by the same conventions (``multion.sim.render.base``): the box corners are
the mesh's own float32 vertex coordinates; a hit on a box face is shaded as the mesh triangle of
that face containing the hit point (the two triangles of a face may look different; the face's
diagonal tells them apart); the normal is the face's axis, facing the camera; the patterns, the
shading and the analytic goal cylinders are the very kernels of the open3d path (``shading``:
``nb_pattern_xz`` / ``nb_pattern_y``, ``nb_write``, ``shade_goal_cylinders``), so goals are
inserted or removed per call without rebuilding anything.  The plan grid and the column walk are
in ``box_kernels``.  Depth is the z-distance (the ray's parameter, its forward component being
1), 0 where nothing is hit, as open3d's ``inf`` becomes there.  Pixels differ only where two
float32 ray-surface intersections disagree at a silhouette edge, a triangle diagonal or a pattern
cell boundary (``tests/sim/test_heightmap.py`` measures it).  The camera must be outside every box
(a navigable pose is).

``renderer=auto`` (``auto.AutoRenderer``) builds this renderer when every scene has boxes and
open3d otherwise (meshes loaded from files).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import List

import numpy as np

from multion.core.threads import NumbaThreads
from multion.sim.render.base import RENDERERS, Renderer, RenderOutput
from multion.sim.render.box_kernels import CELL_SIZE, face_diagonals, nb_render_boxes, plan_grid
from multion.sim.render.open3d_renderer import Open3DRendererConfig, check_renderer_config
from multion.sim.render.shading import ShortOmpSpin, shade_goal_cylinders
from multion.sim.scene import Scene

_D = Open3DRendererConfig()  # the camera defaults are open3d's: one source, no drift

#: The config keys the heightmap renderer shares with the open3d renderer.
CAMERA_KEYS = ("width", "height", "hfov", "camera_height", "ambient", "light_direction", "num_threads")


@dataclass
class HeightmapRendererConfig:
    """Config of the heightmap renderer (the camera keys of ``Open3DRendererConfig``)."""

    #: plugin name (selects ``HeightmapRenderer``)
    name: str = "heightmap"
    #: image width in pixels, 8..2048
    width: int = _D.width
    #: image height in pixels, 8..2048
    height: int = _D.height
    #: horizontal field of view in degrees, in (0, 170)
    hfov: float = _D.hfov
    #: camera height above the agent's floor position in metres (> 0)
    camera_height: float = _D.camera_height
    #: ambient light fraction in [0, 1]; the rest is Lambertian from ``light_direction``
    ambient: float = _D.ambient
    #: direction towards the light (world frame, normalised by the renderer)
    light_direction: List[float] = field(default_factory=lambda: list(_D.light_direction))
    #: threads of the numba kernels (0 = numba's default, all cores)
    num_threads: int = _D.num_threads


def check_camera_config(cfg) -> None:
    """Validate the camera keys of ``cfg`` with the open3d renderer's own checks (one set of
    rules and messages: each error names the key, the bad value and the valid range)."""
    check_renderer_config(Open3DRendererConfig(**{k: getattr(cfg, k) for k in CAMERA_KEYS}))


def _no_boxes_error(scene: Scene) -> ValueError:
    return ValueError(
        f"renderer=heightmap cannot render scene {scene.scene_id!r}: it has no box description "
        "(Scene.boxes; only scenes built from axis-aligned boxes, such as procedural houses, have "
        "one); use renderer=open3d or renderer=auto"
    )


# -- kernel -------------------------------------------------------------------------------------
# -- the renderer -------------------------------------------------------------------------------
@RENDERERS.register("heightmap", HeightmapRendererConfig)
class HeightmapRenderer(Renderer):
    """Ray casts scenes of axis-aligned boxes over their plan grid, all views in one numba call.

    Renders what ``Open3DRenderer`` renders (see the module docstring); refuses a scene without
    ``Scene.boxes`` (a mesh loaded from a file) with a one-line error.
    """

    def __init__(self, cfg: HeightmapRendererConfig, scenes: List[Scene]):
        super().__init__(cfg, scenes)
        check_camera_config(cfg)
        for scene in self.scenes:
            if scene.boxes is None or not len(scene.boxes):
                raise _no_boxes_error(scene)
        # -- all scenes' boxes, faces and plan grids, concatenated -------------------------------
        lo, hi, tri, diag, cols, pats, scales = [], [], [], [], [], [], []
        origins, dims, starts, ids = [], [], [], []
        box_base, cell_base = [], []
        n_faces = n_boxes = n_cells = n_ids = 0
        for scene in self.scenes:
            boxes = scene.boxes
            lo.append(boxes.lo)
            hi.append(boxes.hi)
            tri.append(boxes.triangles + n_faces)
            diag.append(face_diagonals(scene))
            cols.append(scene.face_colors)
            pats.append(scene.face_patterns)
            scales.append(scene.face_pattern_scales)
            o, d, st, bi = plan_grid(scene, CELL_SIZE)
            origins.append(o)
            dims.append(d)
            starts.append(st[:-1] + n_ids)
            ids.append(bi + n_boxes)
            box_base.append(n_boxes)
            cell_base.append(n_cells)
            n_faces += scene.num_faces
            n_boxes += len(boxes)
            n_cells += len(st) - 1
            n_ids += len(bi)
        c = np.ascontiguousarray
        self._box_lo, self._box_hi = c(np.concatenate(lo)), c(np.concatenate(hi))
        self._box_tri, self._box_diag = c(np.concatenate(tri)), c(np.concatenate(diag))
        self._face_colors = c(np.concatenate(cols), dtype=np.float32)
        self._face_patterns = c(np.concatenate(pats), dtype=np.int8)
        self._face_inv_scales = c(
            1.0 / np.maximum(np.concatenate(scales).astype(np.float32), np.float32(1e-6)), dtype=np.float32
        )
        self._grid_origin = c(np.stack(origins), dtype=np.float64)
        self._grid_cell = np.full(len(self.scenes), CELL_SIZE, dtype=np.float64)
        self._grid_dims = c(np.stack(dims), dtype=np.int64)
        self._cell_start = c(np.concatenate(starts + [np.array([n_ids])]), dtype=np.int64)
        self._cell_box = c(np.concatenate(ids), dtype=np.int64)
        self._cell_base = np.asarray(cell_base, dtype=np.int64)
        self._box_base = np.asarray(box_base, dtype=np.int64)
        self._max_boxes = int(max(len(s.boxes) for s in self.scenes))

        # -- camera rays in the camera frame (the base's: every backend casts the same rays) -----
        _, fy, _, cy = self.intrinsics()
        dirs = self.camera_directions()
        self._u, self._w = c(dirs[:, 0]), c(dirs[:, 1])
        self._u_col = c(self._u[: self.width])
        w_row = self._w[:: self.width]
        with np.errstate(divide="ignore"):  # a level row (odd height): +-1e30, finite for the band loop
            self._inv_w = c(np.clip(np.float32(1.0) / w_row, -1e30, 1e30), dtype=np.float32)
        self._fy, self._cy = float(fy), float(cy)
        self._light, self._ambient = self.lighting()
        self._warm_up()

    def render(self, scene_index, positions, headings, object_positions=None, object_classes=None) -> RenderOutput:
        scene_index = np.ascontiguousarray(np.asarray(scene_index, dtype=np.int64).reshape(-1))
        n = len(scene_index)
        if n and (scene_index.min() < 0 or scene_index.max() >= len(self.scenes)):
            raise IndexError(f"scene_index out of range 0..{len(self.scenes) - 1}: {scene_index}")
        H, W = self.height, self.width
        th = np.asarray(headings, dtype=np.float64).reshape(-1)
        origins = np.asarray(positions, dtype=np.float32).reshape(-1, 3).copy()
        origins[:, 1] += np.float32(self.cfg.camera_height)
        cos_t, sin_t = np.cos(th).astype(np.float32), np.sin(th).astype(np.float32)
        if object_positions is not None and object_classes is not None:
            opos = np.ascontiguousarray(np.asarray(object_positions, dtype=np.float32).reshape(n, -1, 3))
            ocls = np.ascontiguousarray(np.asarray(object_classes, dtype=np.int64).reshape(n, -1))
        else:
            opos, ocls = np.zeros((n, 0, 3), np.float32), np.zeros((n, 0), np.int64)
        valid = ocls >= 0
        n_slots = valid.sum(axis=1).astype(np.int64)
        slots = np.ascontiguousarray(np.argsort(~valid, axis=1, kind="stable").astype(np.int64))
        rgb = np.empty((n, H * W, 3), dtype=np.uint8)
        depth = np.empty((n, H * W), dtype=np.float32)
        class_id = np.empty((n, H * W), dtype=np.int16)
        object_index = np.empty((n, H * W), dtype=np.int16)
        t_hit = np.empty((n, H * W), dtype=np.float32)
        with NumbaThreads(int(self.cfg.num_threads)):
            self._draw(
                scene_index,
                origins,
                cos_t,
                sin_t,
                H,
                W,
                opos,
                ocls,
                slots,
                n_slots,
                rgb,
                depth,
                t_hit,
                class_id,
                object_index,
            )
        return RenderOutput(
            rgb=rgb.reshape(n, H, W, 3),
            depth=depth.reshape(n, H, W),
            class_id=class_id.reshape(n, H, W),
            object_index=object_index.reshape(n, H, W),
        )

    def _draw(
        self,
        scene_index,
        origins,
        cos_t,
        sin_t,
        H,
        W,
        opos,
        ocls,
        slots,
        n_slots,
        rgb,
        depth,
        t_hit,
        class_id,
        object_index,
    ) -> None:
        """The boxes, then the goal cylinders composited over them (open3d's goal pass)."""
        nb_render_boxes(
            scene_index,
            origins,
            cos_t,
            sin_t,
            self._u,
            self._w,
            self._inv_w[:H],
            self._fy,
            self._cy,
            H,
            W,
            self._grid_origin,
            self._grid_cell,
            self._grid_dims,
            self._cell_base,
            self._cell_start,
            self._cell_box,
            self._box_base,
            self._max_boxes,
            self._box_lo,
            self._box_hi,
            self._box_tri,
            self._box_diag,
            self._face_colors,
            self._face_patterns,
            self._face_inv_scales,
            self._light,
            self._ambient,
            rgb,
            depth,
            t_hit,
            class_id,
            object_index,
        )
        shade_goal_cylinders(
            t_hit, origins, cos_t, sin_t, self._u, self._w, self._u_col, H, W, self._light, self._ambient,
            opos, ocls, slots, n_slots, (rgb, depth, class_id, object_index),
        )  # fmt: skip

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the kernels on a one-pixel view."""
        with ShortOmpSpin(), NumbaThreads(int(self.cfg.num_threads)), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*TBB threading layer")  # as in open3d's
            one = np.zeros(1, np.int64)
            self._draw(
                one,
                np.zeros((1, 3), np.float32),
                np.ones(1, np.float32),
                np.zeros(1, np.float32),
                1,
                1,
                np.zeros((1, 1, 3), np.float32),
                np.zeros((1, 1), np.int64),
                np.zeros((1, 1), np.int64),
                np.ones(1, np.int64),
                np.empty((1, 1, 3), np.uint8),
                np.empty((1, 1), np.float32),
                np.empty((1, 1), np.float32),
                np.empty((1, 1), np.int16),
                np.empty((1, 1), np.int16),
            )

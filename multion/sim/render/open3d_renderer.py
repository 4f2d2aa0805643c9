"""The open3d renderer: batched headless ray casting of triangle-mesh scenes.

A pinhole camera at the agent's eye renders each environment.  All scenes sit in one
``open3d.t.geometry.RaycastingScene`` (each shifted along x so that none overlap), and one
``cast_rays`` call traces the rays of every environment at once, so that open3d spreads the
whole batch over all cores.  The goal cylinders (radius ``GOAL_RADIUS``, height
``GOAL_HEIGHT``, Marza et al. 2022, Sec. IV) are intersected analytically per environment and
composited with the mesh hit by the smaller hit distance, so objects can change every step
without rebuilding the acceleration structure.  Conventions: ``multion.sim.render.base``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from multion.core.threads import NumbaThreads
from multion.sim.render.base import RENDERERS, Renderer, RenderOutput
from multion.sim.render.shading import (
    GOAL_COLORS_F,
    ShortOmpSpin,
    nb_build_rays,
    nb_shade_mesh,
    pattern_xyz,
    shade_goal_cylinders,
)
from multion.sim.scene import GOAL_HEIGHT, GOAL_RADIUS, Scene

#: Gap (metres) left between neighbouring scenes in the shared raycasting scene.
SCENE_GAP = 100.0
_BACKENDS = ("numba", "numpy")


@dataclass
class Open3DRendererConfig:
    """Config of the open3d ray-casting renderer."""

    #: plugin name (selects ``Open3DRenderer``)
    name: str = "open3d"
    #: image width in pixels, 8..2048
    width: int = 64
    #: image height in pixels, 8..2048
    height: int = 64
    #: horizontal field of view in degrees, in (0, 170)
    hfov: float = 79.0
    #: camera height above the agent's floor position in metres (> 0)
    camera_height: float = 0.88
    #: open3d device string for the raycasting scene ("CPU:0"; "CUDA:0" with a CUDA build)
    device: str = "CPU:0"
    #: ambient light fraction in [0, 1]; the rest is Lambertian from ``light_direction``
    ambient: float = 0.45
    #: direction towards the light (world frame, normalised by the renderer)
    light_direction: List[float] = field(default_factory=lambda: [0.3, 1.0, 0.5])
    #: threads for open3d's ray casting and the numba post-processing (0 = all cores)
    num_threads: int = 0
    #: post-processing implementation: "numba" (fused parallel kernels, the default) or
    #: "numpy" (the vectorised reference, kept to check the kernels against)
    backend: str = "numba"


def check_renderer_config(cfg: Open3DRendererConfig) -> None:
    def bad(key: str, value, valid: str) -> ValueError:
        return ValueError(f"renderer config {key}={value!r} is invalid; valid range: {valid}")

    for key in ("width", "height"):
        v = getattr(cfg, key)
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 8 <= v <= 2048:
            raise bad(key, v, "an integer in [8, 2048]")
    if not (isinstance(cfg.hfov, (int, float)) and 0.0 < float(cfg.hfov) < 170.0):
        raise bad("hfov", cfg.hfov, "degrees in (0, 170)")
    if not (isinstance(cfg.camera_height, (int, float)) and float(cfg.camera_height) > 0.0):
        raise bad("camera_height", cfg.camera_height, "metres > 0")
    if not (isinstance(cfg.ambient, (int, float)) and 0.0 <= float(cfg.ambient) <= 1.0):
        raise bad("ambient", cfg.ambient, "[0, 1]")
    light = np.asarray(list(cfg.light_direction), dtype=np.float64)
    if light.shape != (3,) or not np.all(np.isfinite(light)) or np.linalg.norm(light) == 0:
        raise bad("light_direction", list(cfg.light_direction), "a non-zero 3-vector")
    if not isinstance(cfg.num_threads, (int, np.integer)) or cfg.num_threads < 0:
        raise bad("num_threads", cfg.num_threads, "an integer >= 0 (0 = all cores)")
    if cfg.backend not in _BACKENDS:
        raise bad("backend", cfg.backend, " or ".join(repr(b) for b in _BACKENDS))


@RENDERERS.register("open3d", Open3DRendererConfig)
class Open3DRenderer(Renderer):
    """Ray casts all environments' cameras in one open3d call (CPU, or CUDA with that build)."""

    def __init__(self, cfg: Open3DRendererConfig, scenes: List[Scene]):
        super().__init__(cfg, scenes)
        check_renderer_config(cfg)
        # lazy: open3d is heavy; the renderers load with the plugins at every command's start
        import open3d as o3d

        self._o3d = o3d
        try:
            self._device = o3d.core.Device(str(cfg.device))
        except Exception as exc:  # open3d raises a RuntimeError with a long C++ prefix
            raise ValueError(
                f"renderer config device={cfg.device!r} is invalid: expected an open3d device "
                f"string such as 'CPU:0' or 'CUDA:0' ({exc})"
            ) from None
        if self._device.get_type() == o3d.core.Device.DeviceType.CUDA and not o3d.core.cuda.is_available():
            raise ValueError(
                f"renderer config device={cfg.device!r} is not available: this open3d build has no "
                f"CUDA support or sees no GPU; use 'CPU:0'"
            )
        try:
            self._rc_scene = o3d.t.geometry.RaycastingScene(nthreads=int(cfg.num_threads), device=self._device)
        except Exception as exc:
            raise ValueError(
                f"renderer config device={cfg.device!r} cannot hold a RaycastingScene in this open3d build ({exc})"
            ) from None
        self._on_cpu = self._device.get_type() == o3d.core.Device.DeviceType.CPU

        # -- all scenes in one raycasting scene, shifted along x --------------------------
        offsets = np.zeros((len(self.scenes), 3), dtype=np.float64)
        face_offsets = []
        colors, patterns, scales = [], [], []
        geom_face_offset = {}
        cursor = None
        n_faces = 0
        for i, scene in enumerate(self.scenes):
            if scene.num_faces and len(scene.vertices):
                lo, hi = float(scene.vertices[:, 0].min()), float(scene.vertices[:, 0].max())
            else:
                lo = hi = 0.0
            off = 0.0 if cursor is None else cursor - lo
            offsets[i, 0] = off
            cursor = hi + off + SCENE_GAP
            face_offsets.append(n_faces)
            if scene.num_faces:
                verts = (scene.vertices.astype(np.float64) + offsets[i]).astype(np.float32)
                vt = o3d.core.Tensor(verts, dtype=o3d.core.float32, device=self._device)
                ft = o3d.core.Tensor(
                    np.ascontiguousarray(scene.faces, dtype=np.uint32), dtype=o3d.core.uint32, device=self._device
                )
                gid = int(self._rc_scene.add_triangles(vt, ft))
                geom_face_offset[gid] = n_faces
            colors.append(scene.face_colors)
            patterns.append(scene.face_patterns)
            scales.append(scene.face_pattern_scales)
            n_faces += scene.num_faces
        self._offsets = offsets
        self._face_offsets = np.asarray(face_offsets, dtype=np.int64)
        max_gid = max(geom_face_offset) + 1 if geom_face_offset else 1
        # (geometry_id -> first global face) lookup; the last slot serves INVALID_ID hits
        self._geom_face_offset = np.zeros(max_gid + 1, dtype=np.int64)
        for gid, off in geom_face_offset.items():
            self._geom_face_offset[gid] = off
        cat = lambda arrs, shape, dt: np.concatenate(arrs).astype(dt) if arrs else np.zeros(shape, dt)
        self._face_colors = cat(colors, (0, 3), np.float32)
        self._face_patterns = cat(patterns, (0,), np.int8)
        self._face_scales = cat(scales, (0,), np.float32)

        # -- camera rays, once, in the camera frame (x right, y up, looking along -z) ----------
        self._dirs_cam = self.camera_directions()  # forward component 1: open3d's t is the z-depth
        self._u = np.ascontiguousarray(self._dirs_cam[:, 0])
        self._w = np.ascontiguousarray(self._dirs_cam[:, 1])
        self._u_col = np.ascontiguousarray(self._u[: self.width])  # u varies by column only
        self._light, self._ambient = self.lighting()
        self._face_inv_scales = np.ascontiguousarray(
            1.0 / np.maximum(self._face_scales.astype(np.float32), np.float32(1e-6)), dtype=np.float32
        )
        self._face_colors = np.ascontiguousarray(self._face_colors)
        self._rays_buf: Optional[np.ndarray] = None
        if cfg.backend == "numba":
            self._warm_up()

    # -- helpers ------------------------------------------------------------------------------
    def scene_offsets(self) -> np.ndarray:
        """(S, 3) translation of each scene inside the shared raycasting scene (only x != 0)."""
        return self._offsets.copy()

    def build_rays(self, scene_index: np.ndarray, positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """(N, H*W, 6) float32 rays in the shared (offset) frame, as passed to ``cast_rays``."""
        scene_index = np.asarray(scene_index, dtype=np.int64).reshape(-1)
        if self.cfg.backend == "numba":  # the very rays ``render`` casts
            origins, cos_t, sin_t = self._camera(positions, headings)
            rays = np.empty((len(origins), self.height * self.width, 6), dtype=np.float32)
            with self._numba_threads():
                nb_build_rays(
                    origins + self._offsets[scene_index].astype(np.float32),
                    cos_t,
                    sin_t,
                    self._u,
                    self._w,
                    self.height,
                    self.width,
                    rays,
                )
            return rays
        origins, (dx, dy, dz) = self._rays_local(positions, headings)
        return self._pack_rays(origins + self._offsets[scene_index].astype(np.float32), dx, dy, dz)

    @staticmethod
    def _pack_rays(origins, dx, dy, dz) -> np.ndarray:
        n, r = dx.shape
        rays = np.empty((n, r, 6), dtype=np.float32)
        rays[..., :3] = origins[:, None, :]
        rays[..., 3] = dx
        rays[..., 4] = dy
        rays[..., 5] = dz
        return rays

    def _rays_local(self, positions: np.ndarray, headings: np.ndarray):
        """Scene-local camera origins (N, 3) and world ray direction components (N, R) each."""
        th = np.asarray(headings, dtype=np.float64).reshape(-1, 1)
        c, s = np.cos(th).astype(np.float32), np.sin(th).astype(np.float32)
        u = self._u[None, :]
        # d = u * right + w * up + forward, right = (c, 0, -s), forward = (-s, 0, -c)
        dx = u * c - s
        dz = -u * s - c
        dy = np.broadcast_to(self._w[None, :], dx.shape)
        origins = np.asarray(positions, dtype=np.float32).reshape(-1, 3).copy()
        origins[:, 1] += np.float32(self.cfg.camera_height)
        return origins, (dx, dy, dz)

    def cast(self, rays: np.ndarray) -> dict:
        """Raw open3d ``cast_rays`` on (..., 6) float32 rays; results as numpy arrays."""
        o3d = self._o3d
        t = o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, dtype=np.float32))
        if not self._on_cpu:
            t = t.to(self._device)
        res = self._rc_scene.cast_rays(t, nthreads=int(self.cfg.num_threads))
        return {k: (v.numpy() if self._on_cpu else v.cpu().numpy()) for k, v in res.items()}

    # -- render -------------------------------------------------------------------------------
    def render(self, scene_index, positions, headings, object_positions=None, object_classes=None) -> RenderOutput:
        scene_index = np.asarray(scene_index, dtype=np.int64).reshape(-1)
        n = len(scene_index)
        if n and (scene_index.min() < 0 or scene_index.max() >= len(self.scenes)):
            raise IndexError(f"scene_index out of range 0..{len(self.scenes) - 1}: {scene_index}")
        if self.cfg.backend == "numpy":
            return self._render_numpy(scene_index, positions, headings, object_positions, object_classes)
        return self._render_numba(scene_index, positions, headings, object_positions, object_classes)

    def _objects(self, n: int, object_positions, object_classes):
        """(N, K, 3) float32 base centres and (N, K) int64 classes (K = 0 without objects)."""
        if object_positions is not None and object_classes is not None:
            opos = np.ascontiguousarray(np.asarray(object_positions, dtype=np.float32).reshape(n, -1, 3))
            ocls = np.ascontiguousarray(np.asarray(object_classes, dtype=np.int64).reshape(n, -1))
        else:
            opos = np.zeros((n, 0, 3), dtype=np.float32)
            ocls = np.zeros((n, 0), dtype=np.int64)
        return opos, ocls

    def _camera(self, positions, headings):
        """Scene-local camera origins (N, 3) and cos / sin of the headings (N,), float32."""
        th = np.asarray(headings, dtype=np.float64).reshape(-1)
        origins = np.asarray(positions, dtype=np.float32).reshape(-1, 3).copy()
        origins[:, 1] += np.float32(self.cfg.camera_height)
        return origins, np.cos(th).astype(np.float32), np.sin(th).astype(np.float32)

    def _ray_buffer(self, n: int) -> np.ndarray:
        """A reused (N, H*W, 6) float32 ray buffer (open3d reads it during ``cast`` only)."""
        buf = self._rays_buf
        if buf is None or buf.shape[0] != n:
            buf = self._rays_buf = np.empty((n, self.height * self.width, 6), dtype=np.float32)
        return buf

    def _numba_threads(self):
        """Context for the numba kernels' thread count (``num_threads``; 0 leaves numba's)."""
        return NumbaThreads(int(self.cfg.num_threads))

    def _render_numba(self, scene_index, positions, headings, object_positions, object_classes) -> RenderOutput:
        """``render`` by the fused numba kernels (pixel for pixel the numpy reference's result)."""
        n = len(scene_index)
        H, W = self.height, self.width
        R = H * W
        origins, cos_t, sin_t = self._camera(positions, headings)
        shifted = origins + self._offsets[scene_index].astype(np.float32)
        opos, ocls = self._objects(n, object_positions, object_classes)
        valid = ocls >= 0
        n_slots = valid.sum(axis=1).astype(np.int64)
        # valid slots first, in ascending order (ties go to the lower slot, as in numpy)
        slots = np.ascontiguousarray(np.argsort(~valid, axis=1, kind="stable").astype(np.int64))
        rgb = np.empty((n, R, 3), dtype=np.uint8)
        depth = np.empty((n, R), dtype=np.float32)
        class_id = np.empty((n, R), dtype=np.int16)
        object_index = np.empty((n, R), dtype=np.int16)
        with self._numba_threads():
            rays = self._ray_buffer(n)
            nb_build_rays(shifted, cos_t, sin_t, self._u, self._w, H, W, rays)
            res = self.cast(rays)
            self._shade(
                res, origins, cos_t, sin_t, H, W, opos, ocls, slots, n_slots, rgb, depth, class_id, object_index
            )
        return RenderOutput(
            rgb=rgb.reshape(n, H, W, 3),
            depth=depth.reshape(n, H, W),
            class_id=class_id.reshape(n, H, W),
            object_index=object_index.reshape(n, H, W),
        )

    def _shade(self, res, origins, cos_t, sin_t, H, W, opos, ocls, slots, n_slots, rgb, depth, class_id, object_index):
        """Both shading passes on ``cast``'s results ``res`` into the output arrays."""
        nb_shade_mesh(
            res["t_hit"],
            res["geometry_ids"],
            res["primitive_ids"],
            res["primitive_normals"],
            origins,
            cos_t,
            sin_t,
            self._u,
            self._w,
            H,
            W,
            self._geom_face_offset,
            self._face_colors,
            self._face_patterns,
            self._face_inv_scales,
            self._light,
            self._ambient,
            rgb,
            depth,
            class_id,
            object_index,
        )
        shade_goal_cylinders(
            res["t_hit"], origins, cos_t, sin_t, self._u, self._w, self._u_col, H, W, self._light, self._ambient,
            opos, ocls, slots, n_slots, (rgb, depth, class_id, object_index),
        )  # fmt: skip

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the kernels on a one-ray input."""
        rays = np.zeros((1, 1, 6), dtype=np.float32)
        origins = np.zeros((1, 3), dtype=np.float32)
        cs = np.ones(1, dtype=np.float32)
        with ShortOmpSpin(), self._numba_threads(), warnings.catch_warnings():
            # numba probes its TBB layer first and warns when TBB is too old; it then uses OpenMP
            warnings.filterwarnings("ignore", message=".*TBB threading layer")
            nb_build_rays(origins, cs, cs * 0, self._u[:1], self._w[:1], 1, 1, rays)
            res = self.cast(rays)
            self._shade(
                res,
                origins,
                cs,
                cs * 0,
                1,
                1,
                np.zeros((1, 1, 3), np.float32),
                np.zeros((1, 1), np.int64),
                np.zeros((1, 1), np.int64),
                np.ones(1, np.int64),
                np.empty((1, 1, 3), np.uint8),
                np.empty((1, 1), np.float32),
                np.empty((1, 1), np.int16),
                np.empty((1, 1), np.int16),
            )

    def _render_numpy(self, scene_index, positions, headings, object_positions, object_classes) -> RenderOutput:
        """``render`` in vectorised numpy: the reference the numba kernels are tested against."""
        n = len(scene_index)
        H, W = self.height, self.width
        R = H * W
        origins, (dx, dy, dz) = self._rays_local(positions, headings)  # scene-local
        res = self.cast(self._pack_rays(origins + self._offsets[scene_index].astype(np.float32), dx, dy, dz))
        t = res["t_hit"].astype(np.float32, copy=False)  # (N, R), inf for a miss

        # -- goal cylinders, analytic (loop over the K slots only) --------------------------
        obj_t = np.full((n, R), np.inf, dtype=np.float32)
        obj_k = np.full((n, R), -1, dtype=np.int16)
        obj_cap = np.zeros((n, R), dtype=bool)
        if object_positions is not None and object_classes is not None:
            opos = np.asarray(object_positions, dtype=np.float32).reshape(n, -1, 3)
            ocls = np.asarray(object_classes, dtype=np.int64).reshape(n, -1)
        else:
            opos = np.zeros((n, 0, 3), dtype=np.float32)
            ocls = np.zeros((n, 0), dtype=np.int64)
        a = (self._u * self._u + 1.0)[None, :]  # dx^2 + dz^2: heading does not change it
        r2 = np.float32(GOAL_RADIUS * GOAL_RADIUS)
        for k in range(ocls.shape[1]):
            valid = ocls[:, k] >= 0
            if not valid.any():
                continue
            rel = origins - opos[:, k]  # camera relative to the cylinder's base centre
            ox, oy, oz = rel[:, 0:1], rel[:, 1:2], rel[:, 2:3]
            b = ox * dx + oz * dz  # half of the quadratic's b
            c = ox * ox + oz * oz - r2  # > 0: camera outside the cylinder (inside sees nothing)
            disc = b * b - a * c
            ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
            ys = oy + ts * dy
            tk = np.where((disc >= 0) & (c > 0) & (ts > 0) & (ys >= 0) & (ys <= GOAL_HEIGHT), ts, np.inf)
            cap = np.zeros_like(tk, dtype=bool)
            above = (oy[:, 0] > GOAL_HEIGHT) & valid
            if above.any():  # the top cap is seen only from above it
                with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                    tc = (np.float32(GOAL_HEIGHT) - oy) / dy
                    px, pz = ox + tc * dx, oz + tc * dz
                    cap = above[:, None] & (dy < 0) & (tc > 0) & (px * px + pz * pz <= r2) & (tc < tk)
                tk = np.where(cap, tc, tk)
            tk[~valid] = np.inf
            closer = tk < obj_t
            obj_t = np.where(closer, tk, obj_t)
            obj_k[closer] = k
            obj_cap = np.where(closer, cap, obj_cap)

        # -- composite by the nearer hit -------------------------------------------------
        goal = obj_t < t
        depth = np.where(goal, obj_t, t)
        hit = np.isfinite(depth)
        mesh = hit & ~goal
        tt = np.where(hit, depth, 0.0).astype(np.float32)
        # scene-local hit points
        px = origins[:, 0:1] + tt * dx
        py = origins[:, 1:2] + tt * dy
        pz = origins[:, 2:3] + tt * dz

        # mesh: (geometry_id, primitive_id) -> global face; misses read face 0, masked later
        gid = np.minimum(res["geometry_ids"].astype(np.int64), len(self._geom_face_offset) - 1)
        face = self._geom_face_offset[gid] + res["primitive_ids"].astype(np.int64)
        face = np.where(mesh, face, 0)
        nrm = res["primitive_normals"]
        nx, ny, nz = nrm[..., 0], nrm[..., 1], nrm[..., 2]
        # face the camera: flip normals that point away from it
        sign = np.where(nx * dx + ny * dy + nz * dz > 0, np.float32(-1.0), np.float32(1.0))
        nx, ny, nz = nx * sign, ny * sign, nz * sign

        # goals: radial normal on the side, +y on the cap
        kk = np.maximum(obj_k, 0).astype(np.int64)
        if ocls.shape[1]:
            gcls = np.take_along_axis(ocls, kk, axis=1)
            gx = px - np.take_along_axis(opos[:, :, 0], kk, axis=1)
            gz = pz - np.take_along_axis(opos[:, :, 2], kk, axis=1)
            norm = np.maximum(np.sqrt(gx * gx + gz * gz), np.float32(1e-9))
            gx, gz = gx / norm, gz / norm
            gx = np.where(obj_cap, 0.0, gx)
            gz = np.where(obj_cap, 0.0, gz)
            nx = np.where(goal, gx, nx)
            ny = np.where(goal, np.where(obj_cap, 1.0, 0.0), ny)
            nz = np.where(goal, gz, nz)
        else:
            gcls = np.zeros((n, R), dtype=np.int64)

        lx, ly, lz = (np.float32(v) for v in self._light)
        shade = self._ambient + (1.0 - self._ambient) * np.maximum(nx * lx + ny * ly + nz * lz, 0.0)

        # pattern at the scene-local hit point, pushed just inside the surface so that an
        # axis-aligned face does not flicker between two pattern cells
        flat = mesh.ravel()
        idx = np.flatnonzero(flat)
        eps = np.float32(1e-3)
        bright = np.ones(n * R, dtype=np.float32)
        if len(idx) and len(self._face_patterns):
            f = face.ravel()[idx]
            bright[idx] = pattern_xyz(
                (px - eps * nx).ravel()[idx],
                (py - eps * ny).ravel()[idx],
                (pz - eps * nz).ravel()[idx],
                self._face_patterns[f],
                self._face_scales[f],
            )
        if len(self._face_colors):
            base = self._face_colors[face]  # (N, R, 3)
        else:
            base = np.zeros((n, R, 3), dtype=np.float32)
        base = np.where(goal[..., None], GOAL_COLORS_F[gcls], base)
        light = np.where(hit, shade * bright.reshape(n, R), 0.0).astype(np.float32)
        rgb = base * light[..., None]

        class_id = np.where(goal, gcls, -1).astype(np.int16)
        object_index = np.where(goal, obj_k, -1).astype(np.int16)
        rgb_u8 = (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        return RenderOutput(
            rgb=rgb_u8.reshape(n, H, W, 3),
            depth=tt.reshape(n, H, W),
            class_id=class_id.reshape(n, H, W),
            object_index=object_index.reshape(n, H, W),
        )

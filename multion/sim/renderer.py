"""Batched headless rendering of Multi-ON scenes: RGB, depth and goal semantics by ray casting.

A pinhole camera at the agent's eye renders each environment.  All scenes sit in one
``open3d.t.geometry.RaycastingScene`` (each shifted along x so that none overlap), and one
``cast_rays`` call traces the rays of every environment at once, so that open3d spreads the
whole batch over all cores.  The goal cylinders (radius ``GOAL_RADIUS``, height
``GOAL_HEIGHT``, Marza et al. 2022, Sec. IV) are intersected analytically per environment and
composited with the mesh hit by the smaller hit distance, so objects can change every step
without rebuilding the acceleration structure.

Conventions (habitat's): metres, y up; heading ``theta`` about +y, ``theta = 0`` looks along -z,
forward = (-sin t, 0, -cos t), right = (cos t, 0, -sin t).  Depth is the z-distance along the
optical axis (not the ray length), 0 where nothing is hit.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np
from numba import njit, prange

from multion.core.registry import Registry
from multion.sim.scene import (
    GOAL_COLORS_U8,
    GOAL_HEIGHT,
    GOAL_RADIUS,
    PATTERN_CHECKER,
    PATTERN_NOISE,
    PATTERN_STRIPES,
    Scene,
)

#: Gap (metres) left between neighbouring scenes in the shared raycasting scene.
SCENE_GAP = 100.0
_GOAL_COLORS_F = GOAL_COLORS_U8.astype(np.float32) / np.float32(255.0)
_BACKENDS = ("numba", "numpy")


@dataclass
class RenderOutput:
    """The observations of a batch of N cameras.

    Attributes:
        rgb: (N, H, W, 3) uint8 colour image.
        depth: (N, H, W) float32 z-distance along the optical axis in metres, 0 where no hit.
        class_id: (N, H, W) int16 goal class 0..7 where a goal cylinder is seen, -1 elsewhere.
        object_index: (N, H, W) int16 slot k of the goal object seen, -1 elsewhere.
    """

    rgb: np.ndarray
    depth: np.ndarray
    class_id: np.ndarray
    object_index: np.ndarray


class Renderer:
    """Base of the renderer plugins: renders N agents' views in a batch.

    Subclasses are registered in ``RENDERERS`` with a config dataclass and built as
    ``RENDERERS.get(cfg.name)(cfg, scenes)``.
    """

    def __init__(self, cfg, scenes: List[Scene]):
        """Prepare rendering of ``scenes`` (indexed 0..len-1 by ``render``'s ``scene_index``)."""
        self.cfg = cfg
        self.scenes = list(scenes)

    @property
    def width(self) -> int:
        """Image width in pixels."""
        return int(self.cfg.width)

    @property
    def height(self) -> int:
        """Image height in pixels."""
        return int(self.cfg.height)

    @property
    def hfov(self) -> float:
        """Horizontal field of view in degrees."""
        return float(self.cfg.hfov)

    def intrinsics(self) -> Tuple[float, float, float, float]:
        """Pinhole intrinsics ``(fx, fy, cx, cy)`` in pixels (square pixels, fy = fx)."""
        fx = (self.width / 2.0) / math.tan(math.radians(self.hfov) / 2.0)
        return fx, fx, self.width / 2.0, self.height / 2.0

    def render(
        self,
        scene_index: np.ndarray,
        positions: np.ndarray,
        headings: np.ndarray,
        object_positions: Optional[np.ndarray] = None,
        object_classes: Optional[np.ndarray] = None,
    ) -> RenderOutput:
        """Render N views.

        Args:
            scene_index: (N,) int index into the renderer's scenes.
            positions: (N, 3) agent positions (x, floor_y, z); the camera is ``camera_height``
                above.
            headings: (N,) headings in radians about +y (0 looks along -z).
            object_positions: (N, K, 3) float base centres of the goal cylinders.
            object_classes: (N, K) int goal classes, -1 for an empty slot.
        """
        raise NotImplementedError


RENDERERS: Registry = Registry("renderer", group="renderer", base=Renderer)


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


def _check_config(cfg: Open3DRendererConfig) -> None:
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


def _hash01(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray) -> np.ndarray:
    """A deterministic hash of integer cells to [0, 1] (value noise without a table)."""
    h = (
        ix.astype(np.int64) * 73856093
        ^ iy.astype(np.int64) * 19349663
        ^ iz.astype(np.int64) * 83492791
    ) & 0xFFFFFFFF
    h = h.astype(np.uint32)
    # xorshift-multiply finaliser so that neighbouring cells decorrelate
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x7FEB352D)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x846CA68B)
    h ^= h >> np.uint32(16)
    return (h & np.uint32(0xFFFF)).astype(np.float32) / np.float32(65535.0)


def pattern_brightness(points: np.ndarray, patterns: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Brightness factor (M,) of the surface patterns at scene-local points (M, 3)."""
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    return _pattern_xyz(points[:, 0], points[:, 1], points[:, 2], np.asarray(patterns), np.asarray(scales))


def _pattern_xyz(x, y, z, patterns, scales) -> np.ndarray:
    """``pattern_brightness`` on flat coordinate arrays (M,) each."""
    out = np.ones(x.shape, dtype=np.float32)
    for pattern in (PATTERN_CHECKER, PATTERN_STRIPES, PATTERN_NOISE):
        m = patterns == pattern
        if not m.any():
            continue
        inv = 1.0 / np.maximum(scales[m].astype(np.float32), np.float32(1e-6))
        if pattern == PATTERN_STRIPES:
            cell = np.floor((x[m] + z[m]) * inv)
            out[m] = np.where(np.remainder(cell, 2.0) == 0, 1.0, 0.8)
        elif pattern == PATTERN_CHECKER:
            cell = np.floor(x[m] * inv) + np.floor(y[m] * inv) + np.floor(z[m] * inv)
            out[m] = np.where(np.remainder(cell, 2.0) == 0, 1.0, 0.75)
        else:
            cx, cy, cz = (np.floor(c[m] * inv).astype(np.int64) for c in (x, y, z))
            out[m] = 0.7 + 0.3 * _hash01(cx, cy, cz)
    return out


# -- numba kernels ------------------------------------------------------------------------------
# The numba backend fuses all per-pixel work (depth, face lookup, pattern, shading, the analytic
# goal cylinders and compositing) into one parallel loop over image rows, in float32 like the
# numpy reference.  No fastmath: its "nnan" / "ninf" would break the inf tests of misses, and
# FMA contraction changes results (the cylinders' b^2 - a c cancels); the loops are bound by
# memory, not arithmetic, so it buys nothing measurable here.
_FASTMATH = False
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)


@njit(parallel=True, cache=True)  # no FMA contraction: the same float32 rays as numpy's
def _nb_build_rays(origins, cos_t, sin_t, u, w, height, width, out):  # pragma: no cover - jitted
    """out (N, H*W, 6) <- origin and direction of every camera ray (shared frame)."""
    n = origins.shape[0]
    for job in prange(n * height):
        i = job // height
        row = job - i * height
        c = cos_t[i]
        s = sin_t[i]
        ox, oy, oz = origins[i, 0], origins[i, 1], origins[i, 2]
        base = row * width
        for col in range(width):
            j = base + col
            uj = u[j]
            out[i, j, 0] = ox
            out[i, j, 1] = oy
            out[i, j, 2] = oz
            out[i, j, 3] = uj * c - s
            out[i, j, 4] = w[j]
            out[i, j, 5] = -uj * s - c


@njit(inline="always", cache=True, fastmath=_FASTMATH)
def _nb_pattern(x, y, z, pattern, inv):  # pragma: no cover - jitted
    """Brightness of one surface point (same cells and values as ``_pattern_xyz``)."""
    if pattern == 1:  # PATTERN_CHECKER
        cell = np.int64(np.floor(x * inv)) + np.int64(np.floor(y * inv)) + np.int64(np.floor(z * inv))
        return _F1 if (cell & 1) == 0 else np.float32(0.75)
    if pattern == 2:  # PATTERN_STRIPES
        cell = np.int64(np.floor((x + z) * inv))
        return _F1 if (cell & 1) == 0 else np.float32(0.8)
    if pattern == 3:  # PATTERN_NOISE: _hash01 on int64 with 32-bit wrap-around
        m32 = np.int64(0xFFFFFFFF)
        ix = np.int64(np.floor(x * inv))
        iy = np.int64(np.floor(y * inv))
        iz = np.int64(np.floor(z * inv))
        h = ((ix * np.int64(73856093)) ^ (iy * np.int64(19349663)) ^ (iz * np.int64(83492791))) & m32
        h ^= h >> 16
        h = (h * np.int64(0x7FEB352D)) & m32
        h ^= h >> 15
        h = (h * np.int64(0x846CA68B)) & m32
        h ^= h >> 16
        return np.float32(0.7) + np.float32(0.3) * (np.float32(h & 0xFFFF) / np.float32(65535.0))
    return _F1


@njit(cache=True, fastmath=_FASTMATH)
def _nb_cylinder_sides(origins, cos_t, sin_t, u_col, obj_pos, slots, n_slots, goal_radius, side_t, span):  # pragma: no cover
    """side_t (N, K, W) <- ray length to the side of each valid slot's infinite cylinder (inf if
    missed or behind) and span (N, K, 2) <- the columns [first, last + 1) where it is finite.
    Both depend on the image column only: dx, dz (and dx^2 + dz^2) do not vary by row."""
    r2 = goal_radius * goal_radius
    inf = np.float32(np.inf)
    for i in range(origins.shape[0]):
        c = cos_t[i]
        s = sin_t[i]
        for q in range(n_slots[i]):
            k = slots[i, q]
            rx = origins[i, 0] - obj_pos[i, k, 0]
            rz = origins[i, 2] - obj_pos[i, k, 2]
            cc = rx * rx + rz * rz - r2  # > 0: camera outside the cylinder (inside sees nothing)
            first = u_col.shape[0]
            last = -1
            for col in range(u_col.shape[0]):
                uj = u_col[col]
                dx = uj * c - s
                dz = -uj * s - c
                a = uj * uj + _F1
                b = rx * dx + rz * dz
                disc = b * b - a * cc
                tk = inf
                if disc >= _F0 and cc > _F0:
                    ts = (-b - np.sqrt(disc)) / a
                    if ts > _F0:
                        tk = ts
                        first = min(first, col)
                        last = col
                side_t[i, q, col] = tk
            span[i, q, 0] = first
            span[i, q, 1] = max(last + 1, first)


@njit(inline="always", cache=True, fastmath=_FASTMATH)
def _nb_write(rgb, depth, i, j, d, br, bg, bb, nx, ny, nz, bright, lx, ly, lz, ambient):  # pragma: no cover
    """Lambert-shade one pixel of colour (br, bg, bb) and store it with its depth."""
    shade = ambient + (_F1 - ambient) * max(nx * lx + ny * ly + nz * lz, _F0)
    lit = shade * bright
    depth[i, j] = d
    rgb[i, j, 0] = np.uint8(min(max(br * lit, _F0), _F1) * np.float32(255.0) + np.float32(0.5))
    rgb[i, j, 1] = np.uint8(min(max(bg * lit, _F0), _F1) * np.float32(255.0) + np.float32(0.5))
    rgb[i, j, 2] = np.uint8(min(max(bb * lit, _F0), _F1) * np.float32(255.0) + np.float32(0.5))


@njit(parallel=True, cache=True, fastmath=_FASTMATH)
def _nb_shade_mesh(
    t_hit, geometry_ids, primitive_ids, normals,  # cast_rays results (N, R[, 3])
    origins, cos_t, sin_t, u, w, height, width,  # scene-local cameras and camera-frame rays
    geom_face_offset, face_colors, face_patterns, face_inv_scales, light, ambient,
    rgb, depth, class_id, object_index,  # outputs (N, R, 3) u8, (N, R) f32, i16, i16
):  # pragma: no cover - jitted
    """Pass 1: every pixel as the mesh (or the void) shows it."""
    n = origins.shape[0]
    n_gid = geom_face_offset.shape[0]
    lx, ly, lz = light[0], light[1], light[2]
    eps = np.float32(1e-3)
    for job in prange(n * height):
        i = job // height
        row = job - i * height
        c = cos_t[i]
        s = sin_t[i]
        ox, oy, oz = origins[i, 0], origins[i, 1], origins[i, 2]
        base = row * width
        for col in range(width):
            j = base + col
            class_id[i, j] = -1
            object_index[i, j] = -1
            t = t_hit[i, j]
            if not np.isfinite(t):
                depth[i, j] = _F0
                rgb[i, j, 0] = 0
                rgb[i, j, 1] = 0
                rgb[i, j, 2] = 0
                continue
            uj = u[j]
            dx = uj * c - s
            dy = w[j]
            dz = -uj * s - c
            gid = min(np.int64(geometry_ids[i, j]), n_gid - 1)
            f = geom_face_offset[gid] + np.int64(primitive_ids[i, j])
            nx = normals[i, j, 0]
            ny = normals[i, j, 1]
            nz = normals[i, j, 2]
            if nx * dx + ny * dy + nz * dz > _F0:  # face the camera
                nx, ny, nz = -nx, -ny, -nz
            # pattern at the hit point pushed just inside the surface (no flicker between cells)
            bright = _nb_pattern(
                (ox + t * dx) - eps * nx, (oy + t * dy) - eps * ny, (oz + t * dz) - eps * nz,
                face_patterns[f], face_inv_scales[f],
            )
            _nb_write(rgb, depth, i, j, t, face_colors[f, 0], face_colors[f, 1], face_colors[f, 2],
                      nx, ny, nz, bright, lx, ly, lz, ambient)


@njit(parallel=True, cache=True, fastmath=_FASTMATH)
def _nb_shade_goals(
    t_hit, origins, cos_t, sin_t, u, w, height, width, light, ambient,
    obj_pos, obj_cls, slots, n_slots, side_t, span, goal_colors, goal_radius, goal_height,
    rgb, depth, class_id, object_index,
):  # pragma: no cover - jitted
    """Pass 2: overwrite the pixels where a goal cylinder is nearer than the mesh.

    Visits only the columns where a slot's side can be hit (all of them when the camera is above
    the cylinder and may see its cap).  Slots go in ascending order and must be strictly nearer
    than the mesh and than the goals before them: the numpy reference's argmin and composite."""
    n = origins.shape[0]
    r2 = goal_radius * goal_radius
    lx, ly, lz = light[0], light[1], light[2]
    inf = np.float32(np.inf)
    for i in prange(n):
        c = cos_t[i]
        s = sin_t[i]
        ox, oy, oz = origins[i, 0], origins[i, 1], origins[i, 2]
        for q in range(n_slots[i]):
            k = slots[i, q]
            rx = ox - obj_pos[i, k, 0]
            ry = oy - obj_pos[i, k, 1]
            rz = oz - obj_pos[i, k, 2]
            above = ry > goal_height  # the top cap is seen only from above it
            c0, c1 = (0, width) if above else (span[i, q, 0], span[i, q, 1])
            g = obj_cls[i, k]
            br, bg, bb = goal_colors[g, 0], goal_colors[g, 1], goal_colors[g, 2]
            for row in range(height):
                dy = w[row * width]
                cap_row = above and dy < _F0
                for col in range(c0, c1):
                    j = row * width + col
                    tk = side_t[i, q, col]
                    if tk < inf:
                        ys = ry + tk * dy
                        if not (ys >= _F0 and ys <= goal_height):
                            tk = inf
                    cap = False
                    uj = u[j]
                    dx = uj * c - s
                    dz = -uj * s - c
                    if cap_row:
                        tc = (goal_height - ry) / dy
                        px = rx + tc * dx
                        pz = rz + tc * dz
                        if tc > _F0 and px * px + pz * pz <= r2 and tc < tk:
                            tk = tc
                            cap = True
                    if not tk < inf:
                        continue
                    current = depth[i, j] if object_index[i, j] >= 0 else t_hit[i, j]
                    if not tk < current:
                        continue
                    if cap:
                        nx, nz = _F0, _F0
                        ny = _F1
                    else:
                        gx = (ox + tk * dx) - obj_pos[i, k, 0]
                        gz = (oz + tk * dz) - obj_pos[i, k, 2]
                        nrm = max(np.sqrt(gx * gx + gz * gz), np.float32(1e-9))
                        nx, ny, nz = gx / nrm, _F0, gz / nrm
                    class_id[i, j] = g
                    object_index[i, j] = k
                    _nb_write(rgb, depth, i, j, tk, br, bg, bb, nx, ny, nz, _F1, lx, ly, lz, ambient)

#: spin iterations of idle libgomp workers after a parallel region (libgomp's default, 300,000,
#: is milliseconds of busy-waiting that take the cores from open3d's ray casting threads)
_GOMP_SPINCOUNT = "1000"


class _ShortOmpSpin:
    """Start numba's OpenMP threading layer with a short spin-wait, leaving the environment as it was.

    libgomp reads ``GOMP_SPINCOUNT`` once, when it is loaded: numba's first parallel kernel.  The
    variable is set only for that moment (unless the user set it or ``OMP_WAIT_POLICY``), so that
    another OpenMP runtime loaded later (torch's) keeps its defaults.  No effect once loaded.
    """

    def __enter__(self):
        self.set = "GOMP_SPINCOUNT" not in os.environ and "OMP_WAIT_POLICY" not in os.environ
        if self.set:
            os.environ["GOMP_SPINCOUNT"] = _GOMP_SPINCOUNT
        return self

    def __exit__(self, *exc):
        if self.set:
            os.environ.pop("GOMP_SPINCOUNT", None)
        return False

class _NumbaThreads:
    """Sets numba's thread count for a block (and restores it); 0 keeps numba's default."""

    def __init__(self, n: int):
        self.n = n
        self.prev = 0

    def __enter__(self):
        if self.n > 0:
            import numba

            self.prev = numba.get_num_threads()
            numba.set_num_threads(min(self.n, numba.config.NUMBA_NUM_THREADS))
        return self

    def __exit__(self, *exc):
        if self.n > 0:
            import numba

            numba.set_num_threads(self.prev)
        return False


@RENDERERS.register("open3d", Open3DRendererConfig)
class Open3DRenderer(Renderer):
    """Ray casts all environments' cameras in one open3d call (CPU, or CUDA with that build)."""

    def __init__(self, cfg: Open3DRendererConfig, scenes: List[Scene]):
        super().__init__(cfg, scenes)
        _check_config(cfg)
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
                f"renderer config device={cfg.device!r} cannot hold a RaycastingScene in this "
                f"open3d build ({exc})"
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
        fx, fy, cx, cy = self.intrinsics()
        u = (np.arange(self.width, dtype=np.float64) + 0.5 - cx) / fx
        v = (np.arange(self.height, dtype=np.float64) + 0.5 - cy) / fy
        uu, vv = np.meshgrid(u, v)  # (H, W)
        # forward component 1, so open3d's t is the z-depth directly
        self._dirs_cam = np.stack([uu, -vv, -np.ones_like(uu)], -1).reshape(-1, 3).astype(np.float32)
        self._u = np.ascontiguousarray(self._dirs_cam[:, 0])
        self._w = np.ascontiguousarray(self._dirs_cam[:, 1])
        self._u_col = np.ascontiguousarray(self._u[: self.width])  # u varies by column only
        light = np.asarray(list(cfg.light_direction), dtype=np.float32)
        self._light = light / np.linalg.norm(light)
        self._ambient = np.float32(cfg.ambient)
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
                _nb_build_rays(
                    origins + self._offsets[scene_index].astype(np.float32), cos_t, sin_t, self._u, self._w,
                    self.height, self.width, rays,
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
        return _NumbaThreads(int(self.cfg.num_threads))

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
            _nb_build_rays(shifted, cos_t, sin_t, self._u, self._w, H, W, rays)
            res = self.cast(rays)
            self._shade(res, origins, cos_t, sin_t, H, W, opos, ocls, slots, n_slots, rgb, depth, class_id, object_index)
        return RenderOutput(
            rgb=rgb.reshape(n, H, W, 3),
            depth=depth.reshape(n, H, W),
            class_id=class_id.reshape(n, H, W),
            object_index=object_index.reshape(n, H, W),
        )

    def _shade(self, res, origins, cos_t, sin_t, H, W, opos, ocls, slots, n_slots, rgb, depth, class_id, object_index):
        """Both shading passes on ``cast``'s results ``res`` into the output arrays."""
        _nb_shade_mesh(
            res["t_hit"], res["geometry_ids"], res["primitive_ids"], res["primitive_normals"],
            origins, cos_t, sin_t, self._u, self._w, H, W,
            self._geom_face_offset, self._face_colors, self._face_patterns, self._face_inv_scales,
            self._light, self._ambient, rgb, depth, class_id, object_index,
        )
        k = max(int(n_slots.max(initial=0)), 1)
        side_t = np.empty((len(origins), k, W), dtype=np.float32)
        span = np.zeros((len(origins), k, 2), dtype=np.int64)
        radius, height = np.float32(GOAL_RADIUS), np.float32(GOAL_HEIGHT)
        _nb_cylinder_sides(origins, cos_t, sin_t, self._u_col[:W], opos, slots, n_slots, radius, side_t, span)
        _nb_shade_goals(
            res["t_hit"], origins, cos_t, sin_t, self._u, self._w, H, W, self._light, self._ambient,
            opos, ocls, slots, n_slots, side_t, span, _GOAL_COLORS_F, radius, height,
            rgb, depth, class_id, object_index,
        )

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the kernels on a one-ray input."""
        rays = np.zeros((1, 1, 6), dtype=np.float32)
        origins = np.zeros((1, 3), dtype=np.float32)
        cs = np.ones(1, dtype=np.float32)
        with _ShortOmpSpin(), self._numba_threads(), warnings.catch_warnings():
            # numba probes its TBB layer first and warns when TBB is too old; it then uses OpenMP
            warnings.filterwarnings("ignore", message=".*TBB threading layer")
            _nb_build_rays(origins, cs, cs * 0, self._u[:1], self._w[:1], 1, 1, rays)
            res = self.cast(rays)
            self._shade(
                res, origins, cs, cs * 0, 1, 1, np.zeros((1, 1, 3), np.float32), np.zeros((1, 1), np.int64),
                np.zeros((1, 1), np.int64), np.ones(1, np.int64), np.empty((1, 1, 3), np.uint8),
                np.empty((1, 1), np.float32), np.empty((1, 1), np.int16), np.empty((1, 1), np.int16),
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
            bright[idx] = _pattern_xyz(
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
        base = np.where(goal[..., None], _GOAL_COLORS_F[gcls], base)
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

"""Surface patterns, shading and the numba kernels shared by the renderers.

``pattern_brightness`` / ``pattern_xyz`` are the vectorised numpy reference of the surface
patterns (checker, stripes, value noise); the ``nb_*`` kernels fuse the per-pixel work of the
numba backend (ray building, pattern, Lambert shading, analytic goal cylinders, compositing).
"""

from __future__ import annotations

import os

import numpy as np
from numba import njit, prange

from multion.sim.scene import (
    GOAL_COLORS_U8,
    GOAL_HEIGHT,
    GOAL_RADIUS,
    PATTERN_CHECKER,
    PATTERN_NOISE,
    PATTERN_STRIPES,
)

GOAL_COLORS_F = GOAL_COLORS_U8.astype(np.float32) / np.float32(255.0)


def _hash01(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray) -> np.ndarray:
    """A deterministic hash of integer cells to [0, 1] (value noise without a table)."""
    h = (ix.astype(np.int64) * 73856093 ^ iy.astype(np.int64) * 19349663 ^ iz.astype(np.int64) * 83492791) & 0xFFFFFFFF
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
    return pattern_xyz(points[:, 0], points[:, 1], points[:, 2], np.asarray(patterns), np.asarray(scales))


def pattern_xyz(x, y, z, patterns, scales) -> np.ndarray:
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
#: A surface's pattern is read this far (m) inside it, against its normal, so that a point on
#: an axis-aligned face does not flicker between two pattern cells.
PATTERN_EPS = np.float32(1e-3)


@njit(parallel=True, cache=True)  # no FMA contraction: the same float32 rays as numpy's
def nb_build_rays(origins, cos_t, sin_t, u, w, height, width, out):  # pragma: no cover - jitted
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
def nb_pattern_xz(x, z, pattern, inv):  # pragma: no cover - jitted
    """The part of a pattern that depends on x and z only, as an int64 key for ``nb_pattern_y``
    (a renderer that shades many points of one vertical line computes it once)."""
    if pattern == 1:  # PATTERN_CHECKER: x and z cells of the cell sum
        return np.int64(np.floor(x * inv)) + np.int64(np.floor(z * inv))
    if pattern == 2:  # PATTERN_STRIPES: the whole cell
        return np.int64(np.floor((x + z) * inv))
    if pattern == 3:  # PATTERN_NOISE: x and z terms of the hash
        return (np.int64(np.floor(x * inv)) * np.int64(73856093)) ^ (np.int64(np.floor(z * inv)) * np.int64(83492791))
    return np.int64(0)


@njit(inline="always", cache=True, fastmath=_FASTMATH)
def nb_pattern_y(key, y, pattern, inv):  # pragma: no cover - jitted
    """Brightness of the point at height ``y`` whose ``nb_pattern_xz`` key is ``key`` (the same
    integers as ``nb_pattern``: integer sums and xors do not depend on the order)."""
    if pattern == 1:  # PATTERN_CHECKER
        cell = key + np.int64(np.floor(y * inv))
        return _F1 if (cell & 1) == 0 else np.float32(0.75)
    if pattern == 2:  # PATTERN_STRIPES
        return _F1 if (key & 1) == 0 else np.float32(0.8)
    if pattern == 3:  # PATTERN_NOISE: _hash01 on int64 with 32-bit wrap-around
        m32 = np.int64(0xFFFFFFFF)
        h = (key ^ (np.int64(np.floor(y * inv)) * np.int64(19349663))) & m32
        h ^= h >> 16
        h = (h * np.int64(0x7FEB352D)) & m32
        h ^= h >> 15
        h = (h * np.int64(0x846CA68B)) & m32
        h ^= h >> 16
        return np.float32(0.7) + np.float32(0.3) * (np.float32(h & 0xFFFF) / np.float32(65535.0))
    return _F1


@njit(inline="always", cache=True, fastmath=_FASTMATH)
def nb_pattern(x, y, z, pattern, inv):  # pragma: no cover - jitted
    """Brightness of one surface point (same cells and values as ``pattern_xyz``)."""
    return nb_pattern_y(nb_pattern_xz(x, z, pattern, inv), y, pattern, inv)


@njit(cache=True, fastmath=_FASTMATH)
def nb_cylinder_sides(
    origins, cos_t, sin_t, u_col, obj_pos, slots, n_slots, goal_radius, side_t, span
):  # pragma: no cover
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
def nb_shade(nx, ny, nz, lx, ly, lz, ambient):  # pragma: no cover - jitted
    """Lambert shading factor of unit normal n under the unit light l: ambient + the rest by n.l."""
    return ambient + (_F1 - ambient) * max(nx * lx + ny * ly + nz * lz, _F0)


@njit(inline="always", cache=True, fastmath=_FASTMATH)
def nb_write_lit(rgb, depth, i, j, d, br, bg, bb, lit):  # pragma: no cover - jitted
    """Store one pixel of colour (br, bg, bb) times ``lit`` (shade x pattern) and its depth."""
    depth[i, j] = d
    rgb[i, j, 0] = np.uint8(min(max(br * lit, _F0), _F1) * np.float32(255.0) + np.float32(0.5))
    rgb[i, j, 1] = np.uint8(min(max(bg * lit, _F0), _F1) * np.float32(255.0) + np.float32(0.5))
    rgb[i, j, 2] = np.uint8(min(max(bb * lit, _F0), _F1) * np.float32(255.0) + np.float32(0.5))


@njit(inline="always", cache=True, fastmath=_FASTMATH)
def nb_write(rgb, depth, i, j, d, br, bg, bb, nx, ny, nz, bright, lx, ly, lz, ambient):  # pragma: no cover
    """Lambert-shade one pixel of colour (br, bg, bb) and store it with its depth."""
    nb_write_lit(rgb, depth, i, j, d, br, bg, bb, nb_shade(nx, ny, nz, lx, ly, lz, ambient) * bright)


@njit(parallel=True, cache=True, fastmath=_FASTMATH)
def nb_shade_mesh(
    t_hit,
    geometry_ids,
    primitive_ids,
    normals,  # cast_rays results (N, R[, 3])
    origins,
    cos_t,
    sin_t,
    u,
    w,
    height,
    width,  # scene-local cameras and camera-frame rays
    geom_face_offset,
    face_colors,
    face_patterns,
    face_inv_scales,
    light,
    ambient,
    rgb,
    depth,
    class_id,
    object_index,  # outputs (N, R, 3) u8, (N, R) f32, i16, i16
):  # pragma: no cover - jitted
    """Pass 1: every pixel as the mesh (or the void) shows it."""
    n = origins.shape[0]
    n_gid = geom_face_offset.shape[0]
    lx, ly, lz = light[0], light[1], light[2]
    eps = PATTERN_EPS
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
            bright = nb_pattern(
                (ox + t * dx) - eps * nx,
                (oy + t * dy) - eps * ny,
                (oz + t * dz) - eps * nz,
                face_patterns[f],
                face_inv_scales[f],
            )
            nb_write(
                rgb,
                depth,
                i,
                j,
                t,
                face_colors[f, 0],
                face_colors[f, 1],
                face_colors[f, 2],
                nx,
                ny,
                nz,
                bright,
                lx,
                ly,
                lz,
                ambient,
            )


@njit(parallel=True, cache=True, fastmath=_FASTMATH)
def nb_shade_goals(
    t_hit,
    origins,
    cos_t,
    sin_t,
    u,
    w,
    height,
    width,
    light,
    ambient,
    obj_pos,
    obj_cls,
    slots,
    n_slots,
    side_t,
    span,
    goal_colors,
    goal_radius,
    goal_height,
    rgb,
    depth,
    class_id,
    object_index,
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
                    nb_write(rgb, depth, i, j, tk, br, bg, bb, nx, ny, nz, _F1, lx, ly, lz, ambient)


def shade_goal_cylinders(
    t_hit, origins, cos_t, sin_t, u, w, u_col, height, width, light, ambient, obj_pos, obj_cls, slots, n_slots, out
) -> None:
    """Composite the analytic goal cylinders over a rendered batch (both renderers' second pass).

    ``t_hit`` (N, H*W) is the first pass's ray parameter (inf for a miss); ``u`` / ``w`` the camera
    rays' x / y per pixel and ``u_col`` their x per column; ``obj_pos`` (N, K, 3), ``obj_cls``
    (N, K), ``slots`` / ``n_slots`` the valid goals of each view; ``out`` the
    ``(rgb, depth, class_id, object_index)`` arrays written in place."""
    rgb, depth, class_id, object_index = out
    k = max(int(n_slots.max(initial=0)), 1)
    side_t = np.empty((len(origins), k, width), dtype=np.float32)
    span = np.zeros((len(origins), k, 2), dtype=np.int64)
    radius, goal_height = np.float32(GOAL_RADIUS), np.float32(GOAL_HEIGHT)
    nb_cylinder_sides(origins, cos_t, sin_t, u_col[:width], obj_pos, slots, n_slots, radius, side_t, span)
    nb_shade_goals(
        t_hit, origins, cos_t, sin_t, u, w, height, width, light, ambient, obj_pos, obj_cls, slots, n_slots,
        side_t, span, GOAL_COLORS_F, radius, goal_height, rgb, depth, class_id, object_index,
    )  # fmt: skip


#: spin iterations of idle libgomp workers after a parallel region (libgomp's default, 300,000,
#: is milliseconds of busy-waiting that take the cores from open3d's ray casting threads)
_GOMP_SPINCOUNT = "1000"


class ShortOmpSpin:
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

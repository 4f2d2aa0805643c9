"""Kernels of the heightmap renderer: the plan grid of a scene of axis-aligned boxes and the
numba ray march over it (one 2-D DDA walk per image column, see ``heightmap``'s docstring).

``plan_grid`` and ``face_diagonals`` prepare one scene's arrays; ``nb_render_boxes`` shades every
pixel of a batch of views as the boxes show it, with the open3d path's pattern and shading
kernels (``shading``), so the two renderers agree to float32 rounding.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from multion.sim.render.shading import PATTERN_EPS, nb_pattern_xz, nb_pattern_y, nb_shade, nb_write_lit
from multion.sim.scene import Scene

#: Edge of a plan-grid cell in metres.
CELL_SIZE = 0.5
#: A box is listed in every cell within this distance (m) of it, so that float32 rounding in the
#: walk never skips a box that a ray grazes at a cell boundary.
CELL_MARGIN = 1e-3
#: Image columns per parallel job (its scratch rows are reused across them).
_COLUMN_BLOCK = 8
#: Axis and outward unit normal of each box face (order ``scene.BOX_FACES``).
_FACE_AXIS = np.array([0, 0, 1, 1, 2, 2], dtype=np.int64)
_FACE_NORMAL = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], dtype=np.float32)


@njit(cache=True)
def _nb_march_column(
    ox,
    oy,
    oz,
    dx,
    dz,
    inv_w,
    fy,
    cy,
    height,
    gx0,
    gz0,
    cs,
    nxc,
    nzc,
    cbase,
    cell_start,
    cell_box,
    bbase,
    stamp,
    stamp_id,
    box_lo,
    box_hi,
    best_t,
    best_box,
    best_face,
):  # pragma: no cover - jitted
    """best_* (H,) <- the nearest box entry of every row of one image column (t = inf: none)."""
    inf32 = np.float32(np.inf)
    best_t[:] = inf32
    # -- the 2-D ray (float64) clipped to the grid's rectangle --------------------------------
    x0, z0, ddx, ddz = np.float64(ox), np.float64(oz), np.float64(dx), np.float64(dz)
    gx1 = gx0 + nxc * cs
    gz1 = gz0 + nzc * cs
    t0 = 0.0
    t1 = np.inf
    if ddx != 0.0:
        a1 = (gx0 - x0) / ddx
        a2 = (gx1 - x0) / ddx
        t0 = max(t0, min(a1, a2))
        t1 = min(t1, max(a1, a2))
    elif x0 < gx0 or x0 > gx1:
        return
    if ddz != 0.0:
        a1 = (gz0 - z0) / ddz
        a2 = (gz1 - z0) / ddz
        t0 = max(t0, min(a1, a2))
        t1 = min(t1, max(a1, a2))
    elif z0 < gz0 or z0 > gz1:
        return
    if t0 > t1:
        return
    ix = min(max(np.int64(math.floor((x0 + t0 * ddx - gx0) / cs)), 0), nxc - 1)
    iz = min(max(np.int64(math.floor((z0 + t0 * ddz - gz0) / cs)), 0), nzc - 1)
    sx, tmx, tdx = 0, np.inf, np.inf
    if ddx > 0.0:
        sx, tmx, tdx = 1, (gx0 + (ix + 1) * cs - x0) / ddx, cs / ddx
    elif ddx < 0.0:
        sx, tmx, tdx = -1, (gx0 + ix * cs - x0) / ddx, -cs / ddx
    sz, tmz, tdz = 0, np.inf, np.inf
    if ddz > 0.0:
        sz, tmz, tdz = 1, (gz0 + (iz + 1) * cs - z0) / ddz, cs / ddz
    elif ddz < 0.0:
        sz, tmz, tdz = -1, (gz0 + iz * cs - z0) / ddz, -cs / ddz
    # float32 slab terms of the 2-D ray, shared by every box
    idx = np.float32(1.0) / dx if dx != 0 else inf32
    idz = np.float32(1.0) / dz if dz != 0 else inf32
    fx = 0 if dx > 0 else 1  # the x face a ray enters through: min side when moving to +x
    fz = 4 if dz > 0 else 5
    unhit = height
    far = np.inf  # the farthest row's hit once every row has one
    t_cell = t0
    while True:
        if unhit == 0 and t_cell >= far:
            break  # any box not met yet starts beyond t_cell: no row can get nearer
        cell = cbase + iz * nxc + ix
        changed = False
        for k in range(cell_start[cell], cell_start[cell + 1]):
            b = np.uint64(cell_box[k])  # unsigned indices: no negative-index checks
            sb = np.uint64(cell_box[k] - bbase)
            if stamp[sb] == stamp_id:
                continue
            stamp[sb] = stamp_id
            # x and z slabs (a ray parallel to a slab is inside it or misses the box)
            if dx != 0:
                p = (box_lo[b, 0] - ox) * idx
                q = (box_hi[b, 0] - ox) * idx
                txn, txf = min(p, q), max(p, q)
            elif box_lo[b, 0] <= ox <= box_hi[b, 0]:
                txn, txf = -inf32, inf32
            else:
                continue
            if dz != 0:
                p = (box_lo[b, 2] - oz) * idz
                q = (box_hi[b, 2] - oz) * idz
                tzn, tzf = min(p, q), max(p, q)
            elif box_lo[b, 2] <= oz <= box_hi[b, 2]:
                tzn, tzf = -inf32, inf32
            else:
                continue
            a = max(txn, tzn)
            e = min(txf, tzf)
            if a > e or e <= 0:
                continue
            side = fx if txn >= tzn else fz
            y0 = box_lo[b, 1] - oy
            y1 = box_hi[b, 1] - oy
            # rows whose ray can cross [y0, y1] within [max(a, 0), e]: a band of w = -v
            ap = max(np.float64(a), 1e-30)
            ep = np.float64(e)
            wlo = min(y0 / ap, y0 / ep)
            whi = max(y1 / ap, y1 / ep)
            rf0 = cy - 0.5 - whi * fy
            rf1 = cy - 0.5 - wlo * fy
            r0 = 0 if not rf0 > 1.0 else np.int64(min(rf0, height)) - 1
            r1 = height - 1 if not rf1 < height - 2.0 else np.int64(max(rf1, -2.0)) + 1
            # branch-free over the band, so that LLVM vectorises it (selects, not numba's min / max;
            # inv_w is finite: +-1e30 on a level row)
            yface = 3 if oy > box_hi[b, 1] else 2  # a ray entering through y comes from above or below
            for k in range(np.uint64(r0), np.uint64(r1 + 1)):  # unsigned: no wrap-around checks
                r = np.uint64(k)
                p = y0 * inv_w[r]
                q = y1 * inv_w[r]
                tyn = p if p < q else q
                tyf = q if p < q else p
                tn = a if a > tyn else tyn
                old = best_t[r]
                ok = (tn <= (e if e < tyf else tyf)) & (tn > 0) & (tn < old)
                unhit -= ok & (old == inf32)
                changed |= ok
                best_t[r] = tn if ok else old
                best_box[r] = b if ok else best_box[r]
                best_face[r] = (side if a >= tyn else yface) if ok else best_face[r]
        if unhit == 0 and changed:
            far = np.float64(best_t.max())
        # -- next cell -------------------------------------------------------------------------
        if tmx < tmz:
            if tmx > t1:
                break
            ix += sx
            if ix < 0 or ix >= nxc:
                break
            t_cell = tmx
            tmx += tdx
        else:
            if tmz > t1:
                break
            iz += sz
            if iz < 0 or iz >= nzc:
                break
            t_cell = tmz
            tmz += tdz


@njit(parallel=True, cache=True)
def nb_render_boxes(
    scene_index,
    origins,
    cos_t,
    sin_t,
    u,
    w,
    inv_w,
    fy,
    cy,
    height,
    width,
    grid_origin,
    grid_cell,
    grid_dims,
    cell_base,
    cell_start,
    cell_box,
    box_base,
    max_boxes,
    box_lo,
    box_hi,
    box_tri,
    box_diag,
    face_colors,
    face_patterns,
    face_inv_scales,
    light,
    ambient,
    rgb,
    depth,
    t_hit,
    class_id,
    object_index,
):  # pragma: no cover - jitted
    """Every pixel as the boxes (or the void) show it; ``t_hit`` (N, R) keeps inf for a miss.

    One job is a block of image columns of one view; jobs interleave the views so that the
    static schedule gives each thread a share of every view."""
    n = origins.shape[0]
    n_blocks = (width + _COLUMN_BLOCK - 1) // _COLUMN_BLOCK
    lx, ly, lz = light[0], light[1], light[2]
    eps = PATTERN_EPS
    shade = np.empty(6, dtype=np.float32)  # each face direction's Lambert factor (as nb_write's)
    for f in range(6):
        shade[f] = nb_shade(_FACE_NORMAL[f, 0], _FACE_NORMAL[f, 1], _FACE_NORMAL[f, 2], lx, ly, lz, ambient)
    for job in prange(n * n_blocks):
        i = job % n
        blk = job // n
        c0 = blk * _COLUMN_BLOCK
        nb = min(_COLUMN_BLOCK, width - c0)
        s = scene_index[i]
        bbase = box_base[s]
        stamp = np.full(max_boxes, -1, dtype=np.int64)
        best_t = np.empty((_COLUMN_BLOCK, height), dtype=np.float32)
        best_box = np.empty((_COLUMN_BLOCK, height), dtype=np.int32)
        best_face = np.empty((_COLUMN_BLOCK, height), dtype=np.int32)
        run_t = np.empty(_COLUMN_BLOCK, dtype=np.float32)
        run_tri = np.empty(_COLUMN_BLOCK, dtype=np.uint64)
        run_key = np.empty(_COLUMN_BLOCK, dtype=np.int64)
        c = cos_t[i]
        sn = sin_t[i]
        ox, oy, oz = origins[i, 0], origins[i, 1], origins[i, 2]
        for cb in range(nb):
            uj = u[c0 + cb]
            _nb_march_column(
                ox,
                oy,
                oz,
                uj * c - sn,
                -uj * sn - c,
                inv_w,
                fy,
                cy,
                height,
                np.float64(grid_origin[s, 0]),
                np.float64(grid_origin[s, 1]),
                np.float64(grid_cell[s]),
                grid_dims[s, 0],
                grid_dims[s, 1],
                cell_base[s],
                cell_start,
                cell_box,
                bbase,
                stamp,
                cb,
                box_lo,
                box_hi,
                best_t[cb],
                best_box[cb],
                best_face[cb],
            )
        # shading, row by row over the block; a run of rows that meets one wall at one t (one
        # vertical line of it) shares the x / z part of the pattern (same floats, same integers).
        # Indices are unsigned: numba then drops its negative-index checks.
        iu = np.uint64(i)
        wu = np.uint64(width)
        for cb in range(nb):
            run_t[cb] = -1
        for r in range(height):
            ru = np.uint64(r)
            dy = w[ru * wu]
            for cb in range(nb):
                cbu = np.uint64(cb)
                col = np.uint64(c0 + cb)
                j = ru * wu + col
                class_id[iu, j] = -1
                object_index[iu, j] = -1
                t = best_t[cbu, ru]
                t_hit[iu, j] = t
                if not t < np.inf:
                    depth[iu, j] = 0
                    rgb[iu, j, 0] = 0
                    rgb[iu, j, 1] = 0
                    rgb[iu, j, 2] = 0
                    continue
                uj = u[col]
                dx = uj * c - sn
                dz = -uj * sn - c
                b = np.uint64(best_box[cbu, ru])
                f = best_face[cbu, ru]
                fu = np.uint64(f)
                axis = _FACE_AXIS[fu]
                nx = _FACE_NORMAL[fu, 0]  # outward, so facing the camera
                ny = _FACE_NORMAL[fu, 1]
                nz = _FACE_NORMAL[fu, 2]
                tri = np.uint64(box_tri[b, fu, 0])
                if box_tri[b, fu, 1] != box_tri[b, fu, 0]:  # two looks: the side of the diagonal
                    hp = (ox + t * dx) if axis != 0 else (oy + t * dy)  # (p, q: the other two axes)
                    hq = (oz + t * dz) if axis != 2 else (oy + t * dy)
                    dg = box_diag[b, fu]
                    if dg[2] * (hq - dg[1]) - dg[3] * (hp - dg[0]) < 0:
                        tri = np.uint64(box_tri[b, fu, 1])
                pattern = face_patterns[tri]
                inv = face_inv_scales[tri]
                # the pattern at the hit point pushed just inside the surface, as nb_shade_mesh
                if t == run_t[cbu] and tri == run_tri[cbu]:
                    key = run_key[cbu]
                else:
                    key = nb_pattern_xz((ox + t * dx) - eps * nx, (oz + t * dz) - eps * nz, pattern, inv)
                    run_t[cbu] = t if axis != 1 else np.float32(-1)
                    run_tri[cbu] = tri
                    run_key[cbu] = key
                bright = nb_pattern_y(key, (oy + t * dy) - eps * ny, pattern, inv)
                nb_write_lit(
                    rgb,
                    depth,
                    iu,
                    j,
                    t,
                    face_colors[tri, 0],
                    face_colors[tri, 1],
                    face_colors[tri, 2],
                    shade[fu] * bright,
                )


def face_diagonals(scene: Scene) -> np.ndarray:
    """(B, 6, 4) float32 per box face: a point P of its diagonal and the diagonal's direction E,
    in the face's two other axes (p < q), oriented so that cross(E, X - P) >= 0 on the side of
    the face's first triangle ``boxes.triangles[b, f, 0]`` (all zeros where the two triangles do
    not share an edge: the first triangle everywhere)."""
    tri = scene.boxes.triangles  # (B, 6, 2)
    v = scene.vertices[scene.faces[tri]].astype(np.float64)  # (B, 6, 2 triangles, 3 corners, xyz)
    pq = np.array([(1, 2), (1, 2), (0, 2), (0, 2), (0, 1), (0, 1)])  # the other axes of each face
    v = np.take_along_axis(v, pq[None, :, None, None, :], axis=-1)
    first, second = v[:, :, 0], v[:, :, 1]  # (B, 6, 3, 2)
    shared = np.all(first[:, :, :, None] == second[:, :, None, :], axis=-1).any(-1)  # (B, 6, 3)
    order = np.argsort(~shared, axis=-1, kind="stable")[..., None]  # shared corners first
    p, q, r = (np.take_along_axis(first, order[:, :, k : k + 1], axis=2)[:, :, 0] for k in range(3))
    e = q - p
    flip = e[..., 0] * (r - p)[..., 1] - e[..., 1] * (r - p)[..., 0] < 0
    e[flip] *= -1.0
    out = np.concatenate([p, e], axis=-1)
    out[shared.sum(-1) != 2] = 0.0
    return out.astype(np.float32)


def plan_grid(scene: Scene, cell: float):
    """Origin (x, z), dims (nx, nz) and CSR cell lists (start, local box ids) of one scene."""
    lo, hi = scene.boxes.lo.astype(np.float64), scene.boxes.hi.astype(np.float64)
    origin = lo[:, [0, 2]].min(0) - CELL_MARGIN
    ext = hi[:, [0, 2]].max(0) + CELL_MARGIN - origin
    dims = np.maximum(np.ceil(ext / cell).astype(np.int64), 1)
    lists = [[] for _ in range(int(dims[0] * dims[1]))]
    for b in range(len(lo)):
        a0 = np.floor((lo[b, [0, 2]] - CELL_MARGIN - origin) / cell).astype(np.int64)
        a1 = np.floor((hi[b, [0, 2]] + CELL_MARGIN - origin) / cell).astype(np.int64)
        a0, a1 = np.clip(a0, 0, dims - 1), np.clip(a1, 0, dims - 1)
        for iz in range(a0[1], a1[1] + 1):
            for ix in range(a0[0], a1[0] + 1):
                lists[iz * dims[0] + ix].append(b)
    start = np.zeros(len(lists) + 1, dtype=np.int64)
    start[1:] = np.cumsum([len(c) for c in lists])
    ids = np.asarray([b for c in lists for b in c], dtype=np.int64)
    return origin, dims, start, ids

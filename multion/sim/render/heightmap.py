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
``_nb_pattern_xz`` / ``_nb_pattern_y``, ``_nb_write``, ``_nb_cylinder_sides``,
``_nb_shade_goals``), so goals are inserted or removed per call without rebuilding anything.  Depth is the
z-distance (the ray's
parameter, its forward component being 1), 0 where nothing is hit, as open3d's ``inf`` becomes
there.  Pixels differ only where two float32 ray-surface intersections disagree at a silhouette
edge, a triangle diagonal or a pattern cell boundary (``tests/sim/test_heightmap.py`` measures
it).  The camera must be outside every box (a navigable pose is).

``renderer=auto`` (``AutoRenderer``) builds this renderer when every scene has boxes and open3d
otherwise (meshes loaded from files).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, fields
from typing import List

import numpy as np
from numba import njit, prange

from multion.core.threads import NumbaThreads
from multion.sim.render.base import RENDERERS, Renderer, RenderOutput
from multion.sim.render.open3d_renderer import Open3DRendererConfig, _check_config
from multion.sim.render.shading import (
    _GOAL_COLORS_F,
    _PATTERN_EPS,
    _nb_cylinder_sides,
    _nb_pattern_xz,
    _nb_pattern_y,
    _nb_shade,
    _nb_shade_goals,
    _nb_write_lit,
    _ShortOmpSpin,
)
from multion.sim.scene import GOAL_HEIGHT, GOAL_RADIUS, Scene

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
    _check_config(Open3DRendererConfig(**{k: getattr(cfg, k) for k in CAMERA_KEYS}))


def _no_boxes_error(scene: Scene) -> ValueError:
    return ValueError(
        f"renderer=heightmap cannot render scene {scene.scene_id!r}: it has no box description "
        "(Scene.boxes; only scenes built from axis-aligned boxes, such as procedural houses, have "
        "one); use renderer=open3d or renderer=auto"
    )


# -- kernel -------------------------------------------------------------------------------------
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
def _nb_render_boxes(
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
    eps = _PATTERN_EPS
    shade = np.empty(6, dtype=np.float32)  # each face direction's Lambert factor (as _nb_write's)
    for f in range(6):
        shade[f] = _nb_shade(_FACE_NORMAL[f, 0], _FACE_NORMAL[f, 1], _FACE_NORMAL[f, 2], lx, ly, lz, ambient)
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
                # the pattern at the hit point pushed just inside the surface, as _nb_shade_mesh
                if t == run_t[cbu] and tri == run_tri[cbu]:
                    key = run_key[cbu]
                else:
                    key = _nb_pattern_xz((ox + t * dx) - eps * nx, (oz + t * dz) - eps * nz, pattern, inv)
                    run_t[cbu] = t if axis != 1 else np.float32(-1)
                    run_tri[cbu] = tri
                    run_key[cbu] = key
                bright = _nb_pattern_y(key, (oy + t * dy) - eps * ny, pattern, inv)
                _nb_write_lit(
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


# -- the renderer -------------------------------------------------------------------------------
def _face_diagonals(scene: Scene) -> np.ndarray:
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


def _plan_grid(scene: Scene, cell: float):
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
            diag.append(_face_diagonals(scene))
            cols.append(scene.face_colors)
            pats.append(scene.face_patterns)
            scales.append(scene.face_pattern_scales)
            o, d, st, bi = _plan_grid(scene, CELL_SIZE)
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

        # -- camera rays in the camera frame: the open3d renderer's, to the bit -----------------
        fx, fy, cx, cy = self.intrinsics()
        u = (np.arange(self.width, dtype=np.float64) + 0.5 - cx) / fx
        v = (np.arange(self.height, dtype=np.float64) + 0.5 - cy) / fy
        uu, vv = np.meshgrid(u, v)
        dirs = np.stack([uu, -vv, -np.ones_like(uu)], -1).reshape(-1, 3).astype(np.float32)
        self._u, self._w = c(dirs[:, 0]), c(dirs[:, 1])
        self._u_col = c(self._u[: self.width])
        w_row = self._w[:: self.width]
        with np.errstate(divide="ignore"):  # a level row (odd height): +-1e30, finite for the band loop
            self._inv_w = c(np.clip(np.float32(1.0) / w_row, -1e30, 1e30), dtype=np.float32)
        self._fy, self._cy = float(fy), float(cy)
        light = np.asarray(list(cfg.light_direction), dtype=np.float32)
        self._light = light / np.linalg.norm(light)
        self._ambient = np.float32(cfg.ambient)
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
        _nb_render_boxes(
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
        k = max(int(n_slots.max(initial=0)), 1)
        side_t = np.empty((len(origins), k, W), dtype=np.float32)
        span = np.zeros((len(origins), k, 2), dtype=np.int64)
        radius, height = np.float32(GOAL_RADIUS), np.float32(GOAL_HEIGHT)
        _nb_cylinder_sides(origins, cos_t, sin_t, self._u_col[:W], opos, slots, n_slots, radius, side_t, span)
        _nb_shade_goals(
            t_hit,
            origins,
            cos_t,
            sin_t,
            self._u,
            self._w,
            H,
            W,
            self._light,
            self._ambient,
            opos,
            ocls,
            slots,
            n_slots,
            side_t,
            span,
            _GOAL_COLORS_F,
            radius,
            height,
            rgb,
            depth,
            class_id,
            object_index,
        )

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the kernels on a one-pixel view."""
        with _ShortOmpSpin(), NumbaThreads(int(self.cfg.num_threads)), warnings.catch_warnings():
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


# -- auto ---------------------------------------------------------------------------------------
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
        _check_config(cfg)
        name = choose_renderer(cfg, list(scenes))
        chosen = RENDERERS.config_class(name)
        keys = {f.name for f in fields(chosen)} - {"name"}
        return RENDERERS.get(name)(chosen(**{k: getattr(cfg, k) for k in keys}), scenes)

"""Oracle top-down maps, the "seen" mask, egocentric crops and auxiliary-loss labels.

Marza et al. 2022 ("Teaching Agents how to Map"), Sec. III-IV:

* **OracleMap** reads an egocentric, heading-up crop of the ground-truth top-down map of the
  scene: occupancy (0 outside the map, 1 free, 2 obstacle) and goal objects (0 none,
  ``1 + class id``; each object marks a square block of ``OracleMapConfig.object_cells`` cells
  a side), at the reference's 0.8 m cells, 50 x 50 cells.
* **OracleEgoMap** reads the same object channel, masked by the cells that have been inside
  its field of view this episode (an 80 degree cone, 6 m), with the reference's three states:
  0 never seen, 1 seen and no object, ``2 + class id`` a seen object.  The reference code lets
  the cone see through walls (the bug the paper mentions); here walls block the view unless
  ``OracleMapConfig.see_through_walls`` is set.
* The **auxiliary labels** come from the seen part of the crop: *observed* (some cell of the
  current target is visible), *direction* (12 bins of 30 degrees of the mean visible target
  cell; bin 0 starting straight ahead, or the reference's bins centred on ahead with
  ``direction_bins_centered``) and *distance* (floor of its Euclidean distance in cells).  The
  paper uses 36 distance bins; the reference code has 35 and overflows in the crop's corner, so
  ``num_distance_bins`` covers the diagonal.  They are computed in ``multion.sim.task.labels``;
  the numba kernels of the crops and of the seen mask are in ``multion.sim.task.oracle_kernels``.

Everything on the per-step path (``update_seen``, ``egocentric``, ``labels``) is vectorised over
the batch of envs: the scenes' coarse maps and fine free-floor grids are stacked into padded
arrays so that one fancy-index gather serves all envs whatever their scene.

World frame: metres, y up; heading ``theta`` about +y, ``theta = 0`` looks along -z,
forward ``(-sin theta, 0, -cos theta)``, right ``(cos theta, 0, -sin theta)``, positive
``theta`` turns left.  Coarse grids follow ``NavGrid``: rows along +z, columns along +x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Sequence, Tuple

import numpy as np

from multion.core.rules import require_finite
from multion.sim.navigation import NavGrid
from multion.sim.scene import GoalObject
from multion.sim.task.labels import crop_labels, num_distance_bins
from multion.sim.task.oracle_kernels import crop_kernel, seen_kernel

#: Occupancy codes of the coarse map.
OCC_OUTSIDE = 0
OCC_FREE = 1
OCC_OBSTACLE = 2

# Line-of-sight samples are spaced at most this fraction of a fine cell apart.
_LOS_STEP_FRACTION = 0.5
# Tolerance of the range / cone comparisons (floating point of rotated offsets).
_EPS = 1e-9


#: The largest oracle crop (cells a side): the agents' map input and its per-env buffers grow with
#: its square (the reference's is 50).
MAX_CROP_SIZE = 512


@dataclass
class OracleMapConfig:
    """Geometry of the oracle maps, of the view cone that marks cells as seen, and of the labels."""

    cell_size: float = 0.8
    """Edge of one coarse map cell in metres (the reference's 0.8 m); >= the NavGrid's cell size."""
    crop_size: int = 50
    """Edge of the egocentric crop in cells; the agent sits at cell crop_size // 2, heading up."""
    fov: float = 80.0
    """Full angle in degrees of the view cone that marks cells as seen, in (0, 360]."""
    view_range: float = 6.0
    """Cells whose centre is farther than this (metres) from the agent are not seen."""
    see_through_walls: bool = False
    """Reproduce the reference code's bug: the view cone ignores walls (opt-in)."""
    num_direction_bins: int = 12
    """Number of direction classes: bins of 360 / n degrees, counter-clockwise (see ``direction_bins_centered``)."""
    direction_bins_centered: bool = False
    """False: bin 0 starts straight ahead (ahead on a bin edge). True: the reference's binning, bins
    centred on ahead / left / behind / right with its bin ids (12 bins: ahead 8, left 11, behind 2,
    right 5); needs num_direction_bins divisible by 4. See ``labels.direction_labels``."""
    object_cells: int = 1
    """Edge in cells (odd: 1, 3, 5, ...) of the square block each goal object marks on the object
    channel, centred on the object's cell; the reference marks 3 (2.4 m at 0.8 m cells)."""


def validate_oracle_config(cfg: OracleMapConfig) -> None:
    """Raise ``ValueError`` naming the key (``oracle.<field>``), its value and the valid range if
    ``cfg`` is unusable (NaN and infinite values included)."""
    require_finite(cfg, ("cell_size", "fov", "view_range"), "oracle")
    if not cfg.cell_size > 0:
        raise ValueError(f"oracle.cell_size must be > 0 (metres), got {cfg.cell_size}")
    if not (_is_int(cfg.crop_size) and 3 <= cfg.crop_size <= MAX_CROP_SIZE):
        raise ValueError(
            f"oracle.crop_size must be an integer in [3, {MAX_CROP_SIZE}] (cells; the reference's is 50), "
            f"got {cfg.crop_size!r}"
        )
    if not 0 < cfg.fov <= 360:
        raise ValueError(f"oracle.fov must be in (0, 360] degrees, got {cfg.fov}")
    if not cfg.view_range > 0:
        raise ValueError(f"oracle.view_range must be > 0 (metres), got {cfg.view_range}")
    if not (_is_int(cfg.num_direction_bins) and cfg.num_direction_bins >= 2):
        raise ValueError(f"oracle.num_direction_bins must be an integer >= 2, got {cfg.num_direction_bins!r}")
    for key in ("see_through_walls", "direction_bins_centered"):
        if not isinstance(getattr(cfg, key), (bool, np.bool_)):
            raise ValueError(f"oracle.{key} must be true or false, got {getattr(cfg, key)!r}")
    if cfg.direction_bins_centered and cfg.num_direction_bins % 4:
        raise ValueError(
            f"oracle.num_direction_bins must be divisible by 4 with direction_bins_centered=true (the reference's "
            f"bins put ahead, left, behind and right on bin centres only then), got {cfg.num_direction_bins}"
        )
    if not (_is_int(cfg.object_cells) and cfg.object_cells >= 1 and cfg.object_cells % 2 == 1):
        raise ValueError(
            f"oracle.object_cells must be an odd integer >= 1 (the edge in cells of each object's square block: "
            f"1, 3, 5, ...), got {cfg.object_cells!r}"
        )


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _as_envs(envs, num_envs: int) -> np.ndarray:
    if envs is None:
        return np.arange(num_envs)
    idx = np.atleast_1d(np.asarray(envs, dtype=np.int64))
    if idx.size and (idx.min() < 0 or idx.max() >= num_envs):
        raise ValueError(f"env indices must be in [0, {num_envs}), got {idx.tolist()}")
    return idx


class OracleMaps:
    """Ground-truth coarse maps of a set of scenes plus per-env objects and seen masks.

    Args:
        cfg: map geometry (validated).
        navgrids: one ``NavGrid`` per scene; envs refer to scenes by index into this list.
        num_envs: batch size N.

    Coarse map of a scene: it covers the NavGrid's extent, its cell (0, 0) has its lower
    edges on the fine grid's lower edges (``navgrid.origin - fine_cell / 2``).  A coarse cell
    is ``OCC_FREE`` iff at least half of the fine cells whose centres fall in it are ``free``
    (un-eroded free floor), ``OCC_OBSTACLE`` otherwise; cells beyond the grid (and the padding
    of the stacked arrays) are ``OCC_OUTSIDE``.

    Attributes:
        occupancy: (num_scenes, Hc, Wc) uint8 stacked coarse occupancy, padded with 0.
        coarse_shape: (num_scenes, 2) int64 true (rows, cols) of each scene's coarse map.
        coarse_origin: (num_scenes, 2) world (x, z) of each scene's coarse cell (0, 0) centre.
        scene_of: (N,) int64 scene index of each env (-1 before its first ``reset``).
        objects: (N, Hc, Wc) uint8 object channel of each env (0 none, 1 + class id).
        seen: (N, Hc, Wc) bool cells seen this episode.
    """

    def __init__(self, cfg: OracleMapConfig, navgrids: Sequence[NavGrid], num_envs: int):
        validate_oracle_config(cfg)
        if len(navgrids) == 0:
            raise ValueError("OracleMaps needs at least one NavGrid (one per scene), got none")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.cfg = cfg
        self.num_envs = int(num_envs)
        self.num_scenes = len(navgrids)
        self.num_distance_bins = num_distance_bins(cfg.crop_size)
        cs = float(cfg.cell_size)

        occs: List[np.ndarray] = []
        self.coarse_origin = np.zeros((self.num_scenes, 2), dtype=np.float64)
        self.fine_origin = np.zeros((self.num_scenes, 2), dtype=np.float64)
        self.fine_cell = np.zeros(self.num_scenes, dtype=np.float64)
        self.fine_shape = np.zeros((self.num_scenes, 2), dtype=np.int64)
        for s, g in enumerate(navgrids):
            fcs = float(g.cell_size)
            if cs < fcs - 1e-12:
                raise ValueError(
                    f"cell_size={cs} m is finer than scene {s} ({g.scene_id!r})'s NavGrid cell size "
                    f"{fcs} m; the coarse map cell_size must be >= the NavGrid cell size"
                )
            h, w = g.shape
            lower = g.origin - 0.5 * fcs  # world (x, z) of the fine grid's lower edges
            # Coarse index of each fine cell, by the position of the fine cell's centre.
            rows_c = np.floor((np.arange(h) * fcs + 0.5 * fcs) / cs).astype(np.int64)
            cols_c = np.floor((np.arange(w) * fcs + 0.5 * fcs) / cs).astype(np.int64)
            hc, wc = int(rows_c[-1]) + 1, int(cols_c[-1]) + 1
            flat = (rows_c[:, None] * wc + cols_c[None, :]).ravel()
            total = np.bincount(flat, minlength=hc * wc)
            nfree = np.bincount(flat, weights=g.free.ravel().astype(np.float64), minlength=hc * wc)
            occ = np.where(2 * nfree >= total, OCC_FREE, OCC_OBSTACLE).astype(np.uint8)
            occ[total == 0] = OCC_OUTSIDE
            occs.append(occ.reshape(hc, wc))
            self.coarse_origin[s] = lower + 0.5 * cs
            self.fine_origin[s] = g.origin
            self.fine_cell[s] = fcs
            self.fine_shape[s] = (h, w)

        self.coarse_shape = np.array([o.shape for o in occs], dtype=np.int64)
        hmax, wmax = (int(v) for v in self.coarse_shape.max(axis=0))
        # Internal arrays carry a 1-cell border of zeros (and zero padding beyond each scene's
        # shape): indices clipped into the border read "outside", so crops and rays gather with
        # one flat take and no bounds masks.  The public arrays are views of their interiors.
        self._chw = (hmax + 2, wmax + 2)
        self._occ_pad = np.zeros((self.num_scenes,) + self._chw, dtype=np.uint8)
        for s, o in enumerate(occs):
            self._occ_pad[s, 1 : o.shape[0] + 1, 1 : o.shape[1] + 1] = o
        fh, fw = (int(v) for v in self.fine_shape.max(axis=0))
        self._fhw = (fh + 2, fw + 2)
        self._free_pad = np.zeros((self.num_scenes,) + self._fhw, dtype=bool)
        for s, g in enumerate(navgrids):
            self._free_pad[s, 1 : g.shape[0] + 1, 1 : g.shape[1] + 1] = g.free
        self._objects_pad = np.zeros((self.num_envs,) + self._chw, dtype=np.uint8)
        self._seen_pad = np.zeros((self.num_envs,) + self._chw, dtype=bool)
        self.occupancy = self._occ_pad[:, 1:-1, 1:-1]
        self.objects = self._objects_pad[:, 1:-1, 1:-1]
        self.seen = self._seen_pad[:, 1:-1, 1:-1]
        self.seen_memory = True
        """False: each ``update_seen`` first clears the mask of the envs it updates, so the mask holds
        only the cells in view at this step (the evaluation lesion ``map_memoryless`` of OracleEgoMap,
        ``multion.train.lesions``; the labels then read the current view only as well)."""
        self.scene_of = np.full(self.num_envs, -1, dtype=np.int64)

        # Fixed window of candidate coarse offsets around the agent's cell for update_seen.
        rad = int(math.ceil(cfg.view_range / cs)) + 1
        dr, dc = np.meshgrid(np.arange(-rad, rad + 1), np.arange(-rad, rad + 1), indexing="ij")
        keep = (np.hypot(dr, dc) - 1.5) * cs <= cfg.view_range  # centres that can be in range
        self._win_dr = dr[keep].astype(np.int64)
        self._win_dc = dc[keep].astype(np.int64)
        self._win_own = (self._win_dr == 0) & (self._win_dc == 0)

        # Egocentric crop offsets: crop (i, j) -> (ahead, right) = ((c - i), (j - c)) cells.
        s_ = int(cfg.crop_size)
        c = s_ // 2
        ii, jj = np.meshgrid(np.arange(s_), np.arange(s_), indexing="ij")
        self._crop_ahead = (c - ii).astype(np.float64)
        self._crop_right = (jj - c).astype(np.float64)

    # -- coordinates --------------------------------------------------------------------------
    def coarse_world_to_cell(self, scene, points) -> Tuple[np.ndarray, np.ndarray]:
        """(rows, cols) int64 of the coarse cells of ``scene`` (int or (N,) array) holding (N, 3) points."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        org = self.coarse_origin[np.broadcast_to(np.asarray(scene, dtype=np.int64), (len(pts),))]
        cs = self.cfg.cell_size
        cols = np.floor((pts[:, 0] - org[:, 0]) / cs + 0.5).astype(np.int64)
        rows = np.floor((pts[:, 2] - org[:, 1]) / cs + 0.5).astype(np.int64)
        return rows, cols

    def coarse_cell_to_world(self, scene: int, rows, cols, y: float = 0.0) -> np.ndarray:
        """(N, 3) world points at the centres of coarse cells (rows, cols) of ``scene``, at height ``y``."""
        r = np.atleast_1d(np.asarray(rows, dtype=np.float64))
        c = np.atleast_1d(np.asarray(cols, dtype=np.float64))
        org = self.coarse_origin[int(scene)]
        cs = self.cfg.cell_size
        return np.stack([org[0] + c * cs, np.full_like(r, y), org[1] + r * cs], axis=-1)

    def _in_coarse(self, scenes: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        shp = self.coarse_shape[scenes]
        h = shp[..., 0].reshape(shp.shape[:-1] + (1,) * (rows.ndim - scenes.ndim))
        w = shp[..., 1].reshape(h.shape)
        return (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)

    # -- episodes -----------------------------------------------------------------------------
    def reset(self, env: int, scene_index: int, objects: Sequence[GoalObject], position, heading: float) -> None:
        """Start an episode in ``env``: scene, goal objects, empty seen mask, then the initial view.

        Each object marks with ``1 + class_id`` the square block of ``object_cells`` x
        ``object_cells`` coarse cells centred on the cell of its centre (the part of it inside
        the scene's map).  Where blocks overlap, the later object in ``objects`` (the episode's
        goal order) wins, as in the reference, which writes the goals' 3 x 3 blocks one after
        the other into the map (``habitat/core/env.py`` l. 290-304).  Raises ``ValueError``
        for an object whose centre is outside the scene's map.
        """
        env = int(env)
        if not 0 <= env < self.num_envs:
            raise ValueError(f"env must be in [0, {self.num_envs}), got {env}")
        scene_index = int(scene_index)
        if not 0 <= scene_index < self.num_scenes:
            raise ValueError(f"scene_index must be in [0, {self.num_scenes}), got {scene_index}")
        self.scene_of[env] = scene_index
        self.objects[env] = 0
        self.seen[env] = False
        if len(objects):
            pts = np.stack([np.asarray(o.position, dtype=np.float64).reshape(3) for o in objects])
            rows, cols = self.coarse_world_to_cell(scene_index, pts)
            inside = self._in_coarse(np.full(len(rows), scene_index), rows, cols)
            if not inside.all():
                bad = objects[int(np.flatnonzero(~inside)[0])]
                raise ValueError(
                    f"goal object {bad.name} at {np.round(bad.position, 3).tolist()} is outside the map "
                    f"of scene {scene_index} (coarse shape {self.coarse_shape[scene_index].tolist()})"
                )
            half = int(self.cfg.object_cells) // 2
            h, w = (int(v) for v in self.coarse_shape[scene_index])
            for o, r, c in zip(objects, rows.tolist(), cols.tolist()):  # in order: later ones win
                self.objects[env, max(r - half, 0) : min(r + half + 1, h), max(c - half, 0) : min(c + half + 1, w)] = (
                    1 + int(o.class_id)
                )
        self.update_seen(
            np.asarray(position, dtype=np.float64).reshape(1, 3), np.array([heading], dtype=np.float64), envs=[env]
        )

    def _check_reset(self, idx: np.ndarray) -> np.ndarray:
        scenes = self.scene_of[idx]
        if (scenes < 0).any():
            raise ValueError(f"envs {idx[scenes < 0].tolist()} have not been reset() yet (no scene)")
        return scenes

    def update_seen(self, positions, headings, envs=None, reference: bool = False) -> None:
        """Mark the coarse cells in view of each agent as seen.

        ``positions`` (M, 3) and ``headings`` (M,) have one row per env in ``envs`` (all N envs
        if ``None``).  A coarse cell is seen iff it is in the map and either the agent stands
        in it, or all of:

        * its centre is within ``view_range`` of the agent (x, z distance);
        * the direction to its centre is within ``fov / 2`` of the heading;
        * (unless ``see_through_walls``) line of sight: with ``L`` the distance from the agent
          to the cell centre, the segment from the agent towards the centre, over
          ``[0, L - cell_size / 2]``, is sampled at a spacing of at most half a fine cell (both
          ends included) and every sample must lie on a ``free`` fine cell (off the fine grid
          counts as blocked).  The last half coarse cell before the centre is not checked, so a
          cell whose centre lies just inside a wall is still seen from its free side; a cell
          whose checked segment crosses a wall is not.
        """
        idx = _as_envs(envs, self.num_envs)
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        head = np.atleast_1d(np.asarray(headings, dtype=np.float64)).reshape(-1)
        if len(pos) != len(idx) or len(head) != len(idx):
            raise ValueError(f"positions {pos.shape} and headings {head.shape} need one row per env ({len(idx)})")
        if len(idx) == 0:
            return
        if not self.seen_memory:  # the memoryless lesion: only what is in view now
            self.seen[idx] = False
        scenes = self._check_reset(idx)
        cfg, cs = self.cfg, self.cfg.cell_size
        ar, ac = self.coarse_world_to_cell(scenes, pos)
        if not reference:  # the numba kernel; the numpy code below is its tested reference
            chp, cwp = self._chw
            fhp, fwp = self._fhw
            seen_kernel(
                self._seen_pad.reshape(-1),
                idx.astype(np.int64) * (chp * cwp),
                scenes.astype(np.int64),
                pos,
                head,
                ar,
                ac,
                self._win_dr,
                self._win_dc,
                self._win_own,
                self.coarse_origin,
                self.coarse_shape,
                float(cs),
                float(cfg.view_range),
                math.radians(cfg.fov) / 2 if cfg.fov < 360 else -1.0,
                not cfg.see_through_walls,
                self._free_pad.reshape(-1),
                self.fine_origin,
                self.fine_cell,
                np.arange(self.num_scenes, dtype=np.int64) * (fhp * fwp),
                fhp,
                fwp,
                chp,
                cwp,
                _LOS_STEP_FRACTION,
                _EPS,
            )
            return
        rows = ar[:, None] + self._win_dr[None, :]  # (M, K)
        cols = ac[:, None] + self._win_dc[None, :]
        org = self.coarse_origin[scenes]
        dx = org[:, 0, None] + cols * cs - pos[:, 0, None]
        dz = org[:, 1, None] + rows * cs - pos[:, 2, None]
        dist = np.hypot(dx, dz)
        sin, cos = np.sin(head)[:, None], np.cos(head)[:, None]
        ahead = -dx * sin - dz * cos
        right = dx * cos - dz * sin
        visible = self._in_coarse(scenes, rows, cols) & (dist <= cfg.view_range + _EPS)
        if cfg.fov < 360:
            off_axis = np.abs(np.arctan2(right, ahead))
            visible &= off_axis <= math.radians(cfg.fov) / 2 + _EPS
        own = np.broadcast_to(self._win_own[None, :], rows.shape)
        visible |= own & self._in_coarse(scenes, rows, cols)

        if not cfg.see_through_walls:
            # Cells already seen this episode stay seen: only the others need a line of sight.
            inside = visible & ~own
            m, k = np.nonzero(inside)
            if m.size:
                done = self.seen[idx[m], rows[m, k], cols[m, k]]
                visible[m[done], k[done]] = False  # already marked; nothing to do
                m, k = m[~done], k[~done]
            if m.size:
                visible[m, k] = self._line_of_sight(scenes[m], pos[m], dx[m, k], dz[m, k], dist[m, k])

        m, k = np.nonzero(visible)
        self.seen[idx[m], rows[m, k], cols[m, k]] = True

    def _line_of_sight(self, scenes, origins, dx, dz, dist) -> np.ndarray:
        """(R,) bool: the rays from (R, 3) ``origins`` along (dx, dz) are clear over [0, dist - cs/2].

        The vectorised numpy reference (all samples of all rays) of the line of sight that
        ``seen_kernel`` computes ray by ray.
        """
        cs = self.cfg.cell_size
        check = np.maximum(dist - 0.5 * cs, 0.0)
        fcs = self.fine_cell[scenes]
        step = _LOS_STEP_FRACTION * float(fcs.min())
        n = max(int(math.ceil(float(check.max()) / step)) + 1, 2)
        t = np.linspace(0.0, 1.0, n)[None, :]
        forg = self.fine_origin[scenes]
        # Continuous padded fine-cell coordinates: cell k (1-based after the border) spans
        # [k, k + 1), so truncation is the nearest-cell lookup; anything below 1 or beyond the
        # scene reads the zero border / padding (blocked).
        u0 = (origins[:, 0] - forg[:, 0]) / fcs + 1.5
        v0 = (origins[:, 2] - forg[:, 1]) / fcs + 1.5
        k = check / np.maximum(dist, 1e-12) / fcs
        hp, wp = self._fhw
        cols = np.clip((u0[:, None] + (dx * k)[:, None] * t).astype(np.intp), 0, wp - 1)
        rows = np.clip((v0[:, None] + (dz * k)[:, None] * t).astype(np.intp), 0, hp - 1)
        flat = (scenes.astype(np.intp) * (hp * wp))[:, None] + rows * wp + cols
        return self._free_pad.reshape(-1)[flat].all(axis=1)

    # -- egocentric crops and labels ---------------------------------------------------------
    def egocentric(self, positions, headings, envs=None, reference: bool = False) -> Dict[str, np.ndarray]:
        """Heading-up S x S crops (S = crop_size, agent at c = S // 2) for the envs in ``envs``.

        Crop cell (i, j) (row i from the top, column j from the left) samples, nearest
        neighbour, the world point ``agent + (c - i) * cs * forward + (j - c) * cs * right``.

        Returns:
            ``occupancy`` (M, S, S) uint8, ``objects`` (M, S, S) uint8, ``seen`` (M, S, S) bool;
            outside the map: 0 / 0 / False.  A numba kernel; ``reference=True`` runs the
            vectorised numpy version the tests compare it with.
        """
        idx = _as_envs(envs, self.num_envs)
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        head = np.atleast_1d(np.asarray(headings, dtype=np.float64)).reshape(-1)
        if len(pos) != len(idx) or len(head) != len(idx):
            raise ValueError(f"positions {pos.shape} and headings {head.shape} need one row per env ({len(idx)})")
        scenes = self._check_reset(idx)
        cs = self.cfg.cell_size
        sin, cos = np.sin(head)[:, None, None], np.cos(head)[:, None, None]
        a, r = self._crop_ahead[None], self._crop_right[None]  # in cells
        org = self.coarse_origin[scenes]
        # Padded coarse coordinates (see _line_of_sight): truncation = nearest cell.
        u0 = ((pos[:, 0] - org[:, 0]) / cs + 1.5)[:, None, None]
        v0 = ((pos[:, 2] - org[:, 1]) / cs + 1.5)[:, None, None]
        hp, wp = self._chw
        if not reference:
            size = hp * wp
            occ, obj, seen = crop_kernel(
                self._occ_pad.reshape(-1),
                self._objects_pad.reshape(-1),
                self._seen_pad.reshape(-1),
                scenes.astype(np.intp) * size,
                idx.astype(np.intp) * size,
                hp,
                wp,
                u0[:, 0, 0],
                v0[:, 0, 0],
                sin[:, 0, 0],
                cos[:, 0, 0],
                self._crop_ahead,
                self._crop_right,
            )
            return {"occupancy": occ, "objects": obj, "seen": seen}
        cols = np.clip((u0 - a * sin + r * cos).astype(np.intp), 0, wp - 1)
        rows = np.clip((v0 - a * cos - r * sin).astype(np.intp), 0, hp - 1)
        cell = rows * wp + cols
        size = hp * wp
        at_scene = cell + (scenes.astype(np.intp) * size)[:, None, None]
        at_env = cell + (idx.astype(np.intp) * size)[:, None, None]
        return {
            "occupancy": self._occ_pad.reshape(-1)[at_scene],
            "objects": self._objects_pad.reshape(-1)[at_env],
            "seen": self._seen_pad.reshape(-1)[at_env],
        }

    def labels(self, positions, headings, target_class, envs=None) -> Dict[str, np.ndarray]:
        """Auxiliary labels and the oracle agents' map inputs, from one ``egocentric`` call.

        Visible target cells = crop cells with ``objects == target_class + 1`` and ``seen``
        (a negative ``target_class`` has none); with (x, y) = (j - c, c - i) their mean (x to
        the right, y ahead, in cells; with ``object_cells`` > 1 a block's visible cells):

        * ``observed`` = 1 if there is any visible target cell, else 0;
        * ``direction`` = the bin of its angle (``labels.direction_labels``: bin 0
          starting straight ahead, counter-clockwise, or the reference's bins centred on ahead
          with ``direction_bins_centered``);
        * ``distance`` = ``min(floor(hypot(x, y)), num_distance_bins - 1)``;

        both -1 where not observed.

        Returns:
            ``observed``, ``direction``, ``distance`` (M,) int64; ``oracle_map`` (M, S, S, 2)
            uint8 (occupancy, objects: OracleMap's input); ``oracle_ego_map`` (M, S, S) uint8
            (0 never seen, 1 seen and no object, 2 + class id: OracleEgoMap's input); and the
            crops ``occupancy``, ``objects`` (0 none, 1 + class id), ``seen``.
        """
        return crop_labels(self.egocentric(positions, headings, envs), target_class, self.cfg)

    def step_outputs(self, positions, headings, target_class, envs=None) -> Dict[str, np.ndarray]:
        """One env step: ``update_seen`` at the new poses, then ``labels`` (same arguments)."""
        self.update_seen(positions, headings, envs)
        return self.labels(positions, headings, target_class, envs)

    # -- accessors for pictures ---------------------------------------------------------------
    def global_maps(self, scene: int) -> Dict[str, object]:
        """Scene ``scene``'s coarse map: ``occupancy`` (h, w) uint8 copy, ``origin`` (x, z) of
        cell (0, 0)'s centre, ``cell_size``."""
        h, w = self.coarse_shape[int(scene)]
        return {
            "occupancy": self.occupancy[int(scene), :h, :w].copy(),
            "origin": self.coarse_origin[int(scene)].copy(),
            "cell_size": float(self.cfg.cell_size),
        }

    def global_seen(self, env: int) -> np.ndarray:
        """(h, w) bool copy of ``env``'s seen mask over its scene's coarse map."""
        s = self._check_reset(np.array([int(env)]))[0]
        h, w = self.coarse_shape[s]
        return self.seen[int(env), :h, :w].copy()

    def global_objects(self, env: int) -> np.ndarray:
        """(h, w) uint8 copy of ``env``'s object channel over its scene's coarse map."""
        s = self._check_reset(np.array([int(env)]))[0]
        h, w = self.coarse_shape[s]
        return self.objects[int(env), :h, :w].copy()


__all__ = [
    "OCC_FREE",
    "OCC_OBSTACLE",
    "OCC_OUTSIDE",
    "OracleMapConfig",
    "OracleMaps",
    "num_distance_bins",
    "validate_oracle_config",
]

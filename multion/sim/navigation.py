"""Navigability grid, geodesic distances and discrete agent motion on a ``Scene``.

The grid is a 2D top-down raster of the floor (row index along +z, column index along +x, cell
(0, 0) centred at ``NavGrid.origin``).  Navigability is derived from the triangle mesh alone with
batched vertical and horizontal ray casts (open3d ``RaycastingScene``), so any mesh file can be a
scene; the free floor is then eroded by the agent radius, so that a cell is navigable iff the
agent's *centre* may stand there.

Geodesic distances (Multi-ON's FOUND radius, reward shaping, SPL / PPL; Marza et al. 2022,
Sec. V) are computed per goal with the fast marching method (scikit-fmm, second order), which
gives Euclidean-accurate distances in open space instead of the 8-connected Dijkstra metric's
up-to-8 % overestimate, and routes around obstacles.

Motion follows habitat's discrete actions without sliding: a forward step that would cross a
non-navigable cell anywhere along its segment is refused and reported as a collision.

World frame: metres, y up; heading ``theta`` about +y, ``theta = 0`` looks along -z, forward
vector ``(-sin theta, 0, -cos theta)``, positive ``theta`` turns left (towards -x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np
import skfmm
from scipy import ndimage

from multion.core.memory import available_memory, format_bytes
from multion.core.rules import require_finite
from multion.sim.floors import check_navigable_share
from multion.sim.scene import Scene, SceneError

# A downward ray may hit the floor this far below ``floor_height`` (mesh noise, slanted floors).
FLOOR_TOLERANCE = 0.05


@dataclass
class NavigationConfig:
    """Geometry of the agent and resolution of the navigability grid."""

    cell_size: float = 0.05  # edge of one grid cell in metres; must be in (0, agent_radius]
    agent_radius: float = 0.1  # radius of the agent's cylinder in metres (free floor is eroded by it)
    agent_height: float = 0.88  # height of the agent's cylinder in metres (geometry above it does not block)
    step_height: float = 0.2  # geometry lower than this above the floor is walkable (thresholds, rugs)
    forward_step: float = 0.25  # length of one MOVE_FORWARD action in metres
    turn_angle: float = 30.0  # angle of one TURN_LEFT / TURN_RIGHT action in degrees, in (0, 180)


def validate_navigation_config(cfg: NavigationConfig) -> None:
    """Raise ``ValueError`` naming the key (``navigation.<field>``), its value and the valid range if
    ``cfg`` is unusable (NaN and infinite lengths included)."""
    lengths = ("agent_radius", "cell_size", "agent_height", "forward_step", "turn_angle", "step_height")
    require_finite(cfg, lengths, "navigation")
    if not cfg.agent_radius > 0:
        raise ValueError(f"navigation.agent_radius must be > 0 (metres), got {cfg.agent_radius}")
    if not (cfg.cell_size > 0 and cfg.cell_size <= cfg.agent_radius):
        raise ValueError(
            f"navigation.cell_size={cfg.cell_size} is invalid: it must be in (0, agent_radius={cfg.agent_radius}] "
            f"metres, otherwise a cell is too coarse to resolve the agent's clearance to walls"
        )
    if not cfg.agent_height > 0:
        raise ValueError(f"navigation.agent_height must be > 0 (metres), got {cfg.agent_height}")
    if not cfg.forward_step > 0:
        raise ValueError(f"navigation.forward_step must be > 0 (metres), got {cfg.forward_step}")
    if not 0 < cfg.turn_angle < 180:
        raise ValueError(f"navigation.turn_angle must be in (0, 180) degrees, got {cfg.turn_angle}")
    if not 0 <= cfg.step_height < cfg.agent_height:
        raise ValueError(
            f"navigation.step_height={cfg.step_height} must be in [0, agent_height={cfg.agent_height}) metres"
        )


# -- motion helpers ---------------------------------------------------------------------------
def wrap_angle(angles, closed: str = "upper") -> np.ndarray:
    """Wrap radians to (-pi, pi] (``closed="upper"``: headings) or to [-pi, pi) (``"lower"``: the
    compass reading, ``-wrap_angle(-a)``), float64."""
    a = np.asarray(angles, dtype=np.float64)
    if closed == "upper":
        return np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    if closed == "lower":
        return np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    raise ValueError(f"wrap_angle: closed={closed!r} is invalid; valid: upper ((-pi, pi]), lower ([-pi, pi))")


def forward_vectors(headings) -> np.ndarray:
    """(N, 3) unit forward vectors ``(-sin theta, 0, -cos theta)`` of headings (N,) in radians."""
    h = np.atleast_1d(np.asarray(headings, dtype=np.float64))
    return np.stack([-np.sin(h), np.zeros_like(h), -np.cos(h)], axis=-1)


def turn(headings, direction, angle_deg: float) -> np.ndarray:
    """Headings after turning by ``angle_deg`` degrees; ``direction`` +1 is left, -1 right.

    ``direction`` may be a scalar or an (N,) array (0 leaves a heading unchanged).  The result is
    wrapped to (-pi, pi].
    """
    h = np.asarray(headings, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    return wrap_angle(h + d * math.radians(angle_deg))


def _fmt(p) -> str:
    return "(" + ", ".join(f"{float(v):.3f}" for v in np.asarray(p).reshape(-1)) + ")"


class GeodesicField:
    """Geodesic distances (metres) from every grid cell to one goal; ``inf`` where unreachable.

    Attributes:
        distances: (H, W) float32 distance of each cell centre to ``goal``.
        goal: (3,) goal point the field was computed for.
    """

    def __init__(self, grid: "NavGrid", distances: np.ndarray, goal: np.ndarray):
        self.grid = grid
        self.distances = distances
        self.goal = goal

    def lookup(self, points) -> np.ndarray:
        """Distances of (N, 3) points (or one (3,) point) by cell lookup; ``inf`` off the grid /
        off the navigable area."""
        pts = np.asarray(points, dtype=np.float64)
        single = pts.ndim == 1
        rows, cols = self.grid.world_to_cell(pts.reshape(-1, 3))
        inside = self.grid.in_bounds(rows, cols)
        out = np.full(len(rows), np.inf, dtype=np.float64)
        out[inside] = self.distances[rows[inside], cols[inside]]
        return out[0] if single else out

    def lookup_xz(self, x: float, z: float) -> float:
        """``lookup`` of one point given by its world x and z, without numpy's per-call overhead
        (the task calls it once per env per step); the same cell arithmetic, the same result."""
        g = self.grid
        col = math.floor((x - float(g.origin[0])) / g.cell_size + 0.5)
        row = math.floor((z - float(g.origin[1])) / g.cell_size + 0.5)
        h, w = self.distances.shape
        if 0 <= row < h and 0 <= col < w:
            return float(self.distances[row, col])
        return math.inf


#: Peak bytes per cell of building a grid (14 probe rays of 24 bytes, their hits, the coordinates).
GRID_BUILD_BYTES_PER_CELL = 800


def _check_grid_fits(scene: Scene, width: int, height: int, cell_size: float, extent: np.ndarray) -> None:
    """Refuse a grid whose build would take more memory than the machine has, naming the scene,
    its extent and ``navigation.cell_size`` (a mesh in millimetres read as metres spans km)."""
    need = float(width) * float(height) * GRID_BUILD_BYTES_PER_CELL
    have = available_memory("cpu")
    if have is not None and need > have:
        raise SceneError(
            f"scene {scene.scene_id!r} spans {extent[0]:.1f} m x {extent[2]:.1f} m: its navigation grid at "
            f"navigation.cell_size={cell_size} has {width * height:.3g} cells, about {format_bytes(need)} to "
            f"build, more than the {format_bytes(have)} available; check the mesh's scale (file units to "
            "metres) and up_axis, or give a larger navigation.cell_size"
        )


class NavGrid:
    """Top-down navigability raster of a scene's floor, eroded by the agent radius.

    Attributes:
        origin: (2,) world (x, z) of the centre of cell (0, 0).
        cell_size: cell edge in metres.
        navigable: (H, W) bool, True where the agent's centre may stand.
        free: (H, W) bool free floor before erosion (no wall or obstacle in the cell).
        floor_height: y of the walkable floor.
        shape: (H, W); rows along +z, columns along +x.
    """

    def __init__(
        self,
        navigable: np.ndarray,
        origin,
        cell_size: float,
        floor_height: float = 0.0,
        scene_id: str = "",
        free: Optional[np.ndarray] = None,
    ):
        self.navigable = np.asarray(navigable, dtype=bool)
        #: (H, W) bool free floor before erosion by the agent radius (what a view can cross).
        self.free = self.navigable.copy() if free is None else np.asarray(free, dtype=bool)
        self.origin = np.asarray(origin, dtype=np.float64).reshape(2)
        self.cell_size = float(cell_size)
        self.floor_height = float(floor_height)
        self.scene_id = scene_id
        self._labels: Optional[np.ndarray] = None
        self._nearest: Optional[np.ndarray] = None

    @property
    def shape(self) -> Tuple[int, int]:
        return self.navigable.shape  # type: ignore[return-value]

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_scene(cls, scene: Scene, cfg: Optional[NavigationConfig] = None, margin: float = 0.5) -> "NavGrid":
        """Rasterise ``scene``'s walkable floor with one batched ray cast and erode it.

        Per cell centre: a ray down from ``floor + agent_height`` must first hit the floor
        (within ``[floor - 0.05, floor + step_height]``), a higher hit is an obstacle, no hit or a
        lower hit is no floor; a ray up from ``floor + step_height`` that hits anything below
        ``floor + agent_height`` is an overhang (a table top); horizontal rays (at three heights in
        the agent's body band) that hit a surface within half a cell mark thin vertical surfaces
        (single-quad walls) that vertical rays miss.  A centre inside a closed solid (a wall box
        standing on / through the floor) is detected by back-face hits: if at least 3 of 6 rays
        (the down and up rays, the 4 horizontal ones at mid height) first hit a face from behind,
        the cell is inside geometry.  This needs closed solids with outward normals and open surfaces facing
        the walkable space (trimesh / glTF conventions).

        Erosion rule: with ``d`` the Euclidean distance (scipy ``distance_transform_edt``) from a
        free cell centre to the nearest non-free cell centre, a cell is navigable iff
        ``d >= agent_radius + cell_size`` (1e-6 tolerance).  The nearest cell centre inside an
        obstacle is at most one cell beyond its surface, so every navigable centre keeps at least
        ``agent_radius`` of clearance (up to rasterisation): with the defaults a cell needs 3 free
        cells (0.15 m) to the nearest blocked one, so a 0.9 m doorway keeps ~0.6 m of navigable
        width and any gap wider than ~0.3 m stays passable.
        """
        # lazy: open3d is heavy; navigation loads with the plugins at every command's start
        import open3d as o3d

        cfg = cfg if cfg is not None else NavigationConfig()
        validate_navigation_config(cfg)
        if margin < 0:
            raise ValueError(f"margin must be >= 0 metres, got {margin}")
        if scene.num_faces == 0:
            raise SceneError(f"scene {scene.scene_id!r} has no triangles: no navigable floor")
        cs = cfg.cell_size
        floor = scene.floor_height
        lo, hi = scene.bounds
        origin = np.array([lo[0] - margin, lo[2] - margin], dtype=np.float64)
        width = int(math.ceil((hi[0] - lo[0] + 2 * margin) / cs)) + 1
        height = int(math.ceil((hi[2] - lo[2] + 2 * margin) / cs)) + 1
        _check_grid_fits(scene, width, height, cs, hi - lo)
        rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
        x = (origin[0] + cols * cs).ravel()
        z = (origin[1] + rows * cs).ravel()
        n = x.size

        top = floor + cfg.agent_height
        low = floor + cfg.step_height
        mid = 0.5 * (top + low)
        band = cfg.agent_height - cfg.step_height
        heights_h = (low + 0.1 * band, mid, top - 0.1 * band)
        dirs_h = np.array([[1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)

        def rays_from(y: float, d) -> np.ndarray:
            r = np.empty((n, 6), dtype=np.float32)
            r[:, 0], r[:, 1], r[:, 2] = x, y, z
            r[:, 3:] = d
            return r

        # Ray blocks: 0 down, 1 up, then 4 horizontal directions at each of 3 heights.
        blocks = [rays_from(top, (0, -1, 0)), rays_from(low, (0, 1, 0))]
        for y in heights_h:
            for d in dirs_h:
                blocks.append(rays_from(y, d))
        rays = np.concatenate(blocks)

        rscene = o3d.t.geometry.RaycastingScene()
        rscene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(scene.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(scene.faces, dtype=np.uint32)),
        )
        hits = rscene.cast_rays(o3d.core.Tensor(rays))
        t = hits["t_hit"].numpy().reshape(len(blocks), n)
        normals = hits["primitive_normals"].numpy().reshape(len(blocks), n, 3)
        # A finite hit on a face whose outward normal points along the ray: seen from behind.
        back = np.isfinite(t) & (np.einsum("bnk,bnk->bn", normals, rays[:, 3:].reshape(len(blocks), n, 3)) > 0)

        t_down, t_up = t[0], t[1]
        hit_y = top - t_down
        # A back-face hit alone is not trusted here: a ray grazing an edge of a box lying on the
        # floor can hit the box's bottom face, coincident with the floor; the vote below decides.
        floor_hit = np.isfinite(t_down) & (hit_y >= floor - FLOOR_TOLERANCE) & (hit_y <= low)
        overhang = t_up < band
        thin = (t[2:] < 0.5 * cs).any(axis=0)
        # Inside-solid vote: up, down and the 4 horizontal rays at the middle height.
        mid_block = 2 + 4 * 1  # heights_h[1] is the middle height
        votes = back[0].astype(np.int8) + back[1] + back[mid_block : mid_block + 4].sum(axis=0)
        inside = votes >= 3
        free = (floor_hit & ~overhang & ~thin & ~inside).reshape(height, width)

        # Erode by the agent radius; pad so that the grid border counts as blocked.
        padded = np.pad(free, 1, constant_values=False)
        dist = ndimage.distance_transform_edt(padded)[1:-1, 1:-1] * cs
        navigable = free & (dist >= cfg.agent_radius + cs - 1e-6)
        if not navigable.any():
            raise SceneError(
                f"scene {scene.scene_id!r} has no navigable floor at height {floor:.3f} m "
                f"(free floor cells before erosion by agent_radius={cfg.agent_radius}: {int(free.sum())}); "
                f"check floor_height and that faces point outward / up"
            )
        if "path" in scene.info:  # a mesh file: say so when its floor looks wrong
            check_navigable_share(scene, float(navigable.sum()) * cs * cs)
        return cls(navigable, origin, cs, floor, scene_id=scene.scene_id, free=free)

    # -- coordinates --------------------------------------------------------------------------
    def world_to_cell(self, points) -> Tuple[np.ndarray, np.ndarray]:
        """(rows, cols) int64 arrays of the cells containing (N, 3) world points (may be out of bounds)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        cols = np.floor((pts[:, 0] - self.origin[0]) / self.cell_size + 0.5).astype(np.int64)
        rows = np.floor((pts[:, 2] - self.origin[1]) / self.cell_size + 0.5).astype(np.int64)
        return rows, cols

    def cell_to_world(self, rows, cols) -> np.ndarray:
        """(N, 3) world points at the centres of cells (rows, cols), at floor height."""
        r = np.atleast_1d(np.asarray(rows, dtype=np.float64))
        c = np.atleast_1d(np.asarray(cols, dtype=np.float64))
        return np.stack(
            [
                self.origin[0] + c * self.cell_size,
                np.full_like(r, self.floor_height),
                self.origin[1] + r * self.cell_size,
            ],
            axis=-1,
        )

    def in_bounds(self, rows, cols) -> np.ndarray:
        """Bool array: cells inside the grid."""
        rows, cols = np.asarray(rows), np.asarray(cols)
        h, w = self.shape
        return (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)

    def is_navigable(self, points) -> np.ndarray:
        """Bool (N,) array: the (N, 3) points' cells are navigable (out of bounds is False)."""
        rows, cols = self.world_to_cell(points)
        inside = self.in_bounds(rows, cols)
        out = np.zeros(len(rows), dtype=bool)
        out[inside] = self.navigable[rows[inside], cols[inside]]
        return out

    # -- connectivity and sampling ------------------------------------------------------------
    def components(self) -> np.ndarray:
        """(H, W) int32 labels of 8-connected navigable components (0 = not navigable); cached."""
        if self._labels is None:
            labels, _ = ndimage.label(self.navigable, structure=np.ones((3, 3), dtype=bool))
            self._labels = labels.astype(np.int32)
        return self._labels

    def largest_component_mask(self) -> np.ndarray:
        """(H, W) bool mask of the largest navigable component."""
        labels = self.components()
        counts = np.bincount(labels.ravel())
        if len(counts) < 2:
            return np.zeros(self.shape, dtype=bool)
        return labels == (int(np.argmax(counts[1:])) + 1)

    def sample_navigable(self, rng: np.random.Generator, n: int, mask: Optional[np.ndarray] = None) -> np.ndarray:
        """(n, 3) uniformly drawn navigable cell centres (restricted to ``mask`` if given)."""
        allowed = self.navigable if mask is None else (self.navigable & np.asarray(mask, dtype=bool))
        flat = np.flatnonzero(allowed)
        if flat.size == 0:
            raise ValueError(f"no navigable cell to sample from in scene {self.scene_id!r} (mask empty?)")
        idx = rng.choice(flat, size=int(n), replace=True)
        rows, cols = np.unravel_index(idx, self.shape)
        return self.cell_to_world(rows, cols)

    def nearest_navigable(self, point) -> np.ndarray:
        """(3,) centre of the navigable cell nearest to ``point`` (x, z), at floor height."""
        p = np.asarray(point, dtype=np.float64).reshape(3)
        rows, cols = np.nonzero(self.navigable)
        centres = self.cell_to_world(rows, cols)
        d2 = (centres[:, 0] - p[0]) ** 2 + (centres[:, 2] - p[2]) ** 2
        return centres[int(np.argmin(d2))]

    def snap(self, points) -> Tuple[np.ndarray, np.ndarray]:
        """The navigable cell centre nearest to each of the (N, 3) points, and how far it is.

        A navigable point is returned as it is (distance 0); any other moves to the centre of
        the nearest navigable cell (a Euclidean distance transform over cells, computed once per
        grid), at floor height.  The distance is measured in the floor plane.

        Returns:
            (points (N, 3), distances (N,) in metres)
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self._nearest is None:
            _, idx = ndimage.distance_transform_edt(~self.navigable, return_indices=True)
            self._nearest = idx.astype(np.int32)
        ok = self.is_navigable(pts)
        rows, cols = self.world_to_cell(pts)
        h, w = self.shape
        rows, cols = np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)
        centres = self.cell_to_world(self._nearest[0][rows, cols], self._nearest[1][rows, cols])
        out = np.where(ok[:, None], pts, centres)
        dist = np.where(ok, 0.0, np.hypot(centres[:, 0] - pts[:, 0], centres[:, 2] - pts[:, 2]))
        return out, dist

    def check_start(self, position) -> None:
        """Raise ``ValueError`` if an agent cannot start at ``position`` (inside a wall, within
        agent radius of one, or off the navigable floor), naming the nearest valid point."""
        p = np.asarray(position, dtype=np.float64).reshape(3)
        if not self.is_navigable(p[None])[0]:
            rows, cols = self.world_to_cell(p[None])
            where = "off the grid" if not self.in_bounds(rows, cols)[0] else "not navigable"
            raise ValueError(
                f"start position {_fmt(p)} is {where} in scene {self.scene_id!r}: it is inside or "
                f"too close to an obstacle, or off the floor; the nearest navigable point is "
                f"{_fmt(self.nearest_navigable(p))}"
            )

    # -- geodesics ----------------------------------------------------------------------------
    def geodesic_field(self, goal_point) -> GeodesicField:
        """Fast-marching geodesic distance field (metres) from every cell to ``goal_point``.

        ``phi`` is the Euclidean distance to the goal minus one cell, so its zero contour is a
        circle of one cell around the goal; ``skfmm.distance`` (second order, obstacles masked)
        marches outwards from it and the cell is added back.  Unreachable cells are ``inf``.
        """
        goal = np.asarray(goal_point, dtype=np.float64).reshape(3)
        if not self.is_navigable(goal[None])[0]:
            raise ValueError(
                f"goal point {_fmt(goal)} is not on the navigable area of scene {self.scene_id!r}; "
                f"nearest navigable point: {_fmt(self.nearest_navigable(goal))}"
            )
        cs = self.cell_size
        h, w = self.shape
        xs = self.origin[0] + np.arange(w) * cs
        zs = self.origin[1] + np.arange(h) * cs
        euclid = np.hypot(xs[None, :] - goal[0], zs[:, None] - goal[2])
        blocked = ~self.navigable
        phi = np.ma.MaskedArray(euclid - cs, mask=blocked)
        try:
            d = skfmm.distance(phi, dx=cs, order=2)
            dist = np.ma.filled(d.astype(np.float64), np.inf) + cs
        except ValueError:  # no zero contour among navigable cells: an isolated pocket of cells
            dist = np.where(~blocked & (euclid <= cs), euclid, np.inf)
        # Inside the initial contour the signed distance is ~phi; use the exact Euclidean value.
        near = euclid <= cs
        dist[near & ~blocked] = euclid[near & ~blocked]
        dist[blocked] = np.inf
        return GeodesicField(self, dist.astype(np.float32), goal)

    def geodesic_distance(self, a, b) -> np.ndarray:
        """Geodesic distance from point(s) ``a`` ((3,) or (N, 3)) to point ``b``."""
        return self.geodesic_field(b).lookup(a)

    # -- motion -------------------------------------------------------------------------------
    def try_forward(self, positions, headings, step) -> Tuple[np.ndarray, np.ndarray]:
        """Move (N, 3) agents ``step`` metres along their headings, without sliding.

        The whole segment is sampled at a spacing <= cell_size / 2 (endpoints included); if any
        sample is not navigable the agent stays put and ``collided`` is True.

        Returns:
            (new_positions (N, 3), collided (N,) bool)
        """
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        n = len(pos)
        steps = np.broadcast_to(np.asarray(step, dtype=np.float64), (n,))
        fwd = forward_vectors(np.broadcast_to(np.asarray(headings, dtype=np.float64), (n,)))
        disp = fwd * steps[:, None]
        max_len = float(np.abs(steps).max()) if n else 0.0
        k = int(math.ceil(max_len / (0.5 * self.cell_size))) + 1
        frac = np.linspace(0.0, 1.0, max(k, 2))
        samples = pos[:, None, :] + frac[None, :, None] * disp[:, None, :]
        ok = self.is_navigable(samples.reshape(-1, 3)).reshape(n, -1).all(axis=1)
        new = np.where(ok[:, None], pos + disp, pos)
        return new, ~ok

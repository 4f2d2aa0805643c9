"""A scripted frontier explorer: how much a map of what has been seen is worth in a house regime,
measured without training anything.

Each step, for each env, on the task's coarse map (the oracle's 0.8 m cells):

1. **The target is known** once a cell of the current goal's class has been seen (the task's
   seen mask, ``OracleMaps.seen``: cells inside the view cone, walls blocking): the agent walks
   down that goal's geodesic field, as the shortest-path follower does, and calls FOUND within
   ``found_distance``.
2. **Otherwise it explores**: its frontier is the seen free cells next to an unseen free cell;
   it walks to the frontier cell nearest to it (geodesic; to the navigable point of the cell
   nearest its centre), skipping those within ``min_frontier_distance`` while farther ones
   exist, and picks a new one when that cell stops being a frontier. Once there (within one
   cell) it turns to face the nearest unseen free neighbour of the cell; a cell still a
   frontier then (its unseen side cannot be seen from it: a coarse cell astride a wall, whose
   free part lies in the next room) is given up for as long as the explorer remembers (below).
   Without the giving up, two such cells hold the explorer walking between them until the step
   limit. With no frontier left it turns in place.

``memory=True`` reads the mask of everything seen this episode; ``memory=False`` the same
explorer with the mask of the current view only (the env's ``OracleMaps.seen_memory`` switched
off, as OracleEgoMap's ``map_memoryless`` lesion does): what it saw a step ago is gone, the
target included. ``memory_steps=K`` lies between the two: the explorer remembers the cells seen
in its last ``K`` steps (the current view counted as one; ``K=1`` is ``memory=False``, ``K`` at
least the step limit is ``memory=True``), the scripted counterpart of the learned agents'
``memory_window:K`` lesion: how much of the room a map has needs a memory longer than ``K``
steps. The cells it has given up are a memory too and obey the same span: kept for the episode
with ``memory=True``, for ``K`` steps with ``memory_steps=K``, for the current step only with
``memory=False``. What it keeps whatever its memory is the frontier cell it is walking to, while
that cell is a frontier of its mask (a plan, as a learned agent's recurrent state holds one).
The follower (privileged: it knows where every goal is) bounds all of them from above.

Navigation itself is privileged for all three (the geodesic fields of the task's navigation
grid): what differs is only what the agent knows of the house, which is the quantity a map holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np

from multion.agents.base import AGENTS
from multion.agents.reference import ReferenceAgent, greedy_step
from multion.sim.simulator import Action
from multion.sim.task.oracle import OCC_FREE


@dataclass
class FrontierExplorerConfig:
    name: str = "explorer"
    memory: bool = True
    """True: the frontier of everything seen this episode; False: of the current view only."""
    memory_steps: Optional[int] = None
    """With ``memory=True``: remember only the cells seen in the last this many steps (the current
    view counted as one); None: the whole episode."""
    found_distance: float = 1.4
    """Call FOUND once the geodesic distance to a known target is below this (< task's 1.5 m)."""
    min_frontier_distance: float = 2.0
    """Frontier cells nearer than this (metres, geodesic) are skipped while farther ones exist."""


_NEVER = np.iinfo(np.int64).min // 2  # a cell's last step in view before it was ever seen


def frontier_cells(seen: np.ndarray, free: np.ndarray) -> np.ndarray:
    """(h, w) bool: seen free cells with an unseen free 4-neighbour."""
    unseen_free = free & ~seen
    near = np.zeros_like(seen)
    near[1:] |= unseen_free[:-1]
    near[:-1] |= unseen_free[1:]
    near[:, 1:] |= unseen_free[:, :-1]
    near[:, :-1] |= unseen_free[:, 1:]
    return seen & free & near


@AGENTS.register("explorer", FrontierExplorerConfig)
class FrontierExplorer(ReferenceAgent):
    """Frontier exploration on the seen mask, then the known target's geodesic field (module doc)."""

    def __init__(self, cfg=None, seed: int = 0):
        super().__init__(cfg, seed)
        self._goal: Dict[int, Tuple[int, int, object]] = {}  # env -> (row, col, field) of its frontier cell
        self._given_up: Dict[int, np.ndarray] = {}  # env -> (h, w) the step each cell was given up at
        self._memory = bool(getattr(cfg, "memory", True)) if cfg is not None else True
        window = getattr(cfg, "memory_steps", None) if cfg is not None else None
        if window is not None:
            if isinstance(window, bool) or not isinstance(window, int) or window < 1:
                raise ValueError(f"agent.memory_steps={window!r}: a whole number of steps, at least 1, or null")
            if not self._memory:
                raise ValueError(
                    f"agent.memory_steps={window} with agent.memory=false: a window needs the memory on "
                    "(memory=false already is the current view only, memory_steps=1)"
                )
        self._window: Optional[int] = window
        # how many steps a given-up cell stays given up (None: the episode); memory=False is K = 1
        self._give_up_span: Optional[int] = window if window is not None else (None if self._memory else 1)
        self._step: Optional[np.ndarray] = None  # (N,) steps of each env's episode seen so far
        self._last_seen: Optional[np.ndarray] = None  # (N, H, W) the step each cell was last in view

    def reset(self, done: Optional[np.ndarray] = None) -> None:
        envs = list({*self._goal, *self._given_up}) if done is None else [int(e) for e in np.flatnonzero(done)]
        for e in envs:
            self._goal.pop(e, None)
            self._given_up.pop(e, None)
        if self._step is not None:
            if done is None:
                self._step = self._last_seen = None
            else:
                started = np.asarray(done, bool)
                self._step[started] = 0
                if self._last_seen is not None:
                    self._last_seen[started] = _NEVER

    def given_up(self, e: int) -> Optional[np.ndarray]:
        """(h, w) bool: the frontier cells env ``e`` holds given up at its current step (module
        doc), None before its first."""
        at = self._given_up.get(e)
        if at is None:
            return None
        span = self._give_up_span
        return at != _NEVER if span is None else int(self._step[e]) - at < span

    def _tick(self, num_envs: int) -> None:
        """Count this step in each env's episode (``self._step``: 1 on an episode's first step)."""
        if self._step is None or self._step.shape[0] != num_envs:
            self._step = np.zeros(num_envs, np.int64)
            self._last_seen = None
        self._step += 1

    def _windowed_seen(self, oracle) -> np.ndarray:
        """(N, H, W) bool: the cells in view in the env's last ``memory_steps`` steps (``oracle.seen``
        holds the current view only once ``seen_memory`` is off)."""
        if self._last_seen is None or self._last_seen.shape != oracle.seen.shape:
            self._last_seen = np.full(oracle.seen.shape, _NEVER, np.int64)
        now = self._step[:, None, None]
        np.copyto(self._last_seen, np.broadcast_to(now, self._last_seen.shape), where=oracle.seen)
        return now - self._last_seen < self._window

    def act(self, observations, task) -> np.ndarray:
        oracle = getattr(task, "oracle", None)
        if oracle is None:
            raise ValueError(
                "agent=explorer reads the task's seen mask: the env needs its oracle maps (the env config's "
                "oracle block; it is on by default, so do not set oracle=null)"
            )
        windowed = self._window is not None
        if (windowed or not self._memory) and oracle.seen_memory:
            oracle.seen_memory = False  # from the next step on the mask holds the current view only
            oracle.update_seen(task.sim.positions, task.sim.headings)
        self._tick(task.num_envs)
        seen_all = self._windowed_seen(oracle) if windowed else oracle.seen
        sim = task.sim
        found_distance = float(getattr(self.cfg, "found_distance", 1.4))
        min_dist = float(getattr(self.cfg, "min_frontier_distance", 2.0))
        actions = np.full(task.num_envs, int(Action.LEFT))
        targets = task.target_class
        for e in range(task.num_envs):
            s = int(sim.scene_index[e])
            h, w = oracle.coarse_shape[s]
            seen = seen_all[e, :h, :w]
            if (seen & (oracle.objects[e, :h, :w] == targets[e] + 1)).any():
                self._goal.pop(e, None)
                actions[e] = greedy_step(sim, e, task.current_field(e), found_distance)
                continue
            actions[e] = self._explore(task, e, s, seen, min_dist)
        return actions

    def _explore(self, task, e: int, s: int, seen: np.ndarray, min_dist: float) -> int:
        """Env ``e``'s action while its target is unknown (module doc, 2.)."""
        oracle, sim = task.oracle, task.sim
        h, w = seen.shape
        given_up_at = self._given_up.get(e)
        if given_up_at is None or given_up_at.shape != (h, w):
            given_up_at = self._given_up[e] = np.full((h, w), _NEVER, np.int64)
        now = int(self._step[e])
        given_up = self.given_up(e)
        free = oracle.occupancy[s, :h, :w] == OCC_FREE
        frontier = frontier_cells(seen, free) & ~given_up
        pos = sim.positions[e]
        kept = self._goal.get(e)
        if kept is not None:
            r, c, field = kept
            if frontier[r, c]:
                if float(field.lookup(pos[None])[0]) > oracle.cfg.cell_size:
                    return greedy_step(sim, e, field, found_distance=-1.0)
                turn = self._face_unseen(oracle, sim, e, s, r, c, seen, free)
                if turn is not None:
                    return turn
                given_up_at[r, c] = now  # it faced the unseen side and the cell is still a frontier
                frontier[r, c] = False
            self._goal.pop(e, None)
        field = self._pick_frontier(task, e, s, frontier, min_dist)
        if field is None or not np.isfinite(field.lookup(pos[None])[0]):
            return int(Action.LEFT)
        return greedy_step(sim, e, field, found_distance=-1.0)

    @staticmethod
    def _face_unseen(oracle, sim, e: int, s: int, r: int, c: int, seen: np.ndarray, free: np.ndarray):
        """The turn towards the unseen free 4-neighbour of cell (r, c) that takes the fewest turns,
        or None when the agent faces one (within half a turn) or the cell has none."""
        h, w = seen.shape
        cells = [(r + dr, c + dc) for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1))]
        cells = [(i, j) for i, j in cells if 0 <= i < h and 0 <= j < w and free[i, j] and not seen[i, j]]
        if not cells:
            return None
        pos = sim.positions[e]
        rows, cols = np.array(cells).T
        centres = oracle.coarse_cell_to_world(s, rows, cols, y=float(pos[1]))
        want = np.arctan2(-(centres[:, 0] - pos[0]), -(centres[:, 2] - pos[2]))  # forward is (-sin, -cos)
        diff = np.angle(np.exp(1j * (want - sim.headings[e])))  # wrapped to (-pi, pi]
        k = int(np.argmin(np.abs(diff)))
        if abs(diff[k]) <= np.deg2rad(sim.navigation.turn_angle) / 2:
            return None
        return int(Action.LEFT) if diff[k] > 0 else int(Action.RIGHT)

    def _pick_frontier(self, task, e: int, s: int, frontier: np.ndarray, min_dist: float):
        """The geodesic field of the frontier cell nearest to env ``e`` (module doc), kept as its
        current one; None without a reachable frontier. Fields come from the task's cache
        (``MultiONTask.field``): the explorer's points are cell centres, which recur."""
        oracle, sim = task.oracle, task.sim
        rows, cols = np.nonzero(frontier)
        if rows.size == 0:
            return None
        grid = sim.navgrids[s]
        pos = sim.positions[e]
        # each cell's navigable point nearest its centre, if that point lies in the cell
        points, _ = grid.snap(oracle.coarse_cell_to_world(s, rows, cols, y=float(pos[1])))
        in_r, in_c = oracle.coarse_world_to_cell(s, points)
        ok = (in_r == rows) & (in_c == cols)
        if not ok.any():
            return None
        rows, cols, points = rows[ok], cols[ok], points[ok]
        dist = task.field(s, grid.nearest_navigable(pos)).lookup(points)
        reachable = np.isfinite(dist)
        if not reachable.any():
            return None
        far = reachable & (dist >= min_dist)
        pick = far if far.any() else reachable
        i = int(np.flatnonzero(pick)[np.argmin(dist[pick])])
        field = task.field(s, points[i])
        self._goal[e] = (int(rows[i]), int(cols[i]), field)
        return field

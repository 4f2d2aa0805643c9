"""A scripted frontier explorer: how much a map of what has been seen is worth in a house regime,
measured without training anything.

Each step, for each env, on the task's coarse map (the oracle's 0.8 m cells):

1. **The target is known** once a cell of the current goal's class has been seen (the task's
   seen mask, ``OracleMaps.seen``: cells inside the view cone, walls blocking): the agent walks
   down that goal's geodesic field, as the shortest-path follower does, and calls FOUND within
   ``found_distance``.
2. **Otherwise it explores**: its frontier is the seen free cells next to an unseen free cell;
   it walks to the frontier cell nearest to it (geodesic), skipping those within
   ``min_frontier_distance`` while farther ones exist, and picks a new one when that cell stops
   being a frontier or is reached. With no frontier left it turns in place.

``memory=True`` reads the mask of everything seen this episode; ``memory=False`` the same
explorer with the mask of the current view only (the env's ``OracleMaps.seen_memory`` switched
off, as OracleEgoMap's ``map_memoryless`` lesion does): what it saw a step ago is gone, the
target included. ``memory_steps=K`` lies between the two: the explorer remembers the cells seen
in its last ``K`` steps (the current view counted as one; ``K=1`` is ``memory=False``, ``K`` at
least the step limit is ``memory=True``), the scripted counterpart of the learned agents'
``memory_window:K`` lesion: how much of the room a map has needs a memory longer than ``K``
steps. The follower (privileged: it knows where every goal is) bounds all of them from above.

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
        window = getattr(cfg, "memory_steps", None) if cfg is not None else None
        if window is not None:
            if isinstance(window, bool) or not isinstance(window, int) or window < 1:
                raise ValueError(f"agent.memory_steps={window!r}: a whole number of steps, at least 1, or null")
            if not bool(getattr(cfg, "memory", True)):
                raise ValueError(
                    f"agent.memory_steps={window} with agent.memory=false: a window needs the memory on "
                    "(memory=false already is the current view only, memory_steps=1)"
                )
        self._window: Optional[int] = window
        self._step: Optional[np.ndarray] = None  # (N,) steps of each env's episode seen so far
        self._last_seen: Optional[np.ndarray] = None  # (N, H, W) the step each cell was last in view

    def reset(self, done: Optional[np.ndarray] = None) -> None:
        envs = list(self._goal) if done is None else [int(e) for e in np.flatnonzero(done)]
        for e in envs:
            self._goal.pop(e, None)
        if self._step is not None:
            if done is None:
                self._step = self._last_seen = None
            else:
                started = np.asarray(done, bool)
                self._step[started] = 0
                self._last_seen[started] = _NEVER

    def _windowed_seen(self, oracle) -> np.ndarray:
        """(N, H, W) bool: the cells in view in the env's last ``memory_steps`` steps (``oracle.seen``
        holds the current view only once ``seen_memory`` is off)."""
        if self._step is None or self._last_seen.shape != oracle.seen.shape:
            self._step = np.zeros(oracle.seen.shape[0], np.int64)
            self._last_seen = np.full(oracle.seen.shape, _NEVER, np.int64)
        self._step += 1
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
        memory = bool(getattr(self.cfg, "memory", True))
        windowed = self._window is not None
        if (windowed or not memory) and oracle.seen_memory:
            oracle.seen_memory = False  # from the next step on the mask holds the current view only
            oracle.update_seen(task.sim.positions, task.sim.headings)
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
            field = self._frontier_field(oracle, sim, e, s, seen, min_dist)
            if field is not None and np.isfinite(field.lookup(sim.positions[e][None])[0]):
                actions[e] = greedy_step(sim, e, field, found_distance=-1.0)
        return actions

    def _frontier_field(self, oracle, sim, e: int, s: int, seen: np.ndarray, min_dist: float):
        """The geodesic field of env ``e``'s current frontier cell (kept while it is one and not
        reached; else the nearest, module doc), None without a reachable frontier."""
        h, w = seen.shape
        frontier = frontier_cells(seen, oracle.occupancy[s, :h, :w] == OCC_FREE)
        grid = sim.navgrids[s]
        pos = sim.positions[e]
        kept = self._goal.get(e)
        if kept is not None:
            r, c, field = kept
            if frontier[r, c] and float(field.lookup(pos[None])[0]) > oracle.cfg.cell_size:
                return field
        rows, cols = np.nonzero(frontier)
        if rows.size == 0:
            self._goal.pop(e, None)
            return None
        points = oracle.coarse_cell_to_world(s, rows, cols, y=float(pos[1]))
        ok = grid.is_navigable(points)
        if not ok.any():
            self._goal.pop(e, None)
            return None
        rows, cols, points = rows[ok], cols[ok], points[ok]
        dist = grid.geodesic_field(grid.nearest_navigable(pos)).lookup(points)
        reachable = np.isfinite(dist)
        if not reachable.any():
            self._goal.pop(e, None)
            return None
        far = reachable & (dist >= min_dist)
        pick = far if far.any() else reachable
        i = int(np.flatnonzero(pick)[np.argmin(dist[pick])])
        field = grid.geodesic_field(points[i])
        self._goal[e] = (int(rows[i]), int(cols[i]), field)
        return field

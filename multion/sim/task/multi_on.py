"""The Multi-ON task: episode rules, reward and goal advancement over a batch of envs.

Rules (Wani et al. 2020, as in the CVPR 2021 challenge and Marza et al. 2022, Sec. III):
actions 0 FOUND, 1 FORWARD 0.25 m, 2 LEFT 30 deg, 3 RIGHT 30 deg.  FOUND within
``success_distance`` (1.5 m) geodesic of the current goal advances to the next goal; a FOUND
farther away ends the episode (no extra penalty unless ``wrong_found_penalty``); the episode
also ends when the last goal is found or after ``max_steps`` actions.  Reward per step:

    slack_reward (-0.01) + (previous - current geodesic distance to the current goal)
    + success_reward (3.0) when a goal is found - wrong_found_penalty (0) on a wrong FOUND.

When the goal switches, the previous distance is re-based on the new goal, so there is no
negative jump.

Reference lengths (SPL's L* and PPL's prefixes): an episode's own ``reference_lengths`` when it
has them (an episode file's ``info.reference_lengths``, generated episodes), else measured at
reset in the direction generator and validator use: leg j is the geodesic field of goal j looked
up at the previous point (``multion.sim.episodes.episode.leg_lengths``), the fields the task computes
anyway for the distance to the goal; so leg 1 equals the agent's initial distance to goal 1.  The task is the
only writer of episode state (``EpisodeStats``); metrics and
sensors only read it.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from multion.core.rules import require_finite
from multion.metrics.base import EpisodeStats
from multion.sim.episodes.episode import Episode, leg_lengths
from multion.sim.navigation import GeodesicField
from multion.sim.scene import GOAL_CLASSES
from multion.sim.sensors import TaskObservations
from multion.sim.simulator import Action, SimulatorBase
from multion.sim.task.oracle import OracleMapConfig, OracleMaps


@dataclass
class TaskConfig:
    """Multi-ON rules and reward (reference values; the paper's time limit is 2500)."""

    success_distance: float = 1.5
    """FOUND succeeds within this geodesic distance (m) of the current goal."""
    max_steps: int = 500
    """Time limit in actions per episode (2500 in the paper)."""
    slack_reward: float = -0.01
    """Reward added at every step."""
    success_reward: float = 3.0
    """Reward for each goal found (the last one too)."""
    distance_reward_scale: float = 1.0
    """Weight of the decrease of geodesic distance to the current goal."""
    reset_previous_action: bool = True
    """Reset the previous-action observation at episode start (the reference code does not:
    set False to reproduce that bug)."""
    field_cache_size: int = 8192
    """Most geodesic fields kept in memory (one per goal position), so repeated episodes reset
    fast; the least recently used go first (a cache too small for the episodes' goals makes resets
    recompute fields, which can take most of a rollout's time)."""
    field_cache_mb: float = 1024.0
    """And at most this many MiB of them (a 70 m^2 house's field at 5 cm: ~0.1 MiB)."""
    wrong_found_penalty: float = 0.0
    """Subtracted from the reward of a wrong FOUND (a number >= 0; the reference: 0, no penalty)."""
    wrong_found_window: Optional[int] = None
    """Apply ``wrong_found_penalty`` only to a wrong FOUND within this many actions after a correct
    FOUND (1: the action straight after it); None: to every wrong FOUND."""
    wrong_found_at_goal_only: bool = False
    """Apply ``wrong_found_penalty`` only to a wrong FOUND called within ``success_distance`` of
    another goal of the episode (one already found, or a later one: the wrong object); a FOUND
    near no goal still ends the episode at no cost."""


class MultiONTask:
    """Batched Multi-ON episodes on top of a simulator (any ``SimulatorBase``).

    Args:
        cfg: ``TaskConfig``.
        sim: the world (its scenes, grids, renderer and sensors).
        oracle_cfg: ``OracleMapConfig`` for oracle maps and auxiliary labels; ``None`` turns
            them off (no oracle sensor may then be used).
    """

    def __init__(self, cfg: TaskConfig, sim: SimulatorBase, oracle_cfg: Optional[OracleMapConfig] = None):
        rewards = ("slack_reward", "success_reward", "distance_reward_scale")  # wrong_found_penalty: below
        require_finite(cfg, ("success_distance", *rewards), "task")
        if cfg.success_distance <= 0:
            raise ValueError(f"task.success_distance must be > 0, got {cfg.success_distance}")
        if cfg.max_steps < 1:
            raise ValueError(f"task.max_steps must be >= 1, got {cfg.max_steps}")
        for key, least in (("field_cache_size", 1), ("field_cache_mb", 0)):
            v = getattr(cfg, key)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float, np.integer, np.floating))
                or not least <= v < np.inf
            ):
                raise ValueError(f"task.{key}={v!r} is invalid: valid: a finite number >= {least}")
        p = cfg.wrong_found_penalty
        if isinstance(p, bool) or not isinstance(p, (int, float, np.integer, np.floating)) or not 0 <= p < np.inf:
            raise ValueError(
                f"task.wrong_found_penalty={p!r} is invalid: valid: a finite number >= 0 "
                "(subtracted from the reward of a wrong FOUND; 0: no penalty, the reference)"
            )
        w = cfg.wrong_found_window
        if w is not None and (isinstance(w, bool) or not isinstance(w, (int, np.integer)) or w < 1):
            raise ValueError(
                f"task.wrong_found_window={w!r} is invalid: valid: null (every wrong FOUND) or an "
                "integer >= 1 (actions after a correct FOUND)"
            )
        self.cfg = cfg
        self.sim = sim
        n, k = sim.num_envs, len(GOAL_CLASSES)
        self.num_envs = n
        self.stats = EpisodeStats.empty(n, k)
        self.goal_classes = np.full((n, k), -1, np.int64)
        self.previous_action = np.zeros(n, np.int64)  # 0 = none yet, else action + 1
        self.episodes: List[Optional[Episode]] = [None] * n
        self._fields: List[List[GeodesicField]] = [[] for _ in range(n)]
        self._cache: "OrderedDict[Tuple, GeodesicField]" = OrderedDict()
        self._cache_bytes = 0
        self._scene_index = {s.scene_id: i for i, s in enumerate(sim.scenes)}
        self.oracle = OracleMaps(oracle_cfg, sim.navgrids, n) if oracle_cfg is not None else None
        self.ended_by_wrong_found = np.zeros(n, bool)
        """(N,) the episode that ended at the last ``step`` ended by a wrong FOUND (kept after an
        auto-reset, which clears ``stats.wrong_found``: what the trainer's diagnostics read)."""

    # -- geodesic fields ----------------------------------------------------------------------
    def field(self, scene_index: int, point: np.ndarray) -> GeodesicField:
        """The geodesic field to ``point`` in scene ``scene_index`` (cached, LRU)."""
        key = (scene_index, *np.round(np.asarray(point, float), 4).tolist())
        f = self._cache.get(key)
        if f is None:
            f = self.sim.navgrids[scene_index].geodesic_field(point)
            self._cache[key] = f
            self._cache_bytes += f.distances.nbytes
            budget = float(self.cfg.field_cache_mb) * 2**20
            while len(self._cache) > 1 and (len(self._cache) > self.cfg.field_cache_size or self._cache_bytes > budget):
                self._cache_bytes -= self._cache.popitem(last=False)[1].distances.nbytes
        else:
            self._cache.move_to_end(key)
        return f

    def current_field(self, env: int) -> GeodesicField:
        """Geodesic field of env ``env``'s current goal (the last goal once all are found)."""
        k = int(self.stats.num_goals[env])
        return self._fields[env][min(int(self.stats.goals_found[env]), k - 1)]

    def _current_distances(self, envs: np.ndarray, positions: np.ndarray) -> np.ndarray:
        return np.array(
            [self.current_field(int(e)).lookup_xz(float(p[0]), float(p[2])) for e, p in zip(envs, positions)],
            dtype=np.float64,
        )

    def _goal_near(self, env: int, point: np.ndarray) -> int:
        """The index of the episode's goal nearest ``point`` (geodesic) if it lies within the
        success distance, else -1."""
        k = int(self.stats.num_goals[env])
        d = np.array([self._fields[env][j].lookup_xz(float(point[0]), float(point[2])) for j in range(k)])
        j = int(np.argmin(d))
        return j if d[j] <= self.cfg.success_distance else -1

    # -- episodes -----------------------------------------------------------------------------
    def reset_env(self, env: int, episode: Episode) -> None:
        """Start ``episode`` in env ``env``: place agent and goals, compute geodesic fields."""
        if episode.scene_id not in self._scene_index:
            raise ValueError(
                f"episode {episode.episode_id}: scene {episode.scene_id!r} is not loaded; "
                f"loaded scenes: {sorted(self._scene_index)[:10]}"
            )
        k = episode.num_goals
        if not 1 <= k <= len(GOAL_CLASSES):
            raise ValueError(f"episode {episode.episode_id}: {k} goals; valid 1..{len(GOAL_CLASSES)}")
        s = self._scene_index[episode.scene_id]
        self.sim.set_agent(env, s, episode.start_position, episode.start_heading)
        self.sim.set_objects(env, episode.goals)
        fields = [self.field(s, g.position) for g in episode.goals]
        legs = leg_lengths(fields, episode.start_position)
        for j, leg in enumerate(legs):
            if not np.isfinite(leg):
                raise ValueError(
                    f"episode {episode.episode_id}: goal {j + 1} ({episode.goals[j].name} at "
                    f"{np.round(episode.goals[j].position, 2).tolist()}) is unreachable from the previous point"
                )
        reference = self.reference_lengths(episode, legs)
        self._fields[env] = fields
        self.episodes[env] = episode
        self.goal_classes[env] = -1
        self.goal_classes[env, :k] = [g.class_id for g in episode.goals]
        # The distance to the goal (reward, FOUND) is always the field's; L* is the episode's own.
        self.stats.reset_env(env, k, reference, legs[0])
        if self.cfg.reset_previous_action:
            self.previous_action[env] = 0
        if self.oracle is not None:
            self.oracle.reset(env, s, episode.goals, self.sim.positions[env], self.sim.headings[env])

    @staticmethod
    def reference_lengths(episode: Episode, legs: Sequence[float]) -> List[float]:
        """The legs' reference lengths (SPL's L*, PPL's prefixes): the episode's stored
        ``reference_lengths`` when it has one per goal (an episode file's ``info.reference_lengths``:
        the challenge scores an episode against its own), else ``legs``, measured here with the
        goals' geodesic fields (``multion.sim.episodes.episode.leg_lengths``, as generator and validator)."""
        stored = list(episode.reference_lengths or [])
        if not stored:
            return [float(v) for v in legs]
        if len(stored) != episode.num_goals or not all(np.isfinite(v) and v >= 0 for v in stored):
            raise ValueError(
                f"episode {episode.episode_id}: reference_lengths={stored!r} is invalid: valid: "
                f"{episode.num_goals} finite numbers >= 0 (one per goal, metres), or none (then measured)"
            )
        return [float(v) for v in stored]

    @property
    def target_class(self) -> np.ndarray:
        """(N,) class id of each env's current goal (the last goal once all are found)."""
        idx = np.minimum(self.stats.goals_found, np.maximum(self.stats.num_goals - 1, 0))
        return self.goal_classes[np.arange(self.num_envs), idx]

    # -- stepping -----------------------------------------------------------------------------
    def step(self, actions: Sequence[int]) -> Tuple[np.ndarray, np.ndarray]:
        """Apply one action per env; returns (reward (N,), done (N,)).

        Envs whose episode has already ended must be reset before stepping again.
        """
        a = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        st = self.stats
        if st.done.any():
            raise RuntimeError(f"envs {np.flatnonzero(st.done).tolist()} are done: reset them before stepping")
        envs = np.arange(self.num_envs)
        old = self.sim.positions.copy()
        prev_d = st.distance_to_goal.copy()

        found = a == Action.FOUND
        if found.any():
            near = self._current_distances(envs[found], old[found]) <= self.cfg.success_distance
            hit = np.zeros(self.num_envs, bool)
            hit[np.flatnonzero(found)[near]] = True
            miss = found & ~hit
        else:
            hit = miss = np.zeros(self.num_envs, bool)

        collided = self.sim.step(np.where(found, Action.FOUND, a))  # FOUND does not move the agent
        st.path_length += np.linalg.norm(self.sim.positions - old, axis=1)
        st.collisions += collided
        st.steps += 1

        reward = np.full(self.num_envs, self.cfg.slack_reward, dtype=np.float64)
        if hit.any():
            idx = np.flatnonzero(hit)
            st.path_length_at_found[idx, st.goals_found[idx]] = st.path_length[idx]
            st.steps_at_found[idx, st.goals_found[idx]] = st.steps[idx]
            st.goals_found[idx] += 1
            reward[idx] += self.cfg.success_reward
        # Distance to the (possibly new) current goal.  A goal switch re-bases the previous
        # distance on the new goal (no negative jump): the shaping term is 0 on that step.
        new_d = self._current_distances(envs, self.sim.positions)
        moved = ~hit
        reward[moved] += self.cfg.distance_reward_scale * (prev_d[moved] - new_d[moved])
        st.distance_to_goal[:] = new_d

        success = st.goals_found >= st.num_goals
        st.wrong_found |= miss
        for e in np.flatnonzero(miss):  # which object, if any, the wrong FOUND was called at
            st.wrong_found_goal[e] = self._goal_near(int(e), old[e])
        if self.cfg.wrong_found_penalty:
            penalised = miss
            if self.cfg.wrong_found_window is not None:
                g = st.goals_found
                last = np.where(g > 0, st.steps_at_found[envs, np.maximum(g - 1, 0)], np.nan)
                with np.errstate(invalid="ignore"):
                    penalised = miss & (st.steps - last <= self.cfg.wrong_found_window)
            if self.cfg.wrong_found_at_goal_only:
                penalised = penalised & (st.wrong_found_goal >= 0)
            reward[penalised] -= self.cfg.wrong_found_penalty
        st.timed_out |= (st.steps >= self.cfg.max_steps) & ~success & ~miss
        st.done[:] = success | miss | st.timed_out
        self.ended_by_wrong_found[:] = miss
        self.previous_action[:] = a + 1
        if self.oracle is not None:
            self.oracle.update_seen(self.sim.positions, self.sim.headings)
        return reward, st.done.copy()

    def task_observations(self) -> TaskObservations:
        """What the task sensors read this step: the target, the previous action and, when a
        sensor needs them, the oracle maps and labels."""
        oracle = None
        if self.oracle is not None and self._needs_oracle():
            oracle = self.oracle.labels(self.sim.positions, self.sim.headings, self.target_class)
        return TaskObservations(self.target_class, self.previous_action, oracle)

    def _needs_oracle(self) -> bool:
        return any(getattr(s, "needs_oracle", False) for s in self.sim.sensors.values())

    def observe(self) -> Dict[str, np.ndarray]:
        """All sensors' observations for all envs (one batched render)."""
        return self.sim.observe(self.task_observations())

"""Episode statistics (written by the task only) and the read-only metric plugin base.

The Multi-ON task (``multion.sim.task.multi_on``) owns the episode: it advances goals and records what
happened in an ``EpisodeStats`` batch.  Metrics only *read* those arrays (docs/architecture.md, rule 8:
in the reference code, metrics advance the goal index, so metric order changes behaviour;
here they cannot).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from multion.core.registry import Registry


@dataclass
class EpisodeStats:
    """What happened so far in each of N episodes (arrays batched over envs, K goal slots).

    Attributes:
        num_goals: (N,) k of each episode (goals beyond k are padding).
        goals_found: (N,) goals found in order so far.
        reference_lengths: (N, K) geodesic length of each leg: start->g1, g1->g2, ...
            (between goal positions, as the reference code computes L*); padding is 0.
        path_length: (N,) the agent's path so far: summed Euclidean step lengths (m).
        path_length_at_found: (N, K) ``path_length`` when goal j was found; NaN until then.
        distance_to_goal: (N,) geodesic distance to the current goal (to the last goal once
            all are found).
        steps: (N,) actions taken this episode.
        collisions: (N,) blocked forward steps this episode.
        done: (N,) the episode has ended.
        wrong_found: (N,) it ended with a FOUND called too far from the current goal.
        timed_out: (N,) it ended by the time limit.
        steps_at_found: (N, K) ``steps`` at the correct FOUND of goal j; NaN until then.
        wrong_found_goal: (N,) at a wrong FOUND, the goal (index j) within the success distance of
            the agent (the nearest), -1 when none was: j below ``goals_found`` is a goal already
            found, above it a later one; -1 also when there was no wrong FOUND.
    """

    num_goals: np.ndarray
    goals_found: np.ndarray
    reference_lengths: np.ndarray
    path_length: np.ndarray
    path_length_at_found: np.ndarray
    distance_to_goal: np.ndarray
    steps: np.ndarray
    collisions: np.ndarray
    done: np.ndarray
    wrong_found: np.ndarray
    timed_out: np.ndarray
    steps_at_found: np.ndarray
    wrong_found_goal: np.ndarray

    @classmethod
    def empty(cls, num_envs: int, max_goals: int) -> "EpisodeStats":
        n, k = num_envs, max_goals
        return cls(
            num_goals=np.zeros(n, np.int64),
            goals_found=np.zeros(n, np.int64),
            reference_lengths=np.zeros((n, k), np.float64),
            path_length=np.zeros(n, np.float64),
            path_length_at_found=np.full((n, k), np.nan),
            distance_to_goal=np.zeros(n, np.float64),
            steps=np.zeros(n, np.int64),
            collisions=np.zeros(n, np.int64),
            done=np.zeros(n, bool),
            wrong_found=np.zeros(n, bool),
            timed_out=np.zeros(n, bool),
            steps_at_found=np.full((n, k), np.nan),
            wrong_found_goal=np.full(n, -1, np.int64),
        )

    def reset_env(self, env: int, num_goals: int, reference_lengths: Sequence[float], distance: float) -> None:
        """Start a new episode in env ``env`` (called by the task only)."""
        self.num_goals[env] = num_goals
        self.goals_found[env] = 0
        self.reference_lengths[env] = 0.0
        self.reference_lengths[env, :num_goals] = reference_lengths
        self.path_length[env] = 0.0
        self.path_length_at_found[env] = np.nan
        self.distance_to_goal[env] = distance
        self.steps[env] = 0
        self.collisions[env] = 0
        self.done[env] = False
        self.wrong_found[env] = False
        self.timed_out[env] = False
        self.steps_at_found[env] = np.nan
        self.wrong_found_goal[env] = -1

    def select(self, envs: Any) -> "EpisodeStats":
        """A copy holding only ``envs`` (an index array or a boolean mask)."""
        return EpisodeStats(**{f: np.array(getattr(self, f)[envs]) for f in self.__dataclass_fields__})


class Metric:
    """A read-only function of ``EpisodeStats``, vectorised over envs.

    Subclasses implement ``compute``; the value at episode end is the episode's score, and an
    evaluation averages it over episodes.
    """

    def __init__(self, cfg: Any = None):
        self.cfg = cfg

    @property
    def uuid(self) -> str:
        return type(self).registry_name  # type: ignore[attr-defined]

    def compute(self, stats: EpisodeStats) -> np.ndarray:
        """(N,) float values of this metric for every env (reads only)."""
        raise NotImplementedError


METRICS: Registry = Registry("metric", group="metrics", base=Metric, multi=True, required=("compute",))

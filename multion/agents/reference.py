"""Non-learned reference agents: a uniform random policy and a shortest-path follower (and the
descent step they share with the frontier explorer, ``multion.agents.explorer``).

The follower walks down the geodesic field of the current goal (privileged information from
the task) and calls FOUND once within reach: on the default 3-ON config it must score Success
>= 0.95 and SPL >= 0.8, a check that the task and the metrics agree with each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Optional

import numpy as np

from multion.agents.base import AGENTS
from multion.sim.simulator import Action


class ReferenceAgent:
    """A non-learned policy over a batch of envs: ``act`` returns one action per env."""

    learned = False

    def __init__(self, cfg: Any = None, seed: int = 0):
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)

    def reset(self, done: Optional[np.ndarray] = None) -> None:
        """Called with the mask of envs whose episode just started (None: all)."""

    def act(self, observations: Dict[str, np.ndarray], task: Any) -> np.ndarray:
        """(N,) actions for the current observations; ``task`` is the ``MultiONTask``."""
        raise NotImplementedError


@dataclass
class RandomAgentConfig:
    name: str = "random"
    found_probability: float = 0.25
    """Probability of FOUND per step (the rest is split evenly over the three motions)."""


@AGENTS.register("random", RandomAgentConfig)
class RandomAgent(ReferenceAgent):
    """Uniform random actions (FOUND with ``found_probability``)."""

    def act(self, observations, task) -> np.ndarray:
        p_found = float(getattr(self.cfg, "found_probability", 0.25))
        p = np.array([p_found] + [(1 - p_found) / 3] * 3)
        return self.rng.choice(4, size=task.num_envs, p=p)


@dataclass
class ShortestPathFollowerConfig:
    name: str = "follower"
    found_distance: float = 1.4
    """Call FOUND once the geodesic distance to the goal is below this (< task's 1.5 m)."""


@AGENTS.register("follower", ShortestPathFollowerConfig)
class ShortestPathFollower(ReferenceAgent):
    """Greedy descent of the current goal's geodesic field over the reachable headings.

    Of the 360/turn_angle headings, it picks the one whose forward step lands lowest in the
    field without a collision; it turns towards it (the shorter way) or steps forward.
    """

    def act(self, observations, task) -> np.ndarray:
        found_distance = float(getattr(self.cfg, "found_distance", 1.4))
        fields = [task.current_field(e) for e in range(task.num_envs)]
        return np.array([greedy_step(task.sim, e, f, found_distance) for e, f in enumerate(fields)])


def greedy_step(sim, e: int, field, found_distance: float) -> int:
    """Env ``e``'s action down ``field`` (a ``GeodesicField``): FOUND within ``found_distance``;
    else the turn towards (the shorter way), or the step along, the reachable heading whose
    forward step lands lowest in the field (ties: the fewest turns)."""
    pos = sim.positions[e]
    if float(field.lookup(pos[None])[0]) <= found_distance:
        return int(Action.FOUND)
    turn = np.deg2rad(sim.navigation.turn_angle)
    m = int(round(2 * np.pi / turn))
    offsets = np.arange(m) - (np.arange(m) > m // 2) * m  # 0, 1, ..., -2, -1 turns
    headings = sim.headings[e] + offsets * turn
    grid = sim.navgrids[sim.scene_index[e]]
    new, hit = grid.try_forward(np.repeat(pos[None], m, 0), headings, sim.navigation.forward_step)
    value = np.where(hit, np.inf, field.lookup(new))
    k = offsets[int(np.argmin(value + 1e-3 * np.abs(offsets)))]
    return int(Action.FORWARD) if k == 0 else int(Action.LEFT) if k > 0 else int(Action.RIGHT)

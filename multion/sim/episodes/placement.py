"""Putting an episode file's episodes on a scene's floors: each plays on the floor level of its
start, its goals must be on that floor, and a point near the navigable area moves onto it.

Habitat snaps a file's points onto its navmesh; here a start or goal within ``snap_distance``
(in the floor plane) of the navigable cells of its floor moves to the nearest navigable cell
centre, at the floor's height.  An episode with a point farther away, a point on no floor, a goal
on another floor than its start (stairs are not modelled) or a goal unreachable from the point
before it cannot be played: ``place_episode`` says why, and the dataset skips it (or, strict,
refuses the file).  An episode whose points moved gets its reference lengths measured again;
one that did not keeps its stored ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np

from multion.sim.episodes.episode import Episode, validate_episode
from multion.sim.floors import POINT_ABOVE, POINT_BELOW, base_scene_id, describe_floors, floor_scene_id, level_of
from multion.sim.navigation import NavGrid
from multion.sim.scene import GoalObject


@dataclass
class Placement:
    """Where an episode plays, or why it cannot."""

    episode: Optional[Episode]
    """The episode as played (its points snapped, its ``scene_id`` naming the floor), or None."""
    level: Optional[int]
    """The floor level of its start (None: on no floor)."""
    moved: int = 0
    """How many of its points (start and goals) were moved onto the navigable area."""
    max_move: float = 0.0
    """The longest such move, metres."""
    reason: Optional[str] = None
    """Why the episode cannot be played (None when it can)."""


def _fmt(p) -> str:
    return "(" + ", ".join(f"{float(v):.2f}" for v in np.asarray(p).reshape(-1)) + ")"


def place_episode(
    episode: Episode,
    floors: Sequence[float],
    grid_of_level: Callable[[int], NavGrid],
    snap_distance: float,
) -> Placement:
    """Place ``episode`` on the floor of its start (``floors``: the scene's floor heights;
    ``grid_of_level(k)``: the navigable grid of level k).  The returned episode is a new one
    when a point moved; otherwise ``episode`` itself (its ``scene_id`` set to its floor's id
    and its reference lengths filled when it had none)."""
    level = level_of(float(episode.start_position[1]), floors)
    if level is None:
        return Placement(
            None,
            None,
            reason=(
                f"its start {_fmt(episode.start_position)} is on no floor of the scene ({describe_floors(floors)}; "
                f"a point stands {POINT_BELOW} m below to {POINT_ABOVE} m above a floor)"
            ),
        )
    for i, g in enumerate(episode.goals):
        lg = level_of(float(g.position[1]), floors)
        if lg != level:
            where = "on no floor" if lg is None else f"on floor {lg} (y={floors[lg]:.2f} m)"
            return Placement(
                None,
                level,
                reason=(
                    f"goal {i + 1} ({g.name} at {_fmt(g.position)}) is {where} but its start is on floor {level} "
                    f"(y={floors[level]:.2f} m): stairs are not modelled, the goals must be on the floor of the start"
                ),
            )
    grid = grid_of_level(level)
    points = np.vstack([episode.start_position[None], episode.goal_positions])
    snapped, dist = grid.snap(points)
    far = np.flatnonzero(dist > snap_distance + 1e-9)
    if far.size:
        j = int(far[0])
        what = "its start" if j == 0 else f"goal {j} ({episode.goals[j - 1].name})"
        return Placement(
            None,
            level,
            reason=(
                f"{what} at {_fmt(points[j])} is {dist[j]:.2f} m from the navigable area of floor {level} "
                f"(more than dataset.snap_distance={snap_distance:g} m)"
            ),
        )
    moved = dist > 0
    ep = episode
    if moved.any():
        ep = Episode(
            episode.episode_id,
            episode.scene_id,
            snapped[0],
            episode.start_rotation,
            [GoalObject(g.class_id, p) for g, p in zip(episode.goals, snapped[1:])],
            [],
            dict(episode.info),
        )
    ep.scene_id = floor_scene_id(base_scene_id(episode.scene_id), level)
    try:
        lengths = validate_episode(ep, grid)
    except ValueError as e:
        return Placement(None, level, reason=str(e))
    if moved.any() or not ep.reference_lengths:
        ep.reference_lengths = list(lengths)
        if moved.any() and "geodesic_distance" in ep.info:
            ep.info["geodesic_distance"] = float(sum(lengths))
    return Placement(ep, level, int(moved.sum()), float(dist.max()))

"""Multi-ON episodes: generation on a scene's navigability grid and MultiON json.gz files.

An episode (Marza et al. 2022, Sec. III; the 2021 Multi-ON challenge) is a start pose and an
ordered list of k goal cylinders of distinct classes (k-ON, k = 1..8).  Consecutive points
(start -> g1 -> g2 -> ...) are 2-20 m apart geodesically and mutually reachable.  The geodesic
lengths of these legs are the episode's ``reference_lengths``; their sum is L* of SPL and their
prefix sums the L*_k of PPL.

Every leg's length is measured in one direction, here (generating and validating) and in the
task: ``grid.geodesic_field(goal).lookup(previous point)``, the fast-marching field of the leg's
*goal* (``leg_lengths``).  That is the field the task computes anyway for the agent's distance
to the current goal (reward, FOUND, ``distance_to_goal``), so measuring it costs the task
nothing, and leg 1 equals the agent's initial distance to goal 1; it is also what
``NavGrid.geodesic_distance(a, b)`` means.  (Fast marching on a grid is not exactly symmetric:
the field of the leg's start looked up at the goal differs by up to about a cell, 1 cm on
average and under 1 % on procedural houses; candidates are still drawn with the start's field.)  A validated
file, a generated episode and the task thus agree exactly.  The task scores an episode against
its own stored ``reference_lengths`` when it has them (a file's ``info.reference_lengths``).

Episode files use the challenge's format (``data/3_ON_minival/val/val.json.gz``)::

    {"category_to_task_category_id": {"cylinder_red": 0, ...},
     "category_to_mp3d_category_id": {"cylinder_red": 0, ...},
     "episodes": [{"episode_id": "45", "scene_id": "mp3d/X/X.glb",
                   "start_position": [x, y, z], "start_rotation": [x, y, z, w],
                   "info": {"geodesic_distance": 29.87, "reference_lengths": [...]},
                   "start_room": null, "shortest_paths": [[]],
                   "goals": [{"object_category": "cylinder_red", "position": [x, y, z],
                              "radius": null, "room_id": null, "room_name": null}, ...]}]}

``info.reference_lengths`` is multion's addition (read back when present), and so is the
top-level ``multion`` record of the scene and navigation configs a file was made with
(``multion.sim.episodes.files``; ``multion.sim.episodes.dataset`` plays the file with them).  The challenge's
``start_rotation`` quaternions are yaw-only but not unit norm; they are normalised on load.

World frame: metres, y up; heading ``theta`` about +y, ``theta = 0`` looks along -z, positive
turns left.  Quaternions are ``[x, y, z, w]``; heading ``theta`` is ``[0, sin(theta/2), 0,
cos(theta/2)]``.
"""

from __future__ import annotations

import math
import os
import zlib
from dataclasses import dataclass, field
from typing import Any, Dict, Iterator, List, Optional, Sequence

import numpy as np
from tqdm import tqdm

from multion.core.build import to_dataclass
from multion.sim.mesh_scene import MeshSceneConfig, load_mesh_scene
from multion.sim.navigation import GeodesicField, NavGrid, NavigationConfig, validate_navigation_config, wrap_angle
from multion.sim.procedural import ProceduralSceneSource
from multion.sim.scene import GOAL_CLASSES, GoalObject, Scene, SceneError, SceneSource

#: Goals stand at least this far (metres, Euclidean in the floor plane) from the start and from
#: each other, so that each one is a distinct thing to find.
MIN_SEPARATION = 1.0
#: Most goals in one episode: one per goal class.
MAX_GOALS = len(GOAL_CLASSES)
#: The category -> id table written to episode files (both of the challenge's tables).
CATEGORY_TO_ID: Dict[str, int] = {f"cylinder_{c}": i for i, c in enumerate(GOAL_CLASSES)}


class EpisodeFileError(ValueError):
    """An episode file that cannot be read (names the file, the episode and the bad value)."""


# -- rotations --------------------------------------------------------------------------------
def heading_to_quaternion(theta) -> np.ndarray:
    """Yaw-only quaternion(s) ``[0, sin(theta/2), 0, cos(theta/2)]`` of heading(s) ``theta``.

    A scalar gives a (4,) array, an (N,) array gives (N, 4).
    """
    t = np.asarray(theta, dtype=np.float64)
    half = 0.5 * t
    zero = np.zeros_like(t)
    return np.stack([zero, np.sin(half), zero, np.cos(half)], axis=-1)


def _normalise_quaternion(q, what: str = "quaternion") -> np.ndarray:
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape[-1:] != (4,):
        raise ValueError(f"{what} must have 4 components [x, y, z, w], got shape {arr.shape}: {q!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} has non-finite components: {arr.tolist()}")
    norm = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError(f"{what} is a zero quaternion ({arr.tolist()}): it encodes no rotation")
    return arr / norm


def quaternion_to_heading(q) -> np.ndarray:
    """Heading(s) in (-pi, pi] of ``[x, y, z, w]`` quaternion(s) (normalised first).

    The heading is the yaw of the rotated forward vector ``R(q) (0, 0, -1)``, which equals
    ``2 atan2(q_y, q_w)`` for a yaw-only quaternion and stays meaningful for a slightly tilted
    one.  A (4,) input gives a float, (N, 4) an (N,) array.
    """
    qn = _normalise_quaternion(q)
    x, y, z, w = qn[..., 0], qn[..., 1], qn[..., 2], qn[..., 3]
    # Third column of the rotation matrix, negated: R(q) applied to (0, 0, -1).
    fx = -2.0 * (x * z + w * y)
    fz = -(1.0 - 2.0 * (x * x + y * y))
    yaw_only = np.hypot(fx, fz) < 1e-9  # looking straight up or down: fall back on the formula
    theta = np.where(yaw_only, 2.0 * np.arctan2(y, w), np.arctan2(-fx, -fz))
    out = wrap_angle(theta)
    return float(out) if out.ndim == 0 else out


# -- episodes ---------------------------------------------------------------------------------
@dataclass(eq=False)
class Episode:
    """One Multi-ON episode: a start pose and k ordered goals of distinct classes.

    Attributes:
        episode_id: unique id within its dataset.
        scene_id: scene to load (``procedural/val/3`` or a mesh path under the scenes folder).
        start_position: (3,) start point on the floor (x, y, z), metres.
        start_rotation: (4,) unit quaternion ``[x, y, z, w]`` (normalised on construction).
        goals: the goals in the order they must be found.
        reference_lengths: geodesic length of each leg start -> g1, g1 -> g2, ... (metres,
            ``leg_lengths``); empty when unknown (``validate_episode`` computes them).
        info: free-form extras; ``geodesic_distance`` is the sum of the legs.
    """

    episode_id: str
    scene_id: str
    start_position: np.ndarray
    start_rotation: np.ndarray
    goals: List[GoalObject] = field(default_factory=list)
    reference_lengths: List[float] = field(default_factory=list)
    info: Dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.episode_id = str(self.episode_id)
        self.scene_id = str(self.scene_id)
        pos = np.asarray(self.start_position, dtype=np.float64)
        if pos.size != 3 or not np.all(np.isfinite(pos)):
            raise ValueError(
                f"episode {self.episode_id!r}: start_position must be 3 finite numbers [x, y, z], "
                f"got {np.asarray(self.start_position).tolist()!r}"
            )
        self.start_position = pos.reshape(3)
        self.start_rotation = _normalise_quaternion(
            np.asarray(self.start_rotation, dtype=np.float64).reshape(-1),
            what=f"episode {self.episode_id!r}: start_rotation",
        )
        self.goals = list(self.goals)
        seen: Dict[int, int] = {}
        for i, g in enumerate(self.goals):
            if not isinstance(g, GoalObject):
                raise ValueError(f"episode {self.episode_id!r}: goal {i} is not a GoalObject: {g!r}")
            if g.class_id in seen:
                raise ValueError(
                    f"episode {self.episode_id!r}: duplicate goal class {g.name!r} "
                    f"(goals {seen[g.class_id]} and {i}); the goals of an episode have distinct classes"
                )
            seen[g.class_id] = i
        self.reference_lengths = [float(v) for v in self.reference_lengths]
        self.info = dict(self.info)

    @property
    def start_heading(self) -> float:
        """Start heading (yaw about +y) in radians, in (-pi, pi]."""
        return float(quaternion_to_heading(self.start_rotation))

    @property
    def num_goals(self) -> int:
        return len(self.goals)

    @property
    def goal_classes(self) -> List[int]:
        """Class ids of the goals, in order."""
        return [g.class_id for g in self.goals]

    @property
    def goal_positions(self) -> np.ndarray:
        """(k, 3) goal positions, in order."""
        return np.array([g.position for g in self.goals], dtype=np.float64).reshape(-1, 3)


# -- generation -------------------------------------------------------------------------------
@dataclass
class EpisodeGeneratorConfig:
    """How ``generate_episodes`` samples k-ON episodes."""

    num_goals: int = 3
    """k of k-ON: goals per episode, distinct classes, 1..8."""
    min_distance: float = 2.0
    """Shortest geodesic distance (m) between consecutive points start -> g1 -> g2 -> ..."""
    max_distance: float = 20.0
    """Longest geodesic distance (m) between consecutive points."""
    max_tries: int = 200
    """Start points tried per episode before the scene is declared unable to host one."""
    seed: int = 0
    """Seed of the episode sampler (with the split, it fixes every episode)."""


def validate_generator_config(cfg: EpisodeGeneratorConfig) -> None:
    """Raise ``ValueError`` naming the field, its value and the valid range if ``cfg`` is unusable."""
    k = cfg.num_goals
    if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or not 1 <= k <= MAX_GOALS:
        raise ValueError(
            f"num_goals={k!r} is invalid: valid range 1..{MAX_GOALS} (goals have distinct classes "
            f"among the {MAX_GOALS} cylinders {', '.join(GOAL_CLASSES)})"
        )
    if not (np.isfinite(cfg.min_distance) and cfg.min_distance >= 0):
        raise ValueError(f"min_distance={cfg.min_distance!r} is invalid: valid: a finite number >= 0 (m)")
    if not (np.isfinite(cfg.max_distance) and cfg.max_distance >= cfg.min_distance):
        raise ValueError(
            f"max_distance={cfg.max_distance!r} is invalid: valid: a finite number >= min_distance "
            f"({cfg.min_distance}) (m)"
        )
    if not isinstance(cfg.max_tries, (int, np.integer)) or cfg.max_tries < 1:
        raise ValueError(f"max_tries={cfg.max_tries!r} is invalid: valid: an integer >= 1")
    if not isinstance(cfg.seed, (int, np.integer)) or cfg.seed < 0:
        raise ValueError(f"seed={cfg.seed!r} is invalid: valid: an integer >= 0")


def _split_key(split: str) -> int:
    return zlib.crc32(str(split).encode("utf-8"))


def leg_length(goal_field: GeodesicField, previous_point) -> float:
    """The geodesic length (m) of the leg previous point -> goal: the goal's field at the previous
    point (the one direction every reference length is measured in; module docstring)."""
    return float(goal_field.lookup(np.asarray(previous_point, dtype=np.float64)))


def leg_lengths(goal_fields: Sequence[GeodesicField], start_position) -> List[float]:
    """The reference lengths start -> g1 -> g2 -> ... from the goals' geodesic fields, in order."""
    points = [np.asarray(start_position, dtype=np.float64)] + [f.goal for f in goal_fields[:-1]]
    return [leg_length(f, p) for f, p in zip(goal_fields, points)]


def _sample_episode(
    grid: NavGrid,
    comp: np.ndarray,
    rng: np.random.Generator,
    cfg: EpisodeGeneratorConfig,
    episode_id: str,
    scene_id: str,
) -> Episode:
    """One episode on ``grid``'s component ``comp``; ``ValueError`` after ``cfg.max_tries``."""
    k = int(cfg.num_goals)
    comp_flat = np.flatnonzero(comp)
    h, w = grid.shape
    xs = grid.origin[0] + np.arange(w) * grid.cell_size
    zs = grid.origin[1] + np.arange(h) * grid.cell_size
    best_reach = 0.0  # farthest geodesic distance seen from any point, for the error message
    failed_leg = np.zeros(k, dtype=np.int64)
    for _ in range(int(cfg.max_tries)):
        cell = int(rng.choice(comp_flat))
        r, c = np.unravel_index(cell, grid.shape)
        points = [grid.cell_to_world(r, c)[0]]
        heading = float(rng.uniform(-math.pi, math.pi))
        classes = rng.choice(MAX_GOALS, size=k, replace=False)
        # Cells far enough (Euclidean) from every point placed so far.
        far = np.ones((h, w), dtype=bool)
        lengths: List[float] = []
        # Candidates are drawn with the previous point's field (one field gives the distance
        # to every cell); the leg's length is then the goal's field at the previous point
        # (``leg_length``), and that field draws the next goal's candidates.
        prev_field = grid.geodesic_field(points[0])
        for leg in range(k):
            p = points[-1]
            far &= np.hypot(xs[None, :] - p[0], zs[:, None] - p[2]) >= MIN_SEPARATION
            d = prev_field.distances
            finite = np.isfinite(d)
            if finite.any():
                best_reach = max(best_reach, float(d[finite].max()))
            ok = comp & far & (d >= cfg.min_distance) & (d <= cfg.max_distance)
            cand = np.flatnonzero(ok)
            if cand.size == 0:
                failed_leg[leg] += 1
                break
            cell = int(cand[rng.integers(cand.size)])
            r, c = np.unravel_index(cell, grid.shape)
            points.append(grid.cell_to_world(r, c)[0])
            prev_field = grid.geodesic_field(points[-1])
            lengths.append(leg_length(prev_field, p))
        else:
            goals = [GoalObject(int(cls), pt) for cls, pt in zip(classes, points[1:])]
            return Episode(
                episode_id=episode_id,
                scene_id=scene_id,
                start_position=points[0],
                start_rotation=heading_to_quaternion(heading),
                goals=goals,
                reference_lengths=lengths,
                info={"geodesic_distance": float(sum(lengths))},
            )
    legs = ", ".join(f"leg {i + 1}: {int(n)}" for i, n in enumerate(failed_leg) if n)
    raise ValueError(
        f"scene {scene_id!r} cannot host a {k}-ON episode with consecutive geodesic distances in "
        f"[min_distance={cfg.min_distance}, max_distance={cfg.max_distance}] m (goals >= "
        f"{MIN_SEPARATION} m apart) after max_tries={cfg.max_tries} start points (failures per "
        f"leg: {legs}); the farthest geodesic distance seen was {best_reach:.2f} m. Lower "
        f"min_distance / num_goals, use larger scenes, or raise max_tries"
    )


def generate_episodes(
    source: SceneSource,
    split: str,
    num_episodes: int,
    cfg: Optional[EpisodeGeneratorConfig] = None,
    nav_cfg: Optional[NavigationConfig] = None,
    num_scenes: Optional[int] = None,
    progress: bool = False,
) -> List[Episode]:
    """Sample ``num_episodes`` k-ON episodes on the scenes of ``split``.

    Episode ``i`` (id ``"<split>_<i>"``) lies in scene ``i % S`` of
    ``source.scene_ids(split, num_scenes)`` and is drawn from its own generator seeded by
    ``(cfg.seed, split, i)``, so the result depends on nothing else (asking for more episodes
    keeps the first ones).  On the scene's largest navigable component: a start cell, a heading
    uniform in [-pi, pi), k distinct classes, then each goal uniformly among the cells whose
    geodesic distance from the previous point is in ``[min_distance, max_distance]`` and that are
    at least ``MIN_SEPARATION`` m from every earlier point.

    Raises:
        ValueError: a bad config, a split without scenes, or a scene that cannot host an
            episode after ``cfg.max_tries`` start points (naming the scene and the distances).
    """
    cfg = cfg if cfg is not None else EpisodeGeneratorConfig()
    validate_generator_config(cfg)
    if nav_cfg is not None:
        validate_navigation_config(nav_cfg)
    if not isinstance(num_episodes, (int, np.integer)) or num_episodes < 0:
        raise ValueError(f"num_episodes={num_episodes!r} is invalid: valid: an integer >= 0")
    scene_ids = list(source.scene_ids(split, num_scenes))
    if not scene_ids:
        raise ValueError(f"split {split!r} has no scenes in {type(source).__name__}: cannot generate episodes")
    if num_episodes == 0:
        return []

    grids: Dict[str, NavGrid] = {}
    comps: Dict[str, np.ndarray] = {}
    key = _split_key(split)
    indices: Any = range(int(num_episodes))
    if progress:
        indices = tqdm(indices, desc=f"episodes {split}", unit="ep")
    episodes = []
    for i in indices:
        scene_id = scene_ids[i % len(scene_ids)]
        if scene_id not in grids:
            grid = NavGrid.from_scene(source.load(scene_id), nav_cfg)
            grids[scene_id] = grid
            comps[scene_id] = grid.largest_component_mask()
        rng = np.random.default_rng([int(cfg.seed), key, i])
        episodes.append(_sample_episode(grids[scene_id], comps[scene_id], rng, cfg, f"{split}_{i}", scene_id))
    return episodes


# -- validation -------------------------------------------------------------------------------
def _fmt(p) -> str:
    return "(" + ", ".join(f"{float(v):.3f}" for v in np.asarray(p).reshape(-1)) + ")"


def validate_episode(episode: Episode, grid: NavGrid, nav_cfg: Optional[NavigationConfig] = None) -> List[float]:
    """Check that ``episode`` is playable on ``grid`` and return its reference lengths.

    The start must be navigable (``grid.check_start``), every goal on the navigable area and
    reachable from the previous point.  The returned lengths are geodesic (``leg_lengths``: the
    field of each leg's goal, like ``generate_episodes`` and the task), for callers to fill files
    that lack them.

    Args:
        nav_cfg: if given, the grid's cell size is checked against it (a grid built with other
            settings would give other distances).

    Raises:
        ValueError: naming the episode, the goal (category, position) and what is wrong.
    """
    eid = episode.episode_id
    if nav_cfg is not None:
        validate_navigation_config(nav_cfg)
        if abs(nav_cfg.cell_size - grid.cell_size) > 1e-9:
            raise ValueError(
                f"episode {eid!r}: the grid has cell_size={grid.cell_size} but nav_cfg.cell_size="
                f"{nav_cfg.cell_size}; build the grid with the same NavigationConfig"
            )
    try:
        grid.check_start(episode.start_position)
    except ValueError as e:
        raise ValueError(f"episode {eid!r} in scene {episode.scene_id!r}: {e}") from None
    if not episode.goals:
        raise ValueError(f"episode {eid!r} has no goals")
    for i, g in enumerate(episode.goals):
        if not grid.is_navigable(g.position[None])[0]:
            raise ValueError(
                f"episode {eid!r}: goal {i + 1} ({g.name} at {_fmt(g.position)}) is not on the "
                f"navigable area of scene {episode.scene_id!r}; nearest navigable point: "
                f"{_fmt(grid.nearest_navigable(g.position))}"
            )
    lengths: List[float] = []
    prev, prev_name = episode.start_position, f"the start {_fmt(episode.start_position)}"
    for i, g in enumerate(episode.goals):
        d = leg_length(grid.geodesic_field(g.position), prev)
        if not np.isfinite(d):
            raise ValueError(
                f"episode {eid!r}: goal {i + 1} ({g.name} at {_fmt(g.position)}) is unreachable "
                f"from {prev_name} in scene {episode.scene_id!r} (no navigable path connects them)"
            )
        lengths.append(d)
        prev, prev_name = g.position, f"goal {i + 1} ({g.name} at {_fmt(g.position)})"
    return lengths


# -- scenes of episodes -----------------------------------------------------------------------
def resolve_scene_source(
    scene_id: str, scenes_dir: str = "data/scene_datasets", procedural_cfg: Any = None, mesh_cfg: Any = None
) -> Scene:
    """The ``Scene`` an episode's ``scene_id`` names.

    ``procedural/<split>/<index>`` regenerates the apartment with ``ProceduralSceneSource``
    (``procedural_cfg`` or the default config: it must be the config the episodes were generated
    with).  Any other id is a mesh file: an absolute path, or a path relative to ``scenes_dir``
    (habitat's layout: ``mp3d/<house>/<house>.glb`` under ``data/scene_datasets``) or, failing
    that, to the current folder (the ``scene.path`` a file made by ``multion episodes`` names).
    It is loaded with ``mesh_cfg``'s ``up_axis``, ``scale`` and ``floor_height`` (default: y-up,
    metres, detected floors), at its lowest floor.

    Raises:
        SceneError: the file is missing (naming the id and the full paths looked at) or unreadable.
    """
    scene_id = str(scene_id)
    if scene_id.startswith("procedural/"):
        return ProceduralSceneSource(procedural_cfg).load(scene_id)

    expanded = os.path.expanduser(scene_id)
    if os.path.isabs(expanded):
        candidates = [expanded]
    elif ".." in os.path.normpath(expanded).split(os.sep):
        raise SceneError(
            f"scene {scene_id!r} is refused: a relative scene id stays inside its scenes folder "
            f"(dataset.scenes_dir={scenes_dir!r}) or the current folder, and this one climbs out of it with '..'; "
            "name the mesh by a path inside the scenes folder, or by an absolute path"
        )
    else:
        candidates = [os.path.join(os.path.expanduser(str(scenes_dir)), expanded), expanded]
    candidates = list(dict.fromkeys(os.path.abspath(c) for c in candidates))
    found = [c for c in candidates if os.path.isfile(c)]
    if not found:
        hint = ""
        if scene_id.startswith("mp3d/"):
            hint = (
                " Matterport3D houses need a licence (https://niessner.github.io/Matterport/)"
                " and are not shipped with multion."
            )
        raise SceneError(
            f"scene {scene_id!r} not found: looked for {' and '.join(candidates)} (scenes_dir={scenes_dir!r}). "
            f"Point dataset.scenes_dir= at the folder holding it, or use procedural scenes.{hint}"
        )
    opts = to_dataclass(MeshSceneConfig, mesh_cfg, "the mesh scene config")
    return load_mesh_scene(
        found[0], up_axis=opts.up_axis, scale=opts.scale, floor_height=opts.floor_height, scene_id=scene_id
    )


# -- dataset ----------------------------------------------------------------------------------
class EpisodeDataset:
    """An ordered list of episodes, with per-scene grouping and file I/O."""

    def __init__(self, episodes: Sequence[Episode] = ()):
        self.episodes: List[Episode] = list(episodes)

    def __len__(self) -> int:
        return len(self.episodes)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return EpisodeDataset(self.episodes[index])
        return self.episodes[index]

    def __iter__(self) -> Iterator[Episode]:
        return iter(self.episodes)

    def __repr__(self) -> str:
        return f"EpisodeDataset({len(self)} episodes, {len(self.scene_ids)} scenes)"

    @property
    def scene_ids(self) -> List[str]:
        """Distinct scene ids, in order of first appearance."""
        return list(dict.fromkeys(ep.scene_id for ep in self.episodes))

    def by_scene(self) -> Dict[str, List[Episode]]:
        """Episodes grouped by scene id (scenes in order of first appearance, episodes in order)."""
        out: Dict[str, List[Episode]] = {}
        for ep in self.episodes:
            out.setdefault(ep.scene_id, []).append(ep)
        return out

    @classmethod
    def generate(
        cls,
        source: SceneSource,
        split: str,
        num_episodes: int,
        cfg: Optional[EpisodeGeneratorConfig] = None,
        nav_cfg: Optional[NavigationConfig] = None,
        num_scenes: Optional[int] = None,
        progress: bool = False,
    ) -> "EpisodeDataset":
        """Sample a dataset (see ``generate_episodes``)."""
        return cls(generate_episodes(source, split, num_episodes, cfg, nav_cfg, num_scenes, progress))

"""Episode datasets as a config: generated k-ON episodes on a scene source, or a MultiON json.gz
file whose scenes are regenerated (``procedural/...`` ids) or loaded from ``scenes_dir``.

An episode file is played with the scene options it was made with: a file ``multion episodes``
wrote records its scene and navigation configs (``multion.sim.episodes.files``), its procedural scenes are
regenerated and its meshes loaded with them, and a run whose own options contradict them is
refused naming both.  A file without that record (the challenge's, one made elsewhere) is played
with the run's scene options: ``scene=procedural`` keys for its procedural ids, and for its mesh
files the ``up_axis``, ``scale`` and ``floor_height`` of ``scene=mesh`` (the default: y-up, metres).

Every episode plays on the floor level of its start (``multion.sim.floors``); a file's points
near the navigable area are snapped onto it and unplayable episodes skipped, each named
(``multion.sim.episodes.placement``; ``dataset.strict=true`` refuses both).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Optional, Tuple

import multion.sim.mesh_scene  # noqa: F401,E402 - registers scene=mesh (compared and loaded here)
import multion.sim.procedural  # noqa: F401,E402 - registers scene=procedural
from multion.core.build import to_dataclass
from multion.sim.episodes.episode import Episode, EpisodeGeneratorConfig, generate_episodes, resolve_scene_source
from multion.sim.episodes.files import EpisodeFile, load_episode_file
from multion.sim.episodes.placement import place_episode
from multion.sim.floors import base_scene_id, floor_scene, scene_floors
from multion.sim.navigation import NavGrid, NavigationConfig
from multion.sim.procedural import procedural_split
from multion.sim.scene import SCENE_SOURCES, Scene, build_scene_source

#: Navigation keys that change the grid (and so the points a file's episodes may use).
GRID_KEYS = ("cell_size", "agent_radius", "agent_height", "step_height")
#: Most skipped episodes named one by one.
MAX_NAMED_SKIPS = 10


@dataclass
class DatasetConfig:
    """Which episodes an env plays."""

    split: str = "val"
    """Split to generate / read: train, val or test (disjoint scenes)."""
    num_episodes: int = 100
    """Episodes to generate (ignored when reading ``path``)."""
    num_scenes: Optional[int] = None
    """Use only the first scenes of the split (None: all of them)."""
    num_goals: int = 3
    """k of k-ON (1..8; the paper's benchmark is 3-ON)."""
    min_distance: float = 2.0
    """Minimum geodesic distance (m) between consecutive points start -> g1 -> g2 ..."""
    max_distance: float = 20.0
    """Maximum geodesic distance (m) between consecutive points."""
    seed: int = 0
    """Seed of the episode generator (scenes have their own split seeds)."""
    path: Optional[str] = None
    """A MultiON episode file (json.gz) to read instead of generating episodes."""
    scenes_dir: str = "data/scene_datasets"
    """Where the mesh scenes of an episode file are looked for (``<scenes_dir>/<scene_id>``)."""
    snap_distance: float = 0.25
    """A file's start or goal this close (m, floor plane) to the navigable area moves onto it."""
    strict: bool = False
    """Refuse an episode file with a point off the navigable area or an unplayable episode."""
    check_split: bool = True
    """Refuse an episode file whose procedural scenes (``procedural/<split>/...``) are of another
    split than ``split`` (the run would report test or train episodes as ``split``'s)."""


class SceneMismatchError(ValueError):
    """An episode file played with other scene or navigation options than it was made with."""


# -- the options a file is played with -------------------------------------------------------
def _geometry_keys(cfg: Dict[str, Any]) -> Dict[str, Any]:
    """The keys of a scene config that shape its scenes (not its name, path, floor or counts)."""
    return {
        k: v
        for k, v in cfg.items()
        if k not in ("name", "path", "floor") and not (k.startswith("num_") and k.endswith("_scenes"))
    }


def _differs(a: Any, b: Any) -> bool:
    if (
        isinstance(a, (int, float))
        and isinstance(b, (int, float))
        and not isinstance(a, bool)
        and not isinstance(b, bool)
    ):
        return not math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-9)
    return a != b


def _mismatch(recorded: Dict[str, Any], run: Dict[str, Any]) -> List[str]:
    return [k for k in recorded if k in run and _differs(recorded[k], run[k])]


def _run_scene(scene_cfg: Any) -> Dict[str, Any]:
    """The run's scene config, typed once (its keys checked), as the dict a file records."""
    typed = SCENE_SOURCES.typed(scene_cfg or {}, default="procedural", where="scene")
    if typed is None:  # a scene source that takes no config
        return {"name": getattr(scene_cfg, "name", None) or dict(scene_cfg).get("name")}
    return dataclasses.asdict(typed)


def _full(cfg: Dict[str, Any]) -> Dict[str, Any]:
    """A recorded scene config with its kind's defaults filled in (keys a newer version wrote dropped)."""
    name = cfg.get("name", "procedural")
    try:
        cls = SCENE_SOURCES.config_class(name)
    except Exception:  # noqa: BLE001 - a kind this version does not know: compare what is there
        return dict(cfg)
    if cls is None:
        return dict(cfg)
    names = {f.name for f in dataclasses.fields(cls)}
    return {**dataclasses.asdict(cls()), **{k: v for k, v in cfg.items() if k in names}}


def _options(keys: List[str], values: Dict[str, Any], prefix: str) -> str:
    return " ".join(f"{prefix}.{k}={'null' if values[k] is None else values[k]}" for k in keys)


def file_scene_options(ef: EpisodeFile, scene_cfg: Any, nav_cfg: NavigationConfig) -> Tuple[Any, Any]:
    """``(procedural config, mesh options)`` the scenes of episode file ``ef`` are loaded with.

    Raises:
        SceneMismatchError: the file records a scene config of the run's kind (or a navigation
            config) that differs from the run's, naming the keys and both values.
    """
    run = _run_scene(scene_cfg)
    run_name = run.get("name", "procedural")
    procedural = run if run_name == "procedural" else None
    mesh = run if run_name == "mesh" else None
    rec = _full(ef.scene) if ef.scene else None
    if rec:
        rec_name = rec.get("name")
        if rec_name == run_name:
            recorded, current = _geometry_keys(rec), _geometry_keys(run)
            keys = _mismatch(recorded, current)
            if keys:
                first = next((e.scene_id for e in ef.episodes), "?")
                raise SceneMismatchError(
                    f"episode file {ef.path}: scene {first} was generated with {_options(keys, recorded, 'scene')}, "
                    f"this run has {_options(keys, current, 'scene')}; run with the file's values or make the "
                    f"file again with this run's"
                )
        if rec_name == "procedural":
            procedural = rec
        elif rec_name == "mesh":
            mesh = rec
    if ef.navigation:
        nav = dataclasses.asdict(to_dataclass(NavigationConfig, nav_cfg, "navigation"))
        recorded = {k: ef.navigation[k] for k in GRID_KEYS if k in ef.navigation}
        keys = _mismatch(recorded, nav)
        if keys:
            raise SceneMismatchError(
                f"episode file {ef.path} was made with {_options(keys, recorded, 'navigation')}, this run has "
                f"{_options(keys, nav, 'navigation')}: the navigable grid would differ; run with the file's values"
            )
    return procedural, mesh


# -- loading ---------------------------------------------------------------------------------
def file_splits(ef: EpisodeFile) -> Dict[str, List[str]]:
    """Split -> the ids of the episodes of ``ef`` on procedural scenes of that split (mesh scene
    ids name no split)."""
    out: Dict[str, List[str]] = {}
    for ep in ef.episodes:
        split = procedural_split(base_scene_id(ep.scene_id))
        if split is not None:
            out.setdefault(split, []).append(str(ep.episode_id))
    return out


def _check_file_split(ef: EpisodeFile, cfg: DatasetConfig) -> None:
    if not cfg.check_split:
        return
    other = {s: ids for s, ids in file_splits(ef).items() if s != cfg.split}
    if other:
        split, ids = sorted(other.items(), key=lambda kv: -len(kv[1]))[0]
        more = f" and {len(ids) - 1} more" if len(ids) > 1 else ""
        raise ValueError(
            f"episode file {ef.path}: episode {ids[0]!r}{more} plays a {split} scene, but dataset.split={cfg.split}; "
            f"its results would be reported as {cfg.split}'s. Set dataset.split={split}, or dataset.check_split=false "
            "to play it as it is"
        )


def _check_config(cfg: DatasetConfig) -> None:
    if cfg.num_episodes < 1:
        raise ValueError(f"dataset.num_episodes must be >= 1, got {cfg.num_episodes}")
    snap = cfg.snap_distance
    if isinstance(snap, bool) or not isinstance(snap, (int, float)) or not math.isfinite(snap) or snap < 0:
        raise ValueError(f"dataset.snap_distance={snap!r} is invalid; valid: a finite number of metres >= 0")
    if not isinstance(cfg.strict, bool):
        raise ValueError(f"dataset.strict={cfg.strict!r} is invalid; valid: true or false")


class _Floors:
    """The scenes and grids of the (scene, floor level) pairs an env uses, built on demand."""

    def __init__(self, loader: Callable[[str], Scene], nav_cfg: NavigationConfig):
        self.loader, self.nav_cfg = loader, nav_cfg
        self.base: Dict[str, Scene] = {}
        self.scenes: Dict[Tuple[str, int], Scene] = {}
        self.grids: Dict[Tuple[str, int], NavGrid] = {}

    def scene(self, sid: str) -> Scene:
        if sid not in self.base:
            self.base[sid] = self.loader(sid)
        return self.base[sid]

    def grid(self, sid: str, level: int) -> NavGrid:
        key = (sid, level)
        if key not in self.grids:
            base = self.scene(sid)
            same = base.info.get("floor", 0) == level or len(scene_floors(base)) == 1
            self.scenes[key] = base if same else floor_scene(base, level)
            self.grids[key] = NavGrid.from_scene(self.scenes[key], self.nav_cfg)
        return self.grids[key]


def _place_file_episodes(ef: EpisodeFile, cfg: DatasetConfig, floors: _Floors) -> List[Episode]:
    kept: List[Episode] = []
    skipped: List[Tuple[Episode, str]] = []
    moved = points = 0
    max_move = 0.0
    for ep in ef.episodes:
        sid = base_scene_id(ep.scene_id)
        scene = floors.scene(sid)
        p = place_episode(ep, scene_floors(scene), lambda k: floors.grid(sid, k), float(cfg.snap_distance))
        where = f"episode file {ef.path}, episode {ep.episode_id!r} (scene {sid})"
        if p.reason is not None:
            if cfg.strict:
                raise ValueError(f"{where}: {p.reason} (dataset.strict=true)")
            skipped.append((ep, p.reason))
            continue
        if p.moved and cfg.strict:
            raise ValueError(
                f"{where}: {p.moved} point(s) off the navigable area of floor {p.level} by up to {p.max_move:.3f} m; "
                f"dataset.strict=true refuses to move them (dataset.strict=false snaps points within "
                f"dataset.snap_distance={cfg.snap_distance:g} m)"
            )
        points += 1 + ep.num_goals
        moved += p.moved
        max_move = max(max_move, p.max_move)
        kept.append(p.episode)
    if moved:
        print(
            f"episode file {ef.path}: moved {moved} of {points} points (starts and goals) onto the navigable "
            f"area of their floor, by at most {max_move:.2f} m (dataset.snap_distance={cfg.snap_distance:g})"
        )
    for ep, why in skipped[:MAX_NAMED_SKIPS]:
        print(f"episode file {ef.path}: skipped episode {ep.episode_id!r} (scene {base_scene_id(ep.scene_id)}): {why}")
    if len(skipped) > MAX_NAMED_SKIPS:
        print(f"episode file {ef.path}: ... and {len(skipped) - MAX_NAMED_SKIPS} more skipped episodes")
    if skipped and kept:
        print(f"episode file {ef.path}: playing {len(kept)} of {len(ef.episodes)} episodes ({len(skipped)} skipped)")
    if not kept:
        reasons = "; ".join(f"episode {e.episode_id!r}: {why}" for e, why in skipped[:3])
        raise ValueError(
            f"episode file {ef.path}: none of its {len(ef.episodes)} episodes can be played ({reasons}); check "
            f"scene.up_axis, scene.scale and dataset.scenes_dir, or raise dataset.snap_distance"
        )
    return kept


def load_dataset(
    cfg: DatasetConfig,
    scene_cfg: Any = None,
    nav_cfg: Optional[NavigationConfig] = None,
    progress: bool = False,
) -> Tuple[List[Episode], List[Scene], List[NavGrid]]:
    """The episodes of ``cfg`` with the scenes and navigable grids they play on (validated).

    ``scene_cfg`` is the scene source config (``procedural`` by default); an episode file is
    played with the scene options it records, or else with these (module docstring).  One
    scene and grid is returned per (scene, floor level) that an episode uses; an episode's
    ``scene_id`` names its floor (``house.glb#floor1`` above the lowest).

    Raises:
        SceneMismatchError: the file was made with other scene / navigation options.
        ValueError: a bad config, an empty file, an unplayable episode with ``strict``, or a
            file none of whose episodes can be played.
    """
    nav_cfg = nav_cfg or NavigationConfig()
    scene_cfg = scene_cfg if scene_cfg is not None else {"name": "procedural"}
    _check_config(cfg)
    if cfg.path:
        ef = load_episode_file(cfg.path)
        if not ef.episodes:
            raise ValueError(f"episode file {cfg.path} holds no episodes (its 'episodes' list is empty)")
        _check_file_split(ef, cfg)
        procedural, mesh = file_scene_options(ef, scene_cfg, nav_cfg)
        floors = _Floors(lambda sid: resolve_scene_source(sid, cfg.scenes_dir, procedural, mesh), nav_cfg)
        episodes = _place_file_episodes(ef, cfg, floors)
    else:
        source = build_scene_source(scene_cfg)
        gen = EpisodeGeneratorConfig(
            num_goals=cfg.num_goals, min_distance=cfg.min_distance, max_distance=cfg.max_distance, seed=cfg.seed
        )
        episodes = generate_episodes(
            source, cfg.split, cfg.num_episodes, gen, nav_cfg, num_scenes=cfg.num_scenes, progress=progress
        )
        floors = _Floors(source.load, nav_cfg)
        for ep in episodes:  # valid by construction, on the floor the source loads
            level = int(floors.scene(ep.scene_id).info.get("floor", 0))
            floors.grid(ep.scene_id, level)
            ep.scene_id = floors.scenes[(ep.scene_id, level)].scene_id
    used = list(dict.fromkeys((base_scene_id(e.scene_id), e.scene_id) for e in episodes))
    by_id = {s.scene_id: key for key, s in floors.scenes.items()}
    keys = [by_id[sid] for _, sid in used]
    return episodes, [floors.scenes[k] for k in keys], [floors.grids[k] for k in keys]

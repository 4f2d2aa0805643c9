"""Episode datasets as a config: generated k-ON episodes on procedural scenes, or a MultiON
json.gz file whose scenes are regenerated (``procedural/...`` ids) or loaded from ``scenes_dir``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

from multion.sim.scene import build_scene_source
from multion.sim.episodes import (
    Episode,
    EpisodeGeneratorConfig,
    generate_episodes,
    resolve_scene_source,
    validate_episode,
)
from multion.sim.episode_files import load_episodes
from multion.sim.navigation import NavGrid, NavigationConfig
from multion.sim.scene import Scene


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


def load_dataset(
    cfg: DatasetConfig,
    scene_cfg: Any = None,
    nav_cfg: Optional[NavigationConfig] = None,
    progress: bool = False,
) -> Tuple[List[Episode], List[Scene], List[NavGrid]]:
    """The episodes of ``cfg`` with their scenes and navigable grids (validated).

    ``scene_cfg`` is the scene source config (``procedural`` by default); an episode file's
    procedural scene ids are regenerated with it.
    """
    nav_cfg = nav_cfg or NavigationConfig()
    scene_cfg = scene_cfg if scene_cfg is not None else {"name": "procedural"}
    if cfg.num_episodes < 1:
        raise ValueError(f"dataset.num_episodes must be >= 1, got {cfg.num_episodes}")
    if cfg.path:
        episodes = load_episodes(cfg.path)
        from multion.core.registry import config_to_dict

        scene_dict = config_to_dict(scene_cfg)
        proc = scene_dict if scene_dict.get("name") == "procedural" else None
        loader = lambda sid: resolve_scene_source(sid, cfg.scenes_dir, proc)  # noqa: E731
    else:
        source = build_scene_source(scene_cfg)
        gen = EpisodeGeneratorConfig(
            num_goals=cfg.num_goals, min_distance=cfg.min_distance, max_distance=cfg.max_distance, seed=cfg.seed
        )
        episodes = generate_episodes(
            source, cfg.split, cfg.num_episodes, gen, nav_cfg, num_scenes=cfg.num_scenes, progress=progress
        )
        loader = source.load
    scene_ids = list(dict.fromkeys(e.scene_id for e in episodes))
    scenes: Dict[str, Scene] = {}
    grids: Dict[str, NavGrid] = {}
    for sid in scene_ids:
        scenes[sid] = loader(sid)
        grids[sid] = NavGrid.from_scene(scenes[sid], nav_cfg)
    if cfg.path:  # generated episodes are valid by construction; a file is checked
        for ep in episodes:
            lengths = validate_episode(ep, grids[ep.scene_id], nav_cfg)
            if not ep.reference_lengths:
                ep.reference_lengths = list(lengths)
    return episodes, [scenes[s] for s in scene_ids], [grids[s] for s in scene_ids]

"""The CLI commands (each gets its composed Hydra config)."""

from __future__ import annotations

import os
import time

import numpy as np
from omegaconf import DictConfig

from multion.core.build import to_dataclass
from multion.sim.scene import GOAL_CLASSES, GoalObject, build_scene_source


def command_overrides() -> list:
    """The command line's ``key=value`` overrides (empty when not running under Hydra)."""
    try:
        from hydra.core.hydra_config import HydraConfig

        return list(HydraConfig.get().overrides.task)
    except Exception:  # noqa: BLE001 - not running under Hydra
        return []


def overridden_paths() -> list:
    """Dotted config paths the command line set: ``ppo.lr=1e-4`` -> ``ppo.lr``, ``loss/aux=[..]``
    -> ``loss.aux``, ``agent=oracle_map`` -> ``agent``."""
    paths = []
    for o in command_overrides():
        key = o.split("=", 1)[0].lstrip("+~").replace("/", ".")
        if key and not key.startswith("hydra"):
            paths.append(key)
    return paths


def load_checkpoint(key: str, path: str) -> dict:
    """``load_checkpoint_file``, its error naming the config key (``resume=``, ``checkpoint=``)."""
    from multion.train.checkpoint import load_checkpoint_file

    try:
        return load_checkpoint_file(path)
    except (FileNotFoundError, ValueError) as e:
        raise type(e)(f"{key}={path}: {e}") from None


def overridden_keys(prefix: str) -> list:
    """Keys under ``prefix`` that the command line set (``dataset.num_episodes=50`` -> num_episodes)."""
    keys = []
    for path in overridden_paths():
        if path.startswith(prefix + "."):
            keys.append(path[len(prefix) + 1 :].split(".")[0])
    return keys


def render(cfg: DictConfig) -> None:
    """Write a PNG of one scene (RGB, depth, top-down map) and print its statistics."""
    from multion.sim.navigation import NavGrid, NavigationConfig
    from multion.sim.render import RENDERERS
    from multion.sim.simulator import Simulator
    from multion.sim.viz import save_overview

    if not 0 <= cfg.num_objects <= len(GOAL_CLASSES):
        raise SystemExit(f"num_objects={cfg.num_objects} is out of range; valid: 0..{len(GOAL_CLASSES)}")
    nav_cfg = to_dataclass(NavigationConfig, cfg.navigation, "navigation")
    source = build_scene_source(cfg.scene)
    ids = source.scene_ids(cfg.split)
    if not 0 <= cfg.index < len(ids):
        raise SystemExit(f"index={cfg.index} is out of range for split {cfg.split!r}: valid 0..{len(ids) - 1}")
    t0 = time.perf_counter()
    scene = source.load(ids[cfg.index])
    t1 = time.perf_counter()
    grid = NavGrid.from_scene(scene, nav_cfg)
    t2 = time.perf_counter()

    rng = np.random.default_rng(cfg.seed)
    mask = grid.largest_component_mask()
    start = grid.sample_navigable(rng, 1, mask)[0]
    classes = rng.choice(len(GOAL_CLASSES), size=cfg.num_objects, replace=False)
    objects = [GoalObject(int(c), p) for c, p in zip(classes, grid.sample_navigable(rng, cfg.num_objects, mask))]
    heading = float(rng.uniform(-np.pi, np.pi))
    geo = None
    if objects:
        # Face the first goal, so that the picture usually shows one.
        d = objects[0].position - start
        heading = float(np.arctan2(-d[0], -d[2]))
        t3 = time.perf_counter()
        field = grid.geodesic_field(objects[0].position)
        t_geo = time.perf_counter() - t3
        geo = (float(field.lookup(start[None])[0]), float(np.linalg.norm(d)), t_geo)

    sim = Simulator(
        [scene],
        1,
        nav_cfg,
        RENDERERS.typed(cfg.renderer, default="auto", where="renderer"),
        sensors=None,
        navgrids=[grid],
    )
    sim.set_agent(0, 0, start, heading)
    sim.set_objects(0, objects)
    t4 = time.perf_counter()
    out = sim.render()
    t_render = time.perf_counter() - t4
    from multion.sim.floors import base_scene_id, describe_floors, scene_floors

    floors = scene_floors(scene)
    floor = int(scene.info.get("floor", 0))
    on_floor = f", floor {floor} of {len(floors)} at y={scene.floor_height:.2f} m" if len(floors) > 1 else ""
    save_overview(
        cfg.out,
        out.rgb[0],
        out.depth[0],
        grid,
        start,
        heading,
        objects,
        title=f"{base_scene_id(scene.scene_id)}{on_floor}  ({sim.renderer.width}x{sim.renderer.height}, "
        f"HFOV {sim.renderer.hfov:g} deg)",
    )

    nav_area = grid.navigable.sum() * grid.cell_size**2
    print(f"scene        {scene.scene_id}")
    for key, value in scene.info.items():
        if isinstance(value, (int, float, str)):
            print(f"  {key:<18} {value:.1f}" if isinstance(value, float) else f"  {key:<18} {value}")
    print(f"  triangles          {scene.num_faces}")
    if len(floors) > 1:
        print(
            f"  floors             {describe_floors(floors)}; this picture: floor {floor} (pick one with scene.floor=)"
        )
    print(
        f"  navigable area     {nav_area:.1f} m2 on a {grid.navigable.shape[0]}x{grid.navigable.shape[1]} grid"
        f" of {grid.cell_size * 100:g} cm"
    )
    print(f"  largest component  {mask.sum() * grid.cell_size**2:.1f} m2")
    print(
        f"timing       scene {1e3 * (t1 - t0):.0f} ms, nav grid {1e3 * (t2 - t1):.0f} ms,"
        f" render {1e3 * t_render:.1f} ms"
    )
    if geo is not None:
        print(
            f"first goal   {objects[0].name}: geodesic {geo[0]:.2f} m, straight line {geo[1]:.2f} m"
            f" (field {1e3 * geo[2]:.0f} ms)"
        )
    print(f"wrote        {cfg.out}")


def episodes(cfg: DictConfig) -> None:
    """Generate ``cfg.dataset`` episodes, write them as MultiON json.gz, print their statistics."""
    from multion.core.registry import config_to_dict
    from multion.sim.episodes.dataset import DatasetConfig, load_dataset
    from multion.sim.episodes.files import save_episodes
    from multion.sim.navigation import NavigationConfig

    c = config_to_dict(cfg)
    data = to_dataclass(DatasetConfig, c["dataset"], "dataset")
    if data.path:
        raise ValueError(f"dataset.path={data.path!r}: multion episodes generates episodes; drop dataset.path")
    from multion.sim.floors import base_scene_id

    t0 = time.perf_counter()
    nav = to_dataclass(NavigationConfig, c["navigation"], "navigation")
    eps, scenes, _ = load_dataset(data, c["scene"], nav, progress=cfg.progress)
    dt = time.perf_counter() - t0
    save_episodes(cfg.out, eps, scene=c["scene"], navigation=nav)  # the file records what made it
    legs = np.array([leg for e in eps for leg in (e.reference_lengths or [])], dtype=float)
    num_scenes = len({base_scene_id(s.scene_id) for s in scenes})
    print(
        f"{len(eps)} {data.num_goals}-ON episodes of split {data.split!r} on {num_scenes} scenes "
        f"in {dt:.1f} s ({1e3 * dt / max(len(eps), 1):.0f} ms per episode)"
    )
    if legs.size:
        print(f"geodesic leg length: mean {legs.mean():.2f} m, min {legs.min():.2f} m, max {legs.max():.2f} m")
    print(f"wrote {cfg.out}  (use it with: multion eval dataset.path={cfg.out} dataset.split={data.split})")


def video(cfg: DictConfig) -> None:
    """Write a video (and a PNG strip) of one episode played by a checkpoint."""
    from multion.experiments.video import record, write_strip, write_video

    if os.path.splitext(cfg.out)[1].lower() not in (".gif", ".mp4"):
        raise ValueError(f"out={cfg.out}: the video must end in .gif or .mp4")
    from multion.train.lesions import parse_lesion

    parse_lesion(cfg.lesion)  # an unknown lesion is named before the episode is built
    load_checkpoint("checkpoint", cfg.checkpoint)  # a missing / unsafe file named with its key
    t0 = time.perf_counter()
    rec = record(cfg.checkpoint, cfg)
    frames = rec["frames"]
    write_video(cfg.out, frames, int(cfg.fps))
    metrics = ", ".join(f"{k} {v:.2f}" for k, v in rec["metrics"].items())
    print(
        f"episode {rec['episode_id']} of split {cfg.split!r}: {len(frames)} steps, reward {rec['reward']:.2f}"
        + (f"; {metrics}" if metrics else " (stopped before the end)")
    )
    print(f"wrote {cfg.out} ({len(frames)} frames, {time.perf_counter() - t0:.1f} s)")
    if cfg.strip:
        steps = (
            list(cfg.strip_steps)
            if cfg.strip_steps
            else np.linspace(0, len(frames) - 1, 5).round().astype(int).tolist()
        )
        chosen = write_strip(cfg.strip, frames, steps)
        print(f"wrote {cfg.strip} (steps {chosen})")

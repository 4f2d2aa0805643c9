"""The CLI commands (each gets its composed Hydra config)."""

from __future__ import annotations

import time

import numpy as np
from omegaconf import DictConfig

from multion.core.build import build_scene_source, to_dataclass
from multion.sim.scene import GOAL_CLASSES, GoalObject


def render(cfg: DictConfig) -> None:
    """Write a PNG of one scene (RGB, depth, top-down map) and print its statistics."""
    from multion.sim.navigation import NavGrid, NavigationConfig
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

    sim = Simulator([scene], 1, nav_cfg, cfg.renderer, sensors=None, navgrids=[grid])
    sim.set_agent(0, 0, start, heading)
    sim.set_objects(0, objects)
    t4 = time.perf_counter()
    out = sim.render()
    t_render = time.perf_counter() - t4
    save_overview(
        cfg.out, out.rgb[0], out.depth[0], grid, start, heading, objects,
        title=f"{scene.scene_id}  ({sim.renderer.width}x{sim.renderer.height}, HFOV {sim.renderer.hfov:g} deg)",
    )

    nav_area = grid.navigable.sum() * grid.cell_size**2
    print(f"scene        {scene.scene_id}")
    for key, value in scene.info.items():
        if isinstance(value, (int, float, str)):
            print(f"  {key:<18} {value:.1f}" if isinstance(value, float) else f"  {key:<18} {value}")
    print(f"  triangles          {scene.num_faces}")
    print(f"  navigable area     {nav_area:.1f} m2 on a {grid.navigable.shape[0]}x{grid.navigable.shape[1]} grid of {grid.cell_size * 100:g} cm")
    print(f"  largest component  {mask.sum() * grid.cell_size**2:.1f} m2")
    print(f"timing       scene {1e3 * (t1 - t0):.0f} ms, nav grid {1e3 * (t2 - t1):.0f} ms, render {1e3 * t_render:.1f} ms")
    if geo is not None:
        print(f"first goal   {objects[0].name}: geodesic {geo[0]:.2f} m, straight line {geo[1]:.2f} m (field {1e3 * geo[2]:.0f} ms)")
    print(f"wrote        {cfg.out}")


def evaluate(cfg: DictConfig) -> None:
    """Run ``cfg.agent`` over ``cfg.dataset.num_episodes`` episodes; print the table, write JSON."""
    from multion.agents import AGENTS
    from multion.core.build import build_plugin
    from multion.core.evaluate import evaluate as run_eval
    from multion.core.evaluate import format_table, summarize, write_json
    from multion.core.registry import config_to_dict
    from multion.sim.env import make_vector_env

    agent = build_plugin(AGENTS, cfg.agent, seed=cfg.seed)
    t0 = time.perf_counter()
    env = make_vector_env(cfg, progress=cfg.progress)
    t1 = time.perf_counter()
    rows = run_eval(env, agent, cfg.dataset.num_episodes, seed=cfg.seed, progress=cfg.progress)
    t2 = time.perf_counter()
    summary = summarize(rows)
    name = cfg.agent.name
    print(f"\n{len(rows)} {cfg.dataset.num_goals}-ON episodes of split {cfg.dataset.split!r} "
          f"({len(env.sim.scenes)} scenes), agent {name}, seed {cfg.seed}")
    print(format_table({name: summary}))
    steps = sum(r["episode_length"] for r in rows)
    print(f"setup {t1 - t0:.1f} s, {steps} steps in {t2 - t1:.1f} s ({steps / max(t2 - t1, 1e-9):.0f} env-steps/s)")
    write_json(cfg.out, {"agent": name, "config": config_to_dict(cfg), "summary": summary, "episodes": rows})
    print(f"wrote {cfg.out}")

"""Throughput of the batched world: raw open3d ``cast_rays`` vs ``render()`` vs a full world step.

For each image size it builds one default procedural house, a ``Simulator`` with N agents
(3 goal cylinders each) and the rgb / depth / semantic / gps / compass sensors, and measures

* raw:    ``cast_rays`` alone on the rays of the current poses (``build_rays`` + ``cast``),
* render: ``Renderer.render`` (rays, cast, colour / depth / goal semantics),
* full:   one world step, ``Simulator.step`` (random actions 1..3) + ``observe``,

interleaved (every repetition runs all three, in a rotating order) so that the noise of a
shared machine hits them alike; it reports medians.  ``full / raw`` is the full step's rate
as a fraction of the raw cast rate (the project's target: >= 0.75 at 128x128, 16 agents).

With ``--task`` it also measures the full Multi-ON step (issue 3): a ``MultiONVectorEnv`` of
the same number of envs on one default house, 3-ON episodes, every sensor an agent of the paper
uses (rgb, depth, target_class, previous_action, gps, compass, oracle_map, oracle_ego_map and the
three auxiliary labels; the seen mask and labels on), interleaved with the world-only step of the
same simulator (``sim.step`` + ``sim.observe``); ``task overhead`` is how much longer the Multi-ON
step takes.  It also times one episode reset with the geodesic-field cache cleared (fields for
all 3 goals, seen mask, first view).

With ``--renderers open3d heightmap`` it compares renderers on the same house and poses: for
each size, the world step (as ``full``) and the full Multi-ON step (as ``--task``) of every
renderer, all interleaved in one loop, and each one's rate as a multiple of the first renderer's.
``raw`` exists only for open3d (the heightmap renderer has no separate cast).

Usage::

    python benchmarks/sim_throughput.py --envs 16 --sizes 64 128 256 --steps 50 --seed 0
    python benchmarks/sim_throughput.py --backends numba numpy   # the numpy reference too
    python benchmarks/sim_throughput.py --sizes 64 --task        # + the Multi-ON task step
    python benchmarks/sim_throughput.py --renderers open3d heightmap   # renderers side by side
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Callable, Dict, List

import numpy as np

from multion.sim.navigation import NavigationConfig
from multion.sim.procedural import ProceduralSceneConfig, ProceduralSceneSource
from multion.sim.render import RENDERERS
from multion.sim.scene import GOAL_CLASSES, GoalObject
from multion.sim.simulator import Simulator

SENSORS = ["rgb", "depth", "semantic", "gps", "compass"]
GOALS_PER_ENV = 3


def build_sim(scene, navgrid, num_envs: int, size: int, backend: str, seed: int, renderer: str = "open3d") -> Simulator:
    rcfg = {"name": renderer, "width": size, "height": size}
    if renderer == "open3d":
        rcfg["backend"] = backend
    sim = Simulator(
        [scene],
        num_envs,
        navigation=NavigationConfig(),
        renderer=RENDERERS.typed(rcfg),
        sensors={name: {"name": name} for name in SENSORS},
        navgrids=[navgrid] if navgrid is not None else None,
    )
    rng = np.random.default_rng(seed)
    grid = sim.navgrids[0]
    mask = grid.largest_component_mask()
    starts = grid.sample_navigable(rng, num_envs, mask=mask)
    for env in range(num_envs):
        sim.set_agent(env, 0, starts[env], float(rng.uniform(-np.pi, np.pi)))
        where = grid.sample_navigable(rng, GOALS_PER_ENV, mask=mask)
        classes = rng.choice(len(GOAL_CLASSES), GOALS_PER_ENV, replace=False)
        sim.set_objects(env, [GoalObject(int(c), p) for c, p in zip(classes, where)])
    return sim


def measure(sim: Simulator, steps: int, seed: int) -> Dict[str, float]:
    """Median seconds per call of raw cast / render / full step, interleaved over ``steps``."""
    rng = np.random.default_rng(seed + 1)
    r = sim.renderer
    n = sim.num_envs

    def raw() -> None:
        r.cast(rays)

    def render() -> None:
        sim.render()

    def full() -> None:
        sim.step(rng.integers(1, 4, n))
        sim.observe()

    jobs = {"raw": raw, "render": render, "full": full}
    order = list(jobs)
    times: Dict[str, List[float]] = {k: [] for k in jobs}
    # warm-up: JIT / caches / open3d's thread pool
    rays = r.build_rays(sim.scene_index, sim.positions, sim.headings)
    for f in jobs.values():
        f()
    for it in range(steps):
        rays = r.build_rays(sim.scene_index, sim.positions, sim.headings)  # the current poses
        k = it % len(order)
        for name in order[k:] + order[:k]:  # rotate who goes first
            t0 = time.perf_counter()
            jobs[name]()
            times[name].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


TASK_SENSORS = [
    "rgb",
    "depth",
    "target_class",
    "previous_action",
    "gps",
    "compass",
    "oracle_map",
    "oracle_ego_map",
    "observed_label",
    "direction_label",
    "distance_label",
]


def build_task_env(num_envs: int, size: int, seed: int, renderer: str = "open3d"):
    from multion.sim.envs.env import make_vector_env

    cfg = {
        "scene": {"name": "procedural", "num_val_scenes": 1},
        "renderer": {"name": renderer, "width": size, "height": size},
        "sensors": {k: {"name": k} for k in TASK_SENSORS},
        "metrics": {k: {"name": k} for k in ["success", "progress", "spl", "ppl"]},
        "dataset": {"split": "val", "num_episodes": num_envs, "num_goals": GOALS_PER_ENV, "seed": seed},
        "task": {"max_steps": 10**6},
    }
    return make_vector_env(cfg, num_envs=num_envs)


def task_jobs(env, seed: int) -> Dict[str, Callable[[], None]]:
    """The world-only step and the Multi-ON step of ``env`` (after a reset), as timing jobs."""
    rng = np.random.default_rng(seed + 2)
    sim, n = env.sim, env.num_envs
    env.reset(seed=seed)

    from multion.sim.sensors import SensorInput

    world_sensors = {k: sim.sensors[k] for k in ("rgb", "depth", "gps", "compass")}

    def world() -> None:  # motion + collisions + render + the world's sensors, no task
        sim.step(rng.integers(1, 4, n))
        inp = SensorInput(
            render=sim.render(),
            positions=sim.positions,
            headings=sim.headings,
            start_positions=sim.start_positions,
            start_headings=sim.start_headings,
        )
        for sensor in world_sensors.values():
            sensor.get(inp)

    def task() -> None:
        env.step(rng.integers(1, 4, n))  # FORWARD / LEFT / RIGHT: no FOUND, no episode end

    return {"world": world, "task": task}


def interleaved(jobs: Dict[str, Callable[[], None]], steps: int) -> Dict[str, float]:
    """Median seconds per call of each job, over ``steps`` repetitions in a rotating order
    (so that the noise of a shared machine hits them alike), after one warm-up call each."""
    names = list(jobs)
    times: Dict[str, List[float]] = {k: [] for k in names}
    for f in jobs.values():
        f()
    for it in range(steps):
        k = it % len(names)
        for name in names[k:] + names[:k]:
            t0 = time.perf_counter()
            jobs[name]()
            times[name].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def measure_task(env, steps: int, seed: int) -> Dict[str, float]:
    """Median seconds of the world-only step vs the Multi-ON step (interleaved), and of a reset."""
    out = interleaved(task_jobs(env, seed), steps)
    resets = []
    for i in range(min(env.num_envs, 8)):
        env.task._cache.clear()
        t0 = time.perf_counter()
        env.task.reset_env(i, env.task.episodes[i])
        resets.append(time.perf_counter() - t0)
    out["reset"] = statistics.median(resets)
    return out


def thread_info() -> str:
    import numba
    import open3d  # noqa: F401  (its ray casting uses all cores: num_threads=0)

    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        affinity = os.cpu_count()
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet
        layer = "n/a"
    return (
        f"cores: os.cpu_count()={os.cpu_count()}, usable (affinity)={affinity}; "
        f"open3d cast_rays threads: all cores (num_threads=0); "
        f"numba threads: {numba.get_num_threads()} (layer {layer}); "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '<unset>')}"
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--steps", type=int, default=50, help="interleaved repetitions per size")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--backends",
        nargs="+",
        default=["numba"],
        choices=["numba", "numpy"],
        help="renderer post-processing backends to measure (each against its own raw cast)",
    )
    ap.add_argument("--task", action="store_true", help="also measure the Multi-ON task step and reset")
    ap.add_argument(
        "--renderers",
        nargs="+",
        default=None,
        choices=["open3d", "heightmap"],
        help="compare these renderers' world and Multi-ON steps (ratios to the first)",
    )
    args = ap.parse_args(argv)
    if args.renderers:
        compare_renderers(args)
        return

    source = ProceduralSceneSource(ProceduralSceneConfig())
    scene_id = source.scene_ids("val")[0]
    scene = source.load(scene_id)
    print(
        f"scene {scene_id}: {scene.num_faces} triangles; {args.envs} envs, {GOALS_PER_ENV} goals each, "
        f"{args.steps} interleaved repetitions per size (medians)"
    )

    rows = []
    navgrid = None
    for size in args.sizes:
        for backend in args.backends:
            sim = build_sim(scene, navgrid, args.envs, size, backend, args.seed)
            navgrid = sim.navgrids[0]
            t = measure(sim, args.steps, args.seed)
            n = args.envs
            rows.append(
                (
                    size,
                    backend,
                    n / t["raw"],
                    n / t["render"],
                    n / t["full"],
                    t["raw"] / t["full"],
                    t["raw"] / t["render"],
                )
            )
            print(
                f"  {size}x{size} [{backend}]: raw {t['raw'] * 1e3:.2f} ms, render {t['render'] * 1e3:.2f} ms, "
                f"full step {t['full'] * 1e3:.2f} ms",
                flush=True,
            )

    print()
    print(thread_info())
    print()
    print(
        "| size | backend | raw cast_rays frames/s | render() frames/s | full step env-steps/s"
        " | full / raw | render / raw |"
    )
    print("|---|---|---:|---:|---:|---:|---:|")
    for size, backend, raw, ren, full, ratio, rratio in rows:
        print(f"| {size}x{size} | {backend} | {raw:,.0f} | {ren:,.0f} | {full:,.0f} | {ratio:.2f} | {rratio:.2f} |")

    if args.task:
        print()
        print(f"Multi-ON step: {args.envs} envs, 3-ON, sensors {','.join(TASK_SENSORS)}")
        print("| size | world step env-steps/s | Multi-ON step env-steps/s | task overhead | reset (3 fields) ms |")
        print("|---|---:|---:|---:|---:|")
        for size in args.sizes:
            env = build_task_env(args.envs, size, args.seed)
            t = measure_task(env, args.steps, args.seed)
            n = args.envs
            print(
                f"| {size}x{size} | {n / t['world']:,.0f} | {n / t['task']:,.0f} | "
                f"{100 * (t['task'] / t['world'] - 1):+.0f} % | {1e3 * t['reset']:.0f} |",
                flush=True,
            )


def compare_renderers(args) -> None:
    """World step and Multi-ON step of each of ``args.renderers``, interleaved per size."""
    source = ProceduralSceneSource(ProceduralSceneConfig())
    scene = source.load(source.scene_ids("val")[0])
    names = list(dict.fromkeys(args.renderers))
    n = args.envs
    print(
        f"scene {scene.scene_id}: {scene.num_faces} triangles, {len(scene.boxes)} boxes; {n} envs; renderers "
        f"{', '.join(names)}; {args.steps} interleaved repetitions per size (medians)"
    )
    rows = []
    navgrid = None
    for size in args.sizes:
        jobs: Dict[str, Callable[[], None]] = {}
        for name in names:
            sim = build_sim(scene, navgrid, n, size, "numba", args.seed, renderer=name)
            navgrid = sim.navgrids[0]
            rng = np.random.default_rng(args.seed + 1)  # the same actions for every renderer

            def full(sim=sim, rng=rng) -> None:
                sim.step(rng.integers(1, 4, n))
                sim.observe()

            jobs[f"{name}/world"] = full
            for key, job in task_jobs(build_task_env(n, size, args.seed, renderer=name), args.seed).items():
                jobs[f"{name}/{key}"] = job
        t = interleaved(jobs, args.steps)
        base = names[0]
        for name in names:
            rows.append(
                (
                    size,
                    name,
                    n / t[f"{name}/world"],
                    n / t[f"{name}/task"],
                    t[f"{base}/world"] / t[f"{name}/world"],
                    t[f"{base}/task"] / t[f"{name}/task"],
                )
            )
        print("  " + ", ".join(f"{k} {v * 1e3:.2f} ms" for k, v in t.items()), flush=True)
    print()
    print(thread_info())
    print()
    print(
        "world step = Simulator.step + observe (rgb, depth, semantic, gps, compass, 3 goals each); Multi-ON step ="
        " MultiONVectorEnv.step, 3-ON, every sensor of the paper's agents"
    )
    print(
        f"| size | renderer | world step env-steps/s | Multi-ON step env-steps/s | world / {names[0]} "
        f"| Multi-ON / {names[0]} |"
    )
    print("|---|---|---:|---:|---:|---:|")
    for size, name, world, task, rw, rt in rows:
        print(f"| {size}x{size} | {name} | {world:,.0f} | {task:,.0f} | {rw:.2f} | {rt:.2f} |")


if __name__ == "__main__":
    main()

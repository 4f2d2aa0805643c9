"""Training env-steps/s with 1 and 2 data-parallel ranks (torchrun, gloo) in one run.

    python benchmarks/distributed_scaling.py                 # no_map, 64x64, 16 envs in all
    python benchmarks/distributed_scaling.py --agent proj_neural_map --updates 4

Configurations, each the trainer's own loop (rollout + PPO update + gradient all-reduce),
timed over ``--updates`` updates after one warm-up update:
  1 rank  x 16 envs, all cores to torch and the renderer (the single-process baseline);
  2 ranks x  8 envs, the cores split between them (what ``torchrun --nproc_per_node=2`` does);
  1 rank  x  8 envs on half the cores (one rank alone: the ideal for the 2-rank row).
The ratio of the 2-rank row to the baseline is the speed-up data parallelism gives on this
machine; the printout names the cores it used.  Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def worker(args) -> None:
    """One rank: build the trainer, one warm-up update, then time ``args.updates`` updates."""
    from hydra import compose, initialize_config_module

    from multion.cli.main import load_plugins
    from multion.train.trainer import Trainer

    load_plugins()
    overrides = [
        f"agent={args.agent}",
        f"num_envs={args.envs}",
        f"renderer.width={args.size}",
        f"renderer.height={args.size}",
        "tracking=none",
        "eval_episodes=0",
        "progress=false",
        f"threads={args.threads}",
        f"renderer.num_threads={args.threads}",
        f"total_steps={10**9}",
        f"seed={args.seed}",
        f"dataset.num_episodes={args.episodes}",
        "ppo.num_steps=64",
        "ppo.num_minibatches=2",
    ]
    with initialize_config_module("multion.configs", version_base=None):
        cfg = compose("train", overrides=overrides)
    trainer = Trainer(cfg)
    obs, _ = trainer.env.reset(seed=trainer.rank_seed)
    trainer.storage.set_first(obs)

    def one_update() -> None:
        trainer.collect_rollout()
        trainer.update_policy(0.2)

    one_update()  # warm-up: numba, allocator, first episodes
    trainer.dist.barrier()
    t0 = time.perf_counter()
    for _ in range(args.updates):
        one_update()
    (dt,) = trainer.dist.max(time.perf_counter() - t0)
    if trainer.is_main:
        Path(args.out).write_text(
            json.dumps(
                {
                    "ranks": trainer.dist.world_size,
                    "envs_per_rank": args.envs,
                    "threads": args.threads,
                    "steps": args.updates * trainer.steps_per_update,
                    "seconds": dt,
                    "fps": args.updates * trainer.steps_per_update / dt,
                }
            )
        )
    trainer.env.close()
    trainer.dist.close()


def run(ranks: int, envs: int, threads: int, args, out: Path) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        f"--nproc_per_node={ranks}",
        "--standalone",
        __file__,
        "--worker",
        f"--agent={args.agent}",
        f"--envs={envs}",
        f"--threads={threads}",
        f"--size={args.size}",
        f"--updates={args.updates}",
        f"--episodes={args.episodes}",
        f"--seed={args.seed}",
        f"--out={out}",
    ]
    env = dict(
        os.environ,
        OMP_NUM_THREADS=str(threads),
        MULTION_PLUGINS="",
        PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    )
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{ranks}-rank run failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return json.loads(out.read_text())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agent", default="no_map")
    p.add_argument("--total-envs", type=int, default=16)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--updates", type=int, default=6)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cores", type=int, default=os.cpu_count() or 1, help="cores to use in all")
    # worker mode (run by torchrun)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--envs", type=int, default=8, help=argparse.SUPPRESS)
    p.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--out", default="", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        worker(args)
        return
    half = max(1, args.cores // 2)
    print(
        f"{args.agent}, {args.size}x{args.size}, {args.total_envs} envs in all, {args.cores} cores "
        f"(this machine has {os.cpu_count()}), {args.updates} timed updates of 64 steps"
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, ranks, envs, threads in [
            ("1 rank", 1, args.total_envs, args.cores),
            ("2 ranks", 2, args.total_envs // 2, half),
            ("1 rank, half", 1, args.total_envs // 2, half),
        ]:
            r = run(ranks, envs, threads, args, Path(tmp) / f"{ranks}_{envs}.json")
            rows.append((label, r))
            print(f"  {label:<13} {ranks} x {envs:>2} envs, {threads} thread(s) per rank: {r['fps']:8.1f} env-steps/s")
    base, two, alone = rows[0][1]["fps"], rows[1][1]["fps"], rows[2][1]["fps"]
    print(
        f"2 ranks / 1 rank: {two / base:.2f}x; 2 ranks / (2 x one rank alone on half the cores): "
        f"{two / (2 * alone):.2f} (1.00 = perfect scaling)"
    )


if __name__ == "__main__":
    main()

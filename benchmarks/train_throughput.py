"""Training throughput per agent: where a PPO update's time goes, next to the env-only rate.

For each agent it builds the ``multion train`` experiment (the default train config, all
eleven sensors, ``tracking=none``) at the given resolution and number of envs, runs one
warm-up update, then ``--reps`` repetitions of, interleaved:

* env:      the vectorised env alone, ``env.step`` with random FORWARD / LEFT / RIGHT actions
            (the simulator benchmark's "full step" plus the task's sensors, no policy);
* act:      the policy alone, ``policy.act`` on the observations of the last rollout
            (no env, no gradient);
* rollout:  ``Trainer.collect_rollout`` (env + act + storage, what the agent does in training);
* update:   ``Trainer.update_policy`` (epochs x minibatches of recurrent PPO + aux losses);
* e2e:      ``rollout + update`` per training iteration.

An untrained policy calls FOUND on a quarter of its steps, so its episodes last about 4 steps,
which a trained agent's do not (30-150 steps in 1-ON): the GRU's cost over a rollout depends on
where its episodes end. ``--found-bias -2.8`` (the default) lowers the FOUND logit so that the
policy calls it on about 2 % of its steps, and the episodes last about as long as in training
(``0``: the untrained policy as it is).

All rates are env steps per second (medians over the reps), measured in the same process one
after the other, so the ratios (rollout / env, e2e / env) are what to compare across machines.

**The roofline.** Each agent's network work is counted with torch's FLOP counter
(``torch.utils.flop_counter.FlopCounterMode``: matmuls and convolutions, forward and backward) over
one ``act`` pass of the rollout and over one whole ``update_policy`` (every epoch and minibatch,
with the clip factors' extra backward passes), and divided by the samples they processed: act
MFLOP per env step, update MFLOP per sample (an env step is ``ppo.epochs`` samples of the update).
The machine's roofline is the best rate of a square matmul at the same threads and precision
(``torch.mm`` of 512-2048 square matrices, in bf16 under ``precision=bf16``), measured in the same
run. Each phase's achieved GFLOP/s is its FLOPs per env step times its rate; ``% roof`` is that
over the roofline. What the counter does not see (the numba map kernels, the env, gathers,
copies, element-wise ops) costs time but adds no FLOPs: a low fraction says the phase is bound by
that work, not by the network. ``--profile`` prints each phase's ten most expensive torch ops.

Each agent runs once per precision (``--precisions fp32 bf16``: the conv encoders' ``precision``),
GRU implementation (``--gru-impls unrolled packed``: ``gru_impl``, how the update runs the GRU) and
number of minibatches (``--minibatches 4 2``: sequences per minibatch = envs / minibatches), and
once per renderer (``--renderers``); ProjNeuralMap also once per map update
(``--map-updates fused fast reference``: the writes and crops in one autograd node, the writes in one, or
step by step) and projection grid (``--projection-grids 32 0``: points per frame, 0 = f_o's own
feature grid, 4 x 4 at 64 x 64), so that a configuration's cost is a ratio within one run.

Usage::

    python benchmarks/train_throughput.py                       # 4 agents, 64x64, 16 envs
    python benchmarks/train_throughput.py --agents no_map --size 128 --threads 2 --reps 5
    python benchmarks/train_throughput.py --agents no_map --threads 1 --precisions fp32 bf16 \
        --gru-impls packed unrolled --minibatches 4 2
    python benchmarks/train_throughput.py --agents no_map proj_neural_map --renderers open3d heightmap \
        --map-updates fast reference --projection-grids 32 0
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time
from typing import Dict, List

import numpy as np
import torch

AGENTS = ["no_map", "proj_neural_map", "oracle_map", "oracle_ego_map"]


def build_trainer(agent: str, args, extra=()) -> "object":
    from hydra import compose, initialize_config_module

    from multion.cli.main import load_plugins
    from multion.train.trainer import Trainer

    load_plugins()
    overrides = [
        f"agent={agent}",
        f"num_envs={args.envs}",
        f"renderer.width={args.size}",
        f"renderer.height={args.size}",
        f"ppo.num_steps={args.steps}",
        f"ppo.epochs={args.epochs}",
        "tracking=none",
        "eval_episodes=0",
        "progress=false",
        f"threads={args.threads}",
        f"renderer.num_threads={args.threads}",
        f"total_steps={10**9}",
        f"seed={args.seed}",
        f"dataset.num_episodes={args.episodes}",
        # the per-loss gradient norms (every ppo.diagnostics_every updates) are not what is timed
        "ppo.diagnostics_every=0",
        *extra,
    ]
    with initialize_config_module("multion.configs", version_base=None):
        cfg = compose("train", overrides=overrides)
    return Trainer(cfg)


def time_env(trainer, steps: int, rng: np.random.Generator) -> float:
    env = trainer.env
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(rng.integers(1, 4, size=env.num_envs))
    return steps * env.num_envs / (time.perf_counter() - t0)


@torch.no_grad()
def time_act(trainer) -> float:
    st, agent = trainer.storage, trainer.agent
    agent.eval()
    T = st.num_steps
    state = agent.initial_state(trainer.num_envs, trainer.device)
    t0 = time.perf_counter()
    for t in range(T):
        _, _, _, state = agent.act({k: v[t] for k, v in st.obs.items()}, state, st.episode_start[t])
    return T * trainer.num_envs / (time.perf_counter() - t0)


def matmul_roofline(dtype: torch.dtype, sizes=(512, 1024, 2048), reps: int = 5) -> float:
    """The best GFLOP/s of a square ``torch.mm`` at the current threads, in ``dtype``."""
    best = 0.0
    for n in sizes:
        a = torch.randn(n, n).to(dtype)
        b = torch.randn(n, n).to(dtype)
        torch.mm(a, b)  # warm-up (oneDNN / BLAS kernels, page faults)
        for _ in range(reps):
            t0 = time.perf_counter()
            torch.mm(a, b)
            best = max(best, 2 * n**3 / (time.perf_counter() - t0) / 1e9)
    return best


def count_flops(fn) -> float:
    """FLOPs of the matmuls and convolutions that ``fn()`` runs (forward and backward)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return float(counter.get_total_flops())


def profile_phase(name: str, fn, rows: int = 10) -> str:
    """The table of the ``rows`` torch ops of ``fn()`` with the most self CPU time."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        fn()
    table = prof.key_averages(group_by_input_shape=True).table(
        sort_by="self_cpu_time_total", row_limit=rows, max_name_column_width=40, max_shapes_column_width=100
    )
    return f"# profile of {name}\n{table}"


def bench_agent(agent: str, args, extra=()) -> Dict[str, float]:
    trainer = build_trainer(agent, args, extra)
    with torch.no_grad():  # episodes as long as in training (the module docstring)
        trainer.agent.actor.bias[0] += args.found_bias
    obs, _ = trainer.env.reset(seed=args.seed)
    trainer.storage.set_first(obs, torch.ones(trainer.num_envs, dtype=torch.bool))
    rng = np.random.default_rng(args.seed)
    n = trainer.steps_per_update
    clip = trainer.rl_loss.cfg.clip
    trainer.collect_rollout()  # warm-up (numba, allocator, first episodes)
    trainer.update_policy(clip)
    rates: Dict[str, List[float]] = {"env": [], "act": [], "rollout": [], "update": [], "e2e": []}
    for _ in range(args.reps):
        rates["env"].append(time_env(trainer, args.steps, rng))
        # The env was stepped outside the trainer: restart its episodes so the rollout is consistent.
        obs, _ = trainer.env.reset()
        trainer.storage.set_first(obs, torch.ones(trainer.num_envs, dtype=torch.bool))
        r = trainer.collect_rollout()["rollout_time"]
        rates["act"].append(time_act(trainer))
        u = trainer.update_policy(clip)["update_time"]
        rates["rollout"].append(n / r)
        rates["update"].append(n / u)
        rates["e2e"].append(n / (r + u))
    out = {k: statistics.median(v) for k, v in rates.items()}
    # FLOPs per env step of acting and of the update (an env step is ppo.epochs update samples)
    out["act_flops"] = count_flops(lambda: time_act(trainer)) / n
    trainer.collect_rollout()  # an update consumes its rollout's advantages
    out["update_flops"] = count_flops(lambda: trainer.update_policy(clip)) / n
    out["profiles"] = []
    if args.profile:
        label = f"{agent} {' '.join(extra)}"
        out["profiles"] = [
            profile_phase(f"act, {label}", lambda: time_act(trainer)),
            profile_phase(f"update, {label}", lambda: (trainer.collect_rollout(), trainer.update_policy(clip))),
        ]
    out["params"] = sum(p.numel() for p in trainer.agent.parameters())
    out["precision"] = trainer.precision.name
    out["gru_impl"] = trainer.agent.gru_impl
    trainer.env.close()
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", nargs="+", default=AGENTS)
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--steps", type=int, default=128, help="rollout length (ppo.num_steps)")
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument(
        "--minibatches",
        type=int,
        nargs="+",
        default=[4],
        help="ppo.num_minibatches values to compare (sequences per minibatch: envs / this)",
    )
    p.add_argument(
        "--precisions",
        nargs="+",
        default=["auto"],
        choices=["auto", "fp32", "bf16"],
        help="precision values to compare (the conv encoders')",
    )
    p.add_argument(
        "--gru-impls",
        nargs="+",
        default=["auto"],
        choices=["auto", "unrolled", "packed", "spans"],
        help="gru_impl values to compare (spans: one torch.nn.GRU call per span between resets, "
        "nets.gru_spans, an older reference)",
    )
    p.add_argument(
        "--found-bias",
        type=float,
        default=-2.8,
        help="added to the untrained policy's FOUND logit (episodes as long as in training; 0: none)",
    )
    p.add_argument("--episodes", type=int, default=50, help="train episodes to generate")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--renderers", nargs="+", default=["auto"], help="renderer= values to compare")
    p.add_argument(
        "--map-updates",
        nargs="+",
        default=["fused"],
        choices=["fused", "fast", "reference"],
        help="ProjNeuralMap's agent.map_update values to compare",
    )
    p.add_argument(
        "--projection-grids",
        nargs="+",
        type=int,
        default=[32],
        help="ProjNeuralMap's agent.projection_grid values to compare (0: f_o's grid)",
    )
    p.add_argument(
        "--set",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="config overrides for every row (e.g. preset=learn_2on agent.crop_size=25)",
    )
    p.add_argument("--profile", action="store_true", help="print each phase's ten most expensive torch ops")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    from multion.core.precision import BF16_CPU_FLAGS, cpu_flags

    sets = " ".join(args.set) + "; " if args.set else ""
    flags = [f for f in (*BF16_CPU_FLAGS, "avx512f") if f in cpu_flags()]
    print(
        f"# {sets}{args.envs} envs, {args.size}x{args.size}, rollout {args.steps}, {args.epochs} epochs, "
        f"{args.threads} threads, FOUND bias {args.found_bias:g}, median of {args.reps} reps; env steps/s; "
        f"CPU flags: {' '.join(flags) or 'none of ' + ', '.join(BF16_CPU_FLAGS)}; torch {torch.__version__}"
    )
    print(
        "| agent | renderer | map update | grid | precision | GRU | minibatches | params | env | act | rollout "
        "| update | end-to-end | rollout/env | e2e/env | act MFLOP | act GFLOP/s | act % roof "
        "| update MFLOP | update GFLOP/s | update % roof |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    from multion.agents import nets

    rooflines: Dict[str, float] = {}  # GFLOP/s per resolved precision, measured when first needed
    profiles: List[str] = []

    packed = nets.RecurrentActorCritic._run_gru
    for agent in args.agents:
        variants = [("-", "-", [])]
        if agent == "proj_neural_map":
            variants = [
                (u, g, [f"agent.map_update={u}", f"agent.projection_grid={g}"])
                for u in args.map_updates
                for g in args.projection_grids
            ]
        for renderer, (update, grid, extra), precision, impl, mbs in itertools.product(
            args.renderers, variants, args.precisions, args.gru_impls, args.minibatches
        ):
            nets.RecurrentActorCritic._run_gru = (
                packed if impl != "spans" else lambda self, x, h, s: nets.gru_spans(self.gru, x, h, s)
            )
            r = bench_agent(
                agent,
                args,
                [
                    f"renderer={renderer}",
                    f"precision={precision}",
                    f"gru_impl={'packed' if impl == 'spans' else impl}",
                    f"ppo.num_minibatches={mbs}",
                    *extra,
                    *args.set,
                ],
            )
            if r["precision"] not in rooflines:
                dtype = torch.bfloat16 if r["precision"] == "bf16" else torch.float32
                rooflines[r["precision"]] = matmul_roofline(dtype)
            roof = rooflines[r["precision"]]
            act_g, upd_g = r["act_flops"] * r["act"] / 1e9, r["update_flops"] * r["update"] / 1e9
            print(
                f"| {agent} | {renderer} | {update} | {grid} | {r['precision']} | "
                f"{'spans' if impl == 'spans' else r['gru_impl']} | {mbs} | "
                f"{r['params'] / 1e6:.2f} M | {r['env']:.0f} | {r['act']:.0f} | {r['rollout']:.0f} | "
                f"{r['update']:.0f} | {r['e2e']:.0f} | {r['rollout'] / r['env']:.2f} | {r['e2e'] / r['env']:.2f} | "
                f"{r['act_flops'] / 1e6:.1f} | {act_g:.1f} | {100 * act_g / roof:.0f} | "
                f"{r['update_flops'] / 1e6:.1f} | {upd_g:.1f} | {100 * upd_g / roof:.0f} |",
                flush=True,
            )
            profiles += r["profiles"]
    nets.RecurrentActorCritic._run_gru = packed
    print(
        "# roofline (best square torch.mm, same threads): "
        + ", ".join(f"{k} {v:.1f} GFLOP/s" for k, v in rooflines.items())
        + "; MFLOP per env step (the update's: all its epochs)"
    )
    for text in profiles:
        print("\n" + text)


if __name__ == "__main__":
    main()

"""Sharing the machine: the rate of one ``multion eval`` alone and beside a ``multion train``,
under each OpenMP waiting policy.

A fair share of two processes on the machine's cores is 50 % of the quiet rate. torch's OpenMP
threads spin for a while after each parallel region (``OMP_WAIT_POLICY=ACTIVE``-like, libgomp's
default), which takes the cores from the neighbour's threads; multion sets
``OMP_WAIT_POLICY=PASSIVE`` unless the user set it (``multion.core.threads``). For each policy
this runs the evaluation alone, then starts the training neighbour (same policy), waits for it to
train, runs the evaluation again, and stops the neighbour. It prints the env-steps/s that
``multion eval`` reports and the ratio beside / alone.

Usage::

    python benchmarks/shared_machine.py                       # ProjNeuralMap + aux (Table 2 small, s0)
    python benchmarks/shared_machine.py --checkpoint pretrained:learn_3on --episodes 20
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "docs/results/table2_3on/proj_neural_map_small-direction+distance+observed-s0.weights.pt"


def multion(args, env, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "multion", *args], env=env, text=True, **kw)


def eval_rate(checkpoint: str, episodes: int, env: dict, out: str) -> float:
    p = multion(
        [
            "eval",
            f"checkpoint={checkpoint}",
            "dataset.split=test",
            f"dataset.num_episodes={episodes}",
            "num_envs=8",
            "progress=false",
            f"out={out}",
        ],
        env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    text, _ = p.communicate()
    found = re.search(r"\((\d+) env-steps/s\)", text)
    if p.returncode != 0 or not found:
        raise SystemExit(f"multion eval failed:\n{text[-2000:]}")
    return float(found.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=str(DEFAULT), help="what multion eval plays")
    ap.add_argument("--episodes", type=int, default=40, help="test episodes per evaluation")
    ap.add_argument("--policies", nargs="+", default=["ACTIVE", "PASSIVE"], help="OMP_WAIT_POLICY values")
    ap.add_argument("--warmup", type=float, default=15.0, help="seconds the neighbour trains before the eval")
    a = ap.parse_args()
    print(f"cpu: {os.cpu_count()} cores; checkpoint {a.checkpoint}, {a.episodes} episodes, 8 envs")
    print("| OMP_WAIT_POLICY | alone (env-steps/s) | beside multion train | beside / alone |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for policy in a.policies:
            env = dict(os.environ, OMP_WAIT_POLICY=policy)
            alone = eval_rate(a.checkpoint, a.episodes, env, os.path.join(tmp, "alone.json"))
            neighbour = multion(
                [
                    "train",
                    "total_steps=10000000",
                    "eval_episodes=0",
                    "tracking=none",
                    "progress=false",
                    "dataset.num_episodes=100",
                    f"checkpoint_dir={os.path.join(tmp, 'ck-' + policy)}",
                ],
                env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            try:
                time.sleep(a.warmup)
                beside = eval_rate(a.checkpoint, a.episodes, env, os.path.join(tmp, "beside.json"))
            finally:
                neighbour.terminate()
                neighbour.wait()
            print(f"| {policy} | {alone:.0f} | {beside:.0f} | {beside / alone:.2f} |")


if __name__ == "__main__":
    main()

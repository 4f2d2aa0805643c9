"""How much of the task's oracle crop lies outside the centred window an ``input_crop`` agent reads.

``agent=oracle_map_small`` / ``oracle_ego_map_small`` read the centred 25 cells of the task's
50-cell heading-up crop. This walks a scripted agent (the shortest-path follower, or the frontier
explorer, which goes to every corner it has not seen) through a preset's episodes and counts the
agent-steps at which any house cell (occupancy free or obstacle), any object cell, or the current
target's cells lie outside the window: where all three are 0 %, the window loses nothing of those
houses along those walks.

    python benchmarks/oracle_window.py --preset learn_2on --split val --episodes 200 --agent follower
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="learn_2on")
    p.add_argument("--split", default="val")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--agent", default="follower", choices=["follower", "explorer"])
    p.add_argument("--window", type=int, default=25)
    p.add_argument("--envs", type=int, default=8)
    args = p.parse_args()

    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from multion.agents import AGENTS
    from multion.agents.oracle_map import input_window
    from multion.cli.main import load_plugins
    from multion.core.build import build_plugin
    from multion.sim.envs.env import make_vector_env

    load_plugins()
    overrides = [f"preset={args.preset}", "agent=oracle_map", f"dataset.num_episodes={args.episodes}"]
    with initialize_config_module("multion.configs", version_base=None):
        cfg = OmegaConf.to_container(compose("train", overrides=overrides), resolve=True)
    env = make_vector_env(cfg, num_envs=args.envs, split=args.split)
    agent = build_plugin(AGENTS, {"name": args.agent}, seed=0)
    size = int(cfg["oracle"]["crop_size"])
    w = input_window(args.window, size, "oracle_map")
    inside = np.zeros((size, size), bool)
    inside[w, w] = True
    steps = house_out = object_out = target_seen = target_out = episodes = 0
    obs, _ = env.reset(seed=0)
    agent.reset(None)
    while episodes < args.episodes:
        crop, target = obs["oracle_map"], obs["target_class"].reshape(-1)
        occupancy, objects = crop[..., 0], crop[..., 1]
        steps += len(crop)
        house_out += int((occupancy[:, ~inside] != 0).any(axis=1).sum())
        object_out += int((objects[:, ~inside] != 0).any(axis=1).sum())
        is_target = objects == (target[:, None, None] + 1)
        has = is_target.any(axis=(1, 2))
        target_seen += int(has.sum())
        target_out += int((has & ~is_target[:, inside].any(axis=1)).sum())
        obs, _, term, trunc, _ = env.step(agent.act(obs, env.task))
        agent.reset(term | trunc)
        episodes += int((term | trunc).sum())
    print(
        f"preset={args.preset} split={args.split} agent={args.agent}, {episodes} episodes, {steps} agent-steps, "
        f"the centred {args.window} of the {size}-cell crop: a house cell outside it at "
        f"{100 * house_out / steps:.2f} % of the steps, an object cell at {100 * object_out / steps:.2f} %, "
        f"the target wholly outside it at "
        f"{target_out} of the {target_seen} steps with the target in the crop"
    )


if __name__ == "__main__":
    main()

"""What a trained agent expects right after a correct FOUND (a documentation tool, not part of multion).

Plays a checkpoint's policy (argmax) over val episodes and, at every step, reads the critic's
value V(s) and the policy's probability of FOUND. It reports them on three kinds of step:

- ``after_found``: the first action after a correct FOUND that did not end the episode (the
  agent stands at the goal it has just found; the target has switched to the next goal);
- ``leg1_near_goal``: steps before the first FOUND within the success distance of goal 1;
- ``leg1_far``: the other steps before the first FOUND.

A wrong FOUND ends the episode with reward -0.01 and nothing after it, so where V(s) after a
correct FOUND is about 0 or below, ending the episode is worth as much to the agent as searching
on: nothing in the return pushes it away from a second FOUND. Writes a JSON summary::

    python docs/tools/value_after_found.py --checkpoint <ckpt.pt> --episodes 100 --out value.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--envs", type=int, default=4)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    from multion.sim.envs.env import make_vector_env
    from multion.train.checkpoint import checkpoint_env_config, load_checkpoint_file, load_policy, to_torch

    ckpt = load_checkpoint_file(args.checkpoint)
    env = make_vector_env(checkpoint_env_config(ckpt, {"split": "val", "num_episodes": args.episodes}),
                          num_envs=args.envs)
    dev = torch.device("cpu")
    policy = load_policy(ckpt, env, dev)
    success = float(ckpt["config"]["task"]["success_distance"])
    obs, _ = env.reset(seed=0)
    state = policy.initial_state(env.num_envs, dev)
    start = torch.ones(env.num_envs, dtype=torch.bool)
    just_found = np.zeros(env.num_envs, bool)
    kinds = {"after_found": [], "leg1_near_goal": [], "leg1_far": []}
    ended = 0
    while ended < args.episodes:
        st = env.task.stats
        found_before = st.goals_found.copy()
        near = st.distance_to_goal <= success
        out = policy.forward({k: v.unsqueeze(0) for k, v in to_torch(obs, dev).items()}, state, start.unsqueeze(0))
        with torch.no_grad():
            p = torch.softmax(out.logits[0], -1)[:, 0].numpy()
            v = out.value[0].reshape(-1).numpy()
            actions = out.logits[0].argmax(-1).numpy()
        state = {k: t.detach() for k, t in out.state.items()}
        for e in range(env.num_envs):
            kind = ("after_found" if just_found[e] else
                    ("leg1_near_goal" if near[e] else "leg1_far") if found_before[e] == 0 else None)
            if kind:
                kinds[kind].append((float(v[e]), float(p[e]), int(actions[e] == 0)))
        obs, _, term, trunc, infos = env.step(actions)
        done = term | trunc
        just_found = (env.task.stats.goals_found > found_before) & ~done
        start = torch.as_tensor(done)
        ended += int(done.sum())
    summary = {}
    for kind, rows in kinds.items():
        a = np.array(rows) if rows else np.zeros((0, 3))
        summary[kind] = {"steps": len(rows), "value_mean": float(a[:, 0].mean()) if rows else None,
                         "p_found_mean": float(a[:, 1].mean()) if rows else None,
                         "argmax_found_share": float(a[:, 2].mean()) if rows else None}
    result = {"checkpoint": args.checkpoint, "env_steps": int(ckpt["env_steps"]), "episodes": args.episodes,
              "summary": summary}
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()

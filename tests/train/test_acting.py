"""The evaluation actor: sampled actions come from its own generator, seeded, so a sampled
evaluation repeats for a seed and leaves torch's global RNG alone; argmax is the policy's."""

from __future__ import annotations

import numpy as np
import torch

from multion.train.acting import PolicyActor
from tests.agents.test_agents import make, random_obs


def actions(seed, deterministic=False, steps=12):
    agent = make("no_map", seed=3)
    actor = PolicyActor(agent, 4, torch.device("cpu"), deterministic=deterministic, seed=seed)
    obs = random_obs(steps, 4, seed=7)
    return np.stack([actor.act({k: v[t].numpy() for k, v in obs.items()}, None) for t in range(steps)])


def test_sampled_actions_repeat_for_a_seed_and_differ_across_seeds():
    before = torch.random.get_rng_state()
    a, b, c = actions(0), actions(0), actions(1)
    assert torch.equal(torch.random.get_rng_state(), before)  # the global RNG is not consumed
    np.testing.assert_array_equal(a, b)
    assert (a != c).any()


def test_argmax_actions_ignore_the_seed_and_are_the_logits_argmax():
    np.testing.assert_array_equal(actions(0, deterministic=True), actions(5, deterministic=True))
    agent = make("no_map", seed=3).eval()
    obs = {k: v[:1] for k, v in random_obs(12, 4, seed=7).items()}  # the first step of actions()'s
    with torch.no_grad():
        logits = agent(obs, agent.initial_state(4), torch.ones(1, 4, dtype=torch.bool)).logits[0]
    np.testing.assert_array_equal(actions(0, deterministic=True)[0], logits.argmax(-1).numpy())

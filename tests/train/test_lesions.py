"""Lesions, each checked against an independent computation of what it claims: map_off feeds f_m
an all-zero map (or the oracle's code 0), map_memoryless a fresh single-frame map, and
memory_window:K the GRU state that the intact agent reaches from zero over the last K steps."""

from __future__ import annotations

import pytest
import torch

from multion.train.lesions import (
    LesionError,
    MemoryWindowPolicy,
    agent_lesions,
    apply_lesion,
    check_lesion,
    lesion_names,
    parse_lesion,
)
from tests.agents.test_agents import make, random_obs

torch.set_num_threads(2)


def step_obs(obs, t):
    return {k: v[t : t + 1] for k, v in obs.items()}


def test_lesions_parse_and_unknown_ones_are_refused_naming_the_valid_ones():
    assert parse_lesion(None).is_intact and parse_lesion("none").is_intact and parse_lesion("intact").is_intact
    assert parse_lesion("map_off").name == "map_off"
    assert parse_lesion("memory_window:16").window == 16 and parse_lesion("memory_window:16").name == "memory_window:16"
    with pytest.raises(LesionError, match=r"lesion=map_of is unknown; valid: intact, map_off, map_memoryless, memory"):
        parse_lesion("map_of")
    for bad in ("memory_window", "memory_window:0", "memory_window:x"):
        with pytest.raises(LesionError, match="memory_window takes a window of K >= 1 steps"):
            parse_lesion(bad)
    with pytest.raises(LesionError, match="map_off is listed twice"):
        lesion_names(["map_off", "intact", "map_off"])


def test_a_lesion_that_does_not_apply_says_which_the_agent_takes():
    no_map = make("no_map")
    assert agent_lesions(no_map) == ("intact", "memory_window:K")
    assert agent_lesions(make("proj_neural_map")) == ("intact", "map_off", "map_memoryless", "memory_window:K")
    assert agent_lesions(make("oracle_map")) == ("intact", "map_off", "memory_window:K")
    with pytest.raises(LesionError, match=r"lesion=map_off does not apply to agent no_map; it takes: intact, memory"):
        check_lesion(parse_lesion("map_off"), no_map, "no_map")
    with pytest.raises(LesionError, match="does not apply to agent oracle_map; it takes: intact, map_off, memory"):
        check_lesion(parse_lesion("map_memoryless"), make("oracle_map"), "oracle_map")


def f_m_inputs(agent):
    """The crops f_m reads, captured at each call."""
    seen = []
    agent.map_encoder.register_forward_pre_hook(lambda mod, args: seen.append(args[0].detach().clone()))
    return seen


def play(agent, obs, T, B, starts=None):
    state = agent.initial_state(B)
    outs = []
    for t in range(T):
        s = torch.zeros(1, B, dtype=torch.bool) if starts is None else starts[t : t + 1]
        if t == 0:
            s = torch.ones(1, B, dtype=torch.bool)
        out = agent(step_obs(obs, t), state, s)
        state = out.state
        outs.append(out)
    return outs, state


@torch.no_grad()
def test_map_off_feeds_f_m_an_all_zero_map_and_leaves_the_rest_intact():
    T, B = 6, 3
    obs = random_obs(T, B, seed=1)
    agent = make("proj_neural_map", projection_grid=0).eval()
    crops = f_m_inputs(agent)
    apply_lesion(parse_lesion("map_off"), agent)
    outs, state = play(agent, obs, T, B)
    assert len(crops) == T and all(float(c.abs().max()) == 0.0 for c in crops)
    assert float(state["map"].abs().max()) == 0.0  # nothing was ever written
    # the same as an intact agent whose map input is zero: the GRU and f_o untouched
    ref = make("proj_neural_map", projection_grid=0).eval()
    ref.map_encoder.register_forward_pre_hook(lambda mod, args: (torch.zeros_like(args[0]),))
    ref_outs, _ = play(ref, obs, T, B)
    for a, b in zip(outs, ref_outs):
        torch.testing.assert_close(a.logits, b.logits)
    # and it differs from the intact agent (the map mattered to these weights' outputs)
    intact, _ = play(make("proj_neural_map", projection_grid=0).eval(), obs, T, B)
    assert not torch.allclose(intact[-1].logits, outs[-1].logits)


@torch.no_grad()
def test_map_memoryless_feeds_f_m_the_map_of_the_current_frame_alone():
    T, B = 6, 3
    obs = random_obs(T, B, seed=2)
    agent = make("proj_neural_map", projection_grid=0).eval()
    crops = f_m_inputs(agent)
    apply_lesion(parse_lesion("map_memoryless"), agent)
    play(agent, obs, T, B)
    fresh = make("proj_neural_map", projection_grid=0).eval()
    fresh_crops = f_m_inputs(fresh)
    for t in range(T):  # a fresh agent at an episode start sees this one frame only
        fresh(step_obs(obs, t), fresh.initial_state(B), torch.ones(1, B, dtype=torch.bool))
        torch.testing.assert_close(crops[t], fresh_crops[-1])
    assert sum(float(c.abs().sum()) > 0 for c in crops) >= T - 1  # frames do write something
    # the intact map accumulates: its last crop is not the last frame's alone
    intact = make("proj_neural_map", projection_grid=0).eval()
    intact_crops = f_m_inputs(intact)
    play(intact, obs, T, B)
    assert not torch.allclose(intact_crops[-1], crops[-1])


@pytest.mark.parametrize("name,key", [("oracle_map", "oracle_map"), ("oracle_ego_map", "oracle_ego_map")])
@torch.no_grad()
def test_map_off_for_the_oracle_agents_reads_code_zero_everywhere(name, key):
    T, B = 3, 2
    obs = random_obs(T, B, seed=3)
    agent = apply_lesion(parse_lesion("map_off"), make(name).eval())
    outs, _ = play(agent, obs, T, B)
    blank = dict(obs, **{key: torch.zeros_like(obs[key])})
    ref, _ = play(make(name).eval(), blank, T, B)
    for a, b in zip(outs, ref):
        torch.testing.assert_close(a.logits, b.logits)


def test_oracle_ego_map_memoryless_needs_the_env_and_sets_its_seen_mask():
    class Oracle:
        seen_memory = True

    class Task:
        oracle = Oracle()

    class Env:
        task = Task()

    with pytest.raises(LesionError, match="give apply_lesion the env"):
        apply_lesion(parse_lesion("map_memoryless"), make("oracle_ego_map"))
    env = Env()
    apply_lesion(parse_lesion("map_memoryless"), make("oracle_ego_map"), env)
    assert env.task.oracle.seen_memory is False


def test_a_map_lesion_refuses_a_training_sequence():
    agent = apply_lesion(parse_lesion("map_off"), make("proj_neural_map", projection_grid=0))
    obs = random_obs(3, 2)
    with pytest.raises(ValueError, match="acts one step at a time; got a sequence of 3 steps"):
        agent(obs, agent.initial_state(2), torch.zeros(3, 2, dtype=torch.bool))


@pytest.mark.parametrize("name", ["no_map", "proj_neural_map", "oracle_map"])
@pytest.mark.parametrize("window", [1, 3, 50])
@torch.no_grad()
def test_memory_window_is_the_intact_gru_run_from_zero_over_the_last_k_steps(name, window):
    """Independent: for each step t, the intact agent replayed from a zero GRU state over the steps
    max(episode start, t - K + 1) .. t (ProjNeuralMap from its intact map before that step)."""
    T, B = 9, 3
    obs = random_obs(T, B, seed=4)
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[0] = True
    starts[5, 1] = True  # env 1 starts a new episode at step 5
    inner = make(name, **({"projection_grid": 0} if name == "proj_neural_map" else {})).eval()
    lesioned = apply_lesion(parse_lesion(f"memory_window:{window}"), inner)
    assert isinstance(lesioned, MemoryWindowPolicy)
    outs, _ = play(lesioned, obs, T, B, starts)
    # the intact agent's state before each step (its map, for ProjNeuralMap)
    maps_before, state = [], inner.initial_state(B)
    for t in range(T):
        maps_before.append({k: v.clone() for k, v in state.items()})
        state = inner(step_obs(obs, t), state, starts[t : t + 1]).state
    for t in range(T):
        for b in range(B):
            ep_start = max(s for s in range(t + 1) if starts[s, b])
            t0 = max(ep_start, t - window + 1)
            sub = {k: v[t0 : t + 1, b : b + 1] for k, v in obs.items()}
            st = {k: v[..., b : b + 1, :] if k == "hidden" else v[b : b + 1] for k, v in maps_before[t0].items()}
            st["hidden"] = torch.zeros_like(st["hidden"])
            s = torch.zeros(t + 1 - t0, 1, dtype=torch.bool)
            s[0] = bool(starts[t0, b])  # a window that starts at the episode start resets the map too
            ref = inner(sub, st, s)
            torch.testing.assert_close(outs[t].logits[0, b], ref.logits[-1, 0], atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(outs[t].value[0, b], ref.value[-1, 0], atol=1e-5, rtol=1e-5)


@torch.no_grad()
def test_a_long_window_is_the_intact_agent():
    T, B = 7, 2
    obs = random_obs(T, B, seed=5)
    inner = make("no_map").eval()
    outs, _ = play(apply_lesion(parse_lesion("memory_window:64"), inner), obs, T, B)
    ref, _ = play(inner, obs, T, B)
    for a, b in zip(outs, ref):
        torch.testing.assert_close(a.logits, b.logits, atol=1e-5, rtol=1e-5)

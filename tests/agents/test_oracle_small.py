"""The oracle agents' ``input_crop`` (``agent=oracle_map_small`` / ``oracle_ego_map_small``): f_m reads
the centred window of the task's crop, the agent's cell at the window's centre; nothing outside it
reaches the network, and the task's crop (and so its labels) is not changed."""

from __future__ import annotations

import pytest
import torch

from tests.agents.packaged import packaged_agent

CROP = 50
SHAPES = {
    "rgb": (64, 64, 3),
    "depth": (64, 64, 1),
    "oracle_map": (CROP, CROP, 2),
    "oracle_ego_map": (CROP, CROP, 1),
}


def agent_of(config: str, **overrides):
    return packaged_agent(config, SHAPES, **overrides)


def codes_for(name: str, n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    if name == "oracle_map":
        occ = torch.randint(0, 3, (n, CROP, CROP), generator=g)
        obj = torch.randint(0, 9, (n, CROP, CROP), generator=g)
        return torch.stack([occ, obj], -1).to(torch.uint8)
    return torch.randint(0, 10, (n, CROP, CROP, 1), generator=g, dtype=torch.uint8)


def embeddings(agent):
    if hasattr(agent, "occupancy_embedding"):
        return (agent.occupancy_embedding, agent.object_embedding)
    return (agent.object_embedding,)


def f_m_input(agent, codes):
    key = agent.map_key
    with torch.no_grad():
        feats, _ = agent.embed(
            {key: codes}, None, agent.initial_state(len(codes)), torch.ones(len(codes), dtype=torch.bool)
        )
    return feats


@pytest.mark.parametrize(
    "config, name", [("oracle_map_small", "oracle_map"), ("oracle_ego_map_small", "oracle_ego_map")]
)
def test_the_small_oracle_reads_the_centred_25_cells_of_the_tasks_crop(config, name):
    agent = agent_of(config)
    assert agent.cfg.name == name and agent.cfg.input_crop == 25
    assert agent.map_encoder.feature_shape == (32, 8, 8)  # (25 - 4) // 2 + 1 = 11, then 9, then 8
    assert agent.map_encoder.fc.in_features == 32 * 8 * 8
    codes = codes_for(name, 3)
    # rows and columns 13..37: the agent's cell (50 // 2 = 25) is the window's 25 // 2 = 12
    by_hand = agent.map_encoder.forward_codes(codes[:, 13:38, 13:38].contiguous(), embeddings(agent))
    torch.testing.assert_close(f_m_input(agent, codes), by_hand.detach())
    outside = codes.clone()
    outside[:, :13] = outside[:, 38:] = outside[:, :, :13] = outside[:, :, 38:] = 0
    torch.testing.assert_close(f_m_input(agent, outside), f_m_input(agent, codes))  # nothing outside reaches f_m
    inside = codes.clone()
    inside[:, 25, 25] = (inside[:, 25, 25] + 1) % 3
    assert not torch.allclose(f_m_input(agent, inside), f_m_input(agent, codes))


def test_the_whole_crop_is_read_without_input_crop_and_an_odd_window_keeps_the_agent_centred():
    full = agent_of("oracle_map", input_crop=None)
    assert full.map_encoder.feature_shape == (32, 21, 21)
    codes = codes_for("oracle_map", 2, seed=1)
    by_hand = full.map_encoder.forward_codes(codes, embeddings(full))
    torch.testing.assert_close(f_m_input(full, codes), by_hand.detach())
    even = agent_of("oracle_map", input_crop=24)  # 24 // 2 = 12: rows 13..36, the agent at 25
    want = even.map_encoder.forward_codes(codes[:, 13:37, 13:37].contiguous(), embeddings(even))
    torch.testing.assert_close(f_m_input(even, codes), want.detach())


@pytest.mark.parametrize("bad", [0, 51, True, 2.5, "25"])
def test_an_input_crop_outside_the_tasks_crop_is_refused_naming_the_key(bad):
    with pytest.raises(
        ValueError,
        match=rf"agent.input_crop={bad!r} is invalid: an integer number of cells from 1 to the task's "
        r"oracle_map crop \(50",
    ):
        agent_of("oracle_map", input_crop=bad)


def test_a_window_too_small_for_f_m_says_the_minimum():
    with pytest.raises(ValueError, match=r"map crop resolution 5x5 is too small for the convs .* the minimum is"):
        agent_of("oracle_ego_map", input_crop=5)

"""ProjNeuralMap's CPU-scale variants (issue 43): f_m's convs from ``agent.map_encoder_spec``, the
projected features from an earlier conv of f_o (``agent.projection_layer``), and the configs
``agent=proj_neural_map_fit`` / ``proj_neural_map_fine`` that use them."""

from __future__ import annotations

import math

import pytest
import torch

from tests.agents.packaged import packaged_agent

SHAPES = {"rgb": (64, 64, 3), "depth": (64, 64, 1)}


def agent_of(config: str, **overrides):
    return packaged_agent(config, SHAPES, **overrides)


def obs(T=2, B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        "rgb": torch.randint(0, 256, (T, B, 64, 64, 3), generator=g, dtype=torch.uint8),
        "depth": torch.rand(T, B, 64, 64, 1, generator=g) * 0.4 + 0.05,
        "target_class": torch.randint(0, 8, (T, B, 1), generator=g),
        "previous_action": torch.randint(0, 4, (T, B, 1), generator=g),
        "gps": torch.zeros(T, B, 2),
        "compass": (torch.rand(T, B, 1, generator=g) * 2 - 1) * math.pi,
    }


@pytest.mark.parametrize(
    "config, f_m_out, layer_shape",
    [
        ("proj_neural_map_small", (32, 1, 1), (32, 4, 4)),  # the reference's f_m on a 25-cell crop
        ("proj_neural_map_fit", (32, 4, 4), (32, 4, 4)),
        ("proj_neural_map_fine", (32, 4, 4), (32, 15, 15)),
    ],
)
def test_the_variants_reach_the_linear_layer_with_what_they_say(config, f_m_out, layer_shape):
    agent = agent_of(config)
    assert agent.crop_size == 25 and agent.map_encoder.feature_shape == f_m_out
    assert agent.map_encoder.fc.in_features == math.prod(f_m_out)
    layer = agent.cfg.projection_layer or 3
    assert agent.visual.layer_shape(layer) == layer_shape


def test_an_earlier_conv_is_projected_and_the_embedding_is_unchanged():
    """``projection_layer=1``: the features handed to the map are f_o's first conv after its ReLU,
    computed here by hand; f_o's 512-d embedding is the same as without the tap."""
    fine = agent_of("proj_neural_map_fine")
    x = torch.rand(3, 4, 64, 64)
    emb, feats = fine.visual.forward_features(x)
    conv1 = fine.visual.convs[0]
    torch.testing.assert_close(feats, torch.relu(conv1(x)))
    fine.visual.set_feature_layer(None)
    emb_last, last = fine.visual.forward_features(x)
    torch.testing.assert_close(emb, emb_last)
    assert last.shape == (3, 32, 4, 4)


def test_the_map_gradient_of_the_fine_variant_reaches_f_o_through_its_first_conv_only():
    """With f_o's direct path cut (its linear layer zeroed), only the map carries f_o's features to
    the GRU: the map of conv 1's features gives conv 1 a gradient and convs 2 and 3 none."""
    agent = agent_of("proj_neural_map_fine")
    with torch.no_grad():
        agent.visual.fc.weight.zero_()
    starts = torch.zeros(2, 2, dtype=torch.bool)
    starts[0] = True
    out = agent(obs(), agent.initial_state(2), starts)
    out.logits.log_softmax(-1)[..., 1].sum().backward()
    convs = [m for m in agent.visual.convs if isinstance(m, torch.nn.Conv2d)]
    assert convs[0].weight.grad is not None and convs[0].weight.grad.abs().sum() > 0
    for conv in convs[1:]:
        assert conv.weight.grad is None or conv.weight.grad.abs().sum() == 0


def test_acting_step_by_step_equals_the_sequence_for_the_fine_variant():
    agent = agent_of("proj_neural_map_fine").eval()
    o, B = obs(T=3), 2
    starts = torch.zeros(3, B, dtype=torch.bool)
    starts[0] = True
    with torch.no_grad():
        seq = agent(o, agent.initial_state(B), starts)
        state, logits = agent.initial_state(B), []
        for t in range(3):
            step = agent({k: v[t : t + 1] for k, v in o.items()}, state, starts[t : t + 1])
            state = step.state
            logits.append(step.logits)
    torch.testing.assert_close(torch.cat(logits), seq.logits, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(state["map"], seq.state["map"])


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"projection_layer": 4}, r"agent.projection_layer must be null or an integer in 1..3"),
        ({"projection_layer": 0}, r"agent.projection_layer must be null or an integer in 1..3"),
        ({"map_encoder_spec": [[32, 4]]}, r"agent.map_encoder_spec must be null or a list of \[out_channels"),
        ({"map_encoder_spec": [[32, 4, 0]]}, r"agent.map_encoder_spec must be null or a list"),
        ({"map_encoder_spec": [[32, 30, 1]]}, r"map crop resolution 25x25 is too small"),
    ],
)
def test_bad_variant_keys_are_refused_with_what_is_valid(overrides, message):
    with pytest.raises(ValueError, match=message):
        agent_of("proj_neural_map_small", **overrides)

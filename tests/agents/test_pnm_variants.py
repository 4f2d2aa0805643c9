"""ProjNeuralMap's CPU-scale variants (issue 43): f_m's convs from ``agent.map_encoder_spec``, the
projected features from an earlier conv of f_o (``agent.projection_layer``), f_m's crop gated by
the target (``agent.target_gate``), and the configs ``agent=proj_neural_map_fit`` /
``proj_neural_map_fine`` / ``proj_neural_map_gated`` that use them."""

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


def sequence_and_steps(agent, o, starts):
    """The agent over the whole sequence, and stepped one step at a time (no gradient): the two
    outputs, the stepped logits concatenated, and the stepped final state."""
    B = starts.shape[1]
    with torch.no_grad():
        seq = agent(o, agent.initial_state(B), starts)
        state, logits = agent.initial_state(B), []
        for t in range(starts.shape[0]):
            step = agent({k: v[t : t + 1] for k, v in o.items()}, state, starts[t : t + 1])
            state = step.state
            logits.append(step.logits)
    return seq, torch.cat(logits), state


def test_acting_step_by_step_equals_the_sequence_for_the_fine_variant():
    agent = agent_of("proj_neural_map_fine").eval()
    starts = torch.zeros(3, 2, dtype=torch.bool)
    starts[0] = True
    seq, stepped, state = sequence_and_steps(agent, obs(T=3), starts)
    torch.testing.assert_close(stepped, seq.logits, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(state["map"], seq.state["map"])


def test_the_target_gate_starts_as_the_ungated_agent_and_scales_each_channel_by_its_targets_gate():
    """``agent=proj_neural_map_gated``: with its zero-initialised gate table the agent computes what
    ``proj_neural_map_fine`` with the same weights computes; with a table set by hand, f_m receives
    the crop times 2 sigmoid(g[target]) per channel, each step its own target's row; the table gets
    a gradient."""
    gated, fine = agent_of("proj_neural_map_gated"), agent_of("proj_neural_map_fine")
    assert gated.map_gate.weight.shape == (8, gated.map_channels) and fine.map_gate is None
    missing = fine.load_state_dict(gated.state_dict(), strict=False)
    assert missing.unexpected_keys == ["map_gate.weight"] and not missing.missing_keys
    o, starts = obs(T=3), torch.zeros(3, 2, dtype=torch.bool)
    starts[0] = True
    with torch.no_grad():
        a = gated(o, gated.initial_state(2), starts)
        b = fine(o, fine.initial_state(2), starts)
    torch.testing.assert_close(a.logits, b.logits)
    torch.testing.assert_close(a.state["map"], b.state["map"])

    seen = {}
    for agent in (gated, fine):
        agent.map_encoder.register_forward_pre_hook(lambda m, args, agent=agent: seen.__setitem__(agent, args[0]))
    with torch.no_grad():
        gated.map_gate.weight.copy_(torch.randn(8, gated.map_channels, generator=torch.Generator().manual_seed(1)))
        gated(o, gated.initial_state(2), starts)
        fine(o, fine.initial_state(2), starts)
    target = o["target_class"].reshape(-1)
    by_hand = seen[fine] * (2 * torch.sigmoid(gated.map_gate.weight[target]))[:, :, None, None]
    torch.testing.assert_close(seen[gated], by_hand)

    out = gated(o, gated.initial_state(2), starts)
    out.logits.log_softmax(-1)[..., 1].sum().backward()
    used = set(target.tolist())
    grad = gated.map_gate.weight.grad
    assert all(grad[k].abs().sum() > 0 for k in used) and all(grad[k].abs().sum() == 0 for k in set(range(8)) - used)


@pytest.mark.parametrize("update", ["fused", "fast", "reference"])
def test_the_gated_agent_acts_step_by_step_as_over_the_sequence(update):
    """Each of the map's paths gates the crop (acting, and the update's with autograd): stepping
    equals the sequence, and every path gives the fused one's logits."""
    agent = agent_of("proj_neural_map_gated", map_update=update).eval()
    with torch.no_grad():
        agent.map_gate.weight.normal_(generator=torch.Generator().manual_seed(2))
    fused = agent_of("proj_neural_map_gated").eval()
    fused.load_state_dict(agent.state_dict())
    o, B = obs(T=3), 2
    starts = torch.zeros(3, B, dtype=torch.bool)
    starts[0] = True
    seq, stepped, _ = sequence_and_steps(agent, o, starts)
    with torch.no_grad():
        ref = fused(o, fused.initial_state(B), starts)
    torch.testing.assert_close(stepped, seq.logits, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(seq.logits, ref.logits, atol=1e-5, rtol=1e-4)
    trained = agent(o, agent.initial_state(B), starts)  # with autograd: the update's path
    torch.testing.assert_close(trained.logits.detach(), ref.logits, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"projection_layer": 4}, r"agent.projection_layer must be null or an integer in 1..3"),
        ({"projection_layer": 0}, r"agent.projection_layer must be null or an integer in 1..3"),
        ({"map_encoder_spec": [[32, 4]]}, r"agent.map_encoder_spec must be null or a list of \[out_channels"),
        ({"map_encoder_spec": [[32, 4, 0]]}, r"agent.map_encoder_spec must be null or a list"),
        ({"map_encoder_spec": [[32, 30, 1]]}, r"map crop resolution 25x25 is too small"),
        ({"target_gate": "yes"}, r"agent.target_gate must be true or false, got 'yes'"),
    ],
)
def test_bad_variant_keys_are_refused_with_what_is_valid(overrides, message):
    with pytest.raises(ValueError, match=message):
        agent_of("proj_neural_map_small", **overrides)

"""Learned agents: shapes, sequence == stepping, ProjNeuralMap geometry (worked by hand),
sensor checks, gradients and the registry."""

from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest
import torch

from multion.agents import AGENTS, ProjNeuralMapAgent, check_sensors
from multion.agents.nets import RGBD_SPEC, RgbdEncoder, embed_codes, min_input_size
from multion.agents.policy import Policy

torch.set_num_threads(2)

LEARNED = [n for n in AGENTS.names() if issubclass(AGENTS.get(n), Policy)]
HIDDEN = 32


def shapes(size: int, crop: int = 20):
    return {
        "rgb": (size, size, 3),
        "depth": (size, size, 1),
        "oracle_map": (crop, crop, 2),
        "oracle_ego_map": (crop, crop, 1),
    }


def make(name: str, size: int = 64, seed: int = 0, **overrides):
    cfg = AGENTS.make_config(name, {"hidden_size": HIDDEN, **overrides})
    return AGENTS.get(name)(cfg, obs_shapes=shapes(size), seed=seed)


def random_obs(T: int, B: int, size: int = 64, crop: int = 20, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return {
        "rgb": torch.randint(0, 256, (T, B, size, size, 3), generator=g, dtype=torch.uint8),
        "depth": torch.rand(T, B, size, size, 1, generator=g) * 0.9 + 0.05,
        "target_class": torch.randint(0, 8, (T, B, 1), generator=g),
        "previous_action": torch.randint(0, 5, (T, B, 1), generator=g),
        "gps": torch.randn(T, B, 2, generator=g) * 2,
        "compass": (torch.rand(T, B, 1, generator=g) * 2 - 1) * math.pi,
        "oracle_map": torch.stack(
            [
                torch.randint(0, 3, (T, B, crop, crop), generator=g),
                torch.randint(0, 9, (T, B, crop, crop), generator=g),
            ],
            -1,
        ).to(torch.uint8),
        "oracle_ego_map": torch.randint(0, 10, (T, B, crop, crop, 1), generator=g, dtype=torch.uint8),
    }


def test_all_four_learned_agents_registered():
    assert set(LEARNED) == {"no_map", "oracle_map", "oracle_ego_map", "proj_neural_map"}


@pytest.mark.parametrize("size", [64, 128])
@pytest.mark.parametrize("name", LEARNED)
def test_build_forward_act_shapes(name, size):
    agent = make(name, size)
    T, B = 3, 2
    state = agent.initial_state(B)
    assert state["hidden"].shape == (1, B, HIDDEN)
    if name == "proj_neural_map":
        assert state["map"].shape == (B, 32, 64, 64)
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[0] = True
    out = agent(random_obs(T, B, size), state, starts)
    assert out.logits.shape == (T, B, 4)
    assert out.value.shape == (T, B)
    assert out.features.shape == (T, B, HIDDEN)
    assert set(out.state) == set(state)
    for k in state:
        assert out.state[k].shape == state[k].shape
    obs1 = {k: v[0] for k, v in random_obs(1, B, size).items()}
    actions, logp, values, new_state = agent.act(obs1, state, torch.ones(B, dtype=torch.bool))
    assert actions.shape == (B,) and actions.dtype == torch.int64 and ((actions >= 0) & (actions < 4)).all()
    assert logp.shape == (B,) and values.shape == (B,)
    det, _, _, _ = agent.act(obs1, state, torch.ones(B, dtype=torch.bool), deterministic=True)
    assert det.shape == (B,)


def test_oracle_ego_map_embeds_unseen_seen_empty_and_the_8_classes():
    # The reference's Embedding(10, 16): 0 never seen, 1 seen and no object, 2 + class id.
    agent = make("oracle_ego_map")
    assert agent.object_embedding.num_embeddings == 10
    assert make("oracle_map").object_embedding.num_embeddings == 9  # OracleMap: 0 none, 1 + class id
    B = 3
    obs = {k: v[0] for k, v in random_obs(1, B).items()}
    obs["oracle_ego_map"] = torch.stack([torch.full((20, 20, 1), v, dtype=torch.uint8) for v in (0, 1, 9)])
    with torch.no_grad():
        feats, _ = agent.embed(obs, None, agent.initial_state(B), torch.ones(B, dtype=torch.bool))
    assert feats.shape[0] == B and not torch.allclose(feats[0], feats[1])  # unseen != seen and empty


@pytest.mark.parametrize("name", ["oracle_map", "oracle_ego_map"])
def test_folded_map_embedding_equals_embedding_then_conv(name):
    # forward_codes folds the embeddings into f_m's first conv; it must be the same function, with the same
    # gradients, as embedding every cell and convolving (computed here in float64).
    agent = make(name)
    embeddings = (agent.object_embedding,)
    if name == "oracle_map":
        embeddings = (agent.occupancy_embedding, agent.object_embedding)
    codes = random_obs(1, 5, seed=3)[name][0]  # (5, 20, 20, C) uint8
    params = [*agent.map_encoder.parameters(), *(e.weight for e in embeddings)]
    fast = agent.map_encoder.forward_codes(codes, embeddings)
    fast_grads = torch.autograd.grad((fast * torch.linspace(-1, 1, fast.shape[1])).sum(), params)

    slow_encoder, slow_embeddings = agent.map_encoder.double(), [e.double() for e in embeddings]
    slow = slow_encoder(embed_codes(codes, slow_embeddings))  # the literal path, as bf16 runs it
    slow_grads = torch.autograd.grad((slow * torch.linspace(-1, 1, slow.shape[1]).double()).sum(), params)

    assert fast.dtype == torch.float32 and (slow > 0).any()
    torch.testing.assert_close(fast.double(), slow, rtol=1e-5, atol=1e-5)
    for p, g_fast, g_slow in zip(params, fast_grads, slow_grads):
        assert g_slow.abs().max() > 0, p.shape
        torch.testing.assert_close(g_fast.double(), g_slow, rtol=1e-4, atol=1e-5 * g_slow.abs().max().item())


def test_folded_map_embedding_rejects_codes_outside_a_channels_table():
    agent = make("oracle_map")
    embeddings = (agent.occupancy_embedding, agent.object_embedding)
    codes = random_obs(1, 2)["oracle_map"][0].clone()
    codes[1, 4, 7, 0] = 3  # occupancy takes 0, 1, 2: a 3 would silently read the objects' first row
    with pytest.raises(ValueError, match=r"channel 0 holds codes in \[0, 3\]; its embedding takes \[0, 2\]"):
        agent.map_encoder.forward_codes(codes, embeddings)
    with pytest.raises(ValueError, match=r"\(N, S, S, 2\) codes.*got shape \(2, 20, 20, 1\)"):
        agent.map_encoder.forward_codes(codes[..., :1], embeddings)


def test_default_hidden_sizes_and_resolution_error():
    assert AGENTS.make_config("no_map").hidden_size == 512
    assert AGENTS.make_config("proj_neural_map").hidden_size == 512
    assert AGENTS.make_config("oracle_map").hidden_size == 768
    assert AGENTS.make_config("oracle_ego_map").hidden_size == 768
    assert min_input_size(RGBD_SPEC) == 36
    RgbdEncoder((36, 36))
    with pytest.raises(ValueError, match=r"32x32.*minimum is 36x36"):
        make("no_map", 32)


@pytest.mark.parametrize("name", LEARNED)
def test_sequence_equals_stepping_and_reset_equals_fresh(name):
    agent = make(name)
    T, B = 5, 3
    obs = random_obs(T, B, seed=1)
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[0] = True
    starts[2, 1] = True  # env 1 starts a new episode at t = 2
    state0 = agent.initial_state(B)
    with torch.no_grad():
        seq = agent(obs, state0, starts)
        state = state0
        logits, values = [], []
        for t in range(T):
            out = agent({k: v[t : t + 1] for k, v in obs.items()}, state, starts[t : t + 1])
            logits.append(out.logits)
            values.append(out.value)
            state = out.state
        torch.testing.assert_close(torch.cat(logits), seq.logits, atol=1e-5, rtol=0)
        torch.testing.assert_close(torch.cat(values), seq.value, atol=1e-5, rtol=0)
        for k in state:
            torch.testing.assert_close(state[k], seq.state[k], atol=1e-5, rtol=0)
        # Env 1 from t = 2 on equals a fresh start on the same observations.
        fresh = agent({k: v[2:, 1:2] for k, v in obs.items()}, agent.initial_state(1), starts[2:, 1:2])
        torch.testing.assert_close(fresh.logits, seq.logits[2:, 1:2], atol=1e-5, rtol=0)
        torch.testing.assert_close(fresh.value, seq.value[2:, 1:2], atol=1e-5, rtol=0)
        # ... whatever state it carried before (a non-zero GRU state and map are wiped).
        dirty = {k: torch.rand_like(v) for k, v in agent.initial_state(1).items()}
        again = agent({k: v[2:, 1:2] for k, v in obs.items()}, dirty, starts[2:, 1:2])
        torch.testing.assert_close(again.logits, fresh.logits, atol=1e-5, rtol=0)
        for k in again.state:
            torch.testing.assert_close(again.state[k], fresh.state[k], atol=1e-5, rtol=0)
    # The caller's state is never modified in place (the rollout keeps it for the update).
    assert all((v == 0).all() for v in state0.values())


# -- ProjNeuralMap geometry ------------------------------------------------------------------------


def pnm(**overrides) -> ProjNeuralMapAgent:
    """ProjNeuralMap at 64 x 64 projecting f_o's own 4 x 4 grid (the reference's rule), unless
    ``projection_grid`` is given."""
    return make("proj_neural_map", 64, **{"projection_grid": 0, **overrides})


def one_point_depth(agent: ProjNeuralMapAgent, i: int, j: int, z: float) -> torch.Tensor:
    """(1, 64, 64, 1) normalised depth: saturated (dropped) except under feature cell (i, j)."""
    depth = torch.ones(1, 64, 64, 1)
    py, px = (i * 16 + 8), (j * 16 + 8)  # 4 x 4 features at 64 x 64: pixel under the centre
    depth[0, py, px, 0] = (z - agent.min_depth) / (agent.max_depth - agent.min_depth)
    return depth


def test_feature_grid_and_pixel_rays_at_64():
    agent = pnm()
    assert agent.visual.feature_shape == (32, 4, 4)  # 64 -> 15 -> 6 -> 4
    fx = 32 / math.tan(math.radians(79 / 2))  # 38.82 px
    # Feature cell (1, 2) reads pixel (row 24, col 40): ray through (40.5, 24.5).
    p = 1 * 4 + 2
    assert int(agent.pixel_index[p]) == 24 * 64 + 40
    assert float(agent.ray_right[p]) == pytest.approx(8.5 / fx)
    assert float(agent.ray_up[p]) == pytest.approx(7.5 / fx)


def test_point_lands_in_hand_computed_cell():
    agent = pnm()
    c, m = 32, 64
    fx = 32 / math.tan(math.radians(79 / 2))
    z = 4.0
    # Feature (1, 2) at 4 m: 4 m ahead, 8.5 / fx * 4 = 0.876 m right, 0.773 m up (kept).
    depth = one_point_depth(agent, 1, 2, z)
    cells = agent.project(depth, torch.zeros(1, 2), torch.zeros(1, 1))
    valid = cells[0] < m * m
    assert valid.sum() == 1 and bool(valid[1 * 4 + 2])
    right = 8.5 / fx * z
    assert right == pytest.approx(0.876, abs=1e-3)
    assert int(cells[0, 6]) == (c - 5) * m + (c + 1)  # 4 / 0.8 = 5 cells ahead, round(1.09) = 1 right
    # Row 2 (pixel row 40) looks 0.876 m down at 4 m: below the -0.5 m band, dropped.
    assert int(agent.project(one_point_depth(agent, 2, 2, z), torch.zeros(1, 2), torch.zeros(1, 1))[0, 10]) == m * m
    # Same point seen after turning 90 deg left at gps (1.6, -0.8): ahead = -right of the start
    # frame, right = forward: world F = 1.6 + 0.876, R = -0.8 - 4.
    cells = agent.project(depth, torch.tensor([[1.6, -0.8]]), torch.tensor([[math.pi / 2]]))
    row = c - math.floor((1.6 + right) / 0.8 + 0.5)
    col = c + math.floor((-0.8 - z) / 0.8 + 0.5)
    assert (row, col) == (c - 3, c - 6)
    assert int(cells[0, 6]) == row * m + col


def poses_seeing(point, theta_list, agent, i=1, j=2, z=4.0):
    """gps for headings ``theta_list`` such that feature cell (i, j) at depth z sees ``point``."""
    u = float(agent.ray_right[i * 4 + j])
    gps = []
    for th in theta_list:
        fwd = torch.tensor([math.cos(th), -math.sin(th)])
        right = torch.tensor([math.sin(th), math.cos(th)])
        gps.append(torch.tensor(point) - z * fwd - u * z * right)
    return torch.stack(gps), torch.tensor(theta_list).view(-1, 1)


@pytest.mark.parametrize("bug", [False, True])
def test_fixed_world_point_same_cell_from_every_heading(bug):
    agent = pnm(double_rotation_bug=bug)
    c, m = 32, 64
    point = (2.4, -1.6)  # centre of cell (c - 3, c - 2)
    thetas = [k * math.pi / 6 for k in range(-5, 7)]  # 12 headings, 30 deg apart
    gps, compass = poses_seeing(point, thetas, agent)
    depth = one_point_depth(agent, 1, 2, 4.0).expand(len(thetas), -1, -1, -1)
    cells = agent.project(depth, gps, compass)[:, 6]
    expected = (c - 3) * m + (c - 2)
    if not bug:
        assert (cells == expected).all()
    else:
        assert int(cells[thetas.index(0.0)]) == expected  # heading 0: no difference
        assert (cells != expected).any()


def test_fixed_world_point_through_forward_writes_one_cell():
    """The whole forward (T steps moving and turning around the point) writes one cell."""
    agent = pnm()
    c, m = 32, 64
    thetas = [0.0, 0.5, 1.0, -2.0, 3.0]
    gps, compass = poses_seeing((2.4, -1.6), thetas, agent)
    T = len(thetas)
    obs = random_obs(T, 1)
    obs["depth"] = one_point_depth(agent, 1, 2, 4.0).expand(T, -1, -1, -1).unsqueeze(1).contiguous()
    obs["gps"], obs["compass"] = gps.unsqueeze(1), compass.unsqueeze(1)
    starts = torch.zeros(T, 1, dtype=torch.bool)
    starts[0] = True
    with torch.no_grad():
        out = agent(obs, agent.initial_state(1), starts)
    feats = agent.visual.forward_features(RgbdEncoder.prepare(obs["rgb"][:, 0], obs["depth"][:, 0]))[1]
    expected = feats[:, :, 1, 2].max(0).values  # max over the steps of that feature
    assert expected.sum() > 0
    written = out.state["map"][0].abs().sum(0).flatten().nonzero().flatten()
    assert written.tolist() == [(c - 3) * m + (c - 2)]
    torch.testing.assert_close(out.state["map"][0, :, c - 3, c - 2], expected)


def test_write_is_a_max():
    m, C = 4, 3
    map_flat = torch.zeros(1, C, m * m + 1)
    cells = torch.tensor([[5, 5, m * m]])  # two points in cell 5, one dropped
    big = torch.tensor([[[1.0, 0.5, 9.0], [2.0, 3.0, 9.0], [0.0, 0.0, 9.0]]])
    map_flat = ProjNeuralMapAgent.write(map_flat, big, cells)
    assert map_flat[0, :, 5].tolist() == [1.0, 3.0, 0.0]
    small = torch.full((1, C, 3), 0.25)
    map_flat = ProjNeuralMapAgent.write(map_flat, small, cells)
    assert map_flat[0, :, 5].tolist() == [1.0, 3.0, 0.25]  # lower values do not lower a cell
    assert map_flat[0, :, : m * m].sum() == 4.25  # nothing else written (dropped -> dummy cell)
    inplace = map_flat.clone()
    ProjNeuralMapAgent.write(inplace, big * 2, cells, inplace=True)
    assert inplace[0, :, 5].tolist() == [2.0, 6.0, 0.25]


def test_crop_is_heading_up_and_centred():
    agent = pnm()
    c, m, s = 32, 64, 51
    cs = s // 2
    map_ = torch.zeros(1, 32, m, m)
    map_[0, 0, c - 5, c + 1] = 1.0  # 4 m ahead, 0.8 m right of the start
    crop = agent.read(map_, agent.crop_grid(torch.zeros(1, 2), torch.zeros(1, 1)))
    assert crop.shape == (1, 32, s, s)
    assert crop[0, 0].nonzero().tolist() == [[cs - 5, cs + 1]]
    assert float(crop[0, 0, cs - 5, cs + 1]) == pytest.approx(1.0)
    # Agent at gps (0.8, 0) turned 90 deg left: its ahead is -R, its right is +F. The cell's
    # offset (F, R) = (4 - 0.8, 0.8) m is 0.8 m behind and 3.2 m right: 1 row down, 4 right.
    crop = agent.read(map_, agent.crop_grid(torch.tensor([[0.8, 0.0]]), torch.tensor([[math.pi / 2]])))
    assert crop[0, 0].nonzero().tolist() == [[cs + 1, cs + 4]]
    assert float(crop[0, 0, cs + 1, cs + 4]) == pytest.approx(1.0, abs=1e-5)


def test_map_zeroed_at_episode_start():
    agent = pnm()
    B = 2
    obs = random_obs(1, B)
    obs["depth"] = torch.ones_like(obs["depth"])  # nothing written this step
    state = agent.initial_state(B)
    state["map"] = torch.rand_like(state["map"])
    with torch.no_grad():
        out = agent(obs, state, torch.tensor([[True, False]]))
    assert (out.state["map"][0] == 0).all()
    torch.testing.assert_close(out.state["map"][1], state["map"][1])


# -- sensors, gradients, registry ---------------------------------------------------------------


def test_check_sensors_names_the_missing_ones():
    cls = AGENTS.get("proj_neural_map")
    check_sensors(cls, ["rgb", "depth", "target_class", "previous_action", "gps", "compass"])
    with pytest.raises(ValueError, match="proj_neural_map") as e:
        check_sensors(cls, ["rgb", "depth", "target_class", "previous_action"])
    assert "gps" in str(e.value) and "compass" in str(e.value)
    with pytest.raises(ValueError, match=r"'oracle_ego_map'.*oracle_ego_map"):
        check_sensors(AGENTS.get("oracle_ego_map"), ["rgb", "depth", "target_class", "previous_action"])
    check_sensors(AGENTS.get("no_map"), ["rgb", "depth", "target_class", "previous_action", "gps"])


def actor_loss(out):
    logp = torch.log_softmax(out.logits, -1)
    return -(logp[..., 1] * torch.linspace(-1, 1, logp[..., 1].numel()).view_as(logp[..., 1])).sum()


@pytest.mark.parametrize("name", LEARNED)
def test_actor_loss_gradient_reaches_f_o(name):
    agent = make(name)
    T, B = 3, 2
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[0] = True
    out = agent(random_obs(T, B), agent.initial_state(B), starts)
    actor_loss(out).backward()
    for p in agent.visual.parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0
    if name != "no_map":
        for p in agent.map_encoder.parameters():
            assert p.grad is not None and p.grad.abs().sum() > 0


def test_proj_neural_map_gradient_through_the_map_crop():
    agent = pnm()
    with torch.no_grad():
        agent.visual.fc.weight.zero_()  # cut f_o's direct path: only the map carries its features
    T, B = 3, 2
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[0] = True
    obs = random_obs(T, B)
    obs["gps"].zero_()
    obs["compass"].zero_()
    out = agent(obs, agent.initial_state(B), starts)
    actor_loss(out).backward()
    conv1 = agent.visual.convs[0].weight
    assert conv1.grad is not None and conv1.grad.abs().sum() > 0


def test_registry_configs_match_constructors():
    for name in AGENTS.names():
        cls, cfg_cls = AGENTS.get(name), AGENTS.config_class(name)
        fields = dataclasses.fields(cfg_cls)
        assert fields[0].name == "name" and fields[0].default == name
        params = list(inspect.signature(cls.__init__).parameters)
        assert params[1] == "cfg"
        if issubclass(cls, Policy):
            # Every field is consumed and documented (a """docstring""" line after it).
            src = inspect.getsource(cfg_cls)
            for f in fields[1:]:
                after = src.split(f"    {f.name}:", 1)[1].splitlines()[1].strip()
                assert after.startswith('"""'), f"{name}.{f.name} has no docstring"
            assert cfg_cls().hidden_size > 0
            agent = cls(AGENTS.make_config(name, {"hidden_size": HIDDEN}), obs_shapes=shapes(64), seed=0)
            assert agent.cfg.name == name and agent.hidden_size == HIDDEN
            assert set(cls.required_sensors) >= {"rgb", "depth", "target_class", "previous_action"}
        else:
            cls(AGENTS.make_config(name), seed=0)


def test_seed_makes_init_deterministic_without_touching_global_rng():
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a, b = make("no_map", seed=7), make("no_map", seed=7)
    assert torch.rand(1) == before
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)


@pytest.mark.parametrize("impl", ["unrolled", "packed"])
@pytest.mark.parametrize("name", ["no_map", "proj_neural_map"])
def test_sequence_gru_equals_stepping_with_many_resets_and_carried_state(name, impl):
    """Several resets per env, envs that continue the previous rollout's episode (no start at
    t = 0, non-zero incoming state), an env that never resets: forward, final state and the
    gradients equal stepping one step at a time, with either ``gru_impl``."""
    agent = make(name)
    agent.gru_impl = impl
    T, B = 9, 4
    obs = random_obs(T, B, seed=3)
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[0, 0] = True
    starts[[2, 3, 7], 1] = True  # env 1: three resets, one-step segment at t = 2
    starts[5, 2] = True  # env 2 continues from the incoming state, then resets
    # env 3: continues from the incoming state for all T steps
    g = torch.Generator().manual_seed(5)
    state0 = {k: torch.rand(v.shape, generator=g) for k, v in agent.initial_state(B).items()}

    def run_stepping():
        state, outs = state0, []
        for t in range(T):
            out = agent({k: v[t : t + 1] for k, v in obs.items()}, state, starts[t : t + 1])
            outs.append(out)
            state = out.state
        return torch.cat([o.logits for o in outs]), torch.cat([o.value for o in outs]), state

    agent.zero_grad()
    seq = agent(obs, state0, starts)
    (seq.logits.square().sum() + seq.value.sum()).backward()
    grads = {n: p.grad.clone() for n, p in agent.named_parameters() if p.grad is not None}
    agent.zero_grad()
    logits, values, state = run_stepping()
    (logits.square().sum() + values.sum()).backward()
    torch.testing.assert_close(logits, seq.logits, atol=1e-5, rtol=0)
    torch.testing.assert_close(values, seq.value, atol=1e-5, rtol=0)
    for k in state:
        torch.testing.assert_close(state[k].detach(), seq.state[k].detach(), atol=1e-5, rtol=0)
    assert grads.keys() == {n for n, p in agent.named_parameters() if p.grad is not None}
    for n, p in agent.named_parameters():
        if p.grad is not None:
            torch.testing.assert_close(p.grad, grads[n], atol=1e-4, rtol=1e-4, msg=lambda m: f"{n}: {m}")


@pytest.mark.parametrize("impl", ["unrolled", "packed"])
def test_sequence_gru_equals_the_span_reference(impl):
    from multion.agents.nets import gru_spans

    agent = make("no_map")
    agent.gru_impl = impl
    g = torch.Generator().manual_seed(9)
    T, B = 16, 5
    x = torch.randn(T, B, agent.gru.input_size, generator=g)
    h = torch.randn(1, B, HIDDEN, generator=g)
    starts = torch.rand(T, B, generator=g) < 0.25
    with torch.no_grad():
        y1, h1 = agent._run_gru(x, h, starts)
        y2, h2 = gru_spans(agent.gru, x, h, starts)
    torch.testing.assert_close(y1, y2, atol=1e-5, rtol=0)
    torch.testing.assert_close(h1, h2, atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", ["no_map", "proj_neural_map", "oracle_map", "oracle_ego_map"])
def test_agents_take_their_sizes_from_a_gymnasium_dict_space(name):
    """The env's ``single_observation_space`` (a gymnasium Dict) sizes the CNNs: 96 x 96 images
    and 30 x 30 oracle crops, not the 64 / 50 defaults (``key in Dict`` tests a sample, not a key)."""
    from gymnasium import spaces

    size, crop = 96, 30
    space = spaces.Dict(
        {
            "rgb": spaces.Box(0, 255, (size, size, 3), np.uint8),
            "depth": spaces.Box(0, 1, (size, size, 1), np.float32),
            "target_class": spaces.Box(0, 7, (1,), np.int64),
            "previous_action": spaces.Box(0, 4, (1,), np.int64),
            "gps": spaces.Box(-1e3, 1e3, (2,), np.float32),
            "compass": spaces.Box(-4, 4, (1,), np.float32),
            "oracle_map": spaces.Box(0, 9, (crop, crop, 2), np.uint8),
            "oracle_ego_map": spaces.Box(0, 9, (crop, crop, 1), np.uint8),
        }
    )
    agent = AGENTS.get(name)(AGENTS.make_config(name, {"hidden_size": HIDDEN}), space, seed=0)
    assert agent.image_size == (size, size)
    obs = random_obs(2, 2, size=size, crop=crop)
    out = agent(obs, agent.initial_state(2), torch.ones(2, 2, dtype=torch.bool))
    assert out.logits.shape == (2, 2, 4)

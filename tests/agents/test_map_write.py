"""The fast map update (``map_write.cumulative_max_write``) against the step-by-step reference:
the same maps, crops, outputs, losses and gradients on random sequences with resets inside."""

from __future__ import annotations

import pytest
import torch

from multion.agents import AGENTS
from multion.agents.map_write import cumulative_max_write
from tests.agents.test_agents import HIDDEN, random_obs, shapes


def reference_maps(features, cells, starts, init):
    """The maps after each step by plain scatter_reduce, one step at a time (autograd through it)."""
    T, B, C, P = features.shape
    run = torch.cat([init, init.new_zeros(B, C, 1)], 2)
    out = []
    for t in range(T):
        run = run * (~starts[t]).to(run.dtype).view(B, 1, 1)
        idx = cells[t].unsqueeze(1).expand(B, C, P)
        run = run.scatter_reduce(2, idx, features[t], reduce="amax", include_self=True)
        out.append(run[..., :-1])
    return torch.stack(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["numba", "torch"])
def test_maps_and_feature_gradients_equal_the_step_by_step_scatter(seed, dtype):
    """float32 on the CPU runs the numba kernels; other dtypes (and devices) the torch ops."""
    g = torch.Generator().manual_seed(seed)
    T, B, C, P, X = 12, 3, 4, 9, 16
    # Distinct positive features (no ties), few cells so that points collide and overwrite.
    feats = (torch.randperm(T * B * C * P, generator=g).to(dtype) / (T * B * C * P) + 0.01).view(T, B, C, P)
    feats.requires_grad_(True)
    cells = torch.randint(0, X + 1, (T, B, P), generator=g)  # X = dropped
    starts = torch.rand(T, B, generator=g) < 0.15
    starts[0] = torch.tensor([True, False, False])
    init = (torch.rand(B, C, X, generator=g, dtype=dtype) * 0.5).requires_grad_(True)
    weights = torch.randn(T, B, C, X, generator=g, dtype=dtype)
    w_last = torch.randn(B, C, X, generator=g, dtype=dtype)

    maps, last = cumulative_max_write(feats, cells, starts, init)
    ref = reference_maps(feats, cells, starts, init)
    torch.testing.assert_close(maps, ref)
    torch.testing.assert_close(last, ref[-1])
    # gradients into the features and the incoming map, through every map and the last one
    grad, grad_init = torch.autograd.grad((maps * weights).sum() + (last * w_last).sum(), [feats, init])
    grad_ref, grad_init_ref = torch.autograd.grad((ref * weights).sum() + (ref[-1] * w_last).sum(), [feats, init])
    torch.testing.assert_close(grad, grad_ref)
    torch.testing.assert_close(grad_init, grad_init_ref)
    assert grad.abs().sum() > 0 and grad_init.abs().sum() > 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["numba", "torch"])
def test_a_reset_ends_every_source_of_that_env(dtype):
    """A feature written before a reset gets no gradient from the maps after it."""
    feats = torch.tensor([[[[1.0]]], [[[0.5]]], [[[0.25]]]], dtype=dtype, requires_grad=True)  # T=3, B=C=P=1
    cells = torch.zeros(3, 1, 1, dtype=torch.long)
    starts = torch.tensor([[True], [False], [True]])
    maps, _ = cumulative_max_write(feats, cells, starts, torch.zeros(1, 1, 2, dtype=dtype))
    assert maps[:, 0, 0, 0].tolist() == [1.0, 1.0, 0.25]
    (grad,) = torch.autograd.grad(maps[:, 0, 0, 0].sum(), feats)
    assert grad.flatten().tolist() == [2.0, 0.0, 1.0]  # steps 0-1 from the first, step 2 its own


def _pair(update: str = "fast", **overrides):
    cfg = {"hidden_size": HIDDEN, "map_size": 32, "crop_size": 21, "projection_grid": 12, **overrides}
    fast = AGENTS.get("proj_neural_map")(
        AGENTS.make_config("proj_neural_map", {**cfg, "map_update": update}), obs_shapes=shapes(64), seed=0
    )
    ref = AGENTS.get("proj_neural_map")(
        AGENTS.make_config("proj_neural_map", {**cfg, "map_update": "reference"}), obs_shapes=shapes(64), seed=0
    )
    ref.load_state_dict(fast.state_dict())
    return fast, ref


@pytest.mark.parametrize("update, crop_mode", [("fast", "bilinear"), ("fused", "bilinear"), ("fused", "nearest")])
@pytest.mark.parametrize("seed", [0, 3])
def test_agent_outputs_losses_and_gradients_equal_the_reference(seed, update, crop_mode):
    """``map_update=fast`` and ``fused`` against the step-by-step replay."""
    fast, ref = _pair(update, crop_mode=crop_mode)
    T, B = 10, 3
    obs = random_obs(T, B, seed=seed)
    obs["gps"] = obs["gps"] * 0.5  # stay within the 24-cell map more often
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[0, 0] = True
    starts[4, 1] = True
    starts[7, :] = True
    state = fast.initial_state(B)
    state["map"] = torch.rand(state["map"].shape, generator=torch.Generator().manual_seed(seed)) * 0.3
    outs = []
    # The two run f_o's convolutions on batches of different shapes; oneDNN picks a kernel per shape,
    # and on some CPUs (an AMD EPYC with AVX512) two kernels' float32 sums differ by up to 2e-4 in a
    # conv weight's gradient. torch's own kernels keep that difference at rounding level, so the
    # comparison is of the map update, not of oneDNN's kernel choice.
    with torch.backends.mkldnn.flags(enabled=False):
        for agent in (fast, ref):
            agent.zero_grad()
            out = agent(obs, {k: v.clone() for k, v in state.items()}, starts)
            loss = out.logits.logsumexp(-1).sum() + (out.value**2).sum() + out.features.pow(2).mean()
            loss.backward()
            outs.append((out, loss, {n: p.grad.clone() for n, p in agent.named_parameters() if p.grad is not None}))
    (of, lf, gf), (orf, lr, gr) = outs
    torch.testing.assert_close(of.logits, orf.logits)
    torch.testing.assert_close(of.value, orf.value)
    torch.testing.assert_close(of.state["map"], orf.state["map"].detach())
    torch.testing.assert_close(lf, lr)
    assert gf.keys() == gr.keys()
    for name in gf:
        torch.testing.assert_close(gf[name], gr[name], rtol=1e-4, atol=1e-6, msg=lambda m: f"{name}: {m}")
    assert gf["visual.convs.0.weight"].abs().sum() > 0  # the map's gradient reaches f_o


def test_acting_uses_the_in_place_path_and_agrees():
    fast, ref = _pair()
    obs = {k: v[:1] for k, v in random_obs(1, 2).items()}
    starts = torch.ones(1, 2, dtype=torch.bool)
    with torch.no_grad():
        a = fast(obs, fast.initial_state(2), starts)
        b = ref(obs, ref.initial_state(2), starts)
    torch.testing.assert_close(a.logits, b.logits)
    torch.testing.assert_close(a.state["map"], b.state["map"])

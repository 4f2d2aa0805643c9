"""Diagnostics worked out by hand: explained variance of a known array, action shares of a known
rollout, the wrong-FOUND share, and the per-loss gradient norms and clipping (joint / separate) of
a tiny model whose gradients are written down in closed form; both modes on two gloo ranks equal
one rank with all the data."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from multion.sim.simulator import Action
from multion.train.diagnostics import (
    ACTION_NAMES,
    action_shares,
    explained_variance,
    rollout_diagnostics,
    rollout_sums,
)
from multion.train.gradients import clip_factor, grad_norm, minibatch_gradient, sum_terms


# -- rollout diagnostics ------------------------------------------------------------------------
def test_explained_variance_of_known_arrays():
    ret = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    # residual [0, 0, 0, -1]: Var = 0.25 - 0.0625 = 0.1875; Var[returns] = 1.25 -> 1 - 0.15
    assert explained_variance(torch.tensor([[1.0, 2.0], [3.0, 5.0]]), ret) == pytest.approx(0.85)
    assert explained_variance(ret.clone(), ret) == pytest.approx(1.0)
    assert explained_variance(torch.full_like(ret, 2.5), ret) == pytest.approx(0.0)  # the mean: 0
    assert explained_variance(ret + 1.0, ret) == pytest.approx(1.0)  # a constant bias: Var[residual] = 0
    assert explained_variance(-ret, ret) == pytest.approx(1 - 4.0)  # worse than the mean
    assert math.isnan(explained_variance(torch.zeros(3), torch.ones(3)))  # Var[returns] = 0
    v, r = np.random.default_rng(0).normal(size=(2, 50))
    assert explained_variance(torch.tensor(v), torch.tensor(r)) == pytest.approx(1 - np.var(r - v) / np.var(r))


def test_action_shares_of_a_known_rollout():
    assert ACTION_NAMES == tuple(a.name.lower() for a in Action)
    actions = torch.tensor([[0, 1, 1], [2, 3, 1]])
    assert action_shares(actions) == pytest.approx({"found": 1 / 6, "forward": 3 / 6, "left": 1 / 6, "right": 1 / 6})
    assert action_shares(torch.ones(4, 2, dtype=torch.long)) == {
        "found": 0.0,
        "forward": 1.0,
        "left": 0.0,
        "right": 0.0,
    }


def test_wrong_found_share_and_summing_over_ranks():
    v, r = torch.tensor([[0.5, 1.0], [0.0, 2.0]]), torch.tensor([[1.0, 1.0], [0.0, 3.0]])
    a = torch.tensor([[0, 1], [1, 2]])
    logs = rollout_diagnostics(rollout_sums(v, r, a, episodes_ended=4, wrong_found=1))
    assert logs["diag/wrong_found"] == 0.25 and logs["diag/episodes_ended"] == 4
    assert "diag/wrong_found" not in rollout_diagnostics(rollout_sums(v, r, a, 0, 0))  # no episode ended
    # two "ranks": the sum of their vectors gives the diagnostics of the concatenated rollout
    both = rollout_sums(v[:, :1], r[:, :1], a[:, :1], 3, 1) + rollout_sums(v[:, 1:], r[:, 1:], a[:, 1:], 1, 0)
    assert rollout_diagnostics(both) == pytest.approx(rollout_diagnostics(rollout_sums(v, r, a, 4, 1)))


# -- gradients of a tiny model --------------------------------------------------------------------
# Parameters s (shared trunk), a (PPO's head), b (an auxiliary head); constants u, c, q.
#   ppo   = 0.5 |s|^2 + a . u          d/ds = s,      d/da = u, d/db = 0
#   aux/x = 0.25 (c . s + 0.5 |b|^2)   d/ds = 0.25 c, d/da = 0, d/db = 0.25 b
#   aux/y = 0.5 (q . s)                d/ds = 0.5 q
S, U, B = np.array([1.0, 2.0, 2.0]), np.array([0.0, 3.0]), np.array([4.0, 0.0])
C, Q = np.array([2.0, 0.0, -4.0]), np.array([0.0, 2.0, 0.0])


def tiny(two_aux=True):
    s, a, b = (torch.tensor(x, dtype=torch.float32, requires_grad=True) for x in (S, np.zeros(2), B))
    u, c, q = (torch.tensor(x, dtype=torch.float32) for x in (U, C, Q))
    terms = {"ppo": 0.5 * (s * s).sum() + (a * u).sum(), "aux/x": 0.25 * ((c * s).sum() + 0.5 * (b * b).sum())}
    if two_aux:
        terms["aux/y"] = 0.5 * (q * s).sum()
    return [s, a, b], terms


G_PPO = [S, U, np.zeros(2)]
G_X = [0.25 * C, np.zeros(2), 0.25 * B]
G_Y = [0.5 * Q, np.zeros(2), np.zeros(2)]


def norm(parts):
    return float(np.sqrt(sum((p**2).sum() for p in parts)))


def add(*gs, scales=None):
    scales = scales or [1.0] * len(gs)
    return [sum(k * g[i] for k, g in zip(scales, gs)) for i in range(3)]


def grads(params):
    return [p.grad.detach().numpy().astype(np.float64) for p in params]


def test_hand_gradients_norms_and_joint_clip():
    params, terms = tiny()
    total_g = add(G_PPO, G_X, G_Y)
    loss, logs = minibatch_gradient(params, terms, sum_terms(terms), max_norm=1.0, per_loss=True)
    assert loss == pytest.approx(float(sum_terms(tiny()[1]).detach()))
    assert logs["diag/grad_norm/ppo"] == pytest.approx(norm(G_PPO))  # sqrt(9 + 9) = 4.243
    assert logs["diag/grad_norm/aux/x"] == pytest.approx(norm(G_X))  # sqrt(0.25 + 1 + 1) = 1.5
    assert logs["diag/grad_norm/aux/y"] == pytest.approx(norm(G_Y))  # 1
    assert logs["diag/grad_norm/aux"] == pytest.approx(norm(add(G_X, G_Y)))
    assert logs["diag/grad_norm/total"] == logs["loss/grad_norm"] == pytest.approx(norm(total_g), rel=1e-6)
    f = 1.0 / norm(total_g)
    assert logs["diag/clip_factor"] == logs["diag/clip_factor_aux"] == pytest.approx(f)
    for got, want in zip(grads(params), total_g):
        np.testing.assert_allclose(got, f * want, rtol=1e-5)
    # without the per-loss norms: the same step (bitwise), and only the cheap keys
    p2, t2 = tiny()
    _, logs2 = minibatch_gradient(p2, t2, sum_terms(t2), max_norm=1.0)
    assert set(logs2) == {"loss/grad_norm", "diag/grad_norm/total", "diag/clip_factor", "diag/clip_factor_aux"}
    assert all(torch.equal(x.grad, y.grad) for x, y in zip(params, p2))
    # a norm under the clip leaves the gradient alone
    p3, t3 = tiny()
    _, logs3 = minibatch_gradient(p3, t3, sum_terms(t3), max_norm=100.0)
    assert logs3["diag/clip_factor"] == 1.0
    for got, want in zip(grads(p3), total_g):
        np.testing.assert_allclose(got, want, rtol=1e-6)


def test_separate_clips_ppo_and_aux_apart():
    g_aux = add(G_X, G_Y)
    for per_loss in (False, True):
        params, terms = tiny()
        _, logs = minibatch_gradient(
            params, terms, sum_terms(terms), max_norm=1.0, mode="separate", aux_max_norm=0.5, per_loss=per_loss
        )
        f_ppo, f_aux = 1.0 / norm(G_PPO), 0.5 / norm(g_aux)
        assert logs["diag/clip_factor"] == pytest.approx(f_ppo) and logs["diag/clip_factor_aux"] == pytest.approx(f_aux)
        assert logs["diag/grad_norm/ppo"] == pytest.approx(norm(G_PPO))
        assert logs["diag/grad_norm/aux"] == pytest.approx(norm(g_aux))
        assert logs["diag/grad_norm/total"] == pytest.approx(norm(add(G_PPO, g_aux)))
        assert ("diag/grad_norm/aux/x" in logs) == per_loss
        for got, want in zip(grads(params), add(G_PPO, g_aux, scales=[f_ppo, f_aux])):
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    # aux_max_norm None: ppo.max_grad_norm; clips that do not bind: the plain sum
    params, terms = tiny()
    _, logs = minibatch_gradient(params, terms, sum_terms(terms), max_norm=2.0, mode="separate")
    assert logs["diag/clip_factor_aux"] == pytest.approx(min(1.0, 2.0 / norm(g_aux)))
    params, terms = tiny()
    minibatch_gradient(params, terms, sum_terms(terms), max_norm=1e3, mode="separate", aux_max_norm=1e3)
    for got, want in zip(grads(params), add(G_PPO, g_aux)):
        np.testing.assert_allclose(got, want, rtol=1e-6)


def test_lagged_factors_take_one_backward_pass_of_the_scaled_sum():
    """separate with factors measured earlier: the gradient is f_ppo * PPO's + f_aux * aux's (by
    hand), one backward pass, and the sum is bounded by the two clips together."""
    g_aux = add(G_X, G_Y)
    params, terms = tiny()
    _, exact = minibatch_gradient(params, terms, sum_terms(terms), max_norm=1.0, mode="separate", aux_max_norm=0.5)
    want = grads(params)
    p2, t2 = tiny()
    calls = []
    hook = torch.autograd.graph.register_multi_grad_hook(p2, lambda g: calls.append(1), mode="any")
    _, lagged = minibatch_gradient(
        p2,
        t2,
        sum_terms(t2),
        max_norm=1.0,
        mode="separate",
        aux_max_norm=0.5,
        factors=(exact["diag/clip_factor"], exact["diag/clip_factor_aux"]),
    )
    hook.remove()
    assert len(calls) == 1  # one backward pass
    for got, w in zip(grads(p2), want):
        np.testing.assert_allclose(got, w, rtol=1e-5, atol=1e-7)
    assert lagged["diag/clip_factor"] == exact["diag/clip_factor"] and "diag/grad_norm/ppo" not in lagged
    # stale factors (1, 1) on a big gradient: the scaled sum is clipped to 1.0 + 0.5
    p3, t3 = tiny()
    _, logs = minibatch_gradient(
        p3, t3, sum_terms(t3), max_norm=1.0, mode="separate", aux_max_norm=0.5, factors=(1.0, 1.0)
    )
    full = add(G_PPO, g_aux)
    assert logs["diag/grad_norm/scaled"] == pytest.approx(norm(full), rel=1e-6)
    assert norm(grads(p3)) == pytest.approx(1.5, rel=1e-5)
    for got, w in zip(grads(p3), full):
        np.testing.assert_allclose(got, w * 1.5 / norm(full), rtol=1e-5, atol=1e-7)
    # per-loss norms (a diagnostic minibatch) always measure: factors are ignored there
    p4, t4 = tiny()
    _, logs = minibatch_gradient(
        p4, t4, sum_terms(t4), max_norm=1.0, mode="separate", aux_max_norm=0.5, factors=(1.0, 1.0), per_loss=True
    )
    assert logs["diag/clip_factor"] == pytest.approx(exact["diag/clip_factor"]) and "diag/grad_norm/aux/x" in logs


def test_the_reference_crowding_case_is_what_separate_fixes():
    """PPO's norm 0.3 and an aux gradient of 0.8 under max_grad_norm 0.2: joint scales PPO's part by
    about 0.2 / 0.85; separate by 0.2 / 0.3 (two orthogonal gradients, norms exact)."""
    s = torch.zeros(2, requires_grad=True)
    terms = {"ppo": 0.3 * s[0], "aux/x": 0.8 * s[1]}
    _, joint = minibatch_gradient([s], terms, sum_terms(terms), max_norm=0.2)
    assert joint["diag/clip_factor"] == pytest.approx(0.2 / math.hypot(0.3, 0.8), rel=1e-5)
    s2 = torch.zeros(2, requires_grad=True)
    terms = {"ppo": 0.3 * s2[0], "aux/x": 0.8 * s2[1]}
    _, sep = minibatch_gradient([s2], terms, sum_terms(terms), max_norm=0.2, mode="separate", aux_max_norm=0.2)
    assert sep["diag/clip_factor"] == pytest.approx(0.2 / 0.3, rel=1e-5)
    np.testing.assert_allclose(s2.grad.numpy(), [0.2, 0.2], rtol=1e-5)


def test_no_aux_terms_and_bad_mode():
    s = torch.tensor([3.0, 4.0], requires_grad=True)
    terms = {"ppo": 0.5 * (s * s).sum()}
    _, logs = minibatch_gradient([s], terms, terms["ppo"], max_norm=1.0, mode="separate")
    assert logs["diag/grad_norm/ppo"] == pytest.approx(5.0) and "diag/clip_factor_aux" not in logs
    np.testing.assert_allclose(s.grad.numpy(), [0.6, 0.8], rtol=1e-5)
    assert grad_norm([None, torch.tensor([3.0, 4.0])]) == pytest.approx(5.0) and grad_norm([None]) == 0.0
    assert clip_factor(0.5, 0.2) == pytest.approx(0.4, rel=1e-5) and clip_factor(0.1, 0.2) == 1.0
    with pytest.raises(ValueError, match=r"loss.aux_grad_mode='both' is invalid: valid: joint, separate"):
        minibatch_gradient([s], terms, terms["ppo"], max_norm=1.0, mode="both")


# -- two gloo ranks ------------------------------------------------------------------------------
DATA = torch.tensor([[1.0, -2.0, 0.5], [0.3, 1.0, 2.0], [-1.0, 0.0, 1.5], [2.0, 1.0, -0.5]])


def data_terms(params, rows):
    s, a, b = params
    x = DATA[rows]
    h = torch.tanh(x * s)  # a shared trunk
    return {
        "ppo": ((h @ a) ** 2).mean(),
        "aux/x": 0.25 * ((h @ b - 1.0) ** 2).mean(),
        "aux/y": 0.25 * (h.sum(1) ** 2).mean(),
    }


def fresh():
    torch.manual_seed(0)
    return [torch.randn(3, requires_grad=True), torch.randn(3, requires_grad=True), torch.randn(3, requires_grad=True)]


def _rank(rank, path, mode, per_loss, out):
    import torch.distributed as tdist

    from multion.train.distributed import Distributed, LaunchInfo

    tdist.init_process_group("gloo", init_method=f"file://{path}", rank=rank, world_size=2)
    try:
        d = Distributed(LaunchInfo(rank, 2, rank, "torchrun"), "gloo", torch.device("cpu"))
        params = fresh()
        terms = data_terms(params, slice(2 * rank, 2 * rank + 2))
        loss, logs = minibatch_gradient(
            params, terms, sum_terms(terms), max_norm=0.3, mode=mode, aux_max_norm=0.1, dist=d, per_loss=per_loss
        )
        torch.save({"grads": [p.grad for p in params], "loss": loss, "logs": logs}, f"{out}.{rank}")
    finally:
        tdist.destroy_process_group()


@pytest.mark.parametrize("mode, per_loss", [("joint", True), ("separate", False), ("separate", True)])
def test_two_ranks_clip_the_mean_gradient_as_one_rank_with_all_the_data(tmp_path, mode, per_loss):
    import torch.multiprocessing as mp

    out = str(tmp_path / "res")
    mp.spawn(_rank, args=(str(tmp_path / "pg"), mode, per_loss, out), nprocs=2, join=True)
    params = fresh()
    terms = data_terms(params, slice(0, 4))
    loss, logs = minibatch_gradient(
        params, terms, sum_terms(terms), max_norm=0.3, mode=mode, aux_max_norm=0.1, per_loss=per_loss
    )
    for r in (0, 1):
        res = torch.load(f"{out}.{r}")
        assert res["loss"] == pytest.approx(loss, rel=1e-5)
        assert res["logs"] == pytest.approx(logs, rel=1e-4)
        for got, want in zip(res["grads"], params):
            torch.testing.assert_close(got, want.grad, rtol=1e-5, atol=1e-6)
    assert logs["diag/clip_factor"] < 1.0 and logs["diag/clip_factor_aux"] < 1.0  # the clips did bind

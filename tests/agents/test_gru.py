"""``unrolled_gru`` against ``torch.nn.GRU`` stepped one step at a time, and the agents' two GRU paths."""

from __future__ import annotations

import pytest
import torch

from multion.agents.gru import GRU_IMPLS, resolve_gru_impl, unrolled_gru


def stepped(gru: torch.nn.GRU, x: torch.Tensor, h: torch.Tensor, starts: torch.Tensor):
    """The slow reference: one ``torch.nn.GRU`` call per step, the state zeroed at each start."""
    outs = []
    for t in range(x.shape[0]):
        h = h * (~starts[t]).to(h.dtype).view(1, -1, 1)
        o, h = gru(x[t : t + 1], h)
        outs.append(o)
    return torch.cat(outs), h


@pytest.mark.parametrize("T, B, p_reset", [(1, 3, 0.0), (12, 4, 0.0), (12, 4, 0.3), (30, 2, 0.5)])
def test_unrolled_gru_equals_stepping_values_and_every_gradient(T, B, p_reset):
    g = torch.Generator().manual_seed(T * 10 + B)
    gru = torch.nn.GRU(7, 5)
    with torch.no_grad():
        for p in gru.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.5)  # biases too: every term of the equations
    x = torch.randn(T, B, 7, generator=g, requires_grad=True)
    h = torch.randn(1, B, 5, generator=g, requires_grad=True)
    starts = torch.rand(T, B, generator=g) < p_reset
    starts[0, 0] = True  # one env starts fresh, the others carry h in
    wy, wh = torch.randn(T, B, 5, generator=g), torch.randn(1, B, 5, generator=g)
    inputs = [x, h, *gru.parameters()]

    y1, h1 = stepped(gru, x, h, starts)
    g1 = torch.autograd.grad((y1 * wy).sum() + (h1 * wh).sum(), inputs)
    y2, h2 = unrolled_gru(gru, x, h, starts)
    g2 = torch.autograd.grad((y2 * wy).sum() + (h2 * wh).sum(), inputs)
    torch.testing.assert_close(y2, y1, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(h2, h1, atol=1e-6, rtol=1e-5)
    for name, a, b in zip(["x", "h", *(n for n, _ in gru.named_parameters())], g2, g1):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4, msg=lambda m: f"d/d{name}: {m}")


def test_unrolled_gru_state_carries_nothing_across_a_reset():
    gru = torch.nn.GRU(3, 4)
    x = torch.randn(6, 2, 3)
    starts = torch.zeros(6, 2, dtype=torch.bool)
    starts[3] = True
    y_hot, _ = unrolled_gru(gru, x, torch.randn(1, 2, 4) * 10, starts)
    y_cold, _ = unrolled_gru(gru, x[3:], torch.zeros(1, 2, 4), torch.zeros(3, 2, dtype=torch.bool))
    torch.testing.assert_close(y_hot[3:], y_cold)


def test_unrolled_gru_refuses_what_it_does_not_compute():
    with pytest.raises(ValueError, match="one-layer, unidirectional"):
        unrolled_gru(
            torch.nn.GRU(3, 4, num_layers=2),
            torch.randn(2, 1, 3),
            torch.zeros(2, 1, 4),
            torch.zeros(2, 1, dtype=torch.bool),
        )


def test_gru_impl_resolution_and_its_error():
    assert resolve_gru_impl("auto", "cpu") == "unrolled"
    assert resolve_gru_impl("auto", "cuda") == "packed"
    assert resolve_gru_impl("packed", "cpu") == "packed"
    with pytest.raises(ValueError, match=r"gru_impl='fast' is invalid: valid: " + ", ".join(GRU_IMPLS)):
        resolve_gru_impl("fast", "cpu")

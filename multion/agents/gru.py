"""A one-layer GRU over a (T, B) sequence with episode resets, as one autograd node.

``torch.nn.GRU`` on the CPU records every time step's gates in the autograd graph and, for the
PPO update's episode segments, runs a packed sequence; with the few sequences of a recurrent
minibatch (4 envs) each step is a handful of tiny operations, and the backward adds one weight
gradient per step. ``unrolled_gru`` computes the same function (``torch.nn.GRU``'s equations,
below) with a hand-written backward:

* **Forward:** the input projection ``x W_ih^T + b_ih`` of all T x B steps in one matrix
  product; then per step ``gh = h W_hh^T + b_hh`` and the gates. A reset at step t multiplies the
  incoming state by 0 (``keep[t] = 0``), which equals starting a fresh sequence there.
* **Backward:** per step, in reverse, only the gates' elementwise derivatives and
  ``dh_{t-1} = dgh_t W_hh`` (times ``keep[t]``); the weight gradients are two matrix products over
  all steps at the end (``dW_hh = dGH^T H_in``, ``dW_ih = dGI^T X``), not T small ones.

GRU (PyTorch's gate order r, z, n)::

    r = sigmoid(W_ir x + b_ir + W_hr h + b_hr)
    z = sigmoid(W_iz x + b_iz + W_hz h + b_hz)
    n = tanh(W_in x + b_in + r * (W_hn h + b_hn))
    h' = (1 - z) * n + z * h

It is tested against ``torch.nn.GRU`` stepped one step at a time (values and every gradient).
"""

from __future__ import annotations

from typing import Tuple

import torch

GRU_IMPLS = ("auto", "unrolled", "packed")
"""Valid ``gru_impl`` values: how the PPO update runs the GRU over a sequence (acting, one step at a
time, always calls ``torch.nn.GRU``). ``unrolled``: ``unrolled_gru``; ``packed``: ``torch.nn.GRU`` on
a packed sequence of the episode segments (cuDNN's fused kernels on a GPU); ``auto``: ``packed`` on
CUDA, ``unrolled`` elsewhere."""


def resolve_gru_impl(name: str, device_type: str) -> str:
    """``unrolled`` or ``packed`` for the ``gru_impl`` value ``name`` on a device of ``device_type``."""
    if name not in GRU_IMPLS:
        raise ValueError(f"gru_impl={name!r} is invalid: valid: {', '.join(GRU_IMPLS)}")
    if name == "auto":
        return "packed" if device_type == "cuda" else "unrolled"
    return name


class _UnrolledGRU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, h0, keep, w_ih, w_hh, b_ih, b_hh):  # noqa: D102 - see the module docstring
        T, B, _ = x.shape
        H = h0.shape[-1]
        resets = set(torch.nonzero((keep != 1).any(dim=1)).flatten().tolist())
        gi = torch.addmm(b_ih, x.reshape(T * B, -1), w_ih.t()).view(T, B, 3, H)
        w_hh_t = w_hh.t().contiguous()  # a contiguous (H, 3H): the per-step product reads it faster
        gh = x.new_empty(T, B, 3, H)  # W_hh h + b_hh
        gates = x.new_empty(T, B, 3, H)  # r, z, n after their activations
        y = x.new_empty(T, B, H)
        h0 = h0 * keep[0].unsqueeze(1) if 0 in resets else h0
        h = h0
        for t, (gi_t, gh_t, g_t, y_t) in enumerate(zip(gi.unbind(0), gh.unbind(0), gates.unbind(0), y.unbind(0))):
            if t in resets and t > 0:
                h = h * keep[t].unsqueeze(1)
            torch.addmm(b_hh, h, w_hh_t, out=gh_t.view(B, 3 * H))
            rz = g_t[:, :2]
            torch.add(gi_t[:, :2], gh_t[:, :2], out=rz).sigmoid_()
            n = g_t[:, 2]
            torch.addcmul(gi_t[:, 2], g_t[:, 0], gh_t[:, 2], out=n).tanh_()
            torch.addcmul(n, g_t[:, 1], h - n, out=y_t)
            h = y_t
        ctx.save_for_backward(x, h0, keep, w_ih, w_hh, y, gates, gh)
        ctx.resets = resets
        return y, y[-1].clone()

    @staticmethod
    def backward(ctx, grad_y, grad_h):  # noqa: D102
        x, h0, keep, w_ih, w_hh, y, gates, gh = ctx.saved_tensors
        T, B, H = y.shape
        h_in = torch.cat([h0.unsqueeze(0), y[:-1]], 0)  # the state each step starts from ...
        h_in[1:] *= keep[1:].unsqueeze(-1)  # ... after its reset (h0 is already masked)
        r, z, n = gates.unbind(2)
        # d pre-activation / dh_t of each gate, for all steps at once (elementwise, no recurrence):
        # dgh_t = dh_t * c[t] (r, z, n parts), dgi_t = the same with the n part dh_t * c_n.
        c_n = (1 - z) * (1 - n * n)  # tanh' through (1 - z)
        c = torch.stack([c_n * gh[:, :, 2] * r * (1 - r), (h_in - n) * z * (1 - z), c_n * r], 2)
        dgh = x.new_empty(T, B, 3, H)
        dhs = x.new_empty(T, B, H)  # dL/dh_t (through the output and the later steps)
        carry = grad_h  # autograd materialises absent output gradients as zeros
        resets = ctx.resets
        for t in range(T - 1, -1, -1):
            dh = torch.add(carry, grad_y[t], out=dhs[t])
            dgh_t = torch.mul(dh.unsqueeze(1), c[t], out=dgh[t])
            carry = torch.addmm(dh * z[t], dgh_t.view(B, 3 * H), w_hh)
            if t in resets:
                carry = carry * keep[t].unsqueeze(1)
        dgi = dgh.clone()
        dgi[:, :, 2] = dhs * c_n
        dgi2, dgh2 = dgi.view(T * B, 3 * H), dgh.view(T * B, 3 * H)
        dx = (dgi2 @ w_ih).view_as(x) if ctx.needs_input_grad[0] else None
        d_w_ih = dgi2.t() @ x.reshape(T * B, -1)
        d_w_hh = dgh2.t() @ h_in.view(T * B, H)
        return dx, carry, None, d_w_ih, d_w_hh, dgi2.sum(0), dgh2.sum(0)


def unrolled_gru(
    gru: torch.nn.GRU, x: torch.Tensor, h: torch.Tensor, starts: torch.Tensor
) -> Tuple[torch.Tensor, torch.Tensor]:
    """``gru`` (one layer, unidirectional, with biases) over ``x`` (T, B, I) from ``h`` (1, B, H),
    the state zeroed before step t of env b where ``starts[t, b]``: (outputs (T, B, H), last state
    (1, B, H)), as stepping ``gru`` one step at a time."""
    if gru.num_layers != 1 or gru.bidirectional or not gru.bias or gru.batch_first:
        raise ValueError("unrolled_gru needs a one-layer, unidirectional GRU with biases and (T, B, I) inputs")
    keep = (~starts.bool()).to(x.dtype)
    y, hn = _UnrolledGRU.apply(x, h[0], keep, gru.weight_ih_l0, gru.weight_hh_l0, gru.bias_ih_l0, gru.bias_hh_l0)
    return y, hn.unsqueeze(0)

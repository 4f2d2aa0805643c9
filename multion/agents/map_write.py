"""The map writes of a whole sequence at once, for ProjNeuralMap's PPO update.

The step-by-step reference (``ProjNeuralMapAgent._embed_steps``) replays a sequence one step at a
time: ``map_t = max(map_{t-1} (zeroed at a reset), scatter_max(features_t))`` and crops ``map_t``.
Autograd then keeps one (B, C, M * M) map per step, and the backward of every ``scatter_reduce``
works over whole maps (masks, fills and copies of B * C * M * M elements per step): it was 8x
slower than NoMap's update.

``cumulative_max_write`` computes the same T maps with one autograd node whose backward is two
batched gathers:

* **Forward** (no autograd; a numba kernel on the CPU, parallel over envs and channels, torch
  ops elsewhere): the running map is updated in place step by step, and so is, for every cell,
  the *source* of its value: the (step, point) of the feature that holds the max, the incoming
  map, or none (0 after a reset). A source that takes its cell at step s keeps it until the cell
  is overwritten by a larger feature or its env resets, at step e (exclusive); one that is still
  there at the end also carries the last map (row T of the time axis, e = T + 1).
* **Backward** (a numba kernel on the CPU, torch ops elsewhere): a map value that is a source's feature passes
  its gradient to that feature, so
  the feature's gradient is the sum of the maps' gradients over its interval,
  ``sum_{t = s}^{e - 1} dL/dmap_t[cell] = P[e, cell] - P[s, cell]`` with ``P`` the cumulative sum
  over time of the maps' gradients, the last map's gradient as row T (one ``cumsum`` and two
  ``gather``s, no loop); the incoming map's cells get theirs the same way (interval ``[0, e)``),
  so gradients flow across calls as in the step-by-step replay.

Ties: a feature equal to the value already in its cell does not take it over (the old source
keeps the gradient), and among equal new features the one with the largest (step, point) index
wins; ``scatter_reduce``'s backward splits a tie evenly instead. Both are valid subgradients of
the max. For ProjNeuralMap the split never matters for f_o: equal features on the projection
grid come from the same f_o cells with the same upsampling weights (the clamped border of a
bilinear upsampling), and features that are exactly 0 get no gradient through f_o's ReLU.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np
import torch
from numba import njit, prange

from multion.core.threads import NumbaThreads

INIT = -2
"""``src`` of a cell that still holds the incoming map's value (-1: 0 after a reset)."""


@njit(parallel=True, cache=True)
def _write_kernel(features, cells, starts, init, maps, end, end_init, last):  # pragma: no cover - jitted
    """The forward on the CPU: one sequential pass per (env, channel), in parallel over them.

    Ties keep the older value (a strict ``>``), as the torch path."""
    T, B, C, P = features.shape
    X = init.shape[2]
    for bc in prange(B * C):
        b = bc // C
        c = bc - b * C
        run = init[b, c].copy()
        src = np.full(X, INIT, np.int64)
        for t in range(T):
            if starts[t, b]:
                for x in range(X):
                    if src[x] >= 0:
                        end[b, c, src[x]] = t
                    elif src[x] == INIT:
                        end_init[b, c, x] = t
                    run[x] = 0.0
                    src[x] = -1
            for p in range(P):
                x = cells[t, b, p]
                if x >= X:
                    continue
                v = features[t, b, c, p]
                if v > run[x]:
                    if src[x] >= 0:
                        end[b, c, src[x]] = t
                    elif src[x] == INIT:
                        end_init[b, c, x] = t
                    run[x] = v
                    src[x] = t * P + p
                    end[b, c, t * P + p] = T + 1
            maps[t, b, c, :] = run
        last[b, c, :] = run


@njit(parallel=True, cache=True)
def _grad_kernel(grad_maps, grad_last, cells, end, end_init, out, out_init):  # pragma: no cover - jitted
    """The backward on the CPU: per (env, channel) the prefix sums over time of the maps'
    gradients (float64; the last map's as row T), then each source's interval sum
    ``pre[e, x] - pre[s, x]`` (the incoming map's: ``pre[e, x]``)."""
    T, B, C, X = grad_maps.shape
    P = cells.shape[2]
    for bc in prange(B * C):
        b = bc // C
        c = bc - b * C
        pre = np.zeros((T + 2, X), np.float64)
        for t in range(T):
            for x in range(X):
                pre[t + 1, x] = pre[t, x] + grad_maps[t, b, c, x]
        for x in range(X):
            pre[T + 1, x] = pre[T, x] + grad_last[b, c, x]
            out_init[b, c, x] = pre[end_init[b, c, x], x]
        for t in range(T):
            for p in range(P):
                e = end[b, c, t * P + p]
                if e < 0:
                    out[t, b, c, p] = 0.0
                else:
                    x = cells[t, b, p]
                    out[t, b, c, p] = pre[e, x] - pre[t, x]


def _forward_numba(features, cells, starts, init_map):
    """``_write_kernel`` on CPU tensors, with as many numba threads as torch uses (``NumbaThreads``)."""
    T, B, C, P = features.shape
    X = init_map.shape[-1]
    f = features.detach().contiguous()
    maps = torch.empty(T, B, C, X, dtype=f.dtype)
    last = torch.empty(B, C, X, dtype=f.dtype)
    end = torch.full((B, C, T * P + 1), -1, dtype=torch.long)
    end_init = torch.full((B, C, X), T + 1, dtype=torch.long)
    with NumbaThreads(torch.get_num_threads()):
        _write_kernel(
            f.numpy(),
            cells.contiguous().numpy(),
            starts.contiguous().numpy(),
            init_map.detach().to(f.dtype).contiguous().numpy(),
            maps.numpy(),
            end.numpy(),
            end_init.numpy(),
            last.numpy(),
        )
    return maps, last, end, end_init


def _forward_torch(features, cells, starts, init_map):
    """The same as ``_write_kernel`` with torch ops (any device), one step at a time."""
    T, B, C, P = features.shape
    X = init_map.shape[-1]  # M * M cells; index X is the dummy cell of dropped points
    dev, dt = features.device, features.dtype
    f_all = features.detach()
    run = torch.cat([init_map.detach().to(dt), init_map.new_zeros(B, C, 1, dtype=dt)], 2)
    src = torch.full((B, C, X + 1), INIT, dtype=torch.long, device=dev)
    # end[b, c, s * P + p]: the time row at which that point stops being its cell's source; -1
    # never a source; slot T * P absorbs the writes of "no such source".
    end = torch.full((B, C, T * P + 1), -1, dtype=torch.long, device=dev)
    end_init = torch.full((B, C, X + 1), T + 1, dtype=torch.long, device=dev)
    none = T * P
    maps = features.new_empty(T, B, C, X)
    point = torch.arange(P, device=dev).view(1, 1, P)
    resets = starts.any(dim=1).tolist()
    for t in range(T):
        if resets[t]:
            r = starts[t]
            end[r] = end[r].scatter(2, torch.where(src[r] >= 0, src[r], none), t)
            end_init[r] = torch.where(src[r] == INIT, torch.full_like(end_init[r], t), end_init[r])
            run[r] = 0
            src[r] = -1
        # Everything below is per point (B, C, P), not per cell: P is a few hundred to a
        # thousand, M * M four thousand and more.
        idx = cells[t].unsqueeze(1).expand(B, C, P)
        f = f_all[t]
        old = run.gather(2, idx)
        old_src = src.gather(2, idx)
        run.scatter_reduce_(2, idx, f, reduce="amax", include_self=True)
        win = (f > old) & (f == run.gather(2, idx)) & (idx < X)
        # Pool indices grow with t and losers are below both markers, so the amax keeps the old
        # source where nothing won and takes the last winner where one did.
        cand = torch.where(win, t * P + point, -3)
        src.scatter_reduce_(2, idx, cand, reduce="amax", include_self=True)
        end.scatter_(2, torch.where(win & (old_src >= 0), old_src, none), t)  # replaced sources end now
        end_init.scatter_(2, torch.where(win & (old_src == INIT), idx, X), t)
        actual = win & (src.gather(2, idx) == cand)  # of tied winners, the one the cell kept
        end.scatter_(2, torch.where(actual, cand, none), T + 1)
        maps[t] = run[..., :X]
    return maps, run[..., :X].clone(), end, end_init[..., :X].contiguous()


class _CumulativeMaxWrite(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx, features: torch.Tensor, cells: torch.Tensor, starts: torch.Tensor, init_map: torch.Tensor
    ) -> Tuple[torch.Tensor, torch.Tensor]:
        T, B, C, P = features.shape
        numba_path = features.device.type == "cpu" and features.dtype == torch.float32
        maps, last, end, end_init = (_forward_numba if numba_path else _forward_torch)(
            features, cells, starts, init_map
        )
        ctx.save_for_backward(cells, end, end_init)
        ctx.shape = (T, B, C, P, init_map.shape[-1])
        return maps, last

    @staticmethod
    def backward(ctx, grad_maps: torch.Tensor, grad_last: torch.Tensor):
        cells, end, end_init = ctx.saved_tensors
        T, B, C, P, X = ctx.shape
        if grad_maps is None:
            grad_maps = torch.zeros(T, B, C, X, dtype=grad_last.dtype, device=grad_last.device)
        if grad_last is None:
            grad_last = grad_maps.new_zeros(B, C, X)
        if grad_maps.device.type == "cpu" and grad_maps.dtype == torch.float32:
            out = torch.empty(T, B, C, P, dtype=grad_maps.dtype)
            out_init = torch.empty(B, C, X, dtype=grad_maps.dtype)
            with NumbaThreads(torch.get_num_threads()):
                _grad_kernel(
                    grad_maps.contiguous().numpy(),
                    grad_last.contiguous().numpy(),
                    cells.contiguous().numpy(),
                    end.numpy(),
                    end_init.numpy(),
                    out.numpy(),
                    out_init.numpy(),
                )
            return out, None, None, (out_init if ctx.needs_input_grad[3] else None)
        # prefix[k] = sum_{u < k} rows[u], rows = the T maps' gradients then the last map's,
        # over (B, C, cells + dummy), laid out per (b, c)
        rows = torch.cat([grad_maps, grad_last.unsqueeze(0)], 0)
        prefix = rows.new_zeros(B, C, T + 2, X + 1)
        torch.cumsum(rows.permute(1, 2, 0, 3), dim=2, out=prefix[:, :, 1:, :X])
        prefix = prefix.view(B, C, (T + 2) * (X + 1))
        s = torch.arange(T, device=cells.device).view(T, 1, 1)
        cell = cells.permute(1, 0, 2).reshape(B, 1, T * P).expand(B, C, T * P)
        start = s.expand(T, 1, P).reshape(1, 1, T * P).expand(B, C, T * P)
        e = end[..., : T * P]
        e = torch.where(e < 0, start, e)  # never a source: an empty interval
        grad = prefix.gather(2, e * (X + 1) + cell) - prefix.gather(2, start * (X + 1) + cell)
        grad_init = None
        if ctx.needs_input_grad[3]:
            grad_init = prefix.gather(2, end_init * (X + 1) + torch.arange(X, device=cells.device))
        return grad.view(B, C, T, P).permute(2, 0, 1, 3), None, None, grad_init


def cumulative_max_write(
    features: torch.Tensor, cells: torch.Tensor, starts: torch.Tensor, init_map: torch.Tensor
) -> Tuple[torch.Tensor, torch.Tensor]:
    """The maps after each step's max-write, and the last map.

    Args:
        features: (T, B, C, P) the features of each step's P points (non-negative).
        cells: (T, B, P) long, the flat cell of each point in ``[0, M * M]``; ``M * M`` drops it.
        starts: (T, B) bool, env b's map is zeroed before step t.
        init_map: (B, C, M * M) the map before step 0.

    Returns:
        ``(maps, last)``: maps (T, B, C, M * M) and last (B, C, M * M), the map after step
        T - 1, both differentiable w.r.t. ``features`` and ``init_map``.
    """
    return _CumulativeMaxWrite.apply(features, cells, starts, init_map)

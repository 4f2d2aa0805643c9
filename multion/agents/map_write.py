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
  the *source* of its value: the (step, point) of the feature that holds the max, or
  none (0, or the incoming map). Each point that becomes a source at step s stays one until its
  cell is overwritten by a larger feature or its env resets, at step e (exclusive; T if never).
* **Backward** (a numba kernel on the CPU, torch ops elsewhere): a map value that is a source's feature passes its gradient to that feature, so
  the feature's gradient is the sum of the maps' gradients over its interval,
  ``sum_{t = s}^{e - 1} dL/dmap_t[cell] = P[e, cell] - P[s, cell]`` with ``P`` the cumulative sum
  over time of the maps' gradients (one ``cumsum`` and two ``gather``s, no loop).

Ties: a feature equal to the value already in its cell does not take it over (the old source
keeps the gradient), and among equal new features the one with the largest (step, point) index
wins; ``scatter_reduce``'s backward splits a tie evenly instead. Both are valid subgradients of
the max. For ProjNeuralMap the split never matters for f_o: equal features on the projection
grid come from the same f_o cells with the same upsampling weights (the clamped border of a
bilinear upsampling), and features that are exactly 0 get no gradient through f_o's ReLU. No
gradient flows into the incoming map (the rollout's stored state, a constant in the update).
"""

from __future__ import annotations

from typing import Tuple

import numpy as np
import torch
from numba import njit, prange


@njit(parallel=True, cache=True)
def _write_kernel(features, cells, starts, init, maps, end, last):  # pragma: no cover - jitted
    """The forward on the CPU: one sequential pass per (env, channel), in parallel over them.

    Ties keep the older value (a strict ``>``), as the torch path."""
    T, B, C, P = features.shape
    X = init.shape[2]
    for bc in prange(B * C):
        b = bc // C
        c = bc - b * C
        run = init[b, c].copy()
        src = np.full(X, -1, np.int64)
        for t in range(T):
            if starts[t, b]:
                for x in range(X):
                    if src[x] >= 0:
                        end[b, c, src[x]] = t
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
                    run[x] = v
                    src[x] = t * P + p
                    end[b, c, t * P + p] = T
            maps[t, b, c, :] = run
        last[b, c, :] = run


@njit(parallel=True, cache=True)
def _grad_kernel(grad_maps, cells, end, out):  # pragma: no cover - jitted
    """The backward on the CPU: per (env, channel) the prefix sums over time of the maps'
    gradients (in float64), then each source's interval sum ``pre[e, x] - pre[s, x]``."""
    T, B, C, X = grad_maps.shape
    P = cells.shape[2]
    for bc in prange(B * C):
        b = bc // C
        c = bc - b * C
        pre = np.zeros((T + 1, X), np.float64)
        for t in range(T):
            for x in range(X):
                pre[t + 1, x] = pre[t, x] + grad_maps[t, b, c, x]
        for t in range(T):
            for p in range(P):
                e = end[b, c, t * P + p]
                if e < 0:
                    out[t, b, c, p] = 0.0
                else:
                    x = cells[t, b, p]
                    out[t, b, c, p] = pre[e, x] - pre[t, x]


class _NumbaThreads:
    """As many numba threads as torch uses, for one call."""

    def __enter__(self):
        import numba

        self.prev = numba.get_num_threads()
        numba.set_num_threads(max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS)))

    def __exit__(self, *exc):
        import numba

        numba.set_num_threads(self.prev)
        return False


def _forward_numba(features, cells, starts, init_map):
    """``_write_kernel`` on CPU tensors, with as many numba threads as torch uses."""
    T, B, C, P = features.shape
    X = init_map.shape[-1]
    f = features.detach().contiguous()
    maps = torch.empty(T, B, C, X, dtype=f.dtype)
    last = torch.empty(B, C, X, dtype=f.dtype)
    end = torch.full((B, C, T * P + 1), -1, dtype=torch.long)
    with _NumbaThreads():
        _write_kernel(f.numpy(), cells.contiguous().numpy(), starts.contiguous().numpy(),
                      init_map.detach().to(f.dtype).contiguous().numpy(), maps.numpy(), end.numpy(), last.numpy())
    return maps, last, end


class _CumulativeMaxWrite(torch.autograd.Function):
    @staticmethod
    def forward(ctx, features: torch.Tensor, cells: torch.Tensor, starts: torch.Tensor,
                init_map: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        T, B, C, P = features.shape
        X = init_map.shape[-1]  # M * M cells; index X is the dummy cell of dropped points
        if features.device.type == "cpu" and features.dtype == torch.float32:
            maps, last, end = _forward_numba(features, cells, starts, init_map)
            ctx.save_for_backward(cells, end)
            ctx.shape = (T, B, C, P, X)
            ctx.mark_non_differentiable(last)
            return maps, last
        dev = features.device
        run = torch.cat([init_map.detach().to(features.dtype), init_map.new_zeros(B, C, 1, dtype=features.dtype)], 2)
        src = torch.full((B, C, X + 1), -1, dtype=torch.long, device=dev)
        # end[b, c, s * P + p]: the step at which that point stops being its cell's source;
        # -1 never a source, T still one at the end; slot T * P absorbs the "no source" writes.
        end = torch.full((B, C, T * P + 1), -1, dtype=torch.long, device=dev)
        none = T * P
        maps = features.new_empty(T, B, C, X)
        point = torch.arange(P, device=dev).view(1, 1, P)
        resets = starts.any(dim=1).tolist()
        for t in range(T):
            if resets[t]:
                r = starts[t]
                ended = torch.where(src[r] >= 0, src[r], none)
                end[r] = end[r].scatter(2, ended, t)
                run[r] = 0
                src[r] = -1
            # Everything below is per point (B, C, P), not per cell: P is a few hundred to a
            # thousand, M * M four thousand and more.
            idx = cells[t].unsqueeze(1).expand(B, C, P)
            f = features[t]
            old = run.gather(2, idx)
            old_src = src.gather(2, idx)
            run.scatter_reduce_(2, idx, f, reduce="amax", include_self=True)
            win = (f > old) & (f == run.gather(2, idx)) & (idx < X)
            cand = torch.where(win, t * P + point, -1)
            # Pool indices grow with t, so a winner's index beats any older source: the amax
            # keeps the old source where nothing won and takes the last winner where one did.
            src.scatter_reduce_(2, idx, cand, reduce="amax", include_self=True)
            end.scatter_(2, torch.where(win & (old_src >= 0), old_src, none), t)  # replaced sources end now
            actual = win & (src.gather(2, idx) == cand)  # of tied winners, the one the cell kept
            end.scatter_(2, torch.where(actual, cand, none), T)
            maps[t] = run[..., :X]
        ctx.save_for_backward(cells, end)
        ctx.shape = (T, B, C, P, X)
        ctx.mark_non_differentiable(run)
        return maps, run[..., :X].clone()

    @staticmethod
    def backward(ctx, grad_maps: torch.Tensor, _grad_last):
        cells, end = ctx.saved_tensors
        T, B, C, P, X = ctx.shape
        if grad_maps is None:
            return None, None, None, None
        if grad_maps.device.type == "cpu" and grad_maps.dtype == torch.float32:
            out = torch.empty(T, B, C, P, dtype=grad_maps.dtype)
            with _NumbaThreads():
                _grad_kernel(grad_maps.contiguous().numpy(), cells.contiguous().numpy(), end.numpy(), out.numpy())
            return out, None, None, None
        # prefix[k] = sum_{u < k} grad_maps[u], over (B, C, cells + dummy), laid out per (b, c)
        prefix = grad_maps.new_zeros(B, C, T + 1, X + 1)
        torch.cumsum(grad_maps.permute(1, 2, 0, 3), dim=2, out=prefix[:, :, 1:, :X])
        prefix = prefix.view(B, C, (T + 1) * (X + 1))
        s = torch.arange(T, device=cells.device).view(T, 1, 1)
        cell = cells.permute(1, 0, 2).reshape(B, 1, T * P).expand(B, C, T * P)
        start = s.expand(T, 1, P).reshape(1, 1, T * P).expand(B, C, T * P)
        e = end[..., : T * P]
        e = torch.where(e < 0, start, e)  # never a source: an empty interval
        grad = prefix.gather(2, e * (X + 1) + cell) - prefix.gather(2, start * (X + 1) + cell)
        return grad.view(B, C, T, P).permute(2, 0, 1, 3), None, None, None


def cumulative_max_write(features: torch.Tensor, cells: torch.Tensor, starts: torch.Tensor,
                         init_map: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """The maps after each step's max-write, and the last map.

    Args:
        features: (T, B, C, P) the features of each step's P points (non-negative).
        cells: (T, B, P) long, the flat cell of each point in ``[0, M * M]``; ``M * M`` drops it.
        starts: (T, B) bool, env b's map is zeroed before step t.
        init_map: (B, C, M * M) the map before step 0 (no gradient flows into it).

    Returns:
        ``(maps, last)``: maps (T, B, C, M * M), differentiable w.r.t. ``features``; last
        (B, C, M * M), the map after step T - 1, without gradient.
    """
    return _CumulativeMaxWrite.apply(features, cells, starts, init_map)

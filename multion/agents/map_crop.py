"""ProjNeuralMap's map writes and crops of a whole sequence in one autograd node (CPU).

``map_update="fast"`` (``multion.agents.map_write``) materialises the T maps of a sequence,
(T, B, C, M * M), and crops each with ``F.grid_sample``; the backward then zero-fills and
scatters into a gradient of every map and takes prefix sums over it. ``fused_write_crop`` computes
the same crops without ever holding more than one map per env:

* **Taps** (``crop_taps``, torch): each crop cell's bilinear (or nearest) taps on the map, the
  flat cell and weight of each, exactly as ``F.grid_sample(mode, padding_mode="zeros",
  align_corners=False)`` computes them; a tap outside the map has weight 0.
* **Forward** (numba, parallel over envs): per env, one running map in the channels-last layout
  (M * M, C); per step the resets, the max-writes of the step's points (a strict ``>``: ties keep
  the older value, as ``map_write``'s CPU kernel) with the source bookkeeping of ``map_write``
  (each source's end step), then the step's crop from the running map, written channels-last
  (T, B, S * S, C), the layout f_m's convolutions prefer.
* **Backward** (numba, parallel over envs): the gradient of a source that held its cell over
  steps [s, e) is ``A(s) - A(e)``, A(t) the suffix sum over steps >= t of the maps' gradients at
  its cell (the last map's gradient as step T). One sweep from t = T down to 0 keeps A(t) for
  every cell (float64, one map's size), adding step t's crop gradient through its taps; the
  sources that end at t (found by a counting sort of the end steps) take ``-A(t)``, those that
  start at t add ``A(t)``; the incoming map's cells the same way over [0, e).

It equals ``map_update="fast"`` (values to float32 rounding; gradients to float rounding of the
sums) and is tested against it and against the step-by-step reference.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np
import torch
from numba import njit, prange

from multion.agents.map_write import INIT  # the same source bookkeeping as map_write's kernel
from multion.core.threads import NumbaThreads


def crop_taps(grid: torch.Tensor, map_size: int, mode: str = "bilinear") -> Tuple[torch.Tensor, torch.Tensor]:
    """The (N, Q, K) flat map cells and weights of ``F.grid_sample(map, grid, mode,
    padding_mode="zeros", align_corners=False)`` for a (N, S, S, 2) ``grid`` on M x M maps:
    Q = S * S crop cells, K = 4 taps (bilinear) or 1 (nearest); a tap outside the map has cell 0
    and weight 0. (The kernels compute the same taps inline; this is their torch statement, for
    the tests.)"""
    n = grid.shape[0]
    g = grid.reshape(n, -1, 2).float().contiguous()
    k = 4 if mode == "bilinear" else 1
    cells = torch.empty(n, g.shape[1], k, dtype=torch.int64)
    weights = torch.empty(n, g.shape[1], k)
    _taps_kernel(g.numpy(), int(map_size), _mode_id(mode), cells.numpy(), weights.numpy())
    return cells, weights


def _mode_id(mode: str) -> int:
    if mode not in ("bilinear", "nearest"):
        raise ValueError(f"crop mode {mode!r} is invalid: valid: bilinear, nearest")
    return 0 if mode == "bilinear" else 1


@njit(inline="always")
def _taps(gx, gy, m, nearest, cells, weights):  # pragma: no cover - jitted
    """One crop cell's taps into ``cells`` / ``weights`` (length 4, or 1 for nearest), with
    ``grid_sample``'s float32 arithmetic (align_corners=False, zeros padding)."""
    one, two = np.float32(1.0), np.float32(2.0)
    mf = np.float32(m)
    ix = ((gx + one) * mf - one) / two
    iy = ((gy + one) * mf - one) / two
    if nearest:
        x, y = np.rint(ix), np.rint(iy)  # round half to even
        if x >= 0 and x <= m - 1 and y >= 0 and y <= m - 1:
            cells[0], weights[0] = int(y) * m + int(x), one
        else:
            cells[0], weights[0] = 0, np.float32(0.0)
        return
    x0, y0 = np.floor(ix), np.floor(iy)
    x1, y1 = x0 + one, y0 + one
    for k in range(4):
        x = x0 if k == 0 or k == 2 else x1
        y = y0 if k < 2 else y1
        wx = (x1 - ix) if k == 0 or k == 2 else (ix - x0)
        wy = (y1 - iy) if k < 2 else (iy - y0)
        if x >= 0 and x <= m - 1 and y >= 0 and y <= m - 1:
            cells[k], weights[k] = int(y) * m + int(x), wx * wy
        else:
            cells[k], weights[k] = 0, np.float32(0.0)


@njit(cache=True)
def _taps_kernel(grid, m, mode, cells, weights):  # pragma: no cover - jitted
    for n in range(grid.shape[0]):
        for q in range(grid.shape[1]):
            _taps(grid[n, q, 0], grid[n, q, 1], m, mode == 1, cells[n, q], weights[n, q])


@njit(inline="always")
def _crop_cell(g, run, m, nearest, tap_cells, tap_w, row):  # pragma: no cover - jitted
    """``row`` (C,) = the crop cell at grid point ``g`` (2,) of the channels-last map ``run`` (X, C)."""
    _taps(g[0], g[1], m, nearest, tap_cells, tap_w)
    row[:] = 0.0
    for k in range(1 if nearest else 4):
        w = tap_w[k]
        if w != 0.0:
            x = tap_cells[k]
            for c in range(row.shape[0]):
                row[c] += w * run[x, c]


@njit(inline="always")
def _to_bf16(v):  # pragma: no cover - jitted
    """float32 bits (uint32) -> bfloat16 bits (uint16), rounded to nearest even (finite values)."""
    return np.uint16((v + np.uint32(0x7FFF) + ((v >> np.uint32(16)) & np.uint32(1))) >> np.uint32(16))


@njit(parallel=True, cache=True)
def _forward_kernel(feat, cells, starts, init, grids, m, mode, out32, out16, end, end_init, last):  # pragma: no cover
    """feat (T, B, P, C), cells (T, B, P), starts (T, B), init (B, X, C), grids (T, B, Q, 2);
    out: the crops (T, B, Q, C) in ``out32`` (float32) or, if it is empty, ``out16`` (bfloat16
    bits), end (B, T * P, C) (-1 on entry), end_init (B, X, C) (T + 1 on entry), last (B, X, C)."""
    T, B, P, C = feat.shape
    X = init.shape[1]
    Q = grids.shape[2]
    bf16 = out32.shape[0] == 0
    for b in prange(B):
        run = init[b].copy()
        src = np.full((X, C), INIT, np.int32)
        tap_cells = np.zeros(4, np.int64)
        tap_w = np.zeros(4, np.float32)
        row = np.zeros(C, np.float32)
        row_bits = row.view(np.uint32)
        for t in range(T):
            if starts[t, b]:
                for x in range(X):
                    for c in range(C):
                        s = src[x, c]
                        if s >= 0:
                            end[b, s, c] = t
                        elif s == INIT:
                            end_init[b, x, c] = t
                        run[x, c] = 0.0
                        src[x, c] = -1
            for p in range(P):
                x = cells[t, b, p]
                if x >= X:
                    continue
                sid = t * P + p
                for c in range(C):
                    v = feat[t, b, p, c]
                    if v > run[x, c]:
                        s = src[x, c]
                        if s >= 0:
                            end[b, s, c] = t
                        elif s == INIT:
                            end_init[b, x, c] = t
                        run[x, c] = v
                        src[x, c] = sid
                        end[b, sid, c] = T + 1
            for q in range(Q):
                _crop_cell(grids[t, b, q], run, m, mode == 1, tap_cells, tap_w, row)
                if bf16:
                    for c in range(C):
                        out16[t, b, q, c] = _to_bf16(row_bits[c])
                else:
                    out32[t, b, q] = row
        last[b] = run


@njit(parallel=True, cache=True)
def _backward_kernel(g32, g16, glast, cells, grids, m, mode, end, end_init, gfeat, ginit):  # pragma: no cover
    """The crops' gradient (T, B, Q, C) in ``g32`` (float32) or, if it is empty, ``g16`` (bfloat16
    bits), glast (B, X, C); out: gfeat (T, B, P, C), ginit (B, X, C)."""
    T, B, P, C = gfeat.shape
    X = glast.shape[1]
    Q = grids.shape[2]
    K = 1 if mode == 1 else 4
    bf16 = g32.shape[0] == 0
    for b in prange(B):
        # counting sort of the sources, and of the incoming map's cells, by the step e <= T at
        # which they stop holding their cell (e = T + 1: they hold it to the end, A(T + 1) = 0)
        count = np.zeros(T + 2, np.int64)
        count_init = np.zeros(T + 2, np.int64)
        for i in range(T * P):
            for c in range(C):
                e = end[b, i, c]
                if 0 <= e <= T:
                    count[e + 1] += 1
        for x in range(X):
            for c in range(C):
                e = end_init[b, x, c]
                if e <= T:
                    count_init[e + 1] += 1
        for e in range(T + 1):
            count[e + 1] += count[e]
            count_init[e + 1] += count_init[e]
        ev = np.empty(count[T + 1], np.int64)  # source * C + channel, by end step
        ev_init = np.empty(count_init[T + 1], np.int64)
        fill = count[: T + 1].copy()
        fill_init = count_init[: T + 1].copy()
        for i in range(T * P):
            for c in range(C):
                e = end[b, i, c]
                if 0 <= e <= T:
                    ev[fill[e]] = i * C + c
                    fill[e] += 1
        for x in range(X):
            for c in range(C):
                e = end_init[b, x, c]
                if e <= T:
                    ev_init[fill_init[e]] = x * C + c
                    fill_init[e] += 1
        acc = np.zeros((X, C), np.float64)  # A(t)
        out = np.zeros((T * P, C), np.float64)
        out_init = np.zeros((X, C), np.float64)
        tap_cells = np.zeros(4, np.int64)
        tap_w = np.zeros(4, np.float32)
        row = np.zeros(C, np.float32)
        row_bits = row.view(np.uint32)
        for t in range(T, -1, -1):
            if t == T:
                for x in range(X):
                    for c in range(C):
                        acc[x, c] += glast[b, x, c]
            else:
                for q in range(Q):
                    if bf16:
                        for c in range(C):
                            row_bits[c] = np.uint32(g16[t, b, q, c]) << np.uint32(16)
                    else:
                        for c in range(C):
                            row[c] = g32[t, b, q, c]
                    _taps(grids[t, b, q, 0], grids[t, b, q, 1], m, mode == 1, tap_cells, tap_w)
                    for k in range(K):
                        w = tap_w[k]
                        if w != 0.0:
                            x = tap_cells[k]
                            for c in range(C):
                                acc[x, c] += w * row[c]
            for j in range(count[t], count[t + 1]):
                ic = ev[j]
                i = ic // C
                c = ic - i * C
                x = cells[i // P, b, i - (i // P) * P]
                out[i, c] -= acc[x, c]
            for j in range(count_init[t], count_init[t + 1]):
                xc = ev_init[j]
                x = xc // C
                c = xc - x * C
                out_init[x, c] -= acc[x, c]
            if t < T:
                for p in range(P):
                    x = cells[t, b, p]
                    if x >= X:
                        continue
                    i = t * P + p
                    for c in range(C):
                        if end[b, i, c] >= 0:
                            out[i, c] += acc[x, c]
        for i in range(T * P):
            t = i // P
            p = i - t * P
            for c in range(C):
                gfeat[t, b, p, c] = out[i, c]
        for x in range(X):
            for c in range(C):
                ginit[b, x, c] = out_init[x, c] + acc[x, c]


@njit(parallel=True, cache=True)
def _steps_kernel(feat, cells, starts, init, grids, m, mode, out32, out16, last):  # pragma: no cover - jitted
    """The forward of ``_forward_kernel`` without its gradient bookkeeping (acting): feat (T, B, P, C),
    cells (T, B, P), starts (T, B), init (B, X, C), grids (T, B, Q, 2); out: the crops (T, B, Q, C) in
    ``out32`` or, if it is empty, ``out16`` (bfloat16 bits), and ``last`` (B, X, C), the map after
    the last step (``init`` is read, never written)."""
    T, B, P, C = feat.shape
    X = init.shape[1]
    Q = grids.shape[2]
    bf16 = out32.shape[0] == 0
    for b in prange(B):
        run = last[b]
        if starts[0, b]:
            run[:] = 0.0
        else:
            run[:] = init[b]
        tap_cells = np.zeros(4, np.int64)
        tap_w = np.zeros(4, np.float32)
        row = np.zeros(C, np.float32)
        row_bits = row.view(np.uint32)
        for t in range(T):
            if t > 0 and starts[t, b]:
                run[:] = 0.0
            for p in range(P):
                x = cells[t, b, p]
                if x >= X:
                    continue
                for c in range(C):
                    v = feat[t, b, p, c]
                    if v > run[x, c]:
                        run[x, c] = v
            for q in range(Q):
                _crop_cell(grids[t, b, q], run, m, mode == 1, tap_cells, tap_w, row)
                if bf16:
                    for c in range(C):
                        out16[t, b, q, c] = _to_bf16(row_bits[c])
                else:
                    out32[t, b, q] = row


_EMPTY32 = np.zeros((0, 0, 0, 0), np.float32)
_EMPTY16 = np.zeros((0, 0, 0, 0), np.uint16)


class _KernelArgs:
    """What both forward kernels read and write, channels-last: feat (T, B, P, C), init (B, X, C)
    (no-op copies of transposed views), cells, starts, grids (T, B, Q, 2), the crops (T, B, Q, C)
    in ``dtype`` with their float32 / bfloat16-bits views ``out32`` / ``out16``, and ``last``."""

    def __init__(self, features, cells, starts, init_map, grids, dtype):
        T, B = starts.shape
        self.feat = features.detach().float().transpose(2, 3).contiguous()
        self.init = init_map.detach().float().transpose(1, 2).contiguous()
        self.cells = cells.contiguous()
        self.starts = starts.contiguous()
        self.grids = grids.detach().reshape(T, B, -1, 2).float().contiguous()
        self.crops = torch.empty(T, B, self.grids.shape[2], self.init.shape[2], dtype=dtype)
        self.out32, self.out16 = (
            (_EMPTY32, self.crops.view(torch.int16).numpy().view(np.uint16))
            if dtype == torch.bfloat16
            else (self.crops.numpy(), _EMPTY16)
        )
        self.last = torch.empty(B, *self.init.shape[1:])


class _FusedWriteCrop(torch.autograd.Function):
    @staticmethod
    def forward(ctx, features, cells, starts, init_map, grids, map_size, mode, dtype):  # noqa: D102 - module doc
        T, B, C, P = features.shape
        X = init_map.shape[-1]
        a = _KernelArgs(features, cells, starts, init_map, grids, dtype)
        end = torch.full((B, T * P, C), -1, dtype=torch.int32)
        end_init = torch.full((B, X, C), T + 1, dtype=torch.int32)
        with NumbaThreads(torch.get_num_threads()):
            _forward_kernel(
                a.feat.numpy(),
                a.cells.numpy(),
                a.starts.numpy(),
                a.init.numpy(),
                a.grids.numpy(),
                int(map_size),
                _mode_id(mode),
                a.out32,
                a.out16,
                end.numpy(),
                end_init.numpy(),
                a.last.numpy(),
            )
        cells, grids, crops, last = a.cells, a.grids, a.crops, a.last
        ctx.save_for_backward(cells, grids, end, end_init)
        ctx.shape = (T, B, C, P, X, int(map_size), _mode_id(mode))
        return crops, last.transpose(1, 2)

    @staticmethod
    def backward(ctx, grad_crops, grad_last):  # noqa: D102
        cells, grids, end, end_init = ctx.saved_tensors
        T, B, C, P, X, m, mode = ctx.shape
        gfeat = torch.empty(T, B, P, C)
        ginit = torch.empty(B, X, C)
        g = grad_crops.contiguous()
        g32, g16 = (
            (_EMPTY32, g.view(torch.int16).numpy().view(np.uint16))
            if g.dtype == torch.bfloat16
            else (g.float().numpy(), _EMPTY16)
        )
        with NumbaThreads(torch.get_num_threads()):
            _backward_kernel(
                g32,
                g16,
                grad_last.float().transpose(1, 2).contiguous().numpy(),
                cells.numpy(),
                grids.numpy(),
                m,
                mode,
                end.numpy(),
                end_init.numpy(),
                gfeat.numpy(),
                ginit.numpy(),
            )
        return (
            gfeat.transpose(2, 3),
            None,
            None,
            ginit.transpose(1, 2) if ctx.needs_input_grad[3] else None,
            None,
            None,
            None,
            None,
        )


def fused_write_crop(
    features: torch.Tensor,
    cells: torch.Tensor,
    starts: torch.Tensor,
    init_map: torch.Tensor,
    grids: torch.Tensor,
    map_size: int,
    mode: str = "bilinear",
    dtype: torch.dtype = torch.float32,
) -> Tuple[torch.Tensor, torch.Tensor]:
    """The crop of the map after each step's max-write, and the last map (CPU).

    Args:
        features: (T, B, C, P) the features of each step's P points (non-negative).
        cells: (T, B, P) long, the flat cell of each point in ``[0, M * M]``; ``M * M`` drops it.
        starts: (T, B) bool, env b's map is zeroed before step t.
        init_map: (B, C, M * M) the map before step 0.
        grids: (T, B, S, S, 2) each step's ``grid_sample`` grid (``ProjNeuralMapAgent.crop_grid``).
        map_size: M.
        mode: the crop's interpolation, bilinear or nearest.
        dtype: the crops' dtype, float32 or bfloat16 (rounded to nearest even from the float32
            crop: what f_m computes in under ``precision=bf16``).

    Returns:
        ``(crops, last)``: crops (T, B, S * S, C) channels-last, the crop of the map after step
        t's writes; last (B, C, M * M) float32, the map after step T - 1, channels-last in memory
        (a transposed view of (B, M * M, C)); both differentiable w.r.t. ``features`` and
        ``init_map``.

    ``features`` and ``init_map`` are read channels-last: passed as transposed views of
    (T, B, P, C) and (B, M * M, C) tensors, they are not copied. Without gradients (acting) the
    same values come from one pass with no gradient bookkeeping (``write_crop_steps``).
    """
    if dtype not in (torch.float32, torch.bfloat16):
        raise ValueError(f"fused_write_crop: dtype {dtype} is invalid: valid: torch.float32, torch.bfloat16")
    T, B = starts.shape
    g = grids.reshape(T, B, -1, 2)
    if not torch.is_grad_enabled() or not (features.requires_grad or init_map.requires_grad):
        return write_crop_steps(features, cells, starts, init_map, g, map_size, mode, dtype)
    return _FusedWriteCrop.apply(features, cells, starts, init_map, g, map_size, mode, dtype)


def write_crop_steps(
    features: torch.Tensor,
    cells: torch.Tensor,
    starts: torch.Tensor,
    init_map: torch.Tensor,
    grids: torch.Tensor,
    map_size: int,
    mode: str = "bilinear",
    dtype: torch.dtype = torch.float32,
) -> Tuple[torch.Tensor, torch.Tensor]:
    """``fused_write_crop`` without gradients, in one parallel pass over the envs (acting): the
    same arguments and results, ``init_map`` left as it was. Channels-last inputs (transposed
    views, as ``fused_write_crop`` says) are read in place; others are copied once."""
    a = _KernelArgs(features, cells, starts, init_map, grids, dtype)
    with NumbaThreads(torch.get_num_threads()):
        _steps_kernel(
            a.feat.numpy(),
            a.cells.numpy(),
            a.starts.numpy(),
            a.init.numpy(),
            a.grids.numpy(),
            int(map_size),
            _mode_id(mode),
            a.out32,
            a.out16,
            a.last.numpy(),
        )
    crops, last = a.crops, a.last
    return crops, last.transpose(1, 2)

"""The numba kernels of the oracle maps' per-step path: the egocentric crop gather and the
seen-mask update (``multion.sim.task.oracle.OracleMaps.egocentric`` / ``update_seen`` hold their
tested numpy references and the meaning of every argument)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def crop_kernel(occ_flat, obj_flat, seen_flat, scene_off, env_off, hp, wp, u0, v0, sin, cos, a, rr):  # pragma: no cover
    """Nearest-cell heading-up crops (see ``OracleMaps.egocentric``), one pass over the cells."""
    m_count = u0.shape[0]
    n_i, n_j = a.shape
    occ = np.empty((m_count, n_i, n_j), dtype=np.uint8)
    obj = np.empty((m_count, n_i, n_j), dtype=np.uint8)
    seen = np.empty((m_count, n_i, n_j), dtype=np.bool_)
    for m in range(m_count):
        for i in range(n_i):
            for j in range(n_j):
                c = int(u0[m] - a[i, j] * sin[m] + rr[i, j] * cos[m])
                w = int(v0[m] - a[i, j] * cos[m] - rr[i, j] * sin[m])
                c = min(max(c, 0), wp - 1)
                w = min(max(w, 0), hp - 1)
                cell = w * wp + c
                occ[m, i, j] = occ_flat[scene_off[m] + cell]
                obj[m, i, j] = obj_flat[env_off[m] + cell]
                seen[m, i, j] = seen_flat[env_off[m] + cell]
    return occ, obj, seen


@njit(cache=True)
def seen_kernel(
    seen_flat,
    env_off,
    scenes,
    pos,
    head,
    ar,
    ac,
    win_dr,
    win_dc,
    win_own,
    coarse_origin,
    coarse_shape,
    cs,
    view_range,
    half_fov,
    los,
    free_flat,
    fine_origin,
    fine_cell,
    fine_off,
    fhp,
    fwp,
    chp,
    cwp,
    step_fraction,
    eps,
):  # pragma: no cover - jitted
    """``OracleMaps.update_seen`` in two passes over the view windows: (1) the cells in range and
    in the cone (the agent's own cell always), the ones not yet seen becoming line-of-sight
    candidates; (2) the samples along each candidate's ray, with the same global sample count as
    the numpy reference, stopping at the first blocked one.  Float operations as the reference."""
    m_count, k_count = ar.shape[0], win_dr.shape[0]
    cand_m = np.empty(m_count * k_count, np.int64)
    cand_k = np.empty(m_count * k_count, np.int64)
    cand_check = np.empty(m_count * k_count, np.float64)
    n_cand = 0
    max_check = 0.0
    min_fcs = np.inf
    for m in range(m_count):
        sc = scenes[m]
        sn, cs_ = math.sin(head[m]), math.cos(head[m])
        for k in range(k_count):
            r = ar[m] + win_dr[k]
            c = ac[m] + win_dc[k]
            if r < 0 or r >= coarse_shape[sc, 0] or c < 0 or c >= coarse_shape[sc, 1]:
                continue
            cell = env_off[m] + (r + 1) * cwp + (c + 1)
            if win_own[k]:
                seen_flat[cell] = True
                continue
            dx = coarse_origin[sc, 0] + c * cs - pos[m, 0]
            dz = coarse_origin[sc, 1] + r * cs - pos[m, 2]
            dist = math.hypot(dx, dz)
            if not dist <= view_range + eps:
                continue
            if half_fov >= 0.0:
                ahead = -dx * sn - dz * cs_
                right = dx * cs_ - dz * sn
                if not abs(math.atan2(right, ahead)) <= half_fov + eps:
                    continue
            if seen_flat[cell]:
                continue  # already seen this episode: stays seen
            if not los:
                seen_flat[cell] = True
                continue
            cand_m[n_cand] = m
            cand_k[n_cand] = k
            chk = max(dist - 0.5 * cs, 0.0)
            cand_check[n_cand] = chk
            max_check = max(max_check, chk)
            min_fcs = min(min_fcs, fine_cell[sc])
            n_cand += 1
    if n_cand == 0:
        return
    step = step_fraction * min_fcs
    n = max(int(math.ceil(max_check / step)) + 1, 2)
    t = np.linspace(0.0, 1.0, n)
    for q in range(n_cand):
        m, k = cand_m[q], cand_k[q]
        sc = scenes[m]
        r = ar[m] + win_dr[k]
        c = ac[m] + win_dc[k]
        dx = coarse_origin[sc, 0] + c * cs - pos[m, 0]
        dz = coarse_origin[sc, 1] + r * cs - pos[m, 2]
        dist = math.hypot(dx, dz)
        fcs = fine_cell[sc]
        u0 = (pos[m, 0] - fine_origin[sc, 0]) / fcs + 1.5
        v0 = (pos[m, 2] - fine_origin[sc, 1]) / fcs + 1.5
        kk = cand_check[q] / max(dist, 1e-12) / fcs
        du, dv = dx * kk, dz * kk
        clear = True
        for s_ in range(n):
            cc = min(max(int(u0 + du * t[s_]), 0), fwp - 1)
            rr = min(max(int(v0 + dv * t[s_]), 0), fhp - 1)
            if not free_flat[fine_off[sc] + rr * fwp + cc]:
                clear = False
                break
        if clear:
            seen_flat[env_off[m] + (r + 1) * cwp + (c + 1)] = True


__all__ = ["crop_kernel", "seen_kernel"]

"""Auxiliary-loss labels and the oracle agents' map inputs, computed from one egocentric crop.

Marza et al. 2022, Sec. IV-C.  The reference code computes the labels in
``habitat_baselines/rl/ppo/aux_losses_utils.py`` (``get_obj_poses``, ``compute_distance_labels``,
``compute_direction_labels``) from its ``semMap`` crop (``habitat/core/env.py``), whose object
channel for OracleEgoMap is the object map plus one (``env.py`` l. 149-150), objects written as
``class id + 2`` (l. 294-304), masked by the fog of war (l. 313-320): 0 unseen, 1 seen and no
object, 2..9 the objects.  Here:

* ``oracle_ego_map`` = 0 where not seen, else ``1 + objects`` (objects: 0 none, 1 + class id),
  i.e. 0 unseen, 1 seen and no object, ``2 + class id`` a seen object (OracleEgoMap embeds
  these 10 codes);
* ``oracle_map`` = (occupancy, objects) of the whole crop (OracleMap's input, no mask);
* the visible target cells are the crop cells with ``seen`` and ``objects == 1 + target``
  (the reference's ``semMap[..., 1] == target + 2``); *observed* = there is one; *direction* and
  *distance* are those of their mean cell (see ``direction_labels`` and ``distance_labels``).

All functions work on the whole batch at once; the per-env target moments are one numba pass.
"""

from __future__ import annotations

import math
from typing import Dict

import numpy as np
from numba import njit

#: ``oracle_ego_map`` codes: never seen, seen and no object, and the offset of the object codes.
EGO_UNSEEN = 0
EGO_SEEN_EMPTY = 1
EGO_OBJECT_OFFSET = 2

# Tolerance of the non-centred bins' edges (floating point of the offsets' angles).
_EPS = 1e-9


def num_distance_bins(crop_size: int) -> int:
    """Distance classes needed for a ``crop_size`` crop: ``floor(hypot(c, c)) + 1``, c = crop_size // 2.

    36 for the paper's 50 x 50 crop: the farthest crop cell, the corner (0, 0), is
    ``hypot(25, 25) = 35.36`` cells from the agent's cell (25, 25), so the largest label is 35
    (the reference floors the same distance, ``aux_losses_utils.py`` l. 38-44, but its head has
    only 35 outputs, ``policy.py`` l. 400 / 726).
    """
    c = int(crop_size) // 2
    return int(math.floor(math.hypot(c, c))) + 1


@njit(cache=True)
def _target_moments(objects, seen, code):  # pragma: no cover - jitted
    """Per env: the number of seen crop cells holding object ``code[m]`` and the sums of their
    row and column indices (the labels' mean position), in one pass."""
    m_count, n_i, n_j = objects.shape
    count = np.zeros(m_count, np.int64)
    sum_i = np.zeros(m_count, np.float64)
    sum_j = np.zeros(m_count, np.float64)
    for m in range(m_count):
        if code[m] == 0:
            continue
        for i in range(n_i):
            for j in range(n_j):
                if seen[m, i, j] and objects[m, i, j] == code[m]:
                    count[m] += 1
                    sum_i[m] += i
                    sum_j[m] += j
    return count, sum_i, sum_j


def direction_labels(mean_i, mean_j, c: int, num_bins: int, centered: bool) -> np.ndarray:
    """(M,) int64 direction bins of crop points (``mean_i``, ``mean_j``) seen from the agent's cell (c, c).

    ``centered=False`` (``OracleMapConfig.direction_bins_centered``): with (x, y) =
    (mean_j - c, c - mean_i) (x to the right, y ahead, in cells), angle =
    ``(-atan2(x, y)) mod 2 pi`` (counter-clockwise from ahead) and bin
    ``floor(angle / (2 pi / K)) mod K``: bin 0 starts straight ahead, so ahead lies on the edge
    of bins K - 1 and 0 (and counts in 0); left is K / 4, behind K / 2, right 3 K / 4.  An angle
    within 1e-9 of a bin's lower edge counts in that bin (exact edges despite rounding).

    ``centered=True``: the reference's formula (``aux_losses_utils.py`` l. 53-67), bins centred
    on ahead, left, behind and right, with the reference's bin ids.  Its crop (``env.py``
    l. 322-331: the map, rows along -x and columns along +z, turned by ``90 - heading`` degrees
    with ``ndimage.rotate``) has straight ahead at the bottom and the agent's left on the right:
    it is this crop turned by 180 degrees, so its offsets ``(i - 25, j - 25)`` are our
    ``(c - i, c - j)``.  Then ``deg = floor(degrees((-atan2(c - mean_i, c - mean_j)) mod 2 pi))``
    (0 left, 90 behind, 180 right, 270 ahead) and bin ``((deg - B / 2) mod 360) // B``,
    B = 360 / K: bin b covers degrees [B / 2 + b B, B / 2 + (b + 1) B).  For K = 12: ahead 8,
    left 11, behind 2, right 5; the 45 degree diagonals lie on edges and count in the upper bin
    (ahead-left 10, behind-left 1, behind-right 4, ahead-right 7); a target on the agent's own
    cell gets angle 0, bin K - 1, as in the reference.
    """
    mean_i = np.asarray(mean_i, dtype=np.float64)
    mean_j = np.asarray(mean_j, dtype=np.float64)
    k = int(num_bins)
    if not centered:
        angle = np.mod(-np.arctan2(mean_j - c, c - mean_i), 2.0 * np.pi)
        return np.floor(angle / (2.0 * np.pi / k) + _EPS).astype(np.int64) % k
    bin_size = 360.0 / k
    deg = np.floor(np.degrees(np.mod(-np.arctan2(c - mean_i, c - mean_j), 2.0 * np.pi)))
    return (np.mod(deg - bin_size / 2.0, 360.0) // bin_size).astype(np.int64) % k


def direction_bin_angle(direction_bin: int, num_bins: int, centered: bool) -> float:
    """Angle in radians, counter-clockwise from straight ahead, of the centre of bin
    ``direction_bin`` (the inverse of ``direction_labels``, e.g. to draw a predicted bin)."""
    k = int(num_bins)
    b = int(direction_bin) % k
    if not centered:
        return (b + 0.5) * 2.0 * math.pi / k
    # Bin b is centred on the reference angle (b + 1) B, which is measured from the left (+90 deg).
    return math.radians(((b + 1) * 360.0 / k + 90.0) % 360.0)


def distance_labels(mean_i, mean_j, c: int, num_bins: int) -> np.ndarray:
    """(M,) int64 ``min(floor(hypot(c - mean_i, c - mean_j)), num_bins - 1)``: the distance in
    cells, as the reference (``aux_losses_utils.py`` l. 38-44); with ``num_bins =
    num_distance_bins(crop_size)`` the clamp never acts."""
    d = np.hypot(c - np.asarray(mean_i, np.float64), c - np.asarray(mean_j, np.float64))
    return np.minimum(np.floor(d).astype(np.int64), int(num_bins) - 1)


def crop_labels(crop: Dict[str, np.ndarray], target_class, cfg) -> Dict[str, np.ndarray]:
    """Labels and map inputs of a batch of egocentric crops (``OracleMaps.egocentric``'s output).

    Args:
        crop: ``occupancy``, ``objects`` (M, S, S) uint8 and ``seen`` (M, S, S) bool.
        target_class: (M,) or scalar current target class ids; a negative id has no target.
        cfg: the ``OracleMapConfig`` (``crop_size``, ``num_direction_bins``,
            ``direction_bins_centered``).

    Returns:
        ``observed``, ``direction``, ``distance`` (M,) int64 (direction and distance -1 where
        not observed); ``oracle_map`` (M, S, S, 2) uint8; ``oracle_ego_map`` (M, S, S) uint8
        (0 unseen, 1 seen and empty, 2 + class id); and the crops themselves.
    """
    objects, seen = crop["objects"], crop["seen"]
    n = len(objects)
    tgt = np.broadcast_to(np.asarray(target_class, dtype=np.int64).reshape(-1), (n,))
    c = int(cfg.crop_size) // 2
    code = np.where(tgt >= 0, tgt + 1, 0).astype(objects.dtype)  # 0: no target, nothing matches
    count, sum_i, sum_j = _target_moments(objects, seen, code)
    observed = count > 0
    safe = np.maximum(count, 1)
    mean_i, mean_j = sum_i / safe, sum_j / safe
    direction = direction_labels(mean_i, mean_j, c, cfg.num_direction_bins, bool(cfg.direction_bins_centered))
    distance = distance_labels(mean_i, mean_j, c, num_distance_bins(cfg.crop_size))
    ego = np.where(seen, objects + np.uint8(EGO_SEEN_EMPTY), np.uint8(EGO_UNSEEN)).astype(np.uint8)
    return {
        "observed": observed.astype(np.int64),
        "direction": np.where(observed, direction, -1).astype(np.int64),
        "distance": np.where(observed, distance, -1).astype(np.int64),
        "oracle_map": np.stack([crop["occupancy"], objects], axis=-1),
        "oracle_ego_map": ego,
        **crop,
    }


__all__ = [
    "EGO_OBJECT_OFFSET",
    "EGO_SEEN_EMPTY",
    "EGO_UNSEEN",
    "crop_labels",
    "direction_bin_angle",
    "direction_labels",
    "distance_labels",
    "num_distance_bins",
]

"""Data sharding for data-parallel runs: which items (episodes) each rank takes."""

from __future__ import annotations

from typing import List, Sequence


def shard(items: Sequence, keys: Sequence, rank: int, world_size: int) -> List[int]:
    """Indices of ``items`` that rank ``rank`` of ``world_size`` takes.

    Items are split by ``keys`` (their scenes): rank r takes the items whose key is the r-th,
    (r + world_size)-th, ... distinct key, so that ranks see disjoint scene subsets.  With fewer
    distinct keys than ranks, items are dealt out one by one instead.
    """
    if world_size == 1:
        return list(range(len(items)))
    distinct = list(dict.fromkeys(keys))
    if len(distinct) >= world_size:
        mine = set(distinct[rank::world_size])
        return [i for i, k in enumerate(keys) if k in mine]
    return list(range(rank, len(items), world_size))

"""Meshes and episode files the floor / snapping / round-trip tests build for themselves."""

from __future__ import annotations

import gzip
import json
from typing import List, Sequence

import numpy as np
import trimesh

W, D = 8.0, 5.0  # house footprint (x, z), metres
WALL_H, WALL_T = 2.5, 0.1
STOREY = 3.0  # floor-to-floor height of the two-storey house


def box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2))


def storey(y: float) -> List[trimesh.Trimesh]:
    """Two 4 x 5 m rooms side by side (x < 4, x > 4), floor top at ``y``, a 1 m doorway at z 2..3
    in the middle wall; no ceiling."""
    t, h = WALL_T, WALL_H
    return [
        box((0, y - 0.1, 0), (W, y, D)),  # slab
        box((0, y, 0), (W, y + h, t)),
        box((0, y, D - t), (W, y + h, D)),
        box((0, y, 0), (t, y + h, D)),
        box((W - t, y, 0), (W, y + h, D)),
        box((W / 2 - t / 2, y, 0), (W / 2 + t / 2, y + h, 2.0)),
        box((W / 2 - t / 2, y, 3.0), (W / 2 + t / 2, y + h, D)),
    ]


def house(storeys: int = 1) -> trimesh.Trimesh:
    """A y-up house of ``storeys`` identical storeys, ``STOREY`` m apart (no stairs)."""
    return trimesh.util.concatenate([p for s in range(storeys) for p in storey(STOREY * s)])


def to_z_up(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The same house written z-up (file (x, y, z) = room (x, -z, y)): ``up_axis=z`` reads it back."""
    v = mesh.vertices
    return trimesh.Trimesh(np.stack([v[:, 0], -v[:, 2], v[:, 1]], 1), mesh.faces, process=False)


def floating_box() -> trimesh.Trimesh:
    """A 2 x 1 x 2 m box floating above the origin (its top at y = 1.75)."""
    return box((-1, 0.75, -1), (1, 1.75, 1))


def write_episodes(path, episodes: Sequence[dict]) -> str:
    """An episode file in the challenge's format (no multion record), as made outside multion.

    ``episodes``: dicts with scene_id, start (x, y, z), goals [(category, (x, y, z)), ...] and
    optionally reference_lengths."""
    out = []
    for i, e in enumerate(episodes):
        info = {"geodesic_distance": 1.0}
        if e.get("reference_lengths"):
            info["reference_lengths"] = list(e["reference_lengths"])
        out.append(
            {
                "episode_id": str(e.get("episode_id", i)),
                "scene_id": e["scene_id"],
                "start_position": list(e["start"]),
                "start_rotation": [0, 0, 0, 1],
                "info": info,
                "start_room": None,
                "shortest_paths": [[]],
                "goals": [
                    {"object_category": c, "position": list(p), "radius": None, "room_id": None, "room_name": None}
                    for c, p in e["goals"]
                ],
            }
        )
    with gzip.open(path, "wt") as f:
        json.dump({"episodes": out}, f)
    return str(path)

"""Tiny hand-built scenes for tests (boxes with trimesh; floor top at y = 0)."""

import numpy as np
import trimesh

from multion.sim.scene import PATTERN_CHECKER, Scene


def box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


def room_scene(width=10.0, depth=4.0, walls=(), scene_id="test/room", height=2.5, t=0.1):
    """A closed rectangular room [0, width] x [0, depth] (x, z), plus extra wall boxes."""
    parts = [
        box((-t, -0.1, -t), (width + t, 0.0, depth + t)),  # floor slab, top at y = 0
        box((-t, height, -t), (width + t, height + 0.1, depth + t)),  # ceiling
        box((-t, 0, -t), (0, height, depth + t)),
        box((width, 0, -t), (width + t, height, depth + t)),
        box((-t, 0, -t), (width + t, height, 0)),
        box((-t, 0, depth), (width + t, height, depth + t)),
    ]
    parts += [box(lo, hi) for lo, hi in walls]
    mesh = trimesh.util.concatenate(parts)
    f = len(mesh.faces)
    return Scene(
        scene_id=scene_id,
        vertices=mesh.vertices,
        faces=mesh.faces,
        face_colors=np.full((f, 3), 0.6),
        face_patterns=np.full(f, PATTERN_CHECKER),
        face_pattern_scales=np.full(f, 0.5),
    )

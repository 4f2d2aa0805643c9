"""Procedural apartments: a deterministic floor plan, walls with doorways, furniture, patterns.

Substitutes for Matterport3D (which needs a data licence) so that Multi-ON (Marza et al.,
IROS 2022) can be trained and evaluated anywhere.  A house is a rectangle of total floor area
drawn in ``[min_area, max_area]`` (aspect ratio 1-2, corner at the origin, extending to +x and
+z, floor at y = 0), split recursively into ``n`` rooms; rooms that share enough wall are
joined by doorways along a random spanning tree (plus sometimes one extra door), so every room
is reachable.  Furniture boxes stand in room corners, away from doorways, so they never cut the
house apart.  Each room has its own wall and floor colour / pattern, so the agent can tell rooms
apart and perceives motion from texture.

Everything is drawn from ``numpy.random.default_rng(seed)``: the same seed and config give
bit-identical arrays.
"""

from __future__ import annotations

import colorsys
import re
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from multion.core.build import to_dataclass
from multion.core.rules import SPLITS
from multion.sim.scene import (
    PATTERN_CHECKER,
    PATTERN_NOISE,
    PATTERN_PLAIN,
    PATTERN_STRIPES,
    SCENE_SOURCES,
    Scene,
    SceneBoxes,
    SceneError,
    SceneSource,
)

#: Seeds per split; split ``s`` uses seeds ``[i * SEEDS_PER_SPLIT, (i + 1) * SEEDS_PER_SPLIT)``.
SEEDS_PER_SPLIT = 1_000_000
#: Height of a doorway's opening; a lintel closes the wall above it.
DOOR_HEIGHT = 2.1
#: Rooms are no thinner than this (metres, between wall centre lines) when the area allows.
MIN_ROOM_SIDE = 2.0
#: A door keeps this distance (metres) from the perpendicular walls at the end of its wall.
DOOR_END_MARGIN = 0.15
#: Furniture stays this far (metres) from a doorway's opening, in every direction.
DOOR_CLEARANCE = 0.8
_FLOOR_THICKNESS = 0.1
_CEILING_THICKNESS = 0.1
_MAX_PLAN_TRIES = 400


@dataclass
class ProceduralSceneConfig:
    """Procedural apartments (``scene=procedural``)."""

    name: str = "procedural"
    """Registered scene source name."""
    min_rooms: int = 4
    """Fewest rooms in a house (the count is drawn per seed in [min_rooms, max_rooms])."""
    max_rooms: int = 7
    """Most rooms in a house."""
    min_area: float = 40.0
    """Smallest floor area of a whole house, m^2."""
    max_area: float = 150.0
    """Largest floor area of a whole house, m^2."""
    wall_height: float = 2.5
    """Height of the walls and of the ceiling, m."""
    wall_thickness: float = 0.1
    """Thickness of every wall, m."""
    door_width: float = 1.0
    """Width of every doorway, m (at least 0.9 so that the agent passes)."""
    furniture: bool = True
    """Place furniture boxes in the rooms."""
    max_furniture_per_room: int = 2
    """Most furniture boxes in one room (drawn in [0, max])."""
    num_train_scenes: int = 40
    """Number of scenes of the train split."""
    num_val_scenes: int = 10
    """Number of scenes of the val split."""
    num_test_scenes: int = 10
    """Number of scenes of the test split."""


def _coerce_config(cfg: Any) -> ProceduralSceneConfig:
    return to_dataclass(ProceduralSceneConfig, cfg, "the procedural scene config")


def validate_config(cfg: ProceduralSceneConfig) -> None:
    """Raise ``ValueError`` naming the key and the valid range for any bad field of ``cfg``."""

    def need(ok: bool, key: str, valid: str) -> None:
        if not ok:
            raise ValueError(f"procedural scene config: {key}={getattr(cfg, key)!r} is invalid; valid: {valid}")

    need(isinstance(cfg.min_rooms, int) and cfg.min_rooms >= 1, "min_rooms", "an integer >= 1")
    need(
        isinstance(cfg.max_rooms, int) and cfg.max_rooms >= cfg.min_rooms,
        "max_rooms",
        f"an integer >= min_rooms ({cfg.min_rooms})",
    )
    need(cfg.max_rooms <= 32, "max_rooms", "an integer <= 32")
    need(float(cfg.min_area) > 0, "min_area", "a number > 0 (m^2)")
    need(float(cfg.max_area) >= float(cfg.min_area), "max_area", f"a number >= min_area ({cfg.min_area})")
    need(0.01 <= float(cfg.wall_thickness) <= 0.5, "wall_thickness", "0.01 <= wall_thickness <= 0.5 (m)")
    need(float(cfg.wall_height) >= 1.5, "wall_height", "a number >= 1.5 (m), above the 0.88 m camera")
    need(0.9 <= float(cfg.door_width) <= 2.0, "door_width", "0.9 <= door_width <= 2.0 (m)")
    need(isinstance(cfg.furniture, bool), "furniture", "true or false")
    need(
        isinstance(cfg.max_furniture_per_room, int) and 0 <= cfg.max_furniture_per_room <= 4,
        "max_furniture_per_room",
        "an integer in [0, 4] (one box per room corner at most)",
    )
    for split in SPLITS:
        key = f"num_{split}_scenes"
        value = getattr(cfg, key)
        need(isinstance(value, int) and 0 <= value <= SEEDS_PER_SPLIT, key, f"an integer in [0, {SEEDS_PER_SPLIT}]")
    # A house can only hold so many rooms of MIN_ROOM_SIDE x MIN_ROOM_SIDE.
    cap = float(cfg.max_area) / (MIN_ROOM_SIDE * 1.1) ** 2
    need(
        cfg.min_rooms <= cap,
        "min_rooms",
        f"at most {int(cap)} rooms fit in max_area={cfg.max_area} m^2 with rooms >= {MIN_ROOM_SIDE} m wide",
    )


def scene_seed(split: str, index: int) -> int:
    """The generator seed of scene ``index`` of ``split``; the three splits never share a seed."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
    if not isinstance(index, (int, np.integer)) or not 0 <= int(index) < SEEDS_PER_SPLIT:
        raise ValueError(f"scene index {index!r} out of range [0, {SEEDS_PER_SPLIT}) for split {split!r}")
    return SPLITS.index(split) * SEEDS_PER_SPLIT + int(index)


# ---------------------------------------------------------------------------------------------
# floor plan
# ---------------------------------------------------------------------------------------------
Rect = Tuple[float, float, float, float]  # xmin, zmin, xmax, zmax


def _split_rect(rng: np.random.Generator, rect: Rect, k: int, out: List[Rect]) -> None:
    """Split ``rect`` into ``k`` rooms, each part's area proportional to its room count."""
    if k == 1:
        out.append(rect)
        return
    x0, z0, x1, z1 = rect
    w, d = x1 - x0, z1 - z0
    k1 = int(rng.integers(1, k)) if k > 3 else k // 2 if rng.random() < 0.5 else k - k // 2
    k1 = max(1, min(k - 1, k1))
    along_x = w >= d  # cut across the longer side, so rooms stay compact
    if abs(w - d) < 0.25 * min(w, d):
        along_x = bool(rng.random() < 0.5)
    length = w if along_x else d
    frac = k1 / k * float(rng.uniform(0.85, 1.15))
    # Keep both parts wide enough for their room counts when the length allows.
    lo = min(MIN_ROOM_SIDE, length * k1 / k)
    hi = max(length - MIN_ROOM_SIDE, length * k1 / k)
    cut = float(np.clip(frac * length, lo, hi))
    if along_x:
        _split_rect(rng, (x0, z0, x0 + cut, z1), k1, out)
        _split_rect(rng, (x0 + cut, z0, x1, z1), k - k1, out)
    else:
        _split_rect(rng, (x0, z0, x1, z0 + cut), k1, out)
        _split_rect(rng, (x0, z0 + cut, x1, z1), k - k1, out)


def _shared_walls(rooms: List[Rect], eps: float = 1e-6) -> List[Tuple[int, int, int, float, float, float]]:
    """Pairs of rooms sharing a wall: ``(i, j, axis, line, lo, hi)``.

    ``axis`` 0: the wall lies on x = line and spans z in [lo, hi]; 1: on z = line, x in [lo, hi].
    """
    out = []
    for i in range(len(rooms)):
        for j in range(i + 1, len(rooms)):
            a, b = rooms[i], rooms[j]
            for axis in (0, 1):
                # axis 0: vertical line x; a's xmax == b's xmin (or vice versa)
                amin, amax = (a[0], a[2]) if axis == 0 else (a[1], a[3])
                bmin, bmax = (b[0], b[2]) if axis == 0 else (b[1], b[3])
                if abs(amax - bmin) < eps:
                    line = amax
                elif abs(bmax - amin) < eps:
                    line = amin
                else:
                    continue
                olo = max(a[1], b[1]) if axis == 0 else max(a[0], b[0])
                ohi = min(a[3], b[3]) if axis == 0 else min(a[2], b[2])
                if ohi - olo > eps:
                    out.append((i, j, axis, float(line), float(olo), float(ohi)))
    return out


def _spanning_doors(rng, n, walls, need_len):
    """Random spanning tree over door-capable shared walls; ``None`` if the rooms are not connected."""
    usable = [w for w in walls if w[5] - w[4] >= need_len]
    order = rng.permutation(len(usable))
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    tree, rest = [], []
    for k in order:
        w = usable[int(k)]
        ri, rj = find(w[0]), find(w[1])
        if ri != rj:
            parent[ri] = rj
            tree.append(w)
        else:
            rest.append(w)
    if len(tree) != n - 1:
        return None
    if rest and rng.random() < 0.5:  # sometimes a loop, so that there is more than one way round
        tree.append(rest[int(rng.integers(len(rest)))])
    return tree


# ---------------------------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------------------------
def _unit_box() -> Tuple[np.ndarray, np.ndarray]:
    # lazy: trimesh is heavy; procedural loads with the plugins at every command's start
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    return np.asarray(box.vertices, dtype=np.float64), np.asarray(box.faces, dtype=np.int64)


_BOX_V: Optional[np.ndarray] = None
_BOX_F: Optional[np.ndarray] = None
_BOX_FACE_TRIS: Optional[np.ndarray] = None  # (6, 2): the unit box's triangles of each BOX_FACES face


def _face_triangles(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(6, 2) indices of the two triangles on each face of a box mesh (order ``BOX_FACES``)."""
    tri = verts[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.abs(normals).argmax(1)
    face = 2 * axis + (normals[np.arange(len(faces)), axis] > 0)
    out = np.stack([np.flatnonzero(face == f) for f in range(6)])  # a box face is two triangles
    return out.astype(np.int64)


class _MeshBuilder:
    """Concatenates axis-aligned boxes and keeps their per-face appearance (and the boxes)."""

    def __init__(self) -> None:
        global _BOX_V, _BOX_F, _BOX_FACE_TRIS
        if _BOX_V is None:
            _BOX_V, _BOX_F = _unit_box()
            _BOX_FACE_TRIS = _face_triangles(_BOX_V, _BOX_F)
        self.verts: List[np.ndarray] = []
        self.faces: List[np.ndarray] = []
        self.colors: List[np.ndarray] = []
        self.patterns: List[np.ndarray] = []
        self.scales: List[np.ndarray] = []
        self.nv = 0
        self.nf = 0
        self.box_lo: List[np.ndarray] = []
        self.box_hi: List[np.ndarray] = []
        self.box_tris: List[np.ndarray] = []

    def box(self, lo, hi, appearance) -> None:
        """Box from corner ``lo`` to ``hi``; ``appearance(centroids, normals)`` -> colours, patterns, scales."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        if np.any(hi - lo <= 1e-6):
            return
        v = (_BOX_V + 0.5) * (hi - lo) + lo
        f = _BOX_F
        tri = v[f]
        centroids = tri.mean(1)
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        c, p, s = appearance(centroids, normals)
        self.verts.append(v)
        self.faces.append(f + self.nv)
        self.nv += len(v)
        self.colors.append(np.broadcast_to(np.asarray(c, np.float64), (len(f), 3)))
        self.patterns.append(np.broadcast_to(np.asarray(p), (len(f),)))
        self.scales.append(np.broadcast_to(np.asarray(s, np.float64), (len(f),)))
        # the box as its mesh vertices give it (float32, as the Scene stores them)
        self.box_lo.append(v.astype(np.float32).min(0))
        self.box_hi.append(v.astype(np.float32).max(0))
        self.box_tris.append(_BOX_FACE_TRIS + self.nf)
        self.nf += len(f)

    def boxes(self) -> SceneBoxes:
        """The boxes added so far, each face pointing at its mesh triangles."""
        return SceneBoxes(np.stack(self.box_lo), np.stack(self.box_hi), np.stack(self.box_tris))

    def arrays(self):
        return (
            np.concatenate(self.verts),
            np.concatenate(self.faces),
            np.concatenate(self.colors),
            np.concatenate(self.patterns),
            np.concatenate(self.scales),
        )


_PATTERNS = (PATTERN_CHECKER, PATTERN_STRIPES, PATTERN_NOISE, PATTERN_PLAIN)


def _room_looks(rng: np.random.Generator, n: int, sat: Tuple[float, float], val: Tuple[float, float]):
    """``n`` appearances with hues spread evenly (so no two rooms share a colour)."""
    h0 = float(rng.random())
    hues = (h0 + np.arange(n) / n + rng.uniform(-0.2, 0.2, n) / max(n, 1)) % 1.0
    looks = []
    for i in range(n):
        rgb = colorsys.hsv_to_rgb(float(hues[i]), float(rng.uniform(*sat)), float(rng.uniform(*val)))
        # Every room surface is patterned: the pattern is what gives the agent motion cues.
        pattern = _PATTERNS[int(rng.choice(3, p=[0.4, 0.3, 0.3]))]
        looks.append((np.array(rgb), pattern, float(rng.uniform(0.2, 1.0))))
    return looks


def generate_apartment(seed: int, cfg: ProceduralSceneConfig, scene_id: Optional[str] = None) -> Scene:
    """Build the apartment of ``seed`` under ``cfg`` (deterministic: same inputs, same arrays)."""
    cfg = _coerce_config(cfg)
    validate_config(cfg)
    seed = int(seed)
    rng = np.random.default_rng(seed)
    t = float(cfg.wall_thickness)
    H = float(cfg.wall_height)
    dw = float(cfg.door_width)
    need_len = dw + 2 * (DOOR_END_MARGIN + t)

    n = int(rng.integers(cfg.min_rooms, cfg.max_rooms + 1))
    for _ in range(_MAX_PLAN_TRIES):
        area = float(rng.uniform(cfg.min_area, cfg.max_area))
        aspect = float(rng.uniform(1.0, 2.0))
        long_side, short_side = np.sqrt(area * aspect), np.sqrt(area / aspect)
        W, D = (long_side, short_side) if rng.random() < 0.5 else (short_side, long_side)
        rooms: List[Rect] = []
        _split_rect(rng, (0.0, 0.0, float(W), float(D)), n, rooms)
        if min(min(r[2] - r[0], r[3] - r[1]) for r in rooms) < 0.9 * MIN_ROOM_SIDE:
            continue
        doors_walls = _spanning_doors(rng, n, _shared_walls(rooms), need_len)
        if doors_walls is not None:
            break
    else:
        raise SceneError(
            f"could not lay out {n} connected rooms in {cfg.min_area}-{cfg.max_area} m^2 with "
            f"door_width={dw} after {_MAX_PLAN_TRIES} tries (seed {seed}); "
            "raise min_area/max_area, or lower max_rooms or door_width"
        )
    W, D = float(W), float(D)
    rooms_arr = np.array(rooms, dtype=np.float64)

    # -- doors: gap interval on each chosen shared wall -----------------------------------------
    doors = []  # (axis, line, a, b, room_i, room_j)
    for i, j, axis, line, lo, hi in doors_walls:
        c = float(rng.uniform(lo + need_len / 2, hi - need_len / 2))
        doors.append((axis, line, c - dw / 2, c + dw / 2, i, j))

    # -- appearance ------------------------------------------------------------------------------
    wall_looks = _room_looks(rng, n, (0.15, 0.55), (0.55, 0.95))
    floor_looks = _room_looks(rng, n, (0.2, 0.6), (0.3, 0.7))
    exterior = (np.array([0.5, 0.5, 0.5]), PATTERN_PLAIN, 1.0)
    ceiling = (np.array([0.92, 0.92, 0.9]) * float(rng.uniform(0.85, 1.0)), PATTERN_PLAIN, 1.0)

    def room_of(points: np.ndarray) -> np.ndarray:
        """Index of the room containing each (x, z) point, -1 outside the house."""
        x, z = points[:, 0:1], points[:, 2:3]
        inside = (x >= rooms_arr[:, 0]) & (x < rooms_arr[:, 2]) & (z >= rooms_arr[:, 1]) & (z < rooms_arr[:, 3])
        idx = np.where(inside.any(1), inside.argmax(1), -1)
        return idx

    def wall_appearance(centroids, normals):
        # A wall face shows the colour of the room it faces (a shared wall has two colours).
        probe = centroids + 0.02 * normals
        idx = room_of(probe)
        cols, pats, scs = [], [], []
        for r in idx:
            look = wall_looks[r] if r >= 0 else exterior
            cols.append(look[0])
            pats.append(look[1])
            scs.append(look[2])
        return np.array(cols), np.array(pats), np.array(scs)

    def fixed(look):
        return lambda c, n_: (look[0], look[1], look[2])

    mb = _MeshBuilder()

    # -- floors and ceilings, one slab per room ---------------------------------------------------
    for r, (x0, z0, x1, z1) in enumerate(rooms):
        mb.box((x0, -_FLOOR_THICKNESS, z0), (x1, 0.0, z1), fixed(floor_looks[r]))
        mb.box((x0, H, z0), (x1, H + _CEILING_THICKNESS, z1), fixed(ceiling))

    # -- outer walls (their outer faces on the footprint) -----------------------------------------
    mb.box((0.0, 0.0, 0.0), (W, H, t), wall_appearance)
    mb.box((0.0, 0.0, D - t), (W, H, D), wall_appearance)
    mb.box((0.0, 0.0, t), (t, H, D - t), wall_appearance)
    mb.box((W - t, 0.0, t), (W, H, D - t), wall_appearance)

    # -- interior walls: each shared wall, with its door cut out ----------------------------------
    door_top = min(DOOR_HEIGHT, H)
    door_by_wall = {(d[4], d[5]): d for d in doors}
    for i, j, axis, line, lo, hi in _shared_walls(rooms):
        # clip the wall ends to the inner faces of the outer walls
        lim_hi = (D if axis == 0 else W) - t
        lo, hi = max(lo, t), min(hi, lim_hi)
        pieces = []  # (a, b, ybottom, ytop) along the wall
        door = door_by_wall.get((i, j))
        if door is None:
            pieces.append((lo, hi, 0.0, H))
        else:
            a, b = door[2], door[3]
            pieces += [(lo, a, 0.0, H), (b, hi, 0.0, H), (a, b, door_top, H)]
        for a, b, y0, y1 in pieces:
            if axis == 0:
                mb.box((line - t / 2, y0, a), (line + t / 2, y1, b), wall_appearance)
            else:
                mb.box((a, y0, line - t / 2), (b, y1, line + t / 2), wall_appearance)

    # -- furniture: boxes in room corners, away from doorways -----------------------------------
    door_zones = []  # (xmin, zmin, xmax, zmax) of each opening grown by DOOR_CLEARANCE
    for axis, line, a, b, _, _ in doors:
        if axis == 0:
            zone = (line - t / 2, a, line + t / 2, b)
        else:
            zone = (a, line - t / 2, b, line + t / 2)
        door_zones.append(
            (zone[0] - DOOR_CLEARANCE, zone[1] - DOOR_CLEARANCE, zone[2] + DOOR_CLEARANCE, zone[3] + DOOR_CLEARANCE)
        )
    num_furniture = 0
    furniture_boxes = []
    if cfg.furniture and cfg.max_furniture_per_room > 0:
        for x0, z0, x1, z1 in rooms:
            # inner free area of the room (walls: t/2 on shared lines, t on outer lines)
            ix0 = x0 + (t if x0 <= 1e-9 else t / 2) + 0.02
            iz0 = z0 + (t if z0 <= 1e-9 else t / 2) + 0.02
            ix1 = x1 - (t if x1 >= W - 1e-9 else t / 2) - 0.02
            iz1 = z1 - (t if z1 >= D - 1e-9 else t / 2) - 0.02
            iw, idp = ix1 - ix0, iz1 - iz0
            k = int(rng.integers(0, cfg.max_furniture_per_room + 1))
            corners = [int(c) for c in rng.permutation(4)]
            placed = 0
            for corner in corners:
                if placed >= k:
                    break
                # At most 40 % of the room per side: the middle cross of the room stays free,
                # so furniture never disconnects one doorway from another.
                wmax, dmax = min(1.2, 0.4 * iw), min(1.0, 0.4 * idp)
                if wmax < 0.4 or dmax < 0.4:
                    break
                bw, bd = float(rng.uniform(0.4, wmax)), float(rng.uniform(0.4, dmax))
                bh = float(rng.uniform(0.4, 1.0))
                fx0 = ix0 if corner in (0, 3) else ix1 - bw
                fz0 = iz0 if corner in (0, 1) else iz1 - bd
                fb = (fx0, fz0, fx0 + bw, fz0 + bd)
                if any(
                    fb[0] < zx1 and fb[2] > zx0 and fb[1] < zz1 and fb[3] > zz0 for zx0, zz0, zx1, zz1 in door_zones
                ):
                    continue
                hue = float(rng.random())
                rgb = np.array(colorsys.hsv_to_rgb(hue, float(rng.uniform(0.3, 0.8)), float(rng.uniform(0.3, 0.8))))
                pattern = _PATTERNS[int(rng.integers(0, 4))]
                mb.box((fb[0], 0.0, fb[1]), (fb[2], bh, fb[3]), fixed((rgb, pattern, float(rng.uniform(0.2, 1.0)))))
                furniture_boxes.append([fb[0], 0.0, fb[1], fb[2], bh, fb[3]])
                placed += 1
            num_furniture += placed

    vertices, faces, colors, patterns, scales = mb.arrays()
    info: Dict[str, object] = {
        "num_rooms": n,
        "floor_area_m2": float(sum((r[2] - r[0]) * (r[3] - r[1]) for r in rooms)),
        "num_doors": len(doors),
        "num_furniture": num_furniture,
        "seed": seed,
        "footprint": [0.0, 0.0, W, D],
        "rooms": [list(map(float, r)) for r in rooms],
        # doorway openings on wall centre lines: [x0, z0, x1, z1], width = segment length
        "doors": [[line, a, line, b] if axis == 0 else [a, line, b, line] for axis, line, a, b, _, _ in doors],
        "door_rooms": [[i, j] for *_, i, j in doors],
        "door_height": door_top,
        "furniture_boxes": furniture_boxes,
    }
    return Scene(
        scene_id=scene_id if scene_id is not None else f"procedural/seed/{seed}",
        vertices=vertices,
        faces=faces,
        face_colors=np.clip(colors, 0.0, 1.0),
        face_patterns=patterns,
        face_pattern_scales=scales,
        floor_height=0.0,
        info=info,
        boxes=mb.boxes(),
    )


_ID_RE = re.compile(r"^procedural/(train|val|test)/(\d+)$")


def procedural_split(scene_id: str) -> Optional[str]:
    """The split of a procedural scene id (``procedural/val/3`` -> ``val``); None for any other id."""
    m = _ID_RE.match(str(scene_id))
    return m.group(1) if m else None


@SCENE_SOURCES.register("procedural", ProceduralSceneConfig)
class ProceduralSceneSource(SceneSource):
    """Scene ids ``procedural/<split>/<index>``, each generated from ``scene_seed(split, index)``."""

    def __init__(self, cfg: Any = None):
        self.cfg = _coerce_config(cfg if cfg is not None else ProceduralSceneConfig())
        validate_config(self.cfg)

    def scene_ids(self, split: str, count: Optional[int] = None) -> List[str]:
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
        key = f"num_{split}_scenes"
        available = int(getattr(self.cfg, key))
        if available == 0:
            raise ValueError(f"split {split!r} has no procedural scenes ({key}=0); set {key} >= 1")
        if count is None:
            count = available
        if count < 1 or count > available:
            raise ValueError(
                f"asked for {count} scenes of split {split!r}, but {key}={available}; "
                f"ask for 1..{available} or raise {key}"
            )
        return [f"procedural/{split}/{i}" for i in range(count)]

    def load(self, scene_id: str) -> Scene:
        m = _ID_RE.match(str(scene_id))
        if m is None:
            raise SceneError(
                f"bad procedural scene id {scene_id!r}; expected 'procedural/<split>/<index>' "
                f"with split one of {', '.join(SPLITS)} and index an integer >= 0"
            )
        split, index = m.group(1), int(m.group(2))
        try:
            seed = scene_seed(split, index)
        except ValueError as e:
            raise SceneError(f"bad procedural scene id {scene_id!r}: {e}") from None
        return generate_apartment(seed, self.cfg, scene_id=scene_id)

"""An evaluation played again with a record of what happened in it (``multion report``).

``ReplayRecorder`` wraps the vector env that ``multion.train.evaluate.evaluate`` steps, so the
episodes are played by the evaluation's own loop, agent and env (``multion.cli.commands.
prepare_evaluation``), and the rows it returns are an evaluation's rows. Beside them it keeps,
for every episode, the agent's cells on the navigation grid, its actions, the FOUND calls (right
or wrong), the goals and the shortest path through them; and, for the episodes a ``FrameChooser``
picks, each step's RGB and depth (as JPEG data URIs: ``multion.experiments.video.depth_image``
colours the depth) with the target the agent was told to find.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Set, Tuple

import numpy as np

from multion.experiments.video import ACTION_NAMES, depth_image, resize_to_height
from multion.sim.scene import GOAL_CLASSES, GOAL_COLORS_U8

#: An episode's key in an evaluation: (scene id, episode id), as ``multion compare`` pairs them.
EpisodeKey = Tuple[str, str]


def episode_key(row: Dict[str, Any]) -> EpisodeKey:
    """The key of an evaluation row (or an ``Episode``): ``(scene_id, episode_id)``."""
    get = row.get if isinstance(row, dict) else lambda k: getattr(row, k)
    return str(get("scene_id")), str(get("episode_id"))


def key_text(key: EpisodeKey) -> str:
    """A key as one string (``procedural/val/0|val_3``), the page's id of an episode."""
    return f"{key[0]}|{key[1]}"


def image_uri(img: np.ndarray, fmt: str = "JPEG", quality: int = 70) -> str:
    """An (H, W, 3) uint8 image as a ``data:`` URI (JPEG or PNG)."""
    from PIL import Image

    buf = io.BytesIO()
    im = Image.fromarray(np.ascontiguousarray(img))
    if fmt == "PNG":
        im.save(buf, format="PNG", optimize=True)
    else:
        im.save(buf, format="JPEG", quality=int(quality), optimize=True)
    return f"data:image/{fmt.lower()};base64," + base64.b64encode(buf.getvalue()).decode("ascii")


@dataclass
class FrameChooser:
    """Which episodes keep their frames: every one named, and the first ``per_outcome`` to end in
    each way (``multion.train.evaluate.episode_end``: success, time limit, each wrong FOUND)."""

    per_outcome: int = 3
    """Episodes kept per way of ending, in the order they end."""
    named: Set[str] = field(default_factory=set)
    """Episode ids (or ``scene|episode`` keys) always kept."""
    counts: Dict[str, int] = field(default_factory=dict)
    """Episodes kept so far per way of ending."""

    def wants(self, row: Dict[str, Any]) -> bool:
        """Keep ``row``'s frames (and count it)."""
        from multion.train.evaluate import episode_end

        key = episode_key(row)
        if key[1] in self.named or key_text(key) in self.named:
            return True
        end = (episode_end(row) or (0, "unknown"))[1]
        if self.counts.get(end, 0) >= self.per_outcome:
            return False
        self.counts[end] = self.counts.get(end, 0) + 1
        return True


def descend(distances: np.ndarray, cell: Tuple[int, int], stop: float) -> List[Tuple[int, int]]:
    """Cells from ``cell`` down a geodesic field's ``distances`` (8-neighbour steepest descent)
    until within ``stop`` metres of its goal: the shortest path on the grid."""
    h, w = distances.shape
    r, c = int(cell[0]), int(cell[1])
    path = [(r, c)]
    steps = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))
    for _ in range(h * w):
        if not np.isfinite(distances[r, c]) or distances[r, c] <= stop:
            break
        best = min(
            ((distances[r + dr, c + dc], r + dr, c + dc) for dr, dc in steps if 0 <= r + dr < h and 0 <= c + dc < w),
            key=lambda t: t[0],
        )
        if not best[0] < distances[r, c]:
            break
        r, c = best[1], best[2]
        path.append((r, c))
    return path


@dataclass
class _Running:
    """One env's episode in progress."""

    episode: Any
    scene: int
    cells: List[Tuple[int, int]] = field(default_factory=list)
    actions: List[int] = field(default_factory=list)
    targets: List[int] = field(default_factory=list)
    found: List[Dict[str, Any]] = field(default_factory=list)
    views: List[Tuple[np.ndarray, np.ndarray]] = field(default_factory=list)


class ReplayRecorder:
    """A vector env (``MultiONVectorEnv``) that keeps what happened in each episode it plays:
    ``paths`` (per episode key: cells, actions, FOUND calls, goals, shortest path), ``frames``
    (per chosen episode: one JPEG data URI of RGB | depth per step, the target of each step) and
    ``scenes`` (per scene id: the top-down map as a PNG data URI and its size). Everything else
    is the wrapped env's."""

    def __init__(
        self,
        env: Any,
        chooser: Optional[FrameChooser] = None,
        frame_height: int = 96,
        quality: int = 70,
        keys: Optional[Set[EpisodeKey]] = None,
    ):
        self.env = env
        self.chooser = chooser
        self.frame_height = int(frame_height)
        self.quality = int(quality)
        self.keys = keys
        self.paths: Dict[EpisodeKey, Dict[str, Any]] = {}
        self.frames: Dict[EpisodeKey, Dict[str, Any]] = {}
        self.scenes: Dict[str, Dict[str, Any]] = {}
        self._running: List[Optional[_Running]] = [None] * env.num_envs
        self._obs: Dict[str, np.ndarray] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    # -- the env's API, recorded ------------------------------------------------------------
    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        for i in range(self.env.num_envs):
            self._start(i)
        return obs, info

    def step(self, actions):
        env = self.env
        task = env.task
        before = np.asarray(task.stats.goals_found).copy()
        targets = np.asarray(task.target_class).copy()
        for i, run in enumerate(self._running):
            run.cells.append(self._cell(run.scene, env.sim.positions[i]))
            run.actions.append(int(actions[i]))
            run.targets.append(int(targets[i]))
            if self.chooser is not None:
                run.views.append(self._view(self._obs, i))
        obs, reward, term, trunc, infos = env.step(actions)
        done = infos.get("_final_info", np.zeros(env.num_envs, bool))
        for i, run in enumerate(self._running):
            if int(actions[i]) == 0:  # FOUND: right when it counted a goal
                log = infos["final_info"]["found_log"][i] if done[i] else None
                after = len(log["found_steps"]) if log is not None else int(task.stats.goals_found[i])
                run.found.append({"step": len(run.actions) - 1, "cell": run.cells[-1], "right": after > before[i]})
            if done[i]:
                row = {k: v[i] for k, v in infos["final_info"].items()}
                self._finish(run, row)
                self._start(i)
        self._obs = obs
        return obs, reward, term, trunc, infos

    # -- recording ---------------------------------------------------------------------------
    def _start(self, i: int) -> None:
        episode = self.env.task.episodes[i]
        self._running[i] = _Running(episode, int(self.env.sim.scene_index[i]))

    def _grid(self, scene: int):
        return self.env.sim.navgrids[scene]

    def _cell(self, scene: int, position: np.ndarray) -> Tuple[int, int]:
        r, c = self._grid(scene).world_to_cell(np.asarray(position, float)[None])
        return int(r[0]), int(c[0])

    def _view(self, obs: Dict[str, np.ndarray], i: int) -> Tuple[np.ndarray, np.ndarray]:
        rgb = np.asarray(obs["rgb"][i]) if "rgb" in obs else None
        depth = np.asarray(obs["depth"][i]).copy() if "depth" in obs else None
        return (None if rgb is None else rgb.copy()), depth

    def _finish(self, run: _Running, row: Dict[str, Any]) -> None:
        key = episode_key(row)
        if self.keys is not None and key not in self.keys:
            return  # played past the evaluation's episodes (an env ends one more than needed)
        self._scene_image(run)
        ep = run.episode
        goals = [
            {
                "cell": self._cell(run.scene, g.position),
                "name": GOAL_CLASSES[g.class_id],
                "color": "#%02x%02x%02x" % tuple(int(v) for v in GOAL_COLORS_U8[g.class_id]),
            }
            for g in ep.goals
        ]
        self.paths[key] = {
            "scene": str(ep.scene_id),
            "cells": [list(c) for c in run.cells],
            "actions": run.actions,
            "found": [{"step": f["step"], "cell": list(f["cell"]), "right": bool(f["right"])} for f in run.found],
            "goals": goals,
            "shortest": [list(c) for c in self._shortest(run)],
        }
        plain = {k: (v.item() if hasattr(v, "item") else v) for k, v in row.items()}
        if self.chooser is not None and self.chooser.wants(plain):
            self.frames[key] = {
                "images": [self._frame(rgb, depth) for rgb, depth in run.views],
                "targets": [GOAL_CLASSES[t] for t in run.targets],
                "actions": [ACTION_NAMES[a] for a in run.actions],
            }

    def _shortest(self, run: _Running) -> List[Tuple[int, int]]:
        """The geodesic path from the start through the goals in order (the task's fields)."""
        task, grid = self.env.task, self._grid(run.scene)
        path: List[Tuple[int, int]] = []
        point = run.episode.start_position
        for g in run.episode.goals:
            f = task.field(run.scene, g.position)
            leg = descend(f.distances, self._cell(run.scene, point), stop=grid.cell_size)
            path += leg if not path else leg[1:]
            point = g.position
        return path

    def _scene_image(self, run: _Running) -> None:
        sid = str(run.episode.scene_id)
        if sid in self.scenes:
            return
        from multion.sim.viz import topdown_image

        img = topdown_image(self._grid(run.scene))
        self.scenes[sid] = {"image": image_uri(img, "PNG"), "height": int(img.shape[0]), "width": int(img.shape[1])}

    def _frame(self, rgb: Optional[np.ndarray], depth: Optional[np.ndarray]) -> str:
        panels = [p for p in (rgb, None if depth is None else depth_image(depth)) if p is not None]
        panels = [resize_to_height(p, self.frame_height) if p.shape[0] != self.frame_height else p for p in panels]
        gap = np.full((self.frame_height, 2, 3), 255, np.uint8)
        row: List[np.ndarray] = []
        for p in panels:
            row += [p[..., :3].astype(np.uint8), gap]
        return image_uri(np.concatenate(row[:-1], axis=1), "JPEG", self.quality)


def schedule_keys(env: Any, n: int) -> Set[EpisodeKey]:
    """The keys of the first ``n`` episodes of ``env``'s schedule (what ``evaluate`` counts)."""
    e = env.num_envs
    return {episode_key(env.episode_for(i % e, i // e)) for i in range(n)}


def check_same_rows(
    played: Sequence[Dict[str, Any]], given: Sequence[Dict[str, Any]], metrics: Sequence[str] = ("success", "spl")
) -> List[str]:
    """The episodes (``scene|episode``) whose replay differs from the evaluation's row in one of
    ``metrics`` or its length, or that the replay did not play."""
    by_key = {episode_key(r): r for r in played}
    out = []
    for r in given:
        p = by_key.get(episode_key(r))
        keys = [*metrics, "episode_length"]
        if p is None or any(abs(float(p.get(k, np.nan)) - float(r.get(k, np.nan))) > 1e-4 for k in keys if k in r):
            out.append(key_text(episode_key(r)))
    return out

"""An evaluation played again with a record of what happened in it (``multion report``).

``ReplayRecorder`` wraps the vector env that ``multion.train.evaluate.evaluate`` steps, so the
episodes are played by the evaluation's own loop, agent and env (``multion.cli.eval_command.
prepare_evaluation``), and the rows it returns are an evaluation's rows. Beside them it keeps,
for every episode, the agent's cells on the navigation grid, its actions, the FOUND calls (right
or wrong), the goals and the shortest path through them; and, for the episodes a ``FrameChooser``
picks, each step's RGB and depth (as JPEG data URIs: ``multion.experiments.video.depth_image``
colours the depth) with the target the agent was told to find.
"""

from __future__ import annotations

import base64
import functools
import io
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Set, Tuple

import numpy as np
from PIL import Image

from multion.experiments.video import ACTION_NAMES, depth_image, resize_to_height
from multion.sim.scene import GOAL_CLASSES, GOAL_COLORS_U8
from multion.train.evaluate import episode_end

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
    buf = io.BytesIO()
    im = Image.fromarray(np.ascontiguousarray(img))
    if fmt == "PNG":
        im.save(buf, format="PNG", optimize=True)
    else:
        im.save(buf, format="JPEG", quality=int(quality), optimize=True)
    return f"data:image/{fmt.lower()};base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def shares(total: int, counts: Dict[str, int], unbounded: Optional[str] = None) -> Dict[str, int]:
    """``total`` episodes spread over the ways of ending with ``counts`` episodes each, as evenly as
    they allow (water-filling: each gets up to a common level, what is left goes one each in
    ``sorted`` order of the ways); ``unbounded``: one more way, as if it had episodes without end."""
    inf = total + 1
    c = {k: (inf if k == unbounded else int(v)) for k, v in counts.items()}
    if unbounded is not None:
        c.setdefault(unbounded, inf)
    level = 0
    while level < total and sum(min(v, level + 1) for v in c.values()) <= total:
        level += 1
    out = {k: min(v, level) for k, v in c.items()}
    left = total - sum(out.values())
    for k in sorted(c):
        if left <= 0:
            break
        if c[k] > level:
            out[k] += 1
            left -= 1
    return out


@dataclass
class FrameChooser:
    """Which episodes keep their frames: every one named, and either the first ``per_outcome`` to
    end in each way (``multion.train.evaluate.episode_end``: success, time limit, each wrong FOUND)
    or, with ``total``, ``total`` episodes in all spread evenly over the ways they end (``shares``;
    a way with fewer episodes leaves its share to the others), the first of each way.

    With ``total`` the ways' counts are known only at the end: ``wants`` keeps an episode while it
    may still be among the chosen, ``discard`` names the kept ones that no longer can be (their
    frames can go) and ``final`` those left over once every episode has ended."""

    per_outcome: int = 3
    """Episodes kept per way of ending, in the order they end."""
    named: Set[str] = field(default_factory=set)
    """Episode ids (or ``scene|episode`` keys) always kept."""
    total: Optional[int] = None
    """Episodes kept in all (besides the named), instead of ``per_outcome`` of each way."""
    counts: Dict[str, int] = field(default_factory=dict)
    """Episodes ended so far per way of ending (with ``total``), kept so far (without)."""
    kept: Dict[str, List[EpisodeKey]] = field(default_factory=dict)
    """With ``total``: the episodes kept so far per way of ending, in the order they ended."""

    def wants(self, row: Dict[str, Any]) -> bool:
        """Keep ``row``'s frames (and count it)."""
        key = episode_key(row)
        if key[1] in self.named or key_text(key) in self.named:
            return True
        end = (episode_end(row) or (0, "unknown"))[1]
        if self.total is not None:
            kept = self.kept.setdefault(end, [])
            want = len(kept) < shares(self.total, self.counts, unbounded=end)[end]
            self.counts[end] = self.counts.get(end, 0) + 1
            if want:
                kept.append(key)
            return want
        if self.counts.get(end, 0) >= self.per_outcome:
            return False
        self.counts[end] = self.counts.get(end, 0) + 1
        return True

    def discard(self) -> List[EpisodeKey]:
        """The kept episodes that can no longer be chosen (each way's share only shrinks as the
        others' episodes end); forgotten here."""
        if self.total is None:
            return []
        return self._trim({end: shares(self.total, self.counts, unbounded=end)[end] for end in self.kept})

    def final(self) -> List[EpisodeKey]:
        """Once every episode has ended: the kept episodes beyond each way's share."""
        return [] if self.total is None else self._trim(shares(self.total, self.counts))

    def _trim(self, share: Dict[str, int]) -> List[EpisodeKey]:
        out: List[EpisodeKey] = []
        for end, kept in self.kept.items():
            out += kept[share.get(end, 0) :]
            del kept[share.get(end, 0) :]
        return out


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
    readouts: List[Dict[str, Any]] = field(default_factory=list)


class ReplayRecorder:
    """A vector env (``MultiONVectorEnv``) that keeps what happened in each episode it plays:
    ``paths`` (per episode key: cells, actions, FOUND calls, goals, shortest path), ``frames``
    (per chosen episode: one JPEG data URI of RGB | depth per step, the target of each step; with
    a ``readout``, ``multion.experiments.readout.frame_panels``: the map the agent read and its
    auxiliary heads against their labels at each step) and ``scenes`` (per scene id: the top-down
    map as a PNG data URI and its size). Everything else is the wrapped env's."""

    def __init__(
        self,
        env: Any,
        chooser: Optional[FrameChooser] = None,
        frame_height: int = 96,
        quality: int = 70,
        keys: Optional[Set[EpisodeKey]] = None,
        readout: Any = None,
    ):
        self.env = env
        self.chooser = chooser
        self.readout = readout
        """``multion.experiments.readout.AgentReadout`` observing the agent that plays (or None)."""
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
                if self.readout is not None:
                    run.readouts.append(self._readout(self._obs, i))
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

    def _readout(self, obs: Dict[str, np.ndarray], i: int) -> Dict[str, Any]:
        """The agent's readout of this step, with the label sensors the heads are trained on."""
        got = self.readout.take(i)
        keys = self.readout.label_keys.values()
        got["labels"] = {k: int(np.asarray(obs[k][i]).reshape(-1)[0]) for k in keys if k in obs}
        return got

    def finish_frames(self) -> None:
        """Once the evaluation is played: drop the frames the chooser did not choose after all."""
        for key in self.chooser.final() if self.chooser is not None else []:
            self.frames.pop(key, None)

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
            if self.readout is not None:
                # lazy: readout imports torch; replay stays light (report imports it)
                from multion.experiments.readout import frame_panels

                png = functools.partial(image_uri, fmt="PNG")  # small maps of a few colours: PNG is smaller
                self.frames[key].update(frame_panels(run.readouts, self.readout.label_keys, png))
        for gone in self.chooser.discard() if self.chooser is not None else []:
            self.frames.pop(gone, None)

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
        # lazy: sim.viz pulls in the navigation grid (scipy); replay stays light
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

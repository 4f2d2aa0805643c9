"""What a learned agent computes at each step beside its action, for ``multion report``'s scrubber.

``AgentReadout`` is a ``PolicyActor``'s observer (``multion.train.acting``): it sees each step's
observations and ``PolicyOutput`` and keeps, per env,

* the auxiliary heads' class probabilities (the checkpoint's ``observed`` / ``direction`` /
  ``distance`` losses, ``multion.train.checkpoint.load_aux_heads``) on the step's GRU features;
* ProjNeuralMap's egocentric crop, the (C, S, S) tensor its f_m reads at that step, read again
  from the map the step wrote (``ProjNeuralMapAgent.read`` at ``crop_grid`` of the step's pose),
  reduced to its channel max (S, S);
* the oracle agents' maps: the ``oracle_map`` / ``oracle_ego_map`` codes their f_m reads (all
  zero under ``lesion=map_off``, as ``embed`` makes them).

Nothing the agent computes changes: the heads are applied to the features it gave, the crop is
read from the map it kept. ``ReplayRecorder`` adds the label sensors from the observations, and
``frame_panels`` turns one episode's steps into what the page shows: a map image per step (PNG
data URI) and, per head, its prediction against the label at each step.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import torch

from multion.agents.proj_neural_map import ProjNeuralMapAgent
from multion.sim.scene import GOAL_COLORS_U8

#: The maps a step may show, by kind: what the page calls each.
MAP_NAMES = {
    "neural_map": "ProjNeuralMap's egocentric crop (max over channels; agent at the centre, heading up)",
    "oracle_map": "oracle map (occupancy, objects; agent at the centre, heading up)",
    "oracle_ego_map": "oracle ego map (objects seen so far; agent at the centre, heading up)",
}
#: Cell colours of the oracle maps: outside / free / obstacle (oracle_map's occupancy), never seen /
#: seen and empty (oracle_ego_map); objects take their goal colour.
OUTSIDE, FREE, OBSTACLE, UNSEEN = (28, 30, 46), (200, 200, 200), (96, 96, 96), (28, 30, 46)


def head_of(loss: Any) -> Optional[Any]:
    """The linear head of an auxiliary loss that has one and a label sensor (the built-in three);
    None for a loss the report cannot show."""
    head = getattr(loss, "head", None)
    return head if callable(head) and getattr(loss, "label_key", "") else None


def unwrap(policy: Any) -> Any:
    """The agent inside a lesion's wrapper (``MemoryWindowPolicy.inner``), or ``policy``."""
    return getattr(policy, "inner", policy)


class AgentReadout:
    """A ``PolicyActor`` observer keeping, for the step about to be taken, per env ``aux`` (head key
    -> class probabilities), ``neural_map`` (ProjNeuralMap's crop, channel max) and the oracle
    maps' codes (``oracle_map`` / ``oracle_ego_map``) of the agents that read them; ``take(i)``
    hands env ``i``'s over once (``{}`` when no step was observed since)."""

    def __init__(self, policy: Any, heads: Optional[Dict[str, Any]] = None):
        self.agent = unwrap(policy)
        self.heads = {k: v for k, v in (heads or {}).items() if head_of(v) is not None}
        self.label_keys = {k: v.label_key for k, v in self.heads.items()}
        self.neural_map = isinstance(self.agent, ProjNeuralMapAgent)
        sensors = tuple(getattr(self.agent, "required_sensors", ()))
        self.oracle_maps = [k for k in ("oracle_map", "oracle_ego_map") if k in sensors]
        self._last: List[Dict[str, Any]] = []

    @torch.inference_mode()
    def __call__(self, obs: Dict[str, torch.Tensor], out: Any) -> None:
        features = out.features[0]
        n = features.shape[0]
        per: List[Dict[str, Any]] = [{"aux": {}} for _ in range(n)]
        for key, loss in self.heads.items():
            probs = torch.softmax(head_of(loss)(features).float(), -1).cpu().numpy()
            for i in range(n):
                per[i]["aux"][key] = probs[i]
        if self.neural_map and "map" in out.state:
            crop = self.agent.read(out.state["map"].float(), self.agent.crop_grid(obs["gps"], obs["compass"]))
            top = crop.amax(1).cpu().numpy()
            for i in range(n):
                per[i]["neural_map"] = top[i]
        for kind in self.oracle_maps:
            codes = obs[kind].cpu().numpy()
            if getattr(self.agent, "map_lesion", None) == "map_off":  # embed reads code 0 everywhere
                codes = np.zeros_like(codes)
            for i in range(n):
                per[i][kind] = codes[i]
        self._last = per

    def take(self, i: int) -> Dict[str, Any]:
        if i >= len(self._last):
            return {}
        got, self._last[i] = self._last[i], {}
        return got


def neural_map_image(crop: np.ndarray, vmax: float) -> np.ndarray:
    """A crop's channel max (S, S) as a heat map (magma, 0 .. ``vmax``: the episode's largest
    value, so that steps compare), the agent's cell marked white."""
    # lazy: matplotlib is heavy, for the map image only
    import matplotlib

    x = np.clip(crop / vmax, 0.0, 1.0) if vmax > 0 else np.zeros_like(crop)
    img = (matplotlib.colormaps["magma"](x)[..., :3] * 255).astype(np.uint8)
    c = crop.shape[0] // 2
    img[c, c] = 255
    return img


def oracle_image(codes: np.ndarray, kind: str) -> np.ndarray:
    """An oracle crop's codes (S, S, C) as colours: ``oracle_map`` (occupancy 0 outside, 1 free,
    2 obstacle; objects 1 + class id) or ``oracle_ego_map`` (0 never seen, 1 seen and empty,
    2 + class id); the agent's cell white-ringed."""
    s = codes.shape[0]
    img = np.zeros((s, s, 3), np.uint8)
    if kind == "oracle_map":
        occ, obj = codes[..., 0], codes[..., 1]
        img[:], img[occ == 1], img[occ == 2] = OUTSIDE, FREE, OBSTACLE
        offset = 1
    else:
        obj = codes[..., 0]
        img[:], img[obj == 1] = UNSEEN, FREE
        offset = 2
    for k, colour in enumerate(GOAL_COLORS_U8):
        img[obj == k + offset] = colour
    c = s // 2
    img[max(c - 1, 0) : c + 2, max(c - 1, 0) : c + 2] = (255, 140, 0)
    img[c, c] = 255
    return img


def _probability(p: float) -> str:
    return f"{p:.2f}"


def aux_panel(key: str, probs: Sequence[np.ndarray], labels: Optional[Sequence[int]]) -> Dict[str, Any]:
    """One head over an episode's steps: per step ``[predicted class, its probability, label (None:
    no label sensor; -1: not observed yet), the label's probability]`` (probabilities as shown,
    two decimals) and a ``summary`` line (right on how many of the steps with a label)."""
    rows: List[List[Any]] = []
    right = counted = 0
    for t, p in enumerate(probs):
        pred = int(np.argmax(p))
        label = None if labels is None else int(labels[t])
        p_label = _probability(float(p[label])) if label is not None and 0 <= label < len(p) else "–"
        rows.append([pred, _probability(float(p[pred])), label, p_label])
        if label is not None and label >= 0:
            counted += 1
            right += int(pred == label)
    if labels is None:
        summary = f"{key}: no label sensor in this env"
    elif counted:
        summary = f"{key}: right on {right} of {counted} labelled steps ({100 * right / counted:.1f} %)"
    else:
        summary = f"{key}: no step with a label (the target was never observed)"
    return {"name": key, "classes": int(len(probs[0])) if len(probs) else 0, "steps": rows, "summary": summary}


def frame_panels(steps: Sequence[Dict[str, Any]], label_keys: Dict[str, str], png: Any) -> Dict[str, Any]:
    """What the page shows beside one episode's frames, from its per-step readouts (``aux``,
    ``neural_map``, ``oracle_map``, ``oracle_ego_map``, ``labels``): ``map`` (its kind, its name,
    one image per step through ``png``) and ``aux`` (``aux_panel`` per head); keys left out where
    the agent has none."""
    out: Dict[str, Any] = {}
    for kind in MAP_NAMES:
        if steps and all(kind in s for s in steps):
            if kind == "neural_map":
                vmax = max(float(np.max(s[kind])) for s in steps)
                images = [png(neural_map_image(s[kind], vmax)) for s in steps]
            else:
                images = [png(oracle_image(s[kind], kind)) for s in steps]
            out["map"] = {"kind": kind, "name": MAP_NAMES[kind], "images": images}
            break
    heads = [k for k in label_keys if steps and all(k in s.get("aux", {}) for s in steps)]
    if heads:
        panels = []
        for key in heads:
            lk = label_keys[key]
            labels = [s["labels"][lk] for s in steps] if all(lk in s.get("labels", {}) for s in steps) else None
            panels.append(aux_panel(key, [s["aux"][key] for s in steps], labels))
        out["aux"] = panels
    return out

"""What a training checkpoint holds, and how it restores a run exactly.

A checkpoint holds the model, the auxiliary heads, the optimizer, the update and step counters,
and per rank every RNG state, the envs' mid-episode state, the rollout's last observation and
recurrent state and the episode windows of the progress bar, so ``resume=<path>`` continues as if
the run had never stopped.  Rank 0's part sits at the top level (as a one-rank run writes it), the
other ranks' under ``other_ranks``.  A checkpoint written by another number of ranks or envs per
rank restores the learning state exactly and starts the episodes afresh.

The objects a checkpoint serialises own their state: ``RunProgress`` (the counters, the curve and
the stretches of the run), ``EpisodeWindows`` (the progress bar's last episodes), the RNGs
(``rng_state``), and the trainer's components (``RolloutStorage.state_dict``, the env's
``get_state``, the modules' and optimizer's ``state_dict``). ``Trainer.state_dict`` and
``Trainer.load_state_dict`` (``multion.train.trainer``) compose them; ``write_checkpoint`` writes the
file. The file-level checks (format, safe unpickling, pruning, the folder lock) are
``multion.train.checkpoint``'s.
"""

from __future__ import annotations

import os
import random
import shutil
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, List, Mapping, Optional, Tuple

import numpy as np
import torch

from multion.core.files import atomic_path
from multion.core.machine import cpu_model, numeric_cpu_flags
from multion.train.checkpoint import prune_checkpoints
from multion.train.integrity import seal


def seed_everything(seed: int) -> None:
    """Seed python's, numpy's and torch's global RNGs."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rng_state(generator: torch.Generator) -> Dict[str, Any]:
    """Every RNG a rank draws from: torch's, numpy's and python's global ones and its minibatch
    ``generator``."""
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
        "generator": generator.get_state(),
    }


def set_rng_state(state: Mapping[str, Any], generator: torch.Generator) -> None:
    """Restore ``rng_state``'s dict."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    generator.set_state(state["generator"])


@dataclass
class EpisodeWindows:
    """The last episodes a rank finished (their metrics and returns: the progress bar's and the
    ``train/*`` logs' window) and each env's return so far."""

    episodes: deque
    rewards: deque
    episode_reward: np.ndarray

    @classmethod
    def new(cls, size: int, num_envs: int) -> "EpisodeWindows":
        return cls(deque(maxlen=int(size)), deque(maxlen=int(size)), np.zeros(int(num_envs)))

    def add(self, reward: np.ndarray) -> None:
        """One step's rewards, per env."""
        self.episode_reward += reward

    def end(self, env: int, metrics: Dict[str, float]) -> None:
        """Env ``env``'s episode ended with ``metrics``: into the windows, its return reset."""
        self.episodes.append(metrics)
        self.rewards.append(float(self.episode_reward[env]))
        self.episode_reward[env] = 0.0

    def means(self, metric_keys: Iterable[str]) -> Dict[str, float]:
        """``reward`` and each metric's mean over the window (empty when no episode ended yet)."""
        if not self.episodes:
            return {}
        return {
            "reward": float(np.mean(self.rewards)),
            **{k: float(np.mean([e[k] for e in self.episodes])) for k in metric_keys},
        }

    def state_dict(self) -> Dict[str, Any]:
        return {
            "episodes": list(self.episodes),
            "rewards": list(self.rewards),
            "episode_reward": self.episode_reward.copy(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.episodes.extend(state["episodes"])
        self.rewards.extend(state["rewards"])
        self.episode_reward[:] = state["episode_reward"]


#: The training metrics whose curve a run keeps across resumes (in its checkpoints) and a job's
#: record holds.
CURVE_KEYS = (
    "train/success",
    "train/progress",
    "train/spl",
    "train/ppl",
    "train/reward",
    "train/episode_length",
    "diag/wrong_found",
    "train/stage",
)


def curve_points(history: List[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """The entries of a training history cut to their step and ``CURVE_KEYS`` (what a checkpoint
    keeps of the updates before it, a few KB per thousand updates)."""
    out = []
    for h in history:
        point = {k: float(h[k]) for k in CURVE_KEYS if k in h}
        if point:
            out.append({"step": int(h.get("step", h.get("env_steps", 0))), **point})
    return out


@dataclass
class RunProgress:
    """Where a run stands and what it has been: its counters, the curve of the updates before this
    process and the stretches of the run (a resumed run, a chain's stages) with where each ran."""

    update: int = 0
    """Updates done, the run's (a resumed run counts its checkpoint's)."""
    env_steps: int = 0
    """Env steps done by this stage, all ranks together."""
    step_base: Tuple[int, int] = (0, 0)
    """(update, env steps) since which every update has been ``steps_per_update`` env steps (a
    resume on other ranks x envs moves it): a checkpoint's counts are checked against it."""
    step_offset: int = 0
    """Env steps of the stages before this one in a chain (``multion.train.chain``): metrics are
    logged at ``step_offset + env_steps``."""
    past_curve: List[Dict[str, Any]] = field(default_factory=list)
    """The curve before this process's updates (a resume's checkpoint, a chain's earlier stages)."""
    past_parts: List[Dict[str, Any]] = field(default_factory=list)
    """The run's stretches before this process's."""
    part_start: Optional[Tuple[int, float]] = None
    """(global env step, time) this process's stretch began."""
    resumed_run_id: Optional[str] = None
    """The mlflow run of the checkpoint this run resumed."""

    @property
    def global_step(self) -> int:
        """The step metrics are logged at: the chain's earlier stages' env steps and this one's."""
        return self.step_offset + self.env_steps

    def begin_part(self) -> None:
        """This process's stretch of the run starts now."""
        self.part_start = (self.global_step, time.time())

    def current_part(self, precision: str) -> Dict[str, Any]:
        """This process's stretch of the run so far: the env steps it began and reached (the run's,
        a chain's earlier stages included), its wall time and where it ran (a record lists every part
        of a resumed run)."""
        start = self.part_start or (self.global_step, time.time())
        return {
            "from_step": int(start[0]),
            "to_step": int(self.global_step),
            "wall_s": round(time.time() - start[1], 1),
            "cpu": cpu_model(),
            "cpu_flags": numeric_cpu_flags(),
            "precision": precision,
            "threads": torch.get_num_threads(),
        }

    def parts(self, precision: str) -> List[Dict[str, Any]]:
        """The run's parts: those before this process (its checkpoint's, a chain's earlier stages) and
        this process's so far."""
        return [*self.past_parts, self.current_part(precision)]

    def state_dict(self, history: List[Dict[str, Any]], precision: str) -> Dict[str, Any]:
        """What a checkpoint keeps of it (``history``: this process's updates, whose curve it keeps)."""
        return {
            "update": self.update,
            "env_steps": self.env_steps,
            "step_base": list(self.step_base),
            # the curve so far (before a resume too): a record without an mlflow run keeps all of it
            "curve": curve_points(list(self.past_curve) + list(history)),
            "parts": self.parts(precision),  # where and how long each stretch of the run ran
        }

    def load_state_dict(self, ckpt: Mapping[str, Any], same_shape: bool) -> None:
        """The counters, curve and parts of a checkpoint; ``same_shape``: written by as many ranks x
        envs as this run has (else the step base restarts here)."""
        self.update = int(ckpt["update"])
        self.env_steps = int(ckpt["env_steps"])
        self.resumed_run_id = ckpt.get("run_id")
        self.past_curve = list(ckpt.get("curve") or [])
        self.past_parts = list(ckpt.get("parts") or [])
        # a checkpoint from before step_base, or a resume on another shape: counted from here on
        base = ckpt.get("step_base") if same_shape else None
        self.step_base = (int(base[0]), int(base[1])) if base else (self.update, self.env_steps)


def write_checkpoint(state: Dict[str, Any], path: str) -> None:
    """Write ``state`` (sealed) to ``path``, whole or not at all: a kill or a full disk never leaves a
    broken file."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with atomic_path(path, "checkpoint") as tmp:
        torch.save(seal(state), tmp)


def refresh_latest(path: str, latest_dir: str, keep: int) -> None:
    """Copy the checkpoint ``path`` to ``<latest_dir>/latest.pt`` (whole or not at all), then prune
    ``path``'s folder to its ``keep`` newest checkpoints."""
    latest = os.path.join(latest_dir, "latest.pt")
    if os.path.abspath(path) != os.path.abspath(latest):
        with atomic_path(latest, "checkpoint") as tmp:
            shutil.copyfile(path, tmp)
    prune_checkpoints(os.path.dirname(path), keep)

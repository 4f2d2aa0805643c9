"""What a training checkpoint holds, and how it restores a run exactly.

A checkpoint holds the model, the auxiliary heads, the optimizer, the update and step counters,
and per rank every RNG state, the envs' mid-episode state, the rollout's last observation and
recurrent state and the episode windows of the progress bar, so ``resume=<path>`` continues as if
the run had never stopped.  Rank 0's part sits at the top level (as a one-rank run writes it), the
other ranks' under ``other_ranks``.  A checkpoint written by another number of ranks or envs per
rank restores the learning state exactly and starts the episodes afresh.

The functions take a ``Trainer`` (``multion.train.trainer``); the file-level checks (format,
safe unpickling, pruning, the folder lock) are ``multion.train.checkpoint``'s.
"""

from __future__ import annotations

import os
import random
import shutil
import time
from typing import Any, Dict, List, Optional

import numpy as np
import torch

from multion.core.files import atomic_path
from multion.core.machine import cpu_model, numeric_cpu_flags
from multion.train.checkpoint import CHECKPOINT_FORMAT, check_resumable, load_checkpoint_file, prune_checkpoints
from multion.train.integrity import seal


def seed_everything(seed: int) -> None:
    """Seed python's, numpy's and torch's global RNGs."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rank_state(trainer: Any) -> Dict[str, Any]:
    """What only this rank knows: its RNGs, its envs mid-episode, its next rollout's start."""
    return {
        "rng": {
            "torch": torch.get_rng_state(),
            "numpy": np.random.get_state(),
            "python": random.getstate(),
            "generator": trainer.generator.get_state(),
        },
        "env": trainer.env.get_state(),
        "storage": trainer.storage.state_dict(),
        "windows": {
            "episodes": list(trainer.episode_window),
            "rewards": list(trainer.reward_window),
            "episode_reward": trainer.episode_reward.copy(),
        },
    }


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


def current_part(trainer: Any) -> Dict[str, Any]:
    """This process's stretch of the run so far: the env steps it began and reached (the run's,
    a chain's earlier stages included), its wall time and where it ran (a record lists every part
    of a resumed run)."""
    start = getattr(trainer, "part_start", None) or (trainer.step_offset + trainer.env_steps, time.time())
    return {
        "from_step": int(start[0]),
        "to_step": int(trainer.step_offset + trainer.env_steps),
        "wall_s": round(time.time() - start[1], 1),
        "cpu": cpu_model(),
        "cpu_flags": numeric_cpu_flags(),
        "precision": trainer.precision.name,
        "threads": torch.get_num_threads(),
    }


def run_parts(trainer: Any) -> List[Dict[str, Any]]:
    """The run's parts: those before this process (its checkpoint's, a chain's earlier stages) and
    this process's so far."""
    return [*trainer.past_parts, current_part(trainer)]


def trainer_state(trainer: Any, rank_states: Optional[List[Dict[str, Any]]] = None) -> Dict[str, Any]:
    """The checkpoint's contents: the shared state, rank 0's state at the top level and the other
    ranks' states under ``other_ranks`` (``rank_states``: every rank's, rank 0 first; default this
    rank's alone)."""
    ranks = rank_states if rank_states is not None else [rank_state(trainer)]
    return {
        "format": CHECKPOINT_FORMAT,
        "config": trainer.c,
        "agent_name": trainer.agent_name,
        "model": trainer.agent.state_dict(),
        "aux": trainer.aux_losses.state_dict(),
        "optimizer": trainer.optimizer.state_dict(),
        "update": trainer.update,
        "env_steps": trainer.env_steps,
        "steps_per_update": trainer.steps_per_update,
        "step_base": list(trainer.step_base),
        **ranks[0],
        "world_size": len(ranks),
        "num_envs": trainer.num_envs,
        "other_ranks": ranks[1:],
        "run_id": getattr(trainer.tracker, "run_id", None),
        # the curve so far (before a resume too): a record without an mlflow run keeps all of it
        "curve": curve_points(list(trainer.past_curve) + list(trainer.history)),
        "parts": run_parts(trainer),  # where and how long each stretch of the run ran
    }


def save_trainer_checkpoint(trainer: Any, name: Optional[str] = None) -> Optional[str]:
    """Write ``<checkpoint_dir>/<name or ckpt_<update>.pt>`` and refresh ``latest.pt`` (in
    ``latest_dir`` if set), then prune to ``keep_checkpoints``.  Every rank must call it (it
    gathers their states); rank 0 writes and returns the path, the others return None.  Both
    files are written whole or not at all: a kill or a full disk never leaves a broken one."""
    ranks = trainer.dist.gather_objects(rank_state(trainer))
    if not trainer.is_main:
        return None
    os.makedirs(trainer.checkpoint_dir, exist_ok=True)
    path = os.path.join(trainer.checkpoint_dir, name or f"ckpt_{trainer.update:06d}.pt")
    with atomic_path(path, "checkpoint") as tmp:
        torch.save(seal(trainer_state(trainer, ranks)), tmp)
    trainer.last_checkpoint = path  # whole on disk: a failure from here on keeps it
    latest = os.path.join(trainer.latest_dir or trainer.checkpoint_dir, "latest.pt")
    if os.path.abspath(path) != os.path.abspath(latest):
        with atomic_path(latest, "checkpoint") as tmp:
            shutil.copyfile(path, tmp)
    prune_checkpoints(trainer.checkpoint_dir, trainer.cfg.keep_checkpoints)
    return path


def restore_trainer(trainer: Any, path: str) -> None:
    """Load the checkpoint at ``path`` into ``trainer``: exactly, when it was written by as many
    ranks x envs per rank as the trainer has; else the learning state exactly and fresh episodes."""
    ckpt = load_checkpoint_file(path)
    check_resumable(ckpt, path)
    want = trainer.agent_name
    if ckpt["agent_name"] != want:
        raise ValueError(f"checkpoint {path} holds agent {ckpt['agent_name']!r}, this run trains {want!r}")
    try:
        trainer.agent.load_state_dict(ckpt["model"])
        trainer.aux_losses.load_state_dict(ckpt["aux"])
    except RuntimeError as e:
        raise ValueError(f"checkpoint {path} does not fit this agent / aux-loss config: {e}") from None
    trainer.optimizer.load_state_dict(ckpt["optimizer"])
    trainer.update = int(ckpt["update"])
    trainer.env_steps = int(ckpt["env_steps"])
    trainer.resumed_run_id = ckpt.get("run_id")
    trainer.past_curve = list(ckpt.get("curve") or [])
    trainer.past_parts = list(ckpt.get("parts") or [])
    world, envs = int(ckpt.get("world_size", 1)), int(ckpt.get("num_envs", trainer.num_envs))
    same_shape = world == trainer.dist.world_size and envs == trainer.num_envs
    # a checkpoint from before step_base, or a resume on another shape: counted from here on
    base = ckpt.get("step_base") if same_shape else None
    trainer.step_base = (int(base[0]), int(base[1])) if base else (trainer.update, trainer.env_steps)
    if same_shape:
        load_rank_state(trainer, ckpt if trainer.rank == 0 else ckpt["other_ranks"][trainer.rank - 1])
        return
    # N ranks -> M ranks (or other envs per rank): the learning state carries over exactly;
    # the episodes in flight belonged to envs that no longer exist, so each rank starts anew.
    if trainer.is_main:
        print(
            f"checkpoint {path} was written by {world} rank(s) x {envs} envs; resuming on "
            f"{trainer.dist.world_size} rank(s) x {trainer.num_envs} envs: model, optimizer, step count and "
            "schedules restored, episodes start afresh"
        )
    seed = trainer.rank_seed + trainer.update
    seed_everything(seed)
    trainer.generator.manual_seed(seed)
    obs, _ = trainer.env.reset(seed=seed)
    trainer.storage.set_first(obs, torch.ones(trainer.num_envs, dtype=torch.bool))


def load_rank_state(trainer: Any, part: Dict[str, Any]) -> None:
    """Restore one rank's part of a checkpoint (``rank_state``'s dict)."""
    torch.set_rng_state(part["rng"]["torch"])
    np.random.set_state(part["rng"]["numpy"])
    random.setstate(part["rng"]["python"])
    trainer.generator.set_state(part["rng"]["generator"])
    trainer.env.set_state(part["env"])
    trainer.storage.load_state_dict(part["storage"])
    trainer.episode_window.extend(part["windows"]["episodes"])
    trainer.reward_window.extend(part["windows"]["rewards"])
    trainer.episode_reward[:] = part["windows"]["episode_reward"]

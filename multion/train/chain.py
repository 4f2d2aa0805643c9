"""Curricula: a chain of training stages run as one job (``stages=[...]`` in a train config).

Each stage is a mapping of overrides on the job's config with its own ``total_steps`` (and an
optional ``name``), e.g. 1-ON then 2-ON in the same houses::

    stages:
      - {name: 1on, total_steps: 640000, dataset: {num_goals: 1}, task: {max_steps: 150}}
      - {name: 2on, total_steps: 1000000}

Stage 0 starts from scratch (or from the job's ``init_from``); stage i > 0 starts from stage
i - 1's final weights, with a fresh optimizer, step count and schedule (``init_from`` semantics).
Each stage's own env steps run its schedule; the job logs one mlflow run whose metrics are at the
chain's env steps (the stages' steps summed), with ``train/stage`` the stage index.  Only the last
stage evaluates, unless a stage sets ``eval_episodes`` itself.

Checkpoints: stage i writes into ``<checkpoint_dir>/<i>-<name>/`` and every stage's newest
checkpoint is also ``<checkpoint_dir>/latest.pt``, so ``resume=<checkpoint_dir>/latest.pt`` (what
a sweep's job does) continues the chain where it stopped, and a finished stage is never rerun.  A
stage's checkpoint config is that stage's config (eval, video and probe see the env it trained
in), plus ``stage`` (its index) and ``stage_base`` (the job's values of every key a stage
overrides), from which the other stages' configs are rebuilt on resume.
"""

from __future__ import annotations

import copy
import os
import re
import shutil
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

from multion.core.files import atomic_path

#: Keys a stage cannot set: they belong to the job as a whole (or would break the weight transfer).
JOB_KEYS = (
    "agent",
    "stages",
    "stage",
    "stage_base",
    "resume",
    "checkpoint_dir",
    "tracking",
    "run_name",
    "sweep_name",
    "seed",
    "distributed",
    "device",
)


def _leaves(node: Any, prefix: str = "") -> List[Tuple[str, Any]]:
    if isinstance(node, dict) and node:
        out: List[Tuple[str, Any]] = []
        for k, v in node.items():
            out += _leaves(v, f"{prefix}.{k}" if prefix else str(k))
        return out
    return [(prefix, node)]


def _get(cfg: Dict[str, Any], path: str) -> Any:
    node: Any = cfg
    for part in path.split("."):
        node = node[part]
    return node


def _set(cfg: Dict[str, Any], path: str, value: Any) -> None:
    keys = path.split(".")
    node = cfg
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = copy.deepcopy(value)


#: A stage's name: one folder-name part (no separator, no "..": its folder stays in checkpoint_dir).
STAGE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,63}")


def stage_name(stages: List[Dict[str, Any]], i: int) -> str:
    return str(stages[i].get("name") or f"stage{i}")


def stage_overrides(stage: Any, i: int) -> Dict[str, Any]:
    if not isinstance(stage, dict):
        raise ValueError(
            f"stages[{i}]={stage!r} is invalid: valid: a mapping of overrides with its own "
            "total_steps, e.g. {name: 2on, total_steps: 1000000, dataset: {num_goals: 2}}"
        )
    if "total_steps" not in stage:
        raise ValueError(f"stages[{i}] has no total_steps: each stage names its own env steps")
    name = stage.get("name")
    if name is not None and not STAGE_NAME.fullmatch(str(name)):
        raise ValueError(
            f"stages[{i}].name={name!r} is invalid: a stage's folder <checkpoint_dir>/{i}-<name> must stay inside "
            "checkpoint_dir; valid: letters, digits, '.', '_', '+', '-', starting with a letter or digit (e.g. 2on)"
        )
    bad = [k for k in stage if k in JOB_KEYS]
    if bad:
        raise ValueError(
            f"stages[{i}].{bad[0]} cannot be set per stage: {', '.join(JOB_KEYS)} belong to the "
            "job (set them outside stages)"
        )
    if i > 0 and "init_from" in stage:
        raise ValueError(f"stages[{i}].init_from cannot be set: stage {i} starts from stage {i - 1}'s final weights")
    return {k: v for k, v in stage.items() if k != "name"}


def stage_configs(cfg: Dict[str, Any]) -> List[Dict[str, Any]]:
    """The config of every stage of a chain job ``cfg`` (a plain dict with ``stages``); a stage's
    checkpoint config works too (its ``stage_base`` gives back the job's values)."""
    base = chain_base(cfg)
    stages = list(base.get("stages") or [])
    overs = [stage_overrides(s, i) for i, s in enumerate(stages)]
    paths = sorted({p for o in overs for p, _ in _leaves(o)})
    restore: Dict[str, Any] = {}
    for p in paths:
        try:
            restore[p] = copy.deepcopy(_get(base, p))
        except (KeyError, TypeError):
            i = next(i for i, o in enumerate(overs) if p in dict(_leaves(o)))
            parent = p.rpartition(".")[0]
            try:
                keys = sorted(_get(base, parent)) if parent else sorted(base)
            except (KeyError, TypeError):
                keys = []
            raise ValueError(
                f"stages[{i}].{p}: the job's config has no such key"
                + (f"; keys of {parent or 'the config'}: {', '.join(map(str, keys))}" if keys else "")
            ) from None
    for key in ("init_from", "checkpoint_dir", "run_name"):  # the job's: a chain sets them per stage
        restore[key] = base.get(key)
    out = []
    for i, o in enumerate(overs):
        c = copy.deepcopy(base)
        for p, v in _leaves(o):
            _set(c, p, v)
        c["init_from"] = base.get("init_from") if i == 0 else None  # i > 0: stage i - 1's final weights, at its start
        if i < len(overs) - 1 and "eval_episodes" not in o:
            c["eval_episodes"] = 0  # only the last stage evaluates (unless a stage asks)
        c["run_name"] = base.get("run_name")
        c["stage"] = i
        c["stage_base"] = restore
        out.append(c)
    return out


def chain_base(cfg: Dict[str, Any]) -> Dict[str, Any]:
    """The job's config of a chain (the values before any stage's overrides)."""
    base = copy.deepcopy(cfg)
    for p, v in (base.pop("stage_base", None) or {}).items():
        _set(base, p, v)
    base.pop("stage", None)
    return base


def planned_steps(cfg: Dict[str, Any], world_size: int = 1) -> int:
    """Env steps a stage runs on ``world_size`` ranks (``Trainer.planned_steps``)."""
    # lazy: imports torch; chain stays light (cli.schema imports it to check a chain)
    from multion.train.config import PPOConfig, TrainConfig, planned_env_steps

    ppo = cfg.get("ppo") or {}
    per_update = int(ppo.get("num_steps", PPOConfig.num_steps)) * int(cfg.get("num_envs", TrainConfig.num_envs))
    return planned_env_steps(cfg["total_steps"], per_update * int(world_size))


def stage_dir(chain_dir: str, stages: List[Dict[str, Any]], i: int) -> str:
    return os.path.join(chain_dir, f"{i}-{stage_name(stages, i)}")


def run_chain(
    cfg: Dict[str, Any],
    tags: Optional[Dict[str, str]] = None,
    parent_run_id: Optional[str] = None,
    resume: Optional[str] = None,
    handled: Sequence[str] = (),
) -> Tuple[Any, Dict[str, Any]]:
    """Train every stage of ``cfg`` in turn (from ``resume``'s stage when given); returns the last
    stage's ``Trainer`` and its ``train`` result, with ``stages`` (each stage's name, steps and
    status) added. ``handled``: the ``Trainer.CALLER_FIELDS`` the caller acts on (a record)."""
    # lazy: imports torch (see planned_steps)
    from multion.train.trainer import Trainer

    base = chain_base(cfg)
    chain_dir = base.get("checkpoint_dir") or os.path.join("checkpoints", time.strftime("%Y-%m-%d_%H-%M-%S"))
    base["checkpoint_dir"] = chain_dir
    configs = stage_configs(base)
    stages = list(base["stages"])
    first = int(cfg.get("stage") or 0) if resume else 0
    offsets = [0] * len(configs)  # each stage's first env step, set once its trainer knows the ranks
    run_id = None
    trainer = result = None
    history: List[Dict[str, Any]] = []
    parts: List[Dict[str, Any]] = []
    prev_planned = 0
    done: List[Dict[str, Any]] = [
        {"stage": i, "name": stage_name(stages, i), "env_steps": planned_steps(c), "status": "FINISHED"}
        for i, c in enumerate(configs[:first])
    ]
    for i in range(first, len(configs)):
        c = configs[i]
        c["checkpoint_dir"] = stage_dir(chain_dir, stages, i)
        if i > 0:
            c["init_from"] = os.path.join(stage_dir(chain_dir, stages, i - 1), "final.pt")
        c["run_name"] = base.get("run_name")
        c["resume"] = None  # the job's resume= is the first stage's (below), never a later stage's
        if trainer is not None and trainer.is_main:
            print(
                f"\nstage {i} ({stage_name(stages, i)}): from stage {i - 1}'s final weights "
                f"({c['init_from']}), {planned_steps(c)} env steps"
            )
        trainer = Trainer(c, tags=tags, parent_run_id=parent_run_id, handled=handled)
        if i == first:  # the stages before, on this run's ranks
            offsets[i] = sum(planned_steps(b, trainer.dist.world_size) for b in configs[:i])
        else:  # the stage before ran here: its own planned steps (all ranks together)
            offsets[i] = offsets[i - 1] + prev_planned
        trainer.progress.step_offset = offsets[i]
        prev_planned = trainer.planned_steps
        trainer.latest_dir = chain_dir
        if run_id is not None:
            trainer.continue_run_id = run_id
        if i > first:  # its checkpoints keep the curve of the stages before (a resume of it restores it)
            # lazy: imports torch (see planned_steps)
            from multion.train.trainer_state import curve_points

            trainer.progress.past_curve = curve_points(history)
            trainer.progress.past_parts = list(parts)
        result = trainer.train(resume=resume if i == first else None)
        history += (list(result.get("history_before") or []) if i == first else []) + result["history"]
        parts = list(result.get("parts") or [])  # the stages so far, each stretch of each
        run_id = result.get("run_id") or run_id
        done.append(
            {"stage": i, "name": stage_name(stages, i), "env_steps": trainer.env_steps, "status": result["status"]}
        )
        if result["status"] != "FINISHED":
            break
        last = result.get("checkpoint") or (resume if i == first else None)  # a resumed stage already done
        if trainer.is_main and last:
            with atomic_path(os.path.join(c["checkpoint_dir"], "final.pt"), "checkpoint") as tmp:
                shutil.copyfile(last, tmp)
    result["stages"] = done
    result["history"] = history  # every stage's, the curve before a resume included
    result["history_before"] = []
    result["parts"] = parts
    return trainer, result

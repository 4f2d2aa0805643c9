"""``multion eval``: an agent (a checkpoint, a shipped model or a scripted agent) over N episodes,
in the env its checkpoint fixes; ``prepare_evaluation`` and ``evaluation_payload`` are shared with
``multion report``."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from typing import Any, Dict, Optional

from omegaconf import DictConfig

from multion.cli.commands import load_checkpoint, overridden_keys, overridden_paths
from multion.sim.envs.config import ENV_WORLD_KEYS

#: What ``multion eval checkpoint=`` takes from the checkpoint, never from the command line: the
#: agent and the env it was trained in (its metrics may be chosen anew: they only read episodes).
CHECKPOINT_FIXES = ("agent", *(k for k in ENV_WORLD_KEYS if k != "metrics"))


@dataclass
class EvalSetup:
    """What ``multion eval`` plays: the env, the acting agent and where they came from (built by
    ``prepare_evaluation``; ``multion report`` plays the same)."""

    env: Any
    """The vector env of the episodes (``env_cfg``)."""
    agent: Any
    """The acting agent (a ``PolicyActor`` around a checkpoint's policy, or a reference agent)."""
    name: str
    """The agent's name as the table shows it."""
    env_cfg: Dict[str, Any]
    """The env config played (with ``checkpoint``: the checkpoint's, its dataset overrides applied)."""
    lesion: Any
    """The lesion acted under (``multion.train.lesions``)."""
    num_episodes: int
    """Episodes to play (``dataset.num_episodes``, at most the dataset's)."""
    ckpt: Optional[Dict[str, Any]] = None
    """The loaded checkpoint, or None for a reference agent."""
    policy: Any = None
    """The checkpoint's policy (None for a reference agent)."""
    setup_s: float = 0.0
    """Seconds it took to build the env and the agent."""


def prepare_evaluation(cfg: DictConfig, dataset_keys: Optional[list] = None) -> EvalSetup:
    """The env and the agent of ``multion eval``'s config: a checkpoint's agent in the env it was
    trained in (the command line picks the episodes: ``dataset.split`` and the ``dataset`` keys it
    gives, or ``dataset_keys``), or ``cfg.agent`` in ``cfg``'s env."""
    from multion.agents import AGENTS
    from multion.core.build import build_plugin
    from multion.core.registry import config_to_dict
    from multion.sim.envs.env import make_vector_env
    from multion.train.lesions import parse_lesion

    env_cfg = config_to_dict(cfg)
    lesion = parse_lesion(cfg.lesion)
    if not lesion.is_intact and not cfg.checkpoint:
        raise ValueError(
            f"lesion={lesion.name} lesions a learned agent: give checkpoint=<checkpoint or weights file> "
            f"(agent={cfg.agent.name} has nothing to take away)"
        )
    ckpt = policy = None
    if cfg.checkpoint:
        # The checkpoint fixes the agent and what it perceives (sensors, camera, task rules);
        # the command line picks the episodes (dataset.*), the envs and the output.
        given = [p for p in overridden_paths() if p.split(".")[0] in CHECKPOINT_FIXES]
        if given:
            from multion.cli.schema import ConfigError

            raise ConfigError(
                f"checkpoint={cfg.checkpoint} fixes the agent and the env it was trained in "
                f"({', '.join(CHECKPOINT_FIXES)}), so {', '.join(given)} cannot be set; drop "
                f"{'it' if len(given) == 1 else 'them'} (dataset.*, metrics, num_envs, seed, device, "
                "deterministic and out can be)"
            )
        from multion.train.acting import PolicyActor, resolve_device
        from multion.train.checkpoint import checkpoint_env_config, load_policy

        ckpt = load_checkpoint("checkpoint", cfg.checkpoint)
        # Episodes like the training ones, on the split asked for; dataset.* keys given on the
        # command line win, and so do the metrics and the number of envs of this command.
        keys = overridden_keys("dataset") if dataset_keys is None else dataset_keys
        dataset = {"split": cfg.dataset.split, **{k: cfg.dataset[k] for k in keys}}
        env_cfg = {**checkpoint_env_config(ckpt, dataset), "metrics": env_cfg["metrics"], "num_envs": cfg.num_envs}
        t0 = time.perf_counter()
        env = make_vector_env(env_cfg, progress=cfg.progress)
        device = resolve_device(cfg.device)
        from multion.train.lesions import apply_lesion

        policy = apply_lesion(lesion, load_policy(ckpt, env, device, cfg.precision), env, ckpt["agent_name"])
        agent = PolicyActor(policy, env.num_envs, device, deterministic=cfg.deterministic, seed=cfg.seed)
        name = f"{ckpt['agent_name']} ({os.path.basename(cfg.checkpoint)}, {ckpt['env_steps']} steps)"
        if not lesion.is_intact:
            name += f" @ {lesion.name}"
    else:
        agent = build_plugin(AGENTS, cfg.agent, seed=cfg.seed)
        t0 = time.perf_counter()
        env = make_vector_env(env_cfg, progress=cfg.progress)
        name = cfg.agent.name
    n = min(int(env_cfg["dataset"]["num_episodes"]), len(env.episodes))
    return EvalSetup(env, agent, name, env_cfg, lesion, n, ckpt, policy, time.perf_counter() - t0)


def evaluation_payload(cfg: DictConfig, setup: EvalSetup, rows: list) -> Dict[str, Any]:
    """What ``multion eval`` writes to ``out``: the agent, the config and the episodes played,
    where (machine), the summary, the per-leg success and the per-episode rows."""
    from multion.core.files import sha256_of
    from multion.core.registry import config_to_dict
    from multion.experiments.records import machine_info
    from multion.train.evaluate import leg_success, summarize
    from multion.train.tracking.naming import git_commit

    played = config_to_dict(cfg)
    extra: dict = {}
    precision = None
    if cfg.checkpoint:  # what was played: the checkpoint's agent and env, not this command's defaults
        from multion.train.weights_file import resolve_weights_path

        played.update(config_to_dict(setup.env_cfg), agent=setup.ckpt["config"]["agent"])
        extra["checkpoint_sha256"] = sha256_of(resolve_weights_path(str(cfg.checkpoint)))
        precision = setup.policy.precision_in_use  # what the networks computed in
    episode_file = config_to_dict(setup.env_cfg["dataset"]).get("path")
    if episode_file:  # the episodes played are that file's: its hash says which
        extra["episodes_sha256"] = sha256_of(str(episode_file))
    extra["machine"] = machine_info(precision)  # where it was played
    extra["commit"] = git_commit()  # with what code
    extra["command"] = " ".join(sys.argv)  # "multion eval <overrides>" (multion.cli.main sets argv)
    # "config": this command's keys with the env and the agent that were played (with checkpoint=,
    # the checkpoint's, its split and dataset overrides applied); "dataset": the episodes played
    return {
        "agent": setup.name,
        **extra,
        "config": played,
        "dataset": config_to_dict(setup.env_cfg["dataset"]),
        "lesion": setup.lesion.name,
        "summary": summarize(rows),
        "legs": leg_success(rows, setup.env.episodes[0].num_goals),
        "episodes": rows,
    }


def evaluate(cfg: DictConfig) -> None:
    """Run ``cfg.agent`` over ``cfg.dataset.num_episodes`` episodes; print the table, write JSON."""
    from multion.train.evaluate import evaluate as run_eval
    from multion.train.evaluate import (
        format_found_breakdown,
        format_leg_success,
        format_table,
        found_breakdown,
        write_json,
    )

    setup = prepare_evaluation(cfg)
    env, name = setup.env, setup.name
    t1 = time.perf_counter()
    rows = run_eval(env, setup.agent, setup.num_episodes, seed=cfg.seed, progress=cfg.progress)
    t2 = time.perf_counter()
    payload = evaluation_payload(cfg, setup, rows)
    steps = int(sum(r["episode_length"] for r in rows))
    payload["timing"] = {"setup_s": round(setup.setup_s, 1), "play_s": round(t2 - t1, 1), "env_steps": steps}
    print(
        f"\n{len(rows)} {env.episodes[0].num_goals}-ON episodes of split {cfg.dataset.split!r} "
        f"({len(env.sim.scenes)} scenes), agent {name}, seed {cfg.seed}"
    )
    print(format_table({name: payload["summary"]}))
    print(format_leg_success(payload["legs"]))
    print(format_found_breakdown(found_breakdown(rows)))
    print(
        f"setup {setup.setup_s:.1f} s, {steps} steps in {t2 - t1:.1f} s ({steps / max(t2 - t1, 1e-9):.0f} env-steps/s)"
    )
    write_json(cfg.out, payload)
    print(f"wrote {cfg.out}")

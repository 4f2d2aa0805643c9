"""The CLI commands (each gets its composed Hydra config)."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from typing import Any, Dict, Optional

import numpy as np
from omegaconf import DictConfig, OmegaConf

from multion.core.build import to_dataclass
from multion.sim.envs.config import ENV_WORLD_KEYS
from multion.sim.scene import GOAL_CLASSES, GoalObject, build_scene_source


def command_overrides() -> list:
    """The command line's ``key=value`` overrides (empty when not running under Hydra)."""
    try:
        from hydra.core.hydra_config import HydraConfig

        return list(HydraConfig.get().overrides.task)
    except Exception:  # noqa: BLE001 - not running under Hydra
        return []


def overridden_paths() -> list:
    """Dotted config paths the command line set: ``ppo.lr=1e-4`` -> ``ppo.lr``, ``loss/aux=[..]``
    -> ``loss.aux``, ``agent=oracle_map`` -> ``agent``."""
    paths = []
    for o in command_overrides():
        key = o.split("=", 1)[0].lstrip("+~").replace("/", ".")
        if key and not key.startswith("hydra"):
            paths.append(key)
    return paths


def load_checkpoint(key: str, path: str) -> dict:
    """``load_checkpoint_file``, its error naming the config key (``resume=``, ``checkpoint=``)."""
    from multion.train.checkpoint import load_checkpoint_file

    try:
        return load_checkpoint_file(path)
    except (FileNotFoundError, ValueError) as e:
        raise type(e)(f"{key}={path}: {e}") from None


def resume_config(cfg: DictConfig, checkpoint: str) -> dict:
    """The config a resumed run continues with: the checkpoint's, with the command line's
    overrides on top (so ``multion train resume=<ckpt>`` alone continues the same run, and
    ``total_steps=...`` extends it)."""
    from multion.core.registry import config_to_dict
    from multion.train.checkpoint import check_resumable
    from multion.train.tracking import is_remote_uri

    ckpt = load_checkpoint("resume", checkpoint)
    check_resumable(ckpt, checkpoint)  # before any env is built
    base = ckpt["config"]
    new = config_to_dict(cfg)
    for path in overridden_paths():
        keys = path.split(".")
        src, dst = new, base
        try:
            for k in keys[:-1]:
                src = src[k]
                dst = dst.setdefault(k, {})
            dst[keys[-1]] = src[keys[-1]]
        except (KeyError, TypeError):
            continue  # a key the config has no node for (Hydra already validated it)
    # A run goes to a tracking server only when this command names it: a checkpoint that names a
    # remote one (a shared checkpoint could name someone else's) is tracked as this command says.
    theirs, mine = base.get("tracking") or {}, new.get("tracking") or {}
    named_here = any(p == "tracking" or p.startswith("tracking.") for p in overridden_paths())
    uri = str(theirs.get("uri") or "")
    if not named_here and theirs.get("name") == "mlflow" and is_remote_uri(uri):
        print(
            f"resume: the checkpoint was tracked at {uri}; this run is tracked as this command says "
            f"({mine.get('name')}, uri {mine.get('uri') or 'local ./mlruns'}); add tracking.uri={uri} to continue there"
        )
        base["tracking"] = mine
    elif not named_here and theirs.get("name") == "mlflow":
        print(f"resume: tracking in the checkpoint's store ({uri or 'local ./mlruns'})")
    _resume_into_its_folder(base, checkpoint)
    base["resume"] = checkpoint
    return base


def _resume_into_its_folder(base: dict, checkpoint: str) -> None:
    """A resumed run writes into the folder of the checkpoint it was given (a chain: the chain's
    folder above a stage's), not wherever the checkpoint's config says (a copied run folder would
    overwrite the original's files, a crafted checkpoint would choose where), unless the command
    line gives ``checkpoint_dir=``; it says where it writes."""
    if "checkpoint_dir" not in overridden_paths():
        folder = os.path.dirname(os.path.abspath(checkpoint))
        staged = base.get("stage") is not None
        if staged:  # a stage's checkpoint: <chain>/<i>-<name>/...; the job's folder is <chain>
            from multion.train.chain import stage_name

            stages = list((base.get("stage_base") or {}).get("stages") or base.get("stages") or [])
            i = int(base["stage"])
            if 0 <= i < len(stages) and os.path.basename(folder) == f"{i}-{stage_name(stages, i)}":
                folder = os.path.dirname(folder)
        named = (base.get("stage_base") or {}).get("checkpoint_dir") if staged else base.get("checkpoint_dir")
        if named and os.path.abspath(str(named)) != folder:
            print(
                f"resume: the checkpoint's config names checkpoint_dir={named}; writing into {folder}, its own folder"
            )
        base["checkpoint_dir"] = folder
        if isinstance(base.get("stage_base"), dict):
            base["stage_base"]["checkpoint_dir"] = folder
    record = f", the job's record into {base['record_dir']}" if base.get("record_dir") else ""
    print(f"resume: checkpoints and eval.json go to {base['checkpoint_dir']}{record}")


#: What ``multion eval checkpoint=`` takes from the checkpoint, never from the command line: the
#: agent and the env it was trained in (its metrics may be chosen anew: they only read episodes).
CHECKPOINT_FIXES = ("agent", *(k for k in ENV_WORLD_KEYS if k != "metrics"))


def _overridden_keys(prefix: str) -> list:
    """Keys under ``prefix`` that the command line set (``dataset.num_episodes=50`` -> num_episodes)."""
    keys = []
    for path in overridden_paths():
        if path.startswith(prefix + "."):
            keys.append(path[len(prefix) + 1 :].split(".")[0])
    return keys


def render(cfg: DictConfig) -> None:
    """Write a PNG of one scene (RGB, depth, top-down map) and print its statistics."""
    from multion.sim.navigation import NavGrid, NavigationConfig
    from multion.sim.render import RENDERERS
    from multion.sim.simulator import Simulator
    from multion.sim.viz import save_overview

    if not 0 <= cfg.num_objects <= len(GOAL_CLASSES):
        raise SystemExit(f"num_objects={cfg.num_objects} is out of range; valid: 0..{len(GOAL_CLASSES)}")
    nav_cfg = to_dataclass(NavigationConfig, cfg.navigation, "navigation")
    source = build_scene_source(cfg.scene)
    ids = source.scene_ids(cfg.split)
    if not 0 <= cfg.index < len(ids):
        raise SystemExit(f"index={cfg.index} is out of range for split {cfg.split!r}: valid 0..{len(ids) - 1}")
    t0 = time.perf_counter()
    scene = source.load(ids[cfg.index])
    t1 = time.perf_counter()
    grid = NavGrid.from_scene(scene, nav_cfg)
    t2 = time.perf_counter()

    rng = np.random.default_rng(cfg.seed)
    mask = grid.largest_component_mask()
    start = grid.sample_navigable(rng, 1, mask)[0]
    classes = rng.choice(len(GOAL_CLASSES), size=cfg.num_objects, replace=False)
    objects = [GoalObject(int(c), p) for c, p in zip(classes, grid.sample_navigable(rng, cfg.num_objects, mask))]
    heading = float(rng.uniform(-np.pi, np.pi))
    geo = None
    if objects:
        # Face the first goal, so that the picture usually shows one.
        d = objects[0].position - start
        heading = float(np.arctan2(-d[0], -d[2]))
        t3 = time.perf_counter()
        field = grid.geodesic_field(objects[0].position)
        t_geo = time.perf_counter() - t3
        geo = (float(field.lookup(start[None])[0]), float(np.linalg.norm(d)), t_geo)

    sim = Simulator(
        [scene],
        1,
        nav_cfg,
        RENDERERS.typed(cfg.renderer, default="auto", where="renderer"),
        sensors=None,
        navgrids=[grid],
    )
    sim.set_agent(0, 0, start, heading)
    sim.set_objects(0, objects)
    t4 = time.perf_counter()
    out = sim.render()
    t_render = time.perf_counter() - t4
    from multion.sim.floors import base_scene_id, describe_floors, scene_floors

    floors = scene_floors(scene)
    floor = int(scene.info.get("floor", 0))
    on_floor = f", floor {floor} of {len(floors)} at y={scene.floor_height:.2f} m" if len(floors) > 1 else ""
    save_overview(
        cfg.out,
        out.rgb[0],
        out.depth[0],
        grid,
        start,
        heading,
        objects,
        title=f"{base_scene_id(scene.scene_id)}{on_floor}  ({sim.renderer.width}x{sim.renderer.height}, "
        f"HFOV {sim.renderer.hfov:g} deg)",
    )

    nav_area = grid.navigable.sum() * grid.cell_size**2
    print(f"scene        {scene.scene_id}")
    for key, value in scene.info.items():
        if isinstance(value, (int, float, str)):
            print(f"  {key:<18} {value:.1f}" if isinstance(value, float) else f"  {key:<18} {value}")
    print(f"  triangles          {scene.num_faces}")
    if len(floors) > 1:
        print(
            f"  floors             {describe_floors(floors)}; this picture: floor {floor} (pick one with scene.floor=)"
        )
    print(
        f"  navigable area     {nav_area:.1f} m2 on a {grid.navigable.shape[0]}x{grid.navigable.shape[1]} grid"
        f" of {grid.cell_size * 100:g} cm"
    )
    print(f"  largest component  {mask.sum() * grid.cell_size**2:.1f} m2")
    print(
        f"timing       scene {1e3 * (t1 - t0):.0f} ms, nav grid {1e3 * (t2 - t1):.0f} ms,"
        f" render {1e3 * t_render:.1f} ms"
    )
    if geo is not None:
        print(
            f"first goal   {objects[0].name}: geodesic {geo[0]:.2f} m, straight line {geo[1]:.2f} m"
            f" (field {1e3 * geo[2]:.0f} ms)"
        )
    print(f"wrote        {cfg.out}")


def episodes(cfg: DictConfig) -> None:
    """Generate ``cfg.dataset`` episodes, write them as MultiON json.gz, print their statistics."""
    from multion.core.registry import config_to_dict
    from multion.sim.episodes.dataset import DatasetConfig, load_dataset
    from multion.sim.episodes.files import save_episodes
    from multion.sim.navigation import NavigationConfig

    c = config_to_dict(cfg)
    data = to_dataclass(DatasetConfig, c["dataset"], "dataset")
    if data.path:
        raise ValueError(f"dataset.path={data.path!r}: multion episodes generates episodes; drop dataset.path")
    from multion.sim.floors import base_scene_id

    t0 = time.perf_counter()
    nav = to_dataclass(NavigationConfig, c["navigation"], "navigation")
    eps, scenes, _ = load_dataset(data, c["scene"], nav, progress=cfg.progress)
    dt = time.perf_counter() - t0
    save_episodes(cfg.out, eps, scene=c["scene"], navigation=nav)  # the file records what made it
    legs = np.array([leg for e in eps for leg in (e.reference_lengths or [])], dtype=float)
    num_scenes = len({base_scene_id(s.scene_id) for s in scenes})
    print(
        f"{len(eps)} {data.num_goals}-ON episodes of split {data.split!r} on {num_scenes} scenes "
        f"in {dt:.1f} s ({1e3 * dt / max(len(eps), 1):.0f} ms per episode)"
    )
    if legs.size:
        print(f"geodesic leg length: mean {legs.mean():.2f} m, min {legs.min():.2f} m, max {legs.max():.2f} m")
    print(f"wrote {cfg.out}  (use it with: multion eval dataset.path={cfg.out} dataset.split={data.split})")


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
        keys = _overridden_keys("dataset") if dataset_keys is None else dataset_keys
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


def train(cfg: DictConfig) -> None:
    """Train ``cfg.agent`` with PPO + ``cfg.loss.aux``; evaluate it (and the random agent) on val."""
    from multion.agents import AGENTS
    from multion.core.registry import config_to_dict
    from multion.experiments.sweep import job_context
    from multion.experiments.sweep_state import record_job
    from multion.sim.envs.env import make_vector_env
    from multion.train.evaluate import evaluate as run_eval
    from multion.train.evaluate import format_found_breakdown, format_table, found_breakdown, summarize

    if cfg.resume:
        from multion.cli.schema import ConfigError, validate

        cfg = OmegaConf.create(resume_config(cfg, cfg.resume))
        try:  # a checkpoint's config is checked as strictly as the command line
            validate("train", cfg)
        except ConfigError as e:
            raise ConfigError(
                f"resume={cfg.resume}: in the checkpoint's config (with this command's overrides), {e}"
            ) from None
        print(f"resuming {cfg.resume} (its config, with the command line's overrides)")
    ctx = job_context()  # a job of a sweep (multirun): child of the sweep's parent run
    record = _record_of(cfg, ctx)
    if record and os.path.isfile(record[1]):  # finished on some machine, its record committed
        from multion.experiments.records import read_record

        rec = read_record(record[1])
        print(
            f"{'job ' + str(ctx['job']) if ctx else 'this run'}: recorded in {record[1]} "
            f"({rec.get('env_steps')} env steps, commit {str(rec.get('commit'))[:7]}): skipped (remove the record "
            "to train it again)"
        )
        if ctx is not None:
            record_job(
                ctx,
                "FINISHED",
                run_id=rec.get("run_id"),
                summary=(rec.get("eval") or {}).get("summary"),
                note=f"recorded in {record[1]}",
            )
        return
    t_start = time.time()
    if ctx is None:
        _resolve_record_init(cfg, ctx)
        preflight(cfg)
    if ctx is None:
        trainer, result = _run_training(cfg)
    else:
        if not cfg.get("run_name"):
            cfg.run_name = ctx["run_name"]
        if not cfg.get("checkpoint_dir"):
            cfg.checkpoint_dir = os.path.join(ctx["sweep_dir"], str(ctx["job"]), "checkpoints")
        from multion.experiments.sweep_state import prepare_job

        if not prepare_job(ctx, cfg):  # finished in an earlier run of the sweep, or the sweep is stopping
            return
        trainer = None
        try:
            _resolve_record_init(cfg, ctx)
            trainer, result = _run_training(cfg, tags=ctx["tags"], parent_run_id=ctx["parent_run_id"])
        except (Exception, SystemExit) as e:  # the grid goes on; the sweep's end names the failure
            run_id = getattr(getattr(trainer, "tracker", None), "run_id", None)
            if record_job(ctx, "FAILED", run_id=run_id, error=e) == "STOPPED":  # stopped by a signal
                print(f"job {ctx['job']} stopped: {e}")
            else:
                print(f"job {ctx['job']} failed: {type(e).__name__}: {e}")
            return
    if record and trainer.is_main and result["status"] == "FINISHED":
        from multion.experiments.records import write_record

        result["env_steps"] = trainer.progress.global_step
        path = write_record(
            os.path.dirname(record[1]),
            record[0],
            config=config_to_dict(cfg),
            result=result,
            factors=record[2],
            overrides=ctx["overrides"] if ctx else [],
            wall_s=time.time() - t_start,
            checkpoint=result.get("checkpoint"),
            weights=bool(cfg.get("record_weights")),
            precision=trainer.precision.name,
        )
        print(f"record: {path}")
    if ctx is not None:
        record_job(
            ctx, result["status"], run_id=result.get("run_id"), summary=(result.get("eval") or {}).get("summary")
        )
    if not trainer.is_main:  # a data-parallel job reports once, from rank 0
        return
    print(f"\ntrained {trainer.env_steps} env steps in {trainer.update} updates; checkpoint {result['checkpoint']}")
    if result.get("run_id"):
        print(f"mlflow run {result['run_id']} ({config_to_dict(cfg.tracking).get('uri') or 'local ./mlruns'})")
    if "eval" in result:
        rows = {
            config_to_dict(cfg.agent)["name"]
            + " + aux "
            + (",".join(cfg.loss.aux) if cfg.loss.aux else "none"): result["eval"]["summary"]
        }
        if cfg.compare_random:
            env = make_vector_env(config_to_dict(cfg), num_envs=cfg.eval_envs, split=cfg.eval_split)
            rnd = AGENTS.get("random")(AGENTS.make_config("random"), seed=cfg.seed)
            n = min(cfg.eval_episodes, len(env.episodes))
            rows["random"] = summarize(run_eval(env, rnd, n, seed=cfg.seed, progress=cfg.progress))
        print(f"\n{cfg.eval_episodes} {trainer.c['dataset']['num_goals']}-ON episodes of split {cfg.eval_split!r}:")
        print(format_table(rows))
        if result["eval"].get("legs"):
            from multion.train.evaluate import format_leg_success

            print(format_leg_success(result["eval"]["legs"]))
        print(format_found_breakdown(found_breakdown(result["eval"]["episodes"])))
        print(f"per-episode metrics: {result['eval']['path']}")
        page = final_report(result["eval"]["path"], cfg.tracking, result.get("run_id"))
        if page:
            print(f"report: {page}")


def final_report(eval_path: str, tracking: Any, run_id: Optional[str]) -> Optional[str]:
    """The report page of a run's final evaluation (``multion report`` of its eval.json, without a
    replay: the summary and every episode), written beside it and logged to the run's ``eval``
    artifacts; None (with a note) when it cannot be made: the run's results are kept either way."""
    from multion.experiments.report import build_page, read_evaluation_file, write_page

    path = os.path.join(os.path.dirname(eval_path), "report.html")
    try:
        write_page(path, build_page(read_evaluation_file(eval_path)))
        if run_id and tracking is not None and getattr(tracking, "name", None) == "mlflow":
            from multion.train.tracking.store import log_artifacts_to_run

            log_artifacts_to_run(str(tracking.uri or ""), run_id, [path], "eval")
    except Exception as e:  # noqa: BLE001 - a page that cannot be made must not fail a finished run
        print(f"no report page ({type(e).__name__}: {e}); multion report eval={eval_path} makes one")
        return None
    return path


def _record_name_of(cfg: DictConfig, ctx: Optional[dict]) -> tuple:
    """``(name, factors)``: this job's record name (its swept factors, as its run name) and factors."""
    from multion.experiments.records import record_name
    from multion.train.tracking import run_name_of

    factors = {k[len("factor.") :]: v for k, v in (ctx or {}).get("tags", {}).items() if k.startswith("factor.")}
    return record_name(factors, fallback=str(cfg.get("run_name") or run_name_of(cfg))), factors


def _record_of(cfg: DictConfig, ctx: Optional[dict]) -> Optional[tuple]:
    """``(name, path, factors)`` of this job's record with ``record_dir`` set, else None."""
    if not cfg.get("record_dir"):
        return None
    from multion.experiments.records import record_path

    name, factors = _record_name_of(cfg, ctx)
    return name, record_path(str(cfg.record_dir), name), factors


def _resolve_record_init(cfg: DictConfig, ctx: Optional[dict]) -> None:
    """``init_from=record:<folder>`` becomes the weights of this job's record there (same name)."""
    from multion.experiments.records import RECORD_INIT, record_init_weights

    spec = cfg.get("init_from")
    if spec and str(spec).startswith(RECORD_INIT) and not cfg.get("resume"):  # a resume has its weights
        cfg.init_from = record_init_weights(str(spec), _record_name_of(cfg, ctx)[0])
        print(f"init_from={spec}: {cfg.init_from}")


def _run_training(cfg: DictConfig, tags: Optional[dict] = None, parent_run_id: Optional[str] = None) -> tuple:
    """Train one job: a ``Trainer``, or a chain of them when the config has ``stages``; returns the
    (last) trainer and its result."""
    from multion.core.registry import config_to_dict
    from multion.train.trainer import CALLER_FIELDS, Trainer

    if cfg.get("stages"):
        from multion.train.chain import run_chain

        return run_chain(
            config_to_dict(cfg), tags=tags, parent_run_id=parent_run_id, resume=cfg.resume, handled=tuple(CALLER_FIELDS)
        )
    # train() writes the record, a sweep names its parent run: what a bare Trainer refuses
    trainer = Trainer(cfg, tags=tags, parent_run_id=parent_run_id, handled=tuple(CALLER_FIELDS))
    return trainer, trainer.train(resume=cfg.resume)


def preflight(cfg: DictConfig) -> None:
    """What a training run checks before it builds anything: its checkpoint folder is writable and
    not locked by a live run, and its tracking server answers."""
    from multion.core.registry import config_to_dict
    from multion.train.checkpoint import check_checkpoint_dir
    from multion.train.tracking import check_reachable

    if cfg.get("checkpoint_dir"):
        check_checkpoint_dir(str(cfg.checkpoint_dir))
    check_reachable(config_to_dict(cfg.tracking) if cfg.get("tracking") is not None else None)


def video(cfg: DictConfig) -> None:
    """Write a video (and a PNG strip) of one episode played by a checkpoint."""
    from multion.experiments.video import record, write_strip, write_video

    if os.path.splitext(cfg.out)[1].lower() not in (".gif", ".mp4"):
        raise ValueError(f"out={cfg.out}: the video must end in .gif or .mp4")
    from multion.train.lesions import parse_lesion

    parse_lesion(cfg.lesion)  # an unknown lesion is named before the episode is built
    load_checkpoint("checkpoint", cfg.checkpoint)  # a missing / unsafe file named with its key
    t0 = time.perf_counter()
    rec = record(cfg.checkpoint, cfg)
    frames = rec["frames"]
    write_video(cfg.out, frames, int(cfg.fps))
    metrics = ", ".join(f"{k} {v:.2f}" for k, v in rec["metrics"].items())
    print(
        f"episode {rec['episode_id']} of split {cfg.split!r}: {len(frames)} steps, reward {rec['reward']:.2f}"
        + (f"; {metrics}" if metrics else " (stopped before the end)")
    )
    print(f"wrote {cfg.out} ({len(frames)} frames, {time.perf_counter() - t0:.1f} s)")
    if cfg.strip:
        steps = (
            list(cfg.strip_steps)
            if cfg.strip_steps
            else np.linspace(0, len(frames) - 1, 5).round().astype(int).tolist()
        )
        chosen = write_strip(cfg.strip, frames, steps)
        print(f"wrote {cfg.strip} (steps {chosen})")

"""``multion train``: one run, a chain of stages or a sweep's job (its record), resumed from a
checkpoint into its own folder, with its final evaluation and report."""

from __future__ import annotations

import os
import time
from typing import Any, Dict, Optional

from omegaconf import DictConfig, OmegaConf

from multion.cli.commands import load_checkpoint, overridden_paths
from multion.experiments.sweep_progress import format_duration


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
        random_s = None
        if cfg.compare_random:
            t_random = time.time()
            env = make_vector_env(config_to_dict(cfg), num_envs=cfg.eval_envs, split=cfg.eval_split)
            rnd = AGENTS.get("random")(AGENTS.make_config("random"), seed=cfg.seed)
            n = min(cfg.eval_episodes, len(env.episodes))
            rows["random"] = summarize(run_eval(env, rnd, n, seed=cfg.seed, progress=cfg.progress))
            random_s = time.time() - t_random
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
        if not cfg.get("stages"):
            print(wall_time_text(time.time() - t_start, trainer.progress.part_start, t_start, result, random_s))


def wall_time_text(
    total_s: float, part_start: Optional[tuple], t_start: float, result: Dict[str, Any], random_s: Optional[float]
) -> str:
    """Where a run's wall time went: the setup (scenes, episodes, agent; from the command's start to
    the first update), the training (this process's stretch, with its env-steps/s), the final
    evaluation, the random agent's and the rest (tracking, the report page)."""
    part = (result.get("parts") or [{}])[-1]
    train_s = float(part.get("wall_s") or 0.0)
    steps = int(part.get("to_step", 0)) - int(part.get("from_step", 0))
    setup_s = part_start[1] - t_start if part_start else 0.0
    eval_s = float(result.get("eval_wall_s") or 0.0)
    rest = total_s - setup_s - train_s - eval_s - (random_s or 0.0)
    rate = f", {steps / train_s:.0f} env-steps/s" if train_s > 0 else ""
    pieces = [
        f"setup {format_duration(setup_s)} (scenes, episodes, agent)",
        f"training {format_duration(train_s)} ({steps:,} env steps{rate})",
        f"final evaluation {format_duration(eval_s)}",
        *([f"random agent {format_duration(random_s)}"] if random_s is not None else []),
        f"the rest {format_duration(max(rest, 0.0))} (tracking, report)",
    ]
    return f"wall time {format_duration(total_s)}: " + ", ".join(pieces)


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

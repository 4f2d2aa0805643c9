"""``multion report``: one evaluation (or two, side by side) as one self-contained HTML page.

    multion report eval=eval.json                                  # the tables; no paths, no frames
    multion report eval=eval.json checkpoint=<ckpt>                # replays it: paths and frames
    multion report checkpoint=<ckpt> dataset.num_episodes=200      # plays an evaluation, then reports it
    multion report eval=docs/results/table2_3on/<job>.json checkpoint=docs/results/table2_3on/<job>.weights.pt
    multion report 'evals=[intact.json,map_off.json]' 'checkpoints=[<ckpt>,<ckpt>]'
    multion report eval=follower.json                               # a non-learned agent's file replays
    multion report agent=random dataset.num_episodes=50 frames_in_all=10

An evaluation is played by ``multion eval``'s own code (``prepare_evaluation`` and
``multion.train.evaluate.evaluate``) through a ``ReplayRecorder``; a file given with a checkpoint
is replayed on its own episodes (its split, episode count, dataset, seed, envs and lesion) and the
page says where the replay differs from it. A non-learned agent's file (``agent=follower`` or
``random``) names its agent and its env: it is replayed from the file alone (``replay=false``: the
tables only). A learned agent's frames come with what its networks gave at each step
(``multion.experiments.readout``: the auxiliary heads against their labels, the map it read).
The page is ``multion.experiments.report``'s.
"""

from __future__ import annotations

import copy
import os
import time
from typing import Any, Dict, List, Optional

from omegaconf import DictConfig, OmegaConf

#: What a non-learned agent's eval file fixes for its replay: the agent and the env it played.
WORLD_KEYS = ("agent", "scene", "simulator", "renderer", "sensors", "navigation", "task", "oracle")


def replayable_alone(ev: Any) -> bool:
    """``ev`` (an ``Evaluation`` of a file) was played by a non-learned agent, which its file names
    with the env (``multion eval agent=follower out=``): it can be played again without a checkpoint."""
    from multion.agents import AGENTS
    from multion.core.files import load_json

    data = load_json(ev.path, "evaluation")
    name = ((data.get("config") or {}).get("agent") or {}).get("name")
    if data.get("format") == "multion-record-v1" or data.get("checkpoint_sha256") or name not in AGENTS:
        return False
    return not getattr(AGENTS.get(name), "learned", True)


def _file_settings(ev: Any) -> Dict[str, Any]:
    """What an evaluation file says it was played with: ``dataset`` (keys), ``seed``, ``num_envs``,
    ``deterministic`` and ``lesion`` (eval files; a job record's evaluation keys)."""
    from multion.core.files import load_json

    data = load_json(ev.path, "evaluation")
    if data.get("format") == "multion-record-v1":
        c, e = data.get("config") or {}, data.get("eval") or {}
        return {
            "dataset": {"split": e.get("split"), "num_episodes": len(ev.rows)},
            "seed": c.get("seed"),
            "num_envs": c.get("eval_envs"),
            "deterministic": e.get("deterministic", c.get("eval_deterministic")),
            "lesion": None,
        }
    c = data.get("config") or {}
    dataset = dict(data.get("dataset") or {})
    dataset["num_episodes"] = len(ev.rows)
    alone = replayable_alone(ev)
    return {
        "dataset": dataset,
        "seed": c.get("seed"),
        "num_envs": c.get("num_envs"),
        "deterministic": c.get("deterministic"),
        "lesion": data.get("lesion"),
        "world": {k: c[k] for k in WORLD_KEYS if k in c} if alone else None,
    }


def _replay_config(cfg: DictConfig, checkpoint: Optional[str], settings: Optional[Dict[str, Any]]) -> tuple:
    """``(config, dataset keys)`` to play ``checkpoint`` (None: ``cfg.agent``) with: this command's,
    with a file's settings (its episodes, seed, envs, lesion; a non-learned agent's file: its agent
    and env as well) where one is replayed."""
    c = OmegaConf.to_container(cfg, resolve=True)
    c = copy.deepcopy(c)
    c["checkpoint"] = checkpoint
    keys = None
    if settings:
        data = {k: v for k, v in settings["dataset"].items() if k in c["dataset"] and v is not None}
        c["dataset"].update(data)
        keys = [k for k in data if k != "split"]
        for k in ("seed", "num_envs", "deterministic", "lesion"):
            if settings.get(k) is not None:
                c[k] = settings[k]
        c.update(copy.deepcopy(settings.get("world") or {}))
    return OmegaConf.create(c), keys


def frame_chooser(cfg: DictConfig) -> Any:
    """The ``FrameChooser`` of ``frames_per_outcome`` or ``frames_in_all`` (one of them) and
    ``episodes``; None with ``frames=false``."""
    from multion.cli.commands import overridden_paths
    from multion.experiments.replay import FrameChooser

    if not cfg.frames:
        return None
    named = {str(e) for e in cfg.episodes}
    if cfg.frames_in_all is None:
        return FrameChooser(int(cfg.frames_per_outcome), named)
    if "frames_per_outcome" in overridden_paths():
        raise ValueError(
            f"frames_per_outcome={cfg.frames_per_outcome} and frames_in_all={cfg.frames_in_all}: give one of them "
            "(frames_in_all: episodes in all, spread over the ways of ending; frames_per_outcome: episodes per way)"
        )
    return FrameChooser(named=named, total=int(cfg.frames_in_all))


def _readout(setup: Any, chooser: Any) -> Any:
    """An ``AgentReadout`` observing a learned agent's steps (None for a non-learned agent, or
    without frames): its auxiliary heads (the checkpoint's) and its map."""
    if chooser is None or setup.policy is None:
        return None
    from multion.experiments.readout import AgentReadout
    from multion.train.checkpoint import load_aux_heads

    heads = load_aux_heads(setup.ckpt, int(setup.policy.feature_size), setup.agent.device)
    readout = AgentReadout(setup.policy, heads)
    setup.agent.observer = readout
    return readout


def play(cfg: DictConfig, checkpoint: Optional[str], ev: Any = None) -> tuple:
    """Play ``checkpoint`` (None: a non-learned agent, ``ev``'s or ``cfg.agent``) as ``multion eval``
    does, recording each episode; ``(payload, replay)``:
    the evaluation (``evaluation_payload``) and its ``paths``, ``frames``, ``scenes``; with ``ev``
    (an ``Evaluation`` read from a file) on that file's episodes, with ``differs`` (its episodes
    the replay did not reproduce)."""
    from multion.cli.eval_command import evaluation_payload, prepare_evaluation
    from multion.experiments.replay import ReplayRecorder, check_same_rows, schedule_keys
    from multion.train.evaluate import evaluate as run_eval

    settings = _file_settings(ev) if ev is not None else None
    run_cfg, keys = _replay_config(cfg, checkpoint, settings)
    setup = prepare_evaluation(run_cfg, dataset_keys=keys)
    chooser = frame_chooser(cfg)
    env = setup.env
    readout = _readout(setup, chooser)
    recorder = ReplayRecorder(env, chooser, int(cfg.frame_height), int(cfg.jpeg_quality), readout=readout)
    env.reset(seed=int(run_cfg.seed))  # the schedule evaluate() will play, to know its episodes
    recorder.keys = schedule_keys(env, setup.num_episodes)
    t0 = time.perf_counter()
    rows = run_eval(recorder, setup.agent, setup.num_episodes, seed=int(run_cfg.seed), progress=cfg.progress)
    recorder.finish_frames()
    print(f"played {len(rows)} episodes of {checkpoint or setup.name} in {time.perf_counter() - t0:.1f} s")
    replay = {"paths": recorder.paths, "frames": recorder.frames, "scenes": recorder.scenes, "differs": []}
    if ev is not None:
        replay["differs"] = check_same_rows(rows, ev.rows)
        if replay["differs"]:
            print(f"the replay differs from {ev.path} in {len(replay['differs'])} of {len(ev.rows)} episodes")
    return evaluation_payload(run_cfg, setup, rows), replay


def _inputs(cfg: DictConfig) -> List[tuple]:
    """``[(file or None, checkpoint or None)]``: one for a report, two side by side."""
    if cfg.evals and cfg.eval:
        raise ValueError(f"eval={cfg.eval} and evals={list(cfg.evals)}: give one of them")
    if cfg.evals:
        files = [str(p) for p in cfg.evals]
        if len(files) != 2:
            raise ValueError(f"evals={files}: give two evaluations to show side by side (A and B)")
        ckpts = [str(c) if c else None for c in cfg.checkpoints] or [None, None]
        if len(ckpts) != 2:
            raise ValueError(f"checkpoints={list(cfg.checkpoints)}: give one per evaluation of evals (null for none)")
        if cfg.checkpoint:
            raise ValueError(f"checkpoint={cfg.checkpoint}: with evals=[...] give checkpoints=[A's, B's]")
        return list(zip(files, ckpts))
    if cfg.checkpoints:
        raise ValueError(f"checkpoints={list(cfg.checkpoints)}: only with evals=[a,b]; use checkpoint=")
    if not cfg.eval and not cfg.checkpoint:
        from multion.cli.commands import overridden_paths

        if "agent" in overridden_paths():  # a non-learned agent, played with the eval keys
            return [(None, None)]
        raise ValueError(
            "give eval=<eval file or job record>, checkpoint=<checkpoint> (plays one), both, or "
            "agent=<follower|random> (plays one)"
        )
    return [(str(cfg.eval) if cfg.eval else None, str(cfg.checkpoint) if cfg.checkpoint else None)]


def report(cfg: DictConfig) -> None:
    """Write the report page of an evaluation (or of two side by side)."""
    from multion.cli.commands import load_checkpoint
    from multion.experiments.report import Evaluation, build_page, read_evaluation_file, write_page
    from multion.train.evaluate import found_breakdown, write_json

    if not 1 <= int(cfg.jpeg_quality) <= 95:
        raise ValueError(f"jpeg_quality={cfg.jpeg_quality} is invalid; valid: an integer in 1..95")
    frame_chooser(cfg)  # its keys checked before anything is read or played
    inputs = _inputs(cfg)
    read = []
    for path, ckpt in inputs:  # every file and checkpoint named before anything is played
        read.append(read_evaluation_file(path) if path else None)
        if ckpt:
            load_checkpoint("checkpoint", ckpt)
    if len(read) == 2:
        from multion.experiments.report import check_same_episodes

        check_same_episodes(read[0], read[1])
    evs = []
    for (_, ckpt), ev in zip(inputs, read):
        if ckpt or ev is None or (cfg.replay and replayable_alone(ev)):
            payload, replay = play(cfg, ckpt, ev)
            if ev is None:
                rows = payload["episodes"]
                ev = Evaluation(
                    f"checkpoint={ckpt}" if ckpt else f"agent={cfg.agent.name}",
                    payload["agent"],
                    rows,
                    payload["summary"],
                    payload["legs"],
                    found_breakdown(rows),
                    {
                        k: payload.get(k)
                        for k in ("lesion", "checkpoint_sha256", "episodes_sha256", "machine")
                        if payload.get(k)
                    }
                    | {"split": payload["dataset"].get("split")},
                )
                if cfg.eval_out:
                    write_json(str(cfg.eval_out), payload)
                    print(f"wrote {cfg.eval_out}")
            ev.replay = replay
        evs.append(ev)
    t0 = time.perf_counter()
    page = build_page(evs[0], evs[1] if len(evs) > 1 else None, title=cfg.title)
    write_page(str(cfg.out), page)
    frames = sum(len((e.replay or {}).get("frames", {})) for e in evs)
    print(
        f"wrote {cfg.out} ({os.path.getsize(str(cfg.out)) / 1e6:.1f} MB, {len(evs[0].rows)} episodes, "
        f"frames of {frames}, {time.perf_counter() - t0:.1f} s)"
    )

"""Lesion studies of a grid's agents: ``multion lesion records=<folder> lesions=[...]``.

Each record's weights (a grid written with ``record_weights=true``) are evaluated under each
lesion that applies to its agent (``multion.train.lesions``), on the same episodes (by default
the record's own evaluation: its split and number of episodes), argmax, in one precision. Every
evaluation is itself a record, ``<out_dir>/<job>--<lesion>.json`` (``LESION_FORMAT``): the job,
its factors, the weights' file and sha256, the lesion, the settings, the commit, the machine
(CPU, flags, threads, precision), the wall time, the summary, the per-leg success and every
episode. One already there with the same settings and weights is read back, not played again
(a study resumes across sittings and on a fresh clone); one with other settings is an error.

``lesion_table_markdown`` turns the files into the study's tables: per record and lesion the
metrics, the per-leg success, the ends, and the paired difference from the intact agent (95 %
paired t-interval, exact McNemar p; ``multion.experiments.paired``; also for the share of
episodes that ended with a FOUND at a goal already found), then per agent the mean ± std over
seeds of the paired differences.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from multion.agents import AGENTS
from multion.core.files import atomic_path, read_format_json, sha256_of
from multion.experiments.paired import FOUND_AGAIN, compare, format_p
from multion.experiments.records import machine_info, records_with_weights
from multion.sim.envs.env import make_vector_env
from multion.train.acting import PolicyActor, resolve_device
from multion.train.checkpoint import checkpoint_env_config, load_checkpoint_file, load_policy
from multion.train.evaluate import evaluate, found_breakdown, leg_success, summarize
from multion.train.lesions import MAP_LESIONS, Lesion, LesionError, apply_lesion, lesion_names
from multion.train.tracking import git_commit

LESION_FORMAT = "multion-lesion-v1"
#: What an evaluation under a lesion depends on besides the weights and the lesion.
LESION_SETTINGS = ("split", "num_episodes", "num_envs", "seed", "precision", "deterministic")
#: The metrics every lesion record keeps per episode (``multion eval``'s).
STUDY_METRICS = ("success", "progress", "spl", "ppl", "distance_to_goal", "episode_length", "collisions")


def lesion_slug(lesion: Lesion) -> str:
    """The lesion's part of a file name (``memory_window:16`` -> ``memory_window_16``)."""
    return lesion.name.replace(":", "_")


def lesion_file_path(out_dir: str, job: str, lesion: Lesion) -> str:
    return os.path.join(out_dir, f"{job}--{lesion_slug(lesion)}.json")


def read_lesion_file(path: str) -> Dict[str, Any]:
    """One lesion record, checked: a file that is not one is named with what is wrong."""
    data = read_format_json(path, LESION_FORMAT, "multion lesion record")
    for key in ("job", "lesion", "settings", "summary", "episodes", "weights_sha256"):
        if key not in data:
            raise ValueError(f"{path}: the lesion record has no {key!r}")
    return data


def evaluate_under_lesion(
    weights: str, lesion: Lesion, settings: Dict[str, Any], device: str = "cpu", progress: bool = False
) -> Dict[str, Any]:
    """Play ``settings['num_episodes']`` episodes of ``settings['split']`` with the weights (a
    checkpoint or a weights file) under ``lesion``: ``rows``, ``summary``, ``legs``, ``breakdown``,
    ``steps``, ``precision``, ``agent``."""
    ckpt = load_checkpoint_file(weights)
    n = int(settings["num_episodes"])
    env_cfg = checkpoint_env_config(ckpt, {"split": settings["split"], "num_episodes": n})
    env_cfg["metrics"] = {k: {"name": k} for k in STUDY_METRICS}  # metrics only read episodes
    env = make_vector_env(env_cfg, num_envs=min(int(settings["num_envs"]), n), progress=False)
    dev = resolve_device(device)
    policy = load_policy(ckpt, env, dev, settings["precision"])
    acting = apply_lesion(lesion, policy, env, ckpt["agent_name"])
    actor = PolicyActor(
        acting, env.num_envs, dev, deterministic=bool(settings["deterministic"]), seed=int(settings["seed"])
    )
    rows = evaluate(env, actor, min(n, len(env.episodes)), seed=int(settings["seed"]), progress=progress)
    return {
        "agent": ckpt["agent_name"],
        "rows": rows,
        "summary": summarize(rows),
        "legs": leg_success(rows, env.episodes[0].num_goals),
        "breakdown": found_breakdown(rows),
        "steps": int(sum(r["episode_length"] for r in rows)),
        "precision": policy.precision_in_use,
    }


def applicable(agent_name: str, lesion: Lesion) -> bool:
    """Whether ``lesion`` applies to the registered agent ``agent_name`` (by its class: its
    ``map_lesions``; a window needs the recurrent ``gru_inputs`` / ``heads`` hooks)."""
    cls = AGENTS.get(agent_name)
    if lesion.is_intact:
        return True
    if lesion.kind in MAP_LESIONS:
        return lesion.kind in getattr(cls, "map_lesions", ())
    return callable(getattr(cls, "gru_inputs", None)) and callable(getattr(cls, "heads", None))


def plan(records: Sequence[Dict[str, Any]], lesions: Sequence[Lesion]) -> List[Tuple[Lesion, Dict[str, Any]]]:
    """The (lesion, record) evaluations of a study, lesion by lesion in the order given, each
    record's lesions only where they apply."""
    return [
        (lesion, rec)
        for lesion in lesions
        for rec in records
        if applicable(str(rec["config"]["agent"]["name"]), lesion)
    ]


def shard_of_plan(
    jobs: Sequence[Tuple[Lesion, Dict[str, Any]]],
    records: Sequence[Dict[str, Any]],
    lesions: Sequence[Lesion],
    i: int,
    n: int,
) -> List[Tuple[Lesion, Dict[str, Any]]]:
    """Shard ``i`` of ``n`` of a study's ``jobs`` (``plan``'s order kept): the evaluation of the
    r-th record under the l-th lesion goes to shard (l + r + r // n) mod n. Each record's lesions
    are dealt round the shards (their counts at most one apart), and which shard gets a record's
    extra one rotates from record to record, so the split stays even when a seed's records are
    played already (records alternate by seed) or a lesion is added later. It depends on the plan
    alone, so shards started at different times agree. (Every n-th job of the plan, the earlier
    split, put each record wholly in one shard: with eight records, two seeds and two shards, one
    shard had all of seed 3's, read back, and the other all of seed 4's to play.)"""
    rank = {id(rec): r for r, rec in enumerate(records)}
    order = {lesion.name: k for k, lesion in enumerate(lesions)}

    def shard(lesion: Lesion, rec: Dict[str, Any]) -> int:
        r = rank[id(rec)]
        return (order[lesion.name] + r + r // n) % n

    return [(lesion, rec) for lesion, rec in jobs if shard(lesion, rec) == i]


def parse_shard(spec: Any) -> Tuple[int, int]:
    """``"i/n"`` -> (i, n), 0 <= i < n: this process plays every n-th evaluation of the plan from the i-th."""
    text = str(spec or "0/1")
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ValueError(f"shard={text}: give i/n with 0 <= i < n (e.g. 0/2 and 1/2 for two processes)") from None
    if not 0 <= i < n:
        raise ValueError(f"shard={text}: give i/n with 0 <= i < n (e.g. 0/2 and 1/2 for two processes)")
    return i, n


def run_study(
    record_dir: str,
    out_dir: str,
    lesions: Sequence[Any],
    settings: Dict[str, Any],
    device: str = "cpu",
    shard: Any = "0/1",
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> List[Dict[str, Any]]:
    """Evaluate every record's weights in ``record_dir`` under each of ``lesions`` that applies;
    returns the lesion records of this shard (read back where they exist already)."""
    parsed = lesion_names(lesions)
    i, n = parse_shard(shard)
    if not parsed:
        raise LesionError("lesions=[] is empty; give one or more (e.g. [intact,map_off,memory_window:16])")
    todo, records = records_with_weights(record_dir, "lesion")
    jobs = plan(todo, parsed)
    skipped = [f"{lesion.name} x {rec['job']}" for lesion in parsed for rec in todo if (lesion, rec) not in jobs]
    if skipped and i == 0:
        log(f"not applicable, not played: {len(skipped)} (e.g. {skipped[0]})")
    os.makedirs(out_dir, exist_ok=True)
    out = []
    mine = shard_of_plan(jobs, todo, parsed, i, n)
    for k, (lesion, rec) in enumerate(mine):
        resolved = dict(settings)
        ev = rec.get("eval") or {}
        resolved["split"] = resolved.get("split") or ev.get("split")
        resolved["num_episodes"] = int(resolved.get("num_episodes") or ev.get("episodes") or 0)
        if not resolved["split"] or resolved["num_episodes"] < 1:
            raise ValueError(
                f"{rec['job']}: its record names no evaluation split / episodes; give split= and num_episodes="
            )
        resolved = {key: resolved[key] for key in LESION_SETTINGS}
        weights = os.path.join(record_dir, str(rec["weights"]))
        digest = sha256_of(weights)
        path = lesion_file_path(out_dir, rec["job"], lesion)
        if os.path.isfile(path):
            done = read_lesion_file(path)
            if done["settings"] != resolved or done["weights_sha256"] != digest:
                raise ValueError(
                    f"{path} was played with {done['settings']} (weights sha256 {done['weights_sha256'][:12]}), "
                    f"this run asks {resolved} (weights {digest[:12]}): remove the file to play it again, "
                    "or give another out_dir="
                )
            log(f"[{k + 1}/{len(mine)}] {rec['job']} @ {lesion.name}: played already ({path})")
            out.append(done)
            continue
        t0 = time.perf_counter()
        res = evaluate_under_lesion(weights, lesion, resolved, device, progress=progress)
        wall = time.perf_counter() - t0
        payload = {
            "format": LESION_FORMAT,
            "job": rec["job"],
            "factors": rec.get("factors") or {},
            "agent": res["agent"],
            "record": os.path.join(record_dir, f"{rec['job']}.json"),
            "weights": weights,
            "weights_sha256": digest,
            "lesion": lesion.name,
            "settings": resolved,
            "commit": git_commit(),
            "machine": machine_info(res["precision"]),
            "wall_s": round(wall, 1),
            "env_steps": res["steps"],
            "summary": res["summary"],
            "legs": res["legs"],
            "breakdown": res["breakdown"],
            "episodes": res["rows"],
        }
        with atomic_path(path, "lesion record") as tmp, open(tmp, "w", encoding="utf-8") as f:
            json.dump(payload, f, separators=(",", ":"), default=lambda o: o.item() if hasattr(o, "item") else str(o))
            f.write("\n")
        s = res["summary"]
        log(
            f"[{k + 1}/{len(mine)}] {rec['job']} @ {lesion.name}: success {100 * s['success']:.1f}, progress "
            f"{100 * s['progress']:.1f} ({res['steps']} steps in {wall:.0f} s) -> {path}"
        )
        out.append(payload)
    return out


def read_study(out_dir: str) -> List[Dict[str, Any]]:
    """Every lesion record in ``out_dir``, sorted by job and lesion."""
    if not os.path.isdir(out_dir):
        raise ValueError(f"{out_dir}: no such folder of lesion records")
    files = []
    for f in sorted(os.listdir(out_dir)):
        if f.endswith(".json"):
            try:
                files.append(read_lesion_file(os.path.join(out_dir, f)))
            except ValueError:
                continue
    return files


def _group_of(factors: Dict[str, Any]) -> str:
    """A record's factors without its seed: the row of the per-agent table."""
    return ", ".join(f"{k}={v}" for k, v in sorted(factors.items()) if k != "seed") or "all"


def lesion_table_markdown(files: Sequence[Dict[str, Any]], lesion_order: Optional[Sequence[str]] = None) -> str:
    """The study's tables (see the module docstring): per record and lesion, then per agent over seeds."""
    by_job: Dict[str, Dict[str, Dict[str, Any]]] = {}
    for f in files:
        by_job.setdefault(f["job"], {})[f["lesion"]] = f
    order = list(lesion_order or [])
    for f in files:
        if f["lesion"] not in order:
            order.append(f["lesion"])
    pct = lambda v: "–" if v is None else f"{100 * v:.1f}"  # noqa: E731
    lines = [
        "| record | lesion | Success | Progress | goal 1 | goal 2 after 1 | goal 3 after 2 | time limit "
        "| FOUND at a found / later goal | ΔSuccess [95 % CI] | only intact / only lesioned | McNemar p "
        "| ΔProgress [95 % CI] | ΔFOUND at a found goal [95 % CI] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    effects: Dict[Tuple[str, str], List[Tuple[float, float]]] = {}
    for job in sorted(by_job):
        runs = by_job[job]
        base = runs.get("intact")
        for name in order:
            f = runs.get(name)
            if f is None:
                continue
            s = f["summary"]
            legs = {leg["leg"]: leg["p"] for leg in f["legs"]["legs"]}
            ends = f["breakdown"]["ends"]
            cells = [job, name, pct(s["success"]), pct(s["progress"])]
            cells += [pct(legs.get(j)) for j in (1, 2, 3)]
            cells.append(str(ends.get("time_limit", 0)))
            cells.append(f"{ends.get('wrong_found_at_found_goal', 0)} / {ends.get('wrong_found_at_later_goal', 0)}")
            ci = lambda r: f"{100 * r['diff']:+.1f} [{100 * r['low']:+.1f}, {100 * r['high']:+.1f}]"  # noqa: E731
            if base is not None and name != "intact":
                c = {r["name"]: r for r in compare(base["episodes"], f["episodes"], names=("intact", name))["rows"]}
                sc, pc, again = c["success"], c["progress"], c.get(FOUND_AGAIN)
                cells += [ci(sc), f"{sc['only_a']} / {sc['only_b']}", format_p(sc["p"]), ci(pc)]
                cells.append(ci(again) if again else "–")  # episodes without FOUND logs: no lapse to count
                effects.setdefault((_group_of(f["factors"]), name), []).append((sc["diff"], pc["diff"]))
            else:
                cells += ["", "", "", "", ""]
            lines.append("| " + " | ".join(cells) + " |")
    if not effects:
        return "\n".join(lines)
    lines += [
        "",
        "Per agent: the paired differences from intact, mean ± std over seeds (percentage points), and the seeds:",
        "",
        "| agent | lesion | seeds | ΔSuccess | ΔProgress | ΔSuccess per seed |",
        "|---|---|---|---|---|---|",
    ]
    for group, name in sorted(effects, key=lambda g: (g[0], order.index(g[1]))):
        d = np.array(effects[(group, name)]) * 100
        sd = lambda x: f" ± {x.std(ddof=1):.1f}" if len(x) > 1 else ""  # noqa: E731
        lines.append(
            f"| {group} | {name} | {len(d)} | {d[:, 0].mean():+.1f}{sd(d[:, 0])} | "
            f"{d[:, 1].mean():+.1f}{sd(d[:, 1])} | " + ", ".join(f"{v:+.1f}" for v in d[:, 0]) + " |"
        )
    return "\n".join(lines)

"""Evaluation: run an agent over N episodes of a split and average the metrics.

Each episode of the schedule is played exactly once (env ``i`` plays episodes ``i, i + E, ...``
with E envs), so the result does not depend on which episodes happen to finish first.
"""

from __future__ import annotations

import json
import os
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
from tqdm.auto import tqdm

TABLE_METRICS = ("success", "progress", "spl", "ppl")


def evaluate(
    env: Any, agent: Any, num_episodes: Optional[int] = None, seed: int = 0, progress: bool = True
) -> List[Dict[str, Any]]:
    """Per-episode metrics of ``agent`` on the first ``num_episodes`` episodes of ``env``."""
    e = env.num_envs
    total = len(env.episodes) if num_episodes is None else int(num_episodes)
    if not 1 <= total <= len(env.episodes):
        raise ValueError(f"num_episodes={num_episodes}: the dataset has {len(env.episodes)} episodes")
    needed = np.array([len(range(i, total, e)) for i in range(e)])
    done_count = np.zeros(e, np.int64)
    results: List[Dict[str, Any]] = []
    obs, _ = env.reset(seed=seed)
    agent.reset(None)
    bar = tqdm(total=total, desc="eval", unit="ep", disable=not progress, dynamic_ncols=True)
    while (done_count < needed).any():
        actions = agent.act(obs, env.task)
        obs, _, _, _, infos = env.step(actions)
        if "final_info" in infos:
            mask = infos["_final_info"]
            fin = infos["final_info"]
            for i in np.flatnonzero(mask):
                if done_count[i] < needed[i]:
                    row = {k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in fin.items()}
                    row["order"] = int(i + done_count[i] * e)
                    results.append(row)
                    done_count[i] += 1
                    bar.update(1)
                    s = summarize(results)
                    bar.set_postfix(success=f"{s['success']:.2f}", spl=f"{s['spl']:.2f}")
            agent.reset(mask)
    bar.close()
    return sorted(results, key=lambda r: r["order"])


def summarize(rows: Sequence[Dict[str, Any]]) -> Dict[str, float]:
    """Mean of every numeric metric over episodes."""
    keys = [k for k, v in rows[0].items() if isinstance(v, (int, float, np.floating)) and k != "order"]
    return {k: float(np.mean([r[k] for r in rows])) for k in keys}


def found_breakdown(rows: Sequence[Dict[str, Any]]) -> Dict[str, Any]:
    """How the episodes of ``rows`` (``evaluate``'s, with their ``found_log``) ended.

    Returns ``goals_found`` (episodes per number of goals found), ``ends`` (episodes per way of
    ending: ``success``, ``time_limit``, ``wrong_found_at_found_goal`` (called at a goal already
    found), ``wrong_found_at_later_goal`` (at a goal out of order), ``wrong_found_at_no_goal``),
    ``median_length`` (episode length per number of goals found, unfinished episodes only) and
    ``median_steps_to_wrong_found`` (steps from the last correct FOUND to a wrong one that
    followed it, over the episodes that had both; null when none)."""
    logs = [(r, r["found_log"]) for r in rows if isinstance(r.get("found_log"), dict)]
    by_found: Dict[int, int] = {}
    ends: Dict[str, int] = {}
    lengths: Dict[int, List[float]] = {}
    after: List[int] = []
    for r, log in logs:
        n, end = episode_end(r)
        by_found[n] = by_found.get(n, 0) + 1
        if log["end"] == "wrong_found" and n:
            after.append(int(r["episode_length"]) - int(log["found_steps"][-1]))
        ends[end] = ends.get(end, 0) + 1
        if log["end"] != "success":
            lengths.setdefault(n, []).append(float(r["episode_length"]))
    return {
        "episodes": len(logs),
        "goals_found": dict(sorted(by_found.items())),
        "ends": dict(sorted(ends.items())),
        "median_length": {n: float(np.median(v)) for n, v in sorted(lengths.items())},
        "median_steps_to_wrong_found": float(np.median(after)) if after else None,
    }


def episode_end(row: Dict[str, Any]) -> Optional[tuple]:
    """``(goals found, how it ended)`` of one of ``evaluate``'s episodes: ``success``,
    ``time_limit`` or ``wrong_found_at_{found,later,no}_goal``; None without a FOUND log."""
    log = row.get("found_log")
    if not isinstance(log, dict):
        return None
    n = len(log["found_steps"])
    end = log["end"]
    if end == "wrong_found":
        g = log.get("wrong_found_goal")
        end += "_at_no_goal" if g is None or g < 0 else ("_at_found_goal" if g < n else "_at_later_goal")
    return n, end


def num_goals_of(rows: Sequence[Dict[str, Any]]) -> Optional[int]:
    """The goals per episode of ``rows`` (k of k-ON), from their FOUND logs and progress (progress =
    goals found / k); None when no episode found a goal."""
    ks = set()
    for r in rows:
        e = episode_end(r)
        if e is not None and e[0] and float(r.get("progress") or 0) > 0:
            ks.add(int(round(e[0] / float(r["progress"]))))
    if len(ks) > 1:
        raise ValueError(f"the episodes have different numbers of goals ({sorted(ks)}); legs need one k")
    return ks.pop() if ks else None


def leg_success(rows: Sequence[Dict[str, Any]], num_goals: Optional[int] = None) -> Dict[str, Any]:
    """Per-leg success of ``evaluate``'s episodes (with their FOUND logs).

    Returns ``num_goals`` (k; inferred from the rows when not given), ``legs``: for leg j = 1..k,
    ``reached`` (episodes that found goal j - 1: all of them for leg 1), ``found`` (those that went
    on to find goal j) and ``p`` = found / reached (P(goal 1), then P(goal j | goal j - 1); None
    where no episode reached the leg), and ``ends``: for each leg, how the episodes that ended on it
    ended (``time_limit``, ``wrong_found_at_{found,later,no}_goal``)."""
    ends_of = [e for e in (episode_end(r) for r in rows) if e is not None]
    k = int(num_goals) if num_goals else (num_goals_of(rows) or max([n for n, _ in ends_of] + [1]))
    found = [n for n, _ in ends_of]
    legs, ends = [], {}
    for j in range(1, k + 1):
        reached = sum(n >= j - 1 for n in found)
        got = sum(n >= j for n in found)
        legs.append({"leg": j, "reached": reached, "found": got, "p": got / reached if reached else None})
    for n, end in ends_of:
        if end != "success":
            leg = ends.setdefault(str(n + 1), {})
            leg[end] = leg.get(end, 0) + 1
    return {
        "num_goals": k,
        "episodes": len(ends_of),
        "legs": legs,
        "ends": {j: dict(sorted(v.items())) for j, v in sorted(ends.items())},
    }


def leg_metric_values(legs: Dict[str, Any]) -> Dict[str, float]:
    """``leg_success``'s P per leg as metrics, ``{"leg_1": P(goal 1), "leg_2": P(goal 2 | goal 1),
    ...}`` (logged as ``eval/leg_<j>``; a leg no episode reached has none)."""
    return {f"leg_{leg['leg']}": float(leg["p"]) for leg in legs["legs"] if leg["p"] is not None}


#: The ways an unfinished episode ends (``episode_end``), in the order a table shows them.
END_KINDS = ("wrong_found_at_found_goal", "wrong_found_at_later_goal", "wrong_found_at_no_goal", "time_limit")


def end_metric_values(legs: Dict[str, Any]) -> Dict[str, float]:
    """``leg_success``'s ends, summed over the legs, as shares of its episodes: ``{"end_<kind>":
    share}`` for each of ``END_KINDS`` (0 where no episode ended so; logged as ``eval/end_<kind>``;
    none without episodes or without the ends). With the success rate they sum to 1."""
    n = int(legs.get("episodes") or 0)
    if not n or "ends" not in legs:
        return {}
    counts = {k: 0 for k in END_KINDS}
    for ended in (legs.get("ends") or {}).values():
        for kind, c in ended.items():
            if kind not in counts:
                raise ValueError(f"unknown episode end {kind!r} in the legs' ends; known: {', '.join(END_KINDS)}")
            counts[kind] += int(c)
    return {f"end_{k}": c / n for k, c in counts.items()}


def format_leg_success(legs: Dict[str, Any]) -> str:
    """``leg_success`` as two lines of text."""
    if not legs["episodes"]:
        return "(no FOUND log in these results)"
    parts = []
    for leg in legs["legs"]:
        j = leg["leg"]
        name = "goal 1" if j == 1 else f"goal {j} after {j - 1}"
        p = "-" if leg["p"] is None else f"{leg['p']:.2f}"
        parts.append(f"{name} {p} ({leg['found']}/{leg['reached']})")
    lines = ["per leg: " + ", ".join(parts)]
    if legs["ends"]:
        ended = "; ".join(
            f"leg {j}: " + ", ".join(f"{k.replace('_', ' ')} {c}" for k, c in v.items())
            for j, v in legs["ends"].items()
        )
        lines.append(f"ended on: {ended}")
    return "\n".join(lines)


def format_found_breakdown(b: Dict[str, Any]) -> str:
    """``found_breakdown`` as three lines of text."""
    if not b["episodes"]:
        return "(no FOUND log in these results)"
    found = " / ".join(f"{n}: {c}" for n, c in b["goals_found"].items())
    ends = ", ".join(f"{k.replace('_', ' ')} {c}" for k, c in b["ends"].items())
    lengths = ", ".join(f"{n} found: {v:.0f}" for n, v in b["median_length"].items())
    lines = [f"episodes by goals found: {found}", f"ends: {ends}"]
    if lengths:
        lines.append(
            f"median length of unfinished episodes: {lengths}"
            + (
                f"; a wrong FOUND came a median {b['median_steps_to_wrong_found']:.0f} steps after the last correct one"
                if b["median_steps_to_wrong_found"] is not None
                else ""
            )
        )
    return "\n".join(lines)


def format_table(
    summaries: Dict[str, Dict[str, float]], metrics: Sequence[str] = TABLE_METRICS, n: Optional[int] = None
) -> str:
    """A Markdown table, one row per agent, metrics in percent as in the paper."""
    head = "| agent | " + " | ".join(m.upper() if len(m) <= 3 else m.capitalize() for m in metrics) + " |"
    if n is not None:
        head = head[:-1] + "| episodes |"
    lines = [head, "|" + "---|" * (len(metrics) + 1 + (n is not None))]
    for name, s in summaries.items():
        cells = " | ".join(f"{100 * s[m]:.1f}" for m in metrics)
        lines.append(f"| {name} | {cells} |" + (f" {n} |" if n is not None else ""))
    return "\n".join(lines)


def write_json(path: str, payload: Dict[str, Any]) -> None:
    with open(path, "w") as f:
        json.dump(payload, f, indent=1, default=lambda o: o.item() if hasattr(o, "item") else str(o))


def evaluate_trainer(trainer: Any) -> Dict[str, Any]:
    """A training run's final evaluation: ``eval_episodes`` of ``eval_split`` with the trained
    agent (argmax unless ``eval_deterministic=false``), logged as ``eval/*`` at the run's last
    step and written to ``<checkpoint_dir>/eval.json`` (an mlflow artifact too)."""
    # lazy: the env and torch; evaluate stays light (paired, report import it); tests patch acting.PolicyActor
    from multion.sim.envs.env import make_vector_env
    from multion.train.acting import PolicyActor

    cfg = trainer.cfg
    env = make_vector_env(trainer.c, num_envs=int(cfg.eval_envs), split=cfg.eval_split)
    actor = PolicyActor(
        trainer.agent, env.num_envs, trainer.device, deterministic=bool(cfg.eval_deterministic), seed=trainer.seed
    )
    rows = evaluate(
        env, actor, min(int(cfg.eval_episodes), len(env.episodes)), seed=trainer.seed, progress=cfg.progress
    )
    summary = summarize(rows)
    legs = leg_success(rows, env.episodes[0].num_goals)
    trainer.tracker.log_metrics(
        {f"eval/{k}": v for k, v in {**summary, **leg_metric_values(legs), **end_metric_values(legs)}.items()},
        step=trainer.progress.global_step,
    )
    path = os.path.join(trainer.checkpoint_dir, "eval.json")
    os.makedirs(trainer.checkpoint_dir, exist_ok=True)
    write_json(path, {"summary": summary, "legs": legs, "episodes": rows})
    trainer.tracker.log_artifact(path, "eval")
    return {"summary": summary, "legs": legs, "episodes": rows, "path": path}

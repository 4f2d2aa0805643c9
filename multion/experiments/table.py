"""Paper-style tables of a sweep, read back from mlflow (``multion table <sweep>``).

A sweep (``multion train -m ...``) is a parent run tagged ``sweep=<name>`` and ``sweep_id``, and
one child run per job tagged ``factor.<key>`` for each swept override.  ``sweep_table`` takes the
newest sweep of that name (or the one ``sweep_id`` names), groups its FINISHED children by their
factors except the seed, and gives per row the mean and standard deviation over seeds (sample std,
ddof = 1; 0 for a single seed) of Success, Progress, SPL and PPL (the ``eval/*`` metrics, as
percentages) and the number of seeds.  ``to_markdown`` / ``to_latex`` / ``to_csv`` format it.

Published numbers of the paper (docs/architecture.md; 3-ON on Matterport3D) are in ``PAPER`` for a side by
side comparison with the paper-scale sweeps.  The effect of a factor, with its intervals, is
``multion.experiments.contrasts``.
"""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from typing import Any, Dict, List, Optional, Sequence, Tuple

METRICS = ("eval/success", "eval/progress", "eval/spl", "eval/ppl")
SEED_KEYS = ("seed",)

#: Published results (Success, Progress, SPL, PPL in %) by (table, agent, aux-loss set).
PAPER: Dict[Tuple[str, str, str], Tuple[float, float, float, float]] = {
    ("agents", "oracle_map", "none"): (50.4, 60.5, 40.7, 48.8),
    ("agents", "oracle_ego_map", "none"): (32.8, 47.7, 26.1, 37.6),
    ("agents", "oracle_ego_map", "direction,distance,observed"): (44.0, 55.1, 35.0, 43.8),
    ("agents", "proj_neural_map", "none"): (25.9, 43.4, 18.3, 30.9),
    ("agents", "proj_neural_map", "direction,distance,observed"): (57.7, 70.2, 37.5, 45.9),
    ("agents", "no_map", "none"): (16.7, 33.7, 13.1, 26.0),
    ("agents", "no_map", "direction,distance,observed"): (43.0, 58.2, 29.5, 39.9),
    ("aux_losses", "proj_neural_map", "none"): (21.8, 38.6, 15.4, 27.0),
    ("aux_losses", "proj_neural_map", "observed"): (22.4, 40.2, 16.2, 28.9),
    ("aux_losses", "proj_neural_map", "distance"): (27.3, 43.0, 19.2, 30.6),
    ("aux_losses", "proj_neural_map", "direction"): (40.2, 55.9, 26.1, 36.4),
    ("aux_losses", "proj_neural_map", "direction,distance"): (44.3, 58.9, 29.0, 39.0),
    ("aux_losses", "proj_neural_map", "direction,distance,observed"): (49.2, 62.8, 32.0, 41.1),
}


class TableError(ValueError):
    """A sweep that cannot be tabulated (missing, unfinished, or lacking metrics)."""


def find_sweep(uri: str, experiment: str, sweep: str, sweep_id: Optional[str] = None) -> Tuple[Dict, List[Dict]]:
    """The parent run of the newest sweep named ``sweep`` (or of ``sweep_id``) and its children."""
    # lazy: multion.train.tracking pulls in hydra and omegaconf; table stays light
    from multion.train.tracking import read_runs

    runs = read_runs(uri, experiment)
    parents = [r for r in runs if r["tags"].get("multion.role") == "sweep" and r["tags"].get("sweep") == sweep]
    if sweep_id:
        parents = [r for r in parents if r["tags"].get("sweep_id") == sweep_id]
    if not parents:
        known = sorted(
            {
                f"{r['tags'].get('sweep')} ({r['tags'].get('sweep_id')})"
                for r in runs
                if r["tags"].get("multion.role") == "sweep"
            }
        )
        raise TableError(
            f"no sweep {sweep!r}{f' with sweep_id {sweep_id!r}' if sweep_id else ''} in {uri or './mlruns'} "
            f"(experiment {experiment!r}); sweeps there: {', '.join(known) or 'none'}"
        )
    parent = max(parents, key=lambda r: r["start_time"] or 0)
    children = [r for r in runs if r["tags"].get("mlflow.parentRunId") == parent["run_id"]]
    return parent, children


def factor_keys(children: Sequence[Dict]) -> List[str]:
    """The swept factors of a sweep's runs (their ``factor.<key>`` tags), the seed left out, sorted."""
    keys = sorted({k[len("factor.") :] for c in children for k in c["tags"] if k.startswith("factor.")})
    return [k for k in keys if k not in SEED_KEYS]


def row_key(run: Dict, factors: Sequence[str]) -> Tuple[str, ...]:
    if factors:
        return tuple(run["tags"].get(f"factor.{k}", "") for k in factors)
    return (run["tags"].get("agent", "?"), run["tags"].get("aux_losses", "?"))


def fixed_levels(runs: Sequence[Dict]) -> Dict[str, str]:
    """The non-seed factors every one of ``runs`` has at the same level (a ``where=`` that kept one
    level, a grid's fixed part), with that level."""
    fixed = {}
    for k in factor_keys(runs):
        levels = {r["tags"].get(f"factor.{k}") for r in runs}
        if len(levels) == 1 and None not in levels:
            fixed[k] = levels.pop()
    return fixed


def varying_factors(runs: Sequence[Dict]) -> List[str]:
    """The non-seed factors whose level differs among ``runs`` (a plot's legend); all of them when
    none does (a single row keeps its name)."""
    keys = factor_keys(runs)
    fixed = fixed_levels(runs)
    return [k for k in keys if k not in fixed] or keys


def row_label(run: Dict, runs: Sequence[Dict], factors: Optional[Sequence[str]] = None) -> str:
    """The label of ``run``'s row among ``runs`` (its non-seed factors, ``key=value`` joined);
    ``factors``: these factors only (``varying_factors(runs)``, computed once for every run)."""
    factors = factor_keys(runs) if factors is None else factors
    if not factors:
        return f"{run['tags'].get('agent', '?')} + {run['tags'].get('aux_losses', '?')}"
    return " ".join(f"{k}={v}" for k, v in zip(factors, row_key(run, factors)))


def _level_text(value: Any) -> str:
    """A factor level as its ``factor.<key>`` tag spells it: ``[direction,distance]`` for a list."""
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_level_text(v) for v in value) + "]"
    return str(value)


def _same_level(tag: str, wanted: str) -> bool:
    if tag == wanted:
        return True
    try:  # 2.5e-4 and 0.00025 are one level
        return float(tag) == float(wanted)
    except ValueError:
        return False


def select_runs(runs: Sequence[Dict], where: Any) -> List[Dict]:
    """The runs whose factors take the levels ``where`` names: a mapping of factor to a level, or to
    a list of levels any of which will do (``{seed: [1, 2], agent: no_map}``; a list-valued level
    such as a loss set is a string, ``{loss/aux: "[direction,distance,observed]"}``, or a list in
    the list). None or an empty mapping keeps every run.

    Raises ``TableError`` naming the key or level that matches nothing, and the valid ones.
    """
    if where is None:
        return list(runs)
    if not hasattr(where, "items"):
        raise TableError(
            f"where={where!r}: expected a mapping of factor to level(s), e.g. 'where={{seed:[1,2],agent:no_map}}'"
        )
    levels: Dict[str, List[str]] = {}
    for r in runs:
        for k, v in r["tags"].items():
            if k.startswith("factor."):
                levels.setdefault(k[len("factor.") :], [])
                if v not in levels[k[len("factor.") :]]:
                    levels[k[len("factor.") :]].append(v)
    kept = list(runs)
    for key, wanted in where.items():
        key = str(key)
        if key not in levels:
            raise TableError(
                f"where: no run has the factor {key!r}; the factors: {', '.join(sorted(levels)) or 'none'}"
            )
        options = [_level_text(w) for w in (wanted if isinstance(wanted, (list, tuple)) else [wanted])]
        for w in options:
            if not any(_same_level(v, w) for v in levels[key]):
                raise TableError(
                    f"where: {key}={w} matches no run; the levels of {key}: {', '.join(sorted(levels[key]))} "
                    '(a list-valued level is written in quotes: where={loss/aux:"[direction,distance]"})'
                )
        kept = [r for r in kept if any(_same_level(r["tags"].get(f"factor.{key}", ""), w) for w in options)]
    if not kept:
        raise TableError(f"where={dict(where)}: no run takes all of these levels at once")
    return kept


def mean_std(values: Sequence[float]) -> Tuple[float, float]:
    n = len(values)
    mean = sum(values) / n
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
    return mean, std


def sweep_table(
    children: Sequence[Dict], metrics: Sequence[str] = METRICS, sweep: str = "", partial: Sequence[str] = ()
) -> Dict[str, Any]:
    """``{"columns": [...factor columns], "rows": [{"key", "n", "runs", metric: (mean, std), "counts"}]}``.

    ``partial``: metrics (also in ``metrics``) some runs may lack (the legs); a row's value is then
    over the runs that have it, and ``counts[metric]`` says how many (the cell shows "k of n").

    Raises ``TableError`` when no child finished, or when a finished run lacks a metric not in
    ``partial`` (naming the runs and the metric).
    """
    finished = [c for c in children if c["status"] == "FINISHED"]
    if not finished:
        states = ", ".join(f"{c['run_name']} ({c['status']})" for c in children) or "no runs at all"
        raise TableError(f"sweep {sweep!r} has no finished run: {states}")
    missing = [
        (c["run_name"] or c["run_id"], m)
        for c in finished
        for m in metrics
        if m not in c["metrics"] and m not in partial
    ]
    if missing:
        lines = "; ".join(f"run {r!r} lacks {m!r}" for r, m in missing[:20])
        raise TableError(f"sweep {sweep!r}: {lines} (was it trained with eval_episodes=0?)")
    factors = factor_keys(finished)
    groups: Dict[Tuple[str, ...], List[Dict]] = {}
    for c in finished:
        groups.setdefault(row_key(c, factors), []).append(c)
    rows = []
    for key in sorted(groups):
        runs = groups[key]
        row: Dict[str, Any] = {
            "key": key,
            "n": len(runs),
            "runs": [r["run_id"] for r in runs],
            "agent": runs[0]["tags"].get("agent", "?"),
            "aux_losses": runs[0]["tags"].get("aux_losses", "?"),
        }
        row["counts"] = {}
        for m in metrics:
            values = [100.0 * float(r["metrics"][m]) for r in runs if m in r["metrics"]]
            row[m] = mean_std(values) if values else (float("nan"), float("nan"))
            row["counts"][m] = len(values)
        rows.append(row)
    return {
        "columns": factors or ["agent", "aux_losses"],
        "metrics": list(metrics),
        "rows": rows,
        "unfinished": [c["run_name"] for c in children if c["status"] != "FINISHED"],
    }


#: The per-leg metric of leg j: P(goal 1) for j = 1, then P(goal j | goal j - 1) (the share of the
#: episodes that found goal j - 1 that went on to find goal j; ``multion.train.evaluate.leg_success``).
LEG_METRIC = "eval/leg_{}"


def leg_metrics(children: Sequence[Dict], every: bool = False) -> List[str]:
    """The per-leg metrics of the finished runs, in leg order: those some run has (``every``: those
    every run has). A run has none where no episode reached the leg, or where its record predates
    the FOUND logs the legs are counted from."""
    finished = [c for c in children if c["status"] == "FINISHED"]
    have = all if every else any
    j, out = 1, []
    while finished and have(LEG_METRIC.format(j) in c["metrics"] for c in finished):
        out.append(LEG_METRIC.format(j))
        j += 1
    return out


#: The share of episodes that ended each way (``multion.train.evaluate.end_metric_values``), with
#: the name a table gives it.
END_METRICS = {
    "eval/end_wrong_found_at_found_goal": "FOUND at a found goal",
    "eval/end_wrong_found_at_later_goal": "FOUND at a later goal",
    "eval/end_wrong_found_at_no_goal": "FOUND at no goal",
    "eval/end_time_limit": "step limit",
}


def end_metrics(children: Sequence[Dict], every: bool = False) -> List[str]:
    """The episode-end metrics (``END_METRICS``) of the finished runs: all of them when some run has
    them (``every``: when every run has them), else none. A run lacks them where its record predates
    the FOUND logs they are counted from."""
    finished = [c for c in children if c["status"] == "FINISHED"]
    have = all if every else any
    if finished and have(all(m in c["metrics"] for m in END_METRICS) for c in finished):
        return list(END_METRICS)
    return []


def metric_name(m: str) -> str:
    named = {"eval/success": "Success", "eval/progress": "Progress", "eval/spl": "SPL", "eval/ppl": "PPL"}
    if m in named:
        return named[m]
    if m in END_METRICS:
        return END_METRICS[m]
    if m.startswith("eval/leg_") and m[len("eval/leg_") :].isdigit():
        j = int(m[len("eval/leg_") :])
        return "goal 1" if j == 1 else f"goal {j} after {j - 1}"
    return m


def _paper_row(table_name: str, row: Dict) -> Optional[Tuple[float, ...]]:
    base = table_name.replace("_paper", "")
    return PAPER.get((base, row["agent"], row["aux_losses"]))


PAPER_TABLES = ("agents", "aux_losses")


def paper_table(paper: Any, sweep: str) -> Optional[str]:
    """The paper table to show beside a sweep: ``paper=true`` the sweep's own name (``agents``,
    ``aux_losses``, ``*_paper``), ``paper=<table>`` that table, false / None none."""
    if paper is None or paper is False:
        return None
    name = sweep if paper is True else str(paper)
    if name.replace("_paper", "") not in PAPER_TABLES:
        raise TableError(
            f"paper={paper!r}: no published table {name!r} (sweep {sweep!r}); valid: true for a sweep "
            f"named {' / '.join(PAPER_TABLES)}, or paper=agents (Table 2) / paper=aux_losses (Table 1)"
        )
    return name


def _cell(r: Dict[str, Any], m: str, pm: str = " ± ") -> str:
    """``mean ± std`` of a row's metric; the mean alone for one run (its spread is unknown)."""
    mean, std = r[m]
    count = r.get("counts", {}).get(m, r["n"])
    if not count:
        return "–"  # no run of the row has it (a leg none of its runs' records can count)
    if not math.isfinite(mean):
        return "n/a"  # a value some run could not give (a probe without enough data)
    text = f"{mean:.1f}{pm}{std:.1f}" if count > 1 else f"{mean:.1f}"
    return text if count == r["n"] else f"{text} ({count} of {r['n']})"


def to_markdown(t: Dict[str, Any], paper: Optional[str] = None) -> str:
    head = [*t["columns"], *(metric_name(m) for m in t["metrics"]), "seeds"]
    if paper:
        head.append("paper (S / P / SPL / PPL)")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in t["rows"]:
        cells = [*r["key"], *(_cell(r, m) for m in t["metrics"]), str(r["n"])]
        if paper:
            p = _paper_row(paper, r)
            cells.append(" / ".join(f"{v:.1f}" for v in p) if p else "—")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


TEX_PM = r" \pm "


def _tex(s: str) -> str:
    s = s.replace("\\", r"\textbackslash ")
    for a in "_&%#{}$":
        s = s.replace(a, "\\" + a)
    return s


def to_latex(t: Dict[str, Any]) -> str:
    cols = [*t["columns"], *(metric_name(m) for m in t["metrics"]), "seeds"]
    lines = [
        r"\begin{tabular}{" + "l" * len(t["columns"]) + "c" * (len(t["metrics"]) + 1) + "}",
        r"\toprule",
        " & ".join(_tex(c) for c in cols) + r" \\",
        r"\midrule",
    ]
    for r in t["rows"]:
        cells = [
            *(_tex(k) for k in r["key"]),
            *("$" + _cell(r, m, TEX_PM) + "$" for m in t["metrics"]),
            str(r["n"]),
        ]
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines)


def to_csv(t: Dict[str, Any]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow([*t["columns"], *(f"{metric_name(m)} {s}" for m in t["metrics"] for s in ("mean", "std")), "seeds"])
    for r in t["rows"]:
        counts = r.get("counts", {})
        stats = [
            (f"{r[m][0]:.4f}", f"{r[m][1]:.4f}" if counts.get(m, r["n"]) > 1 else "")
            if counts.get(m, r["n"])
            else ("", "")
            for m in t["metrics"]
        ]
        w.writerow([*r["key"], *(v for pair in stats for v in pair), r["n"]])  # one run: no std
    return buf.getvalue()


def run_precision(run: Dict) -> str:
    """What a run's networks computed in: its record's ``machine.precision``, else its ``precision``
    tag (an mlflow run), else ``unknown``."""
    rec = run.get("record") or {}
    return str((rec.get("machine") or {}).get("precision") or run.get("tags", {}).get("precision") or "unknown")


def provenance(children: Sequence[Dict]) -> str:
    """One line: the machines, precisions and commits the finished runs came from, with counts."""
    # lazy: records imports torch (train.trainer_state); table stays light
    from multion.experiments.records import machine_label

    finished = [c for c in children if c["status"] == "FINISHED"]
    machines: Counter = Counter()
    commits: Counter = Counter()
    for c in finished:
        rec = c.get("record") or {}
        machines[machine_label(rec["machine"]) if rec.get("machine") else "unknown machine"] += 1
        commits[str(rec.get("commit") or c.get("tags", {}).get("git_commit") or "unknown")[:7]] += 1
    precisions = Counter(run_precision(c) for c in finished)

    def fmt(counter: Counter) -> str:
        return ", ".join(f"{k} ×{n}" for k, n in sorted(counter.items(), key=lambda kv: (-kv[1], kv[0])))

    return (
        f"provenance of {len(finished)} runs: machines {fmt(machines)}; precisions {fmt(precisions)}; "
        f"commits {fmt(commits)}"
    )

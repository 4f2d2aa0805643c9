"""Contrasts of a sweep's table (``multion table ... contrast=<factor>``): the effect of one factor
against a baseline level, per combination of the other factors, with Welch's t-interval over seeds,
the exact permutation p over seeds and, where every run played the same episodes, the
episodes-only interval; and the interaction of two factors (how much one's effect differs across
the other's levels). The rows they are computed over are ``multion.experiments.table``'s.
"""

from __future__ import annotations

import math
from itertools import combinations
from typing import Any, Dict, List, Optional, Sequence, Tuple

from multion.experiments.table import (
    TableError,
    factor_keys,
    mean_std,
    metric_name,
    row_key,
    run_precision,
)


def welch_interval(a: Sequence[float], b: Sequence[float], level: float = 0.95) -> Tuple[float, float, float, float]:
    """``(mean(a) - mean(b), low, high, df)``: Welch's t-interval of the difference of two means.

    Unequal variances, sample variances (ddof 1), Welch-Satterthwaite degrees of freedom. Needs two
    values on each side (else the interval is ``nan``); when both samples are constant the
    interval is the difference itself (df ``inf``).
    """
    # lazy: scipy.stats is heavy; table stays light
    from scipy import stats

    diff = sum(a) / len(a) - sum(b) / len(b)
    if len(a) < 2 or len(b) < 2:
        return diff, math.nan, math.nan, math.nan
    va = mean_std(a)[1] ** 2 / len(a)
    vb = mean_std(b)[1] ** 2 / len(b)
    se = math.sqrt(va + vb)
    if se == 0.0:
        return diff, diff, diff, math.inf
    df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    half = float(stats.t.ppf(0.5 + level / 2.0, df)) * se
    return diff, diff - half, diff + half, df


def interaction_interval(
    a1: Sequence[float], a0: Sequence[float], b1: Sequence[float], b0: Sequence[float], level: float = 0.95
) -> Tuple[float, float, float, float]:
    """``(estimate, low, high, df)`` of the interaction ``(mean(a1) - mean(a0)) - (mean(b1) - mean(b0))``:
    how much more a factor changes arm ``a`` than arm ``b`` (Table 2's claim: the auxiliary losses'
    gain for the map agent minus NoMap's).  Welch's interval of a contrast of four independent
    means: its variance is the sum of each cell's s²/n, its degrees of freedom Welch-Satterthwaite's.
    Needs two values in each cell (else the interval is ``nan``)."""
    # lazy: scipy.stats is heavy; table stays light
    from scipy import stats

    cells = (a1, a0, b1, b0)
    est = sum((1 if i in (0, 3) else -1) * sum(c) / len(c) for i, c in enumerate(cells))
    if any(len(c) < 2 for c in cells):
        return est, math.nan, math.nan, math.nan
    vs = [mean_std(c)[1] ** 2 / len(c) for c in cells]
    se = math.sqrt(sum(vs))
    if se == 0.0:
        return est, est, est, math.inf
    df = sum(vs) ** 2 / sum(v**2 / (len(c) - 1) for v, c in zip(vs, cells))
    half = float(stats.t.ppf(0.5 + level / 2.0, df)) * se
    return est, est - half, est + half, df


#: Most relabellings ``permutation_p`` enumerates (C(20, 10) = 184,756: ten seeds a side).
MAX_PERMUTATIONS = 200_000


def permutation_p(a: Sequence[float], b: Sequence[float]) -> float:
    """The exact two-sided permutation p of ``mean(a) - mean(b)``: the share of the ways to split the
    pooled values into groups of ``len(a)`` and ``len(b)`` whose difference is at least as far from
    zero as the observed one (the observed split counted).  Distribution-free; its smallest value is
    ``2 / C(n_a + n_b, n_a)`` (0.1 for three seeds against three).  ``nan`` with an empty side or
    more than ``MAX_PERMUTATIONS`` splits."""
    na, nb = len(a), len(b)
    if na == 0 or nb == 0 or math.comb(na + nb, na) > MAX_PERMUTATIONS:
        return math.nan
    pooled = [float(v) for v in (*a, *b)]
    total = sum(pooled)
    observed = abs(sum(a) / na - sum(b) / nb)
    hits = count = 0
    for idx in combinations(range(na + nb), na):
        sa = sum(pooled[i] for i in idx)
        d = abs(sa / na - (total - sa) / nb)
        hits += d >= observed - 1e-9 * max(1.0, observed)
        count += 1
    return hits / count


def episode_interval(
    runs: Sequence[Dict], base: Sequence[Dict], metric: str = "success", level: float = 0.95
) -> Tuple[float, float]:
    """The interval of the difference that the evaluation's episodes alone give, the seeds held fixed:
    each arm's per-episode mean over its seeds, differenced episode by episode, and a paired
    t-interval over the episodes (percentage points).  Evaluation noise only: it says how much the
    choice of episodes moves the difference, not how much a new seed would.  ``(nan, nan)`` unless
    every run is a record holding the same episodes."""
    # lazy: scipy.stats is heavy; table stays light
    from scipy import stats

    def per_episode(r: Dict) -> Optional[Dict[Tuple[str, str], float]]:
        rows = ((r.get("record") or {}).get("eval") or {}).get("per_episode") or []
        out = {(str(e.get("scene_id")), str(e.get("episode_id"))): e.get(metric) for e in rows}
        return out if rows and all(isinstance(v, (int, float)) for v in out.values()) else None

    tables = [per_episode(r) for r in (*runs, *base)]
    if not runs or not base or any(t is None for t in tables) or len({frozenset(t) for t in tables}) != 1:
        return math.nan, math.nan
    keys = sorted(tables[0])
    a = [sum(t[k] for t in tables[: len(runs)]) / len(runs) for k in keys]
    b = [sum(t[k] for t in tables[len(runs) :]) / len(base) for k in keys]
    d = [100.0 * (x - y) for x, y in zip(a, b)]
    n = len(d)
    if n < 2:
        return math.nan, math.nan
    mean = sum(d) / n
    sd = math.sqrt(sum((v - mean) ** 2 for v in d) / (n - 1))
    half = float(stats.t.ppf(0.5 + level / 2.0, n - 1)) * sd / math.sqrt(n)
    return mean - half, mean + half


def contrasts(
    children: Sequence[Dict],
    factor: str,
    baseline: Optional[str] = None,
    metrics: Sequence[str] = ("eval/success",),
    level: float = 0.95,
    sweep: str = "",
) -> Dict[str, Any]:
    """The effect of ``factor`` against its ``baseline`` level within each combination of the other
    (non-seed) factors: per metric the difference of the means over seeds (percentage points) and
    its Welch t-interval over seeds (``welch_interval``).

    ``baseline`` None: the level ``[]`` (no auxiliary loss) if there is one, else the first in
    sorted order. Returns ``{"factor", "baseline", "others", "metrics", "level", "rows": [{"key",
    "level", "n", "n_base", metric: (diff, low, high, df)}]}``.
    """
    finished = [c for c in children if c["status"] == "FINISHED"]
    factors = factor_keys(finished)
    if factor not in factors:
        raise TableError(
            f"contrast={factor!r} is not a factor of sweep {sweep!r}; its factors: {', '.join(factors) or 'none'}"
        )
    levels = sorted({c["tags"].get(f"factor.{factor}", "") for c in finished})
    if baseline is None:
        baseline = "[]" if "[]" in levels else levels[0]
    if baseline not in levels:
        raise TableError(
            f"contrast_baseline={baseline!r} is not a level of {factor!r} in sweep {sweep!r}; "
            f"levels: {', '.join(levels)}"
        )
    others = [f for f in factors if f != factor]
    cells: Dict[Tuple[Tuple[str, ...], str], List[Dict]] = {}
    for c in finished:
        cells.setdefault((row_key(c, others) if others else (), c["tags"].get(f"factor.{factor}", "")), []).append(c)
    rows = []
    for key, lvl in sorted(cells):
        if lvl == baseline or (key, baseline) not in cells:
            continue
        runs, base = cells[(key, lvl)], cells[(key, baseline)]
        row: Dict[str, Any] = {"key": key, "level": lvl, "n": len(runs), "n_base": len(base), "perm_p": {}}
        for m in metrics:
            xs, ys = [100.0 * float(r["metrics"][m]) for r in runs], [100.0 * float(r["metrics"][m]) for r in base]
            row[m] = welch_interval(xs, ys, level)
            row["perm_p"][m] = permutation_p(xs, ys)
        row["precisions"] = (sorted({run_precision(r) for r in runs}), sorted({run_precision(r) for r in base}))
        row["episode_ci"] = episode_interval(runs, base, "success", level)  # evaluation noise only
        rows.append(row)
    return {
        "factor": factor,
        "baseline": baseline,
        "others": others,
        "metrics": list(metrics),
        "level": level,
        "rows": rows,
    }


def interactions(
    children: Sequence[Dict],
    factor: str,
    across: str,
    baseline: Optional[str] = None,
    across_baseline: Optional[str] = None,
    metrics: Sequence[str] = ("eval/success",),
    level: float = 0.95,
    sweep: str = "",
) -> Dict[str, Any]:
    """How much more ``factor`` changes the runs at each level of ``across`` than at its
    ``across_baseline`` level (Table 2's claim: the losses' gain for the map agent minus NoMap's),
    within each combination of the other factors: ``interaction_interval`` of the four cells' seeds.

    The baselines default as in ``contrasts``. Returns ``{"factor", "across", "baseline",
    "across_baseline", "others", "metrics", "level", "rows": [{"key", "level", "across_level", "n":
    (the four cells' seeds), metric: (estimate, low, high, df)}]}``.
    """
    by_factor = contrasts(children, factor, baseline, metrics, level, sweep)
    by_across = contrasts(children, across, across_baseline, metrics, level, sweep)
    base, across_base = by_factor["baseline"], by_across["baseline"]
    others = [f for f in by_factor["others"] if f != across]
    cells: Dict[Tuple[Tuple[str, ...], str, str], List[float]] = {}
    finished = [c for c in children if c["status"] == "FINISHED"]
    for c in finished:
        key = (
            row_key(c, others) if others else (),
            c["tags"].get(f"factor.{factor}", ""),
            c["tags"].get(f"factor.{across}", ""),
        )
        cells.setdefault(key, []).append(c)
    rows = []
    for key, lvl, alvl in sorted(cells):
        if lvl == base or alvl == across_base:
            continue
        four = [(key, lvl, alvl), (key, base, alvl), (key, lvl, across_base), (key, base, across_base)]
        if any(k not in cells for k in four):
            continue
        row: Dict[str, Any] = {"key": key, "level": lvl, "across_level": alvl, "n": [len(cells[k]) for k in four]}
        for m in metrics:
            values = [[100.0 * float(r["metrics"][m]) for r in cells[k]] for k in four]
            row[m] = interaction_interval(*values, level=level)
        rows.append(row)
    return {
        "factor": factor,
        "across": across,
        "baseline": base,
        "across_baseline": across_base,
        "others": others,
        "metrics": list(metrics),
        "level": level,
        "rows": rows,
    }


def interactions_markdown(it: Dict[str, Any]) -> str:
    """``interactions`` as markdown, in percentage points."""
    pct = f"{100 * it['level']:g} %"
    f, a = it["factor"], it["across"]
    head = [
        *it["others"],
        f,
        a,
        *(f"interaction {metric_name(m)} [{pct} CI]" for m in it["metrics"]),
        "seeds",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in it["rows"]:
        cis = []
        for m in it["metrics"]:
            est, lo, hi, _ = r[m]
            cis.append(
                f"{_signed(est)} " + (f"[{_signed(lo)}, {_signed(hi)}]" if math.isfinite(lo) else "[n/a: < 2 seeds]")
            )
        lines.append(
            "| " + " | ".join([*r["key"], r["level"], r["across_level"], *cis, " / ".join(map(str, r["n"]))]) + " |"
        )
    note = (
        f"Interaction: ({f} = level − {it['baseline']}) at {a} = its level, minus the same at {a} = "
        f"{it['across_baseline']}, percentage points; CI: Welch's interval of that contrast of four means "
        "(the four cells' s²/n summed, Welch–Satterthwaite degrees of freedom); seeds: of the four cells, in "
        "that order."
    )
    return "\n".join(lines) + "\n\n" + note


def contrast_factors(contrast: Any, baseline: Any = None) -> List[Tuple[str, Optional[str]]]:
    """``contrast=`` and ``contrast_baseline=`` as ``(factor, baseline level)`` pairs.

    ``contrast`` is one factor (``loss/aux``) or a list of them (``[loss/aux,agent]``: one contrast
    table each); ``baseline`` is None (each factor's default), one level (with one factor) or a
    list of levels, one per factor (None in it: that factor's default).
    """
    listed = lambda v: isinstance(v, Sequence) and not isinstance(v, str)  # noqa: E731 (a ListConfig too)
    factors = list(contrast) if listed(contrast) else [contrast]
    if not factors or not all(isinstance(f, str) and f for f in factors):
        raise TableError(f"contrast={contrast!r} is invalid; valid: a factor (loss/aux) or a list ([loss/aux,agent])")
    if baseline is None:
        baselines: List[Optional[str]] = [None] * len(factors)
    elif not listed(baseline):
        if len(factors) != 1:
            raise TableError(
                f"contrast_baseline={baseline!r} is one level for {len(factors)} factors ({', '.join(factors)}); "
                f"give a list with one level (or null) per factor, or leave it out"
            )
        baselines = [str(baseline)]
    else:
        baselines = [None if b is None else str(b) for b in baseline]
        if len(baselines) != len(factors):
            raise TableError(
                f"contrast_baseline={list(baseline)!r} has {len(baselines)} levels for {len(factors)} factors "
                f"({', '.join(factors)}); give one level (or null) per factor"
            )
    return list(zip(factors, baselines))


def _signed(x: float) -> str:
    """A difference to one decimal with its sign; one that rounds to zero is ``0.0``, not ``-0.0``."""
    s = f"{x:+.1f}"
    return "0.0" if s in ("+0.0", "-0.0") else s


def contrasts_markdown(cs: Any) -> str:
    """``contrasts`` (one, or a list: one table each) as markdown, differences in percentage points;
    the note on what Δ and the interval are comes once, under the last table."""
    tables = []
    for c in [cs] if isinstance(cs, dict) else cs:
        pct = f"{100 * c['level']:g} %"
        head = [
            *c["others"],
            c["factor"],
            *(f"Δ {metric_name(m)} vs {c['baseline']} [{pct} CI]" for m in c["metrics"]),
            "perm. p (Success)" if "eval/success" in c["metrics"] else "perm. p",
            "episodes-only CI (Success)",
            "seeds",
        ]
        pm = "eval/success" if "eval/success" in c["metrics"] else c["metrics"][0]
        mixed = []
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in c["rows"]:
            cis = []
            for m in c["metrics"]:
                d, lo, hi, _ = r[m]
                if not math.isfinite(d):
                    cis.append("n/a")  # a side without a value
                else:
                    ci = f"[{_signed(lo)}, {_signed(hi)}]" if math.isfinite(lo) else "[n/a: < 2 seeds]"
                    cis.append(f"{_signed(d)} {ci}")
            p = (r.get("perm_p") or {}).get(pm, math.nan)
            elo, ehi = r.get("episode_ci") or (math.nan, math.nan)
            eci = f"[{_signed(elo)}, {_signed(ehi)}]" if math.isfinite(elo) else "n/a"
            lines.append(
                "| "
                + " | ".join([*r["key"], r["level"], *cis, "n/a" if not math.isfinite(p) else f"{p:.3g}", eci])
                + f" | {r['n']} vs {r['n_base']} |"
            )
            arms = r.get("precisions")
            if arms and (len(set(arms[0]) | set(arms[1])) > 1):
                where = " ".join([*r["key"], r["level"]]).strip()
                mixed.append(
                    f"Warning: {where} vs {c['baseline']}: the arms ran in different precisions "
                    f"({', '.join(arms[0])} against {', '.join(arms[1])}); the difference carries that too."
                )
        tables.append("\n".join(lines + ([""] + mixed if mixed else [])))
    note = (
        "Δ: difference of the means over seeds, percentage points; CI: Welch's t-interval over seeds (a normal "
        "model; with 3 seeds a side about 4 degrees of freedom); perm. p: the exact two-sided permutation p over "
        "seeds, distribution-free (with 3 against 3 seeds it cannot go below 0.1); episodes-only CI: where every "
        "run played the same episodes, the paired t-interval over episodes of the arms' per-episode means over "
        "seeds, evaluation noise only (it leaves out the seeds' spread)."
    )
    return "\n\n".join(tables) + "\n\n" + note

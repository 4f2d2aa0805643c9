"""Paired comparisons of two evaluations on the same episodes (``multion compare``).

Two agents, or an agent and its lesion, played on the same episodes differ episode by episode;
pairing removes the episodes' own difficulty from the comparison, which two unpaired means keep.
For each metric (and each leg) this gives:

* the difference of means ``B - A`` with a paired 95 % t-interval: the mean of the per-episode
  differences ``d_i = b_i - a_i`` ± ``t(0.975, n - 1) * sd(d) / sqrt(n)``;
* for a 0/1 metric (success, each leg), the discordant counts (episodes only A solves, only B
  solves) and the exact McNemar p-value: two-sided binomial test of the discordant counts against
  1/2, ``p = min(1, 2 * P(X <= min(b, c)))``, ``X ~ Binomial(b + c, 1/2)`` (1 when there are none).

A leg j compares, on the episodes where *both* found goal j - 1 (all episodes for leg 1),
whether each went on to find goal j: a paired P(goal j | goal j - 1).

Files it reads: ``multion eval out=`` files, job records (``multion-record-v1``) and lesion
records (``multion-lesion-v1``); the episodes are matched by (scene id, episode id), and two
files that did not play the same episodes are refused, naming what differs.
"""

from __future__ import annotations

import math
import os
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from multion.core.files import load_json
from multion.train.evaluate import episode_end, num_goals_of

#: The metrics a comparison shows by default (those of the paper's tables).
PAIRED_METRICS = ("success", "progress", "spl", "ppl")


class CompareError(ValueError):
    """Files that cannot be compared (not an evaluation, other episodes); names the file."""


def read_evaluation(path: str) -> Tuple[str, List[Dict[str, Any]]]:
    """``(label, per-episode rows)`` of an eval file, a job record or a lesion record."""
    if not os.path.isfile(path):
        raise CompareError(f"{path}: no such file")
    try:
        data = load_json(path, "evaluation")
    except ValueError as e:
        raise CompareError(f"{path}: not a JSON file ({e})") from None
    if not isinstance(data, dict):
        raise CompareError(f"{path}: not an evaluation (a JSON object with its episodes)")
    fmt = data.get("format")
    if fmt == "multion-record-v1":
        rows, label = (data.get("eval") or {}).get("per_episode"), str(data.get("job"))
    elif fmt == "multion-lesion-v1":
        rows, label = data.get("episodes"), f"{data.get('job')} @ {data.get('lesion')}"
    else:
        rows, label = data.get("episodes"), str(data.get("agent") or os.path.basename(path))
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        raise CompareError(
            f"{path}: holds no per-episode results (an eval file's 'episodes', a job record's 'eval.per_episode' "
            "or a lesion record's 'episodes')"
        )
    for i, r in enumerate(rows):
        if "episode_id" not in r or "scene_id" not in r:
            raise CompareError(f"{path}: episode {i} has no episode_id / scene_id to pair it by")
    return label, rows


def pair_rows(
    a: Sequence[Dict[str, Any]], b: Sequence[Dict[str, Any]], names: Tuple[str, str] = ("A", "B")
) -> List[Tuple[Dict[str, Any], Dict[str, Any]]]:
    """The episodes of ``a`` and ``b`` matched by (scene id, episode id), in ``a``'s order; refused
    (``CompareError``) unless both played exactly the same episodes, each once."""
    keys = []
    for rows, name in ((a, names[0]), (b, names[1])):
        k = [(str(r["scene_id"]), str(r["episode_id"])) for r in rows]
        if len(set(k)) != len(k):
            raise CompareError(f"{name}: an episode appears more than once")
        keys.append(k)
    only_a, only_b = set(keys[0]) - set(keys[1]), set(keys[1]) - set(keys[0])
    if only_a or only_b:
        show = lambda s: ", ".join("/".join(x) for x in sorted(s)[:3]) + (" ..." if len(s) > 3 else "")  # noqa: E731
        raise CompareError(
            f"{names[0]} ({len(a)} episodes) and {names[1]} ({len(b)}) did not play the same episodes: "
            + "; ".join(f"{len(s)} only in {n} ({show(s)})" for s, n in ((only_a, names[0]), (only_b, names[1])) if s)
            + "; evaluate both on the same split, episodes and dataset"
        )
    by_key = dict(zip(keys[1], b))
    return [(r, by_key[k]) for r, k in zip(a, keys[0])]


def paired_interval(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> Dict[str, float]:
    """Mean of ``b - a`` and its paired t-interval: ``diff``, ``low``, ``high``, ``n``."""
    # lazy: scipy.stats is heavy; paired is light (report, lesion_study import it)
    from scipy import stats

    d = np.asarray(b, float) - np.asarray(a, float)
    n = int(d.size)
    mean = float(d.mean()) if n else float("nan")
    if n < 2:
        return {"diff": mean, "low": float("nan"), "high": float("nan"), "n": n}
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * d.std(ddof=1) / math.sqrt(n))
    return {"diff": mean, "low": mean - half, "high": mean + half, "n": n}


def mcnemar(a: np.ndarray, b: np.ndarray) -> Dict[str, Any]:
    """Exact McNemar test of two paired 0/1 outcomes: ``only_a``, ``only_b`` (discordant counts)
    and the two-sided ``p``."""
    # lazy: scipy.stats is heavy; paired is light (report, lesion_study import it)
    from scipy import stats

    a, b = np.asarray(a, bool), np.asarray(b, bool)
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    m = only_a + only_b
    p = 1.0 if m == 0 else min(1.0, 2.0 * float(stats.binom.cdf(min(only_a, only_b), m, 0.5)))
    return {"only_a": only_a, "only_b": only_b, "p": p}


def _is_binary(x: np.ndarray) -> bool:
    return bool(np.isin(x, (0.0, 1.0)).all())


def _goals_found(row: Dict[str, Any]) -> int:
    end = episode_end(row)
    if end is None:
        raise CompareError(f"episode {row.get('episode_id')}: no FOUND log (found_log) to count its legs")
    return end[0]


def compare(
    a: Sequence[Dict[str, Any]],
    b: Sequence[Dict[str, Any]],
    metrics: Sequence[str] = PAIRED_METRICS,
    names: Tuple[str, str] = ("A", "B"),
) -> Dict[str, Any]:
    """``B`` against ``A`` on their common episodes: ``n`` and ``rows``, one per metric, then (with
    FOUND logs) one per leg and one for the lapse ``FOUND_AGAIN``, each with ``name``, ``a`` / ``b``
    (means), ``diff``, ``low``, ``high``, ``n`` and, for a 0/1 outcome, ``only_a``, ``only_b``, ``p``."""
    pairs = pair_rows(a, b, names)
    rows = []
    for m in metrics:
        missing = [n for n, side in zip(names, (0, 1)) if any(m not in p[side] for p in pairs)]
        if missing:
            raise CompareError(f"metric {m!r}: not in every episode of {', '.join(missing)}")
        x = np.array([float(p[0][m]) for p in pairs])
        y = np.array([float(p[1][m]) for p in pairs])
        row = {"name": m, "a": float(x.mean()), "b": float(y.mean()), **paired_interval(x, y)}
        if _is_binary(x) and _is_binary(y):
            row.update(mcnemar(x, y))
        rows.append(row)

    if all(isinstance(r.get("found_log"), dict) for p in pairs for r in p):
        ga = np.array([_goals_found(p[0]) for p in pairs])
        gb = np.array([_goals_found(p[1]) for p in pairs])
        k = num_goals_of([p[0] for p in pairs] + [p[1] for p in pairs]) or int(max(ga.max(), gb.max(), 1))
        for j in range(1, k + 1):
            both = (ga >= j - 1) & (gb >= j - 1)
            x, y = (ga[both] >= j).astype(float), (gb[both] >= j).astype(float)
            name = "goal 1" if j == 1 else f"goal {j} after {j - 1}"
            if not both.any():
                rows.append({"name": name, "a": None, "b": None, "diff": None, "low": None, "high": None, "n": 0})
                continue
            rows.append(
                {"name": name, "a": float(x.mean()), "b": float(y.mean()), **paired_interval(x, y), **mcnemar(x, y)}
            )
        x, y = found_again([p[0] for p in pairs]), found_again([p[1] for p in pairs])
        row = {"name": FOUND_AGAIN, "a": float(x.mean()), "b": float(y.mean()), **paired_interval(x, y)}
        rows.append({**row, **mcnemar(x, y)})
    return {"n": len(pairs), "names": list(names), "rows": rows}


#: ``compare``'s row of the episodes that ended with a FOUND in front of a goal already found.
FOUND_AGAIN = "FOUND at a found goal"


def found_again(rows: Sequence[Dict[str, Any]]) -> np.ndarray:
    """Per episode, 1 where it ended by calling FOUND in front of a goal it had already found (a
    lapse of memory; ``episode_end``'s ``wrong_found_at_found_goal``), else 0."""
    return np.array([float((episode_end(r) or (0, ""))[1] == "wrong_found_at_found_goal") for r in rows])


def _pct(v: Optional[float]) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.1f}"


def _pct_signed(v: Optional[float]) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:+.1f}"


def format_p(p: Optional[float]) -> str:
    """A p-value as text: three significant digits, ``<1e-6`` below that."""
    if p is None:
        return "–"
    return "<1e-6" if p < 1e-6 else (f"{p:.3g}" if p >= 1e-3 else f"{p:.1e}")


def compare_markdown(result: Dict[str, Any]) -> str:
    """``compare``'s result as a markdown table (metrics in %, the difference in points)."""
    a, b = result["names"]
    lines = [
        f"{b} against {a}, paired over {result['n']} episodes "
        "(legs: on the episodes where both found the goal before):",
        "",
        f"| metric | {a} | {b} | B − A [95 % CI] | episodes | only A | only B | McNemar p |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        ci = (
            "–"
            if r["diff"] is None
            else f"{_pct_signed(r['diff'])} [{_pct_signed(r['low'])}, {_pct_signed(r['high'])}]"
        )
        disc = (str(r["only_a"]), str(r["only_b"]), format_p(r["p"])) if "p" in r else ("", "", "")
        lines.append(f"| {r['name']} | {_pct(r['a'])} | {_pct(r['b'])} | {ci} | {r['n']} | " + " | ".join(disc) + " |")
    return "\n".join(lines)

"""Learning curves: a metric against env steps, one line per group of runs (e.g. one agent /
aux-loss set) with a mean +/- std band over its runs (seeds).

Runs log at different steps (different num_envs x num_steps, a run cut short), so each run's
curve is linearly interpolated onto a common step grid that stops at the shortest run of the
group: the band is only drawn where every seed has data.
"""

from __future__ import annotations

from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

Curve = Sequence[Tuple[float, float]]  # [(step, value), ...]


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` points (the first points average what exists)."""
    values = np.asarray(values, dtype=np.float64)
    if window <= 1 or values.size == 0:
        return values
    c = np.cumsum(np.insert(values, 0, 0.0))
    n = np.arange(1, values.size + 1)
    lo = np.maximum(0, n - window)
    return (c[n] - c[lo]) / (n - lo)


def _on_common_span(
    curves: Sequence[Curve], window: int, steps_for: Callable[[List[Curve], float, float], np.ndarray]
) -> Tuple[np.ndarray, np.ndarray]:
    """``(steps, ys)``: each curve smoothed with ``window`` points, then interpolated onto
    ``steps_for(curves, start, stop)``, steps between the latest first step and the earliest last
    step; ``ys`` has one row per curve."""
    curves = [sorted(c) for c in curves if len(c)]
    if not curves:
        raise ValueError("no curve has any point")
    start = max(c[0][0] for c in curves)
    stop = min(c[-1][0] for c in curves)
    steps = steps_for(curves, start, stop)
    ys = [
        np.interp(steps, [float(p[0]) for p in c], smooth(np.array([p[1] for p in c], dtype=np.float64), window))
        for c in curves
    ]
    return steps, np.stack(ys)


def mean_std_on_grid(
    curves: Sequence[Curve], num_points: int = 200, window: int = 1
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(steps, mean, std)`` of ``curves`` on a common grid from the latest first step to the
    earliest last step (each curve smoothed with ``window`` points first, then interpolated)."""

    def grid(_curves, start, stop):
        return np.linspace(start, stop, num_points) if stop > start else np.array([float(stop)])

    steps, ys = _on_common_span(curves, window, grid)
    return steps, ys.mean(axis=0), ys.std(axis=0)


def _on_logged_steps(curves: Sequence[Curve], window: int) -> Tuple[np.ndarray, np.ndarray]:
    """``(steps, mean)``: the curves (each smoothed with ``window`` points) interpolated onto every
    step any of them logged between the latest first step and the earliest last step, and their
    mean there; curves logged at the same steps are averaged point for point, unchanged."""

    def logged(curves_, start, stop):
        return np.unique([float(p[0]) for c in curves_ for p in c if start <= p[0] <= stop])

    steps, ys = _on_common_span(curves, window, logged)
    return steps, ys.mean(axis=0)


def curve_summary(curves: Sequence[Curve], levels: Sequence[float], window: int = 1) -> Dict[str, object]:
    """What a page reads off a group's mean curve: ``crossings`` (per level, the first logged step
    at which the mean reaches it, None when it never does), ``last_tenth`` / ``tenth_before`` (the
    mean over the last tenth of the steps every curve covers and over the tenth before it), ``stop``
    (the last such step) and ``n`` (the curves)."""
    steps, mean = _on_logged_steps(curves, window)
    crossings: Dict[float, Optional[float]] = {}
    for level in levels:
        reached = np.flatnonzero(mean >= level)
        crossings[float(level)] = float(steps[reached[0]]) if reached.size else None
    start, stop = steps[0], steps[-1]
    tenth = (stop - start) / 10.0
    last = mean[steps >= stop - tenth]
    before = mean[(steps >= stop - 2 * tenth) & (steps < stop - tenth)]
    return {
        "n": len([c for c in curves if len(c)]),
        "crossings": crossings,
        "last_tenth": float(last.mean()),
        "tenth_before": float(before.mean()) if before.size else None,
        "stop": float(stop),
    }


def curve_summary_markdown(
    groups: Mapping[str, Sequence[Curve]], metric: str, levels: Sequence[float], window: int = 1
) -> str:
    """A markdown table of :func:`curve_summary` per group: the env steps (in millions) at which
    its mean ``metric`` first reaches each level ("never" within the run), and its mean over the
    last tenth of the run and the tenth before (a curve still rising has the first above the second)."""
    head = [f"{metric} (mean of runs, smoothed over {window} points)", "runs"]
    head += [f"reaches {level:g} at (M env steps)" for level in levels]
    head += ["mean, last tenth", "mean, tenth before", "last step (M)"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" + "---:|" * (len(head) - 1)]
    for label, curves in groups.items():
        s = curve_summary(curves, levels, window)
        cells = [label, str(s["n"])]
        cells += ["never" if v is None else f"{v / 1e6:.2f}" for v in s["crossings"].values()]
        before = s["tenth_before"]
        cells += [f"{s['last_tenth']:.2f}", "–" if before is None else f"{before:.2f}", f"{s['stop'] / 1e6:.2f}"]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def plot_learning_curves(
    groups: Mapping[str, Sequence[Curve]],
    metric: str,
    out: str,
    window: int = 1,
    references: Optional[Mapping[str, float]] = None,
    title: Optional[str] = None,
) -> str:
    """Write a PNG of ``metric`` against env steps: per group its mean line, a +/- std band and
    thin per-run lines; ``references`` draws labelled horizontal lines (e.g. the random agent)."""
    # lazy: matplotlib is heavy, and its Agg backend is set before pyplot loads
    import matplotlib

    matplotlib.use("Agg")
    # lazy: pyplot only after matplotlib.use("Agg") above
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, curves) in enumerate(groups.items()):
        color = colors[i % len(colors)]
        for c in curves:
            c = sorted(c)
            ax.plot([p[0] for p in c], smooth(np.array([p[1] for p in c]), window), color=color, lw=0.6, alpha=0.35)
        steps, mean, std = mean_std_on_grid(curves, window=window)
        ax.plot(steps, mean, color=color, lw=2, label=f"{label} (n={len(curves)})")
        if len(curves) > 1:
            ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.2)
    for j, (label, value) in enumerate((references or {}).items()):
        ax.axhline(value, color="k", ls="--" if j == 0 else ":", lw=1, label=label)
    ax.set_xlabel("env steps")
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or metric)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def group_curves(
    uri: str, runs: Sequence[Dict], metric: str, label: Callable[[Dict], str]
) -> Tuple[Dict[str, List[Curve]], List[str]]:
    """``({label(run): [curve per run]}, [names of the runs without the metric])`` for ``runs``
    (as ``tracking.read_runs`` gives them) of the store ``uri``."""
    # lazy: multion.train.tracking pulls in hydra and omegaconf; plots stays light
    from multion.train.tracking import metric_history

    groups: Dict[str, List[Curve]] = {}
    lacking: List[str] = []
    for run in runs:
        hist = metric_history(uri, run["run_id"], metric)
        if hist:
            groups.setdefault(label(run), []).append(hist)
        else:
            lacking.append(run["run_name"] or run["run_id"])
    return groups, lacking


def curves_from_mlflow(
    stores: Sequence[str], metric: str, experiment: str = "multion", group_by: Sequence[str] = ("agent", "aux_losses")
) -> Dict[str, List[Curve]]:
    """``{group label: [curve per run]}`` of ``metric`` for every run in ``stores`` (mlflow URIs
    or store folders), grouped by the tags ``group_by``."""
    # lazy: multion.train.tracking pulls in hydra and omegaconf; plots stays light
    from multion.train.tracking import read_runs

    groups: Dict[str, List[Curve]] = {}
    for store in stores:
        found, _ = group_curves(
            store,
            read_runs(store, experiment),
            metric,
            lambda run: " + ".join(run["tags"].get(k, "?") for k in group_by),
        )
        for label, curves in found.items():
            groups.setdefault(label, []).extend(curves)
    if not groups:
        raise ValueError(f"no run in {list(stores)} (experiment {experiment!r}) has the metric {metric!r}")
    return groups

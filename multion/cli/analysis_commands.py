"""The commands that read what runs produced and analyse it: ``multion table`` and ``multion plot``
(a sweep's or a folder of records' table, contrasts and learning curves), ``multion probe``
(linear probes on checkpoints' GRU state), ``multion compare`` (paired, on the same episodes) and
``multion lesion`` (a grid's weights under lesions, one lesion record each, and the study's table)."""

from __future__ import annotations

import os
from typing import Any, Optional

from omegaconf import DictConfig, ListConfig, OmegaConf


def compare(cfg: DictConfig) -> None:
    """Paired comparisons: each evaluation after the first against the first, on the same episodes."""
    from multion.experiments.paired import compare as run_compare
    from multion.experiments.paired import compare_markdown, read_evaluation

    paths = [str(p) for p in cfg.evals]
    if len(paths) < 2:
        raise ValueError(
            f"evals={paths}: give two or more evaluations (eval files, job records, lesion records); "
            "each after the first is compared with the first"
        )
    loaded = [read_evaluation(p) for p in paths]
    base_label, base = loaded[0]
    tables = []
    for label, rows in loaded[1:]:
        result = run_compare(base, rows, metrics=list(cfg.metrics), names=(f"A: {base_label}", f"B: {label}"))
        tables.append(compare_markdown(result))
    text = "\n\n".join(tables)
    print(text)
    if cfg.out:
        with open(cfg.out, "w", encoding="utf-8") as f:
            f.write(text + "\n")
        print(f"wrote {cfg.out}")


def lesion(cfg: DictConfig) -> None:
    """A lesion study: each record's weights under each lesion, one lesion record each, and its table."""
    from multion.experiments.lesion_study import LESION_SETTINGS, lesion_table_markdown, read_study, run_study
    from multion.train.lesions import lesion_names

    out_dir = cfg.out_dir or os.path.normpath(str(cfg.records)) + "_lesions"
    order = [le.name for le in lesion_names(cfg.lesions)]
    if not cfg.table_only:  # the process's threads are cfg.threads (multion.cli.main applies them)
        settings = {k: cfg[k] for k in LESION_SETTINGS}
        run_study(str(cfg.records), out_dir, list(cfg.lesions), settings, cfg.device, cfg.shard, progress=cfg.progress)
    files = read_study(out_dir)
    if not files:
        raise ValueError(f"{out_dir}: no lesion records yet (run without table_only=true first)")
    table = lesion_table_markdown(files, order)
    head = (
        f"Lesions of the records in {cfg.records} ({len(files)} lesion records in {out_dir}; per record the "
        "metrics in %, "
        "the per-leg success, and the paired difference from the same weights intact, on the same episodes: "
        "95 % paired t-interval, exact McNemar p)."
    )
    path = os.path.join(out_dir, "table.md")
    from multion.core.files import atomic_path

    with atomic_path(path, "lesion table") as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(head + "\n\n" + table + "\n")
    print(f"\n{table}\nwrote {path}")


def _sweep_store(cfg: DictConfig, command: str) -> tuple:
    """``(uri, experiment)`` of the mlflow store a sweep command reads."""
    from multion.core.registry import config_to_dict

    tr = config_to_dict(cfg.tracking)
    if tr.get("name") != "mlflow":
        raise ValueError(f"multion {command} reads mlflow runs: use tracking=mlflow (tracking.uri=<store>)")
    return tr.get("uri") or "", tr.get("experiment") or "multion"


def _records_dir(cfg: DictConfig) -> Optional[str]:
    """The folder(s) of job records a table / plot reads: a sweep argument that is a folder holding
    records (``multion table docs/results/<grid>``), or several joined by ``:``; None: an mlflow
    sweep of that name."""
    from multion.experiments.records import read_records

    dirs = [d for d in str(cfg.sweep).split(":") if d]
    if not dirs or not all(os.path.isdir(d) for d in dirs):
        return None
    for d in dirs:
        read_records(d)  # a folder without records: named
    return str(cfg.sweep)


def _where(cfg: DictConfig) -> Any:
    """``where=`` as plain Python (lists, dicts), or None."""
    where = cfg.get("where")
    return OmegaConf.to_container(where) if isinstance(where, (DictConfig, ListConfig)) else where


def table(cfg: DictConfig) -> None:
    """Print (and save, and log to the parent run) the table of a sweep."""
    import tempfile

    from multion.experiments.contrasts import (
        contrast_factors,
        contrasts,
        contrasts_markdown,
        interactions,
        interactions_markdown,
    )
    from multion.experiments.table import (
        METRICS,
        TableError,
        end_metrics,
        find_sweep,
        leg_metrics,
        paper_table,
        provenance,
        select_runs,
        sweep_table,
        to_csv,
        to_latex,
        to_markdown,
    )
    from multion.train.tracking import log_artifacts_to_run

    formats = {"markdown": "table.md", "latex": "table.tex", "csv": "table.csv"}
    if cfg.format not in formats:
        raise ValueError(f"format={cfg.format!r} is invalid; valid: {', '.join(formats)}")
    records = _records_dir(cfg)
    paper = paper_table(cfg.paper, os.path.basename(os.path.normpath(records.split(":")[0])) if records else cfg.sweep)
    if records:  # a folder of job records (docs/results/<grid>): no mlflow store needed
        from multion.experiments.records import runs_of_record_dirs

        parent, children = None, runs_of_record_dirs(records)
    else:
        uri, experiment = _sweep_store(cfg, "table")
        parent, children = find_sweep(uri, experiment, cfg.sweep, cfg.sweep_id)
    children = select_runs(children, _where(cfg))
    legs = leg_metrics(children) if cfg.legs else []
    ends = end_metrics(children) if cfg.ends else []
    if cfg.ends and not ends:
        raise TableError(
            f"ends=true: no finished run of {cfg.sweep!r} has the episodes' ends (eval/end_*; a record's "
            "eval.legs or FOUND logs): they are counted from the FOUND logs, which these runs predate"
        )
    t = sweep_table(children, metrics=[*METRICS, *legs, *ends], sweep=cfg.sweep, partial=[*legs, *ends])
    where = provenance(children)  # machines, precisions, commits: what the rows may mix
    texts = {"table.md": to_markdown(t, paper=paper) + f"\n\n{where}", "table.tex": to_latex(t), "table.csv": to_csv(t)}
    if cfg.contrast:  # over the legs every run has (a difference needs both arms' every seed)
        compared = [
            *METRICS,
            *(leg_metrics(children, every=True) if cfg.legs else []),
            *(end_metrics(children, every=True) if cfg.ends else []),
        ]
        pairs = contrast_factors(cfg.contrast, cfg.contrast_baseline)
        texts["contrast.md"] = contrasts_markdown(
            [contrasts(children, factor, base, metrics=compared, sweep=cfg.sweep) for factor, base in pairs]
        )
        if len(pairs) == 2:  # two factors: how much the first one's effect differs across the second's levels
            (factor, base), (across, across_base) = pairs
            it = interactions(children, factor, across, base, across_base, metrics=compared, sweep=cfg.sweep)
            if it["rows"]:
                texts["contrast.md"] += "\n\n" + interactions_markdown(it)
    source = f"records in {records}" if records else f"sweep {cfg.sweep!r} ({parent['tags'].get('sweep_id')})"
    print(
        f"{source}: {sum(r['n'] for r in t['rows'])} finished runs"
        + (f", not finished: {', '.join(t['unfinished'])}" if t["unfinished"] else "")
    )
    print(texts[formats[cfg.format]])
    if cfg.format != "markdown":
        print(where)
    if "contrast.md" in texts:
        print("\n" + texts["contrast.md"])
    log = bool(cfg.log_artifact) and parent is not None
    if not (cfg.out_dir or log):
        return
    with tempfile.TemporaryDirectory(prefix="multion-table-") as tmp:
        out_dir = cfg.out_dir or tmp
        os.makedirs(out_dir, exist_ok=True)
        paths = []
        for name, text in texts.items():
            paths.append(os.path.join(out_dir, name))
            with open(paths[-1], "w") as f:
                f.write(text + "\n")
        if cfg.out_dir:
            print(f"wrote {', '.join(paths)}")
        if log:
            log_artifacts_to_run(uri, parent["run_id"], paths, "table")


def plot(cfg: DictConfig) -> None:
    """Write the learning curves of a sweep (mean +/- std over seeds per factor combination)."""
    from multion.experiments.plots import curve_summary_markdown, group_curves, plot_learning_curves
    from multion.experiments.table import (
        TableError,
        find_sweep,
        fixed_levels,
        row_label,
        select_runs,
        varying_factors,
    )
    from multion.train.tracking import log_artifacts_to_run

    records = _records_dir(cfg)
    if records:  # a folder of job records: their curves
        from multion.experiments.records import record_curve, runs_of_record_dirs

        parent, children = None, select_runs(runs_of_record_dirs(records), _where(cfg))
        shown = varying_factors(children)
        groups, lacking = {}, []
        for run in children:
            curve = record_curve(run["record"], cfg.metric)
            if curve:
                groups.setdefault(row_label(run, children, shown), []).append(curve)
            else:
                lacking.append(run["run_name"])
    else:
        uri, experiment = _sweep_store(cfg, "plot")
        parent, children = find_sweep(uri, experiment, cfg.sweep, cfg.sweep_id)
        children = select_runs(children, _where(cfg))
        shown = varying_factors(children)
        groups, lacking = group_curves(uri, children, cfg.metric, lambda run: row_label(run, children, shown))
    if not groups:
        raise TableError(f"sweep {cfg.sweep!r}: no run has the metric {cfg.metric!r} (runs: {', '.join(lacking)})")
    if lacking:
        print(f"runs without {cfg.metric!r} (left out): {', '.join(lacking)}")
    if records:  # the folders by name (docs/results/<grid>), not by path
        title = "records " + " + ".join(os.path.basename(os.path.normpath(d)) for d in records.split(":") if d)
    else:
        title = f"sweep {cfg.sweep} ({parent['tags'].get('sweep_id')})"
    fixed = fixed_levels(children)
    if fixed and len(groups) > 1:  # what every curve shares, once, under the title
        title += "\n" + " ".join(f"{k}={v}" for k, v in fixed.items())
    groups = dict(sorted(groups.items()))
    plot_learning_curves(groups, cfg.metric, cfg.out, window=cfg.window, title=title)
    n_runs = sum(len(v) for v in groups.values())
    print(f"wrote {cfg.out}: {len(groups)} curves, {n_runs} runs ({'; '.join(groups)})")
    if cfg.levels:
        print("\n" + curve_summary_markdown(groups, cfg.metric, [float(v) for v in cfg.levels], window=cfg.window))
    if cfg.log_artifact and parent is not None:
        log_artifacts_to_run(uri, parent["run_id"], [cfg.out], "plots")


def probe(cfg: DictConfig) -> None:
    """Fit linear probes (observed / direction / distance) on the GRU state of each checkpoint, or
    of each record's weights in a folder of job records (``records=``), with the grid's table."""
    import json

    from multion.experiments.probe import collect, format_results, plain_results, plot_confusions
    from multion.experiments.probe import probe as fit_probes

    if bool(cfg.records) == bool(cfg.checkpoints):
        given = "both are given" if cfg.records else "checkpoints=[...] is empty"
        raise ValueError(f"give checkpoints=[one or more checkpoints] or records=<folder of job records>: {given}")
    if not 0 < cfg.train_fraction < 1:
        raise ValueError(f"train_fraction={cfg.train_fraction} must be in (0, 1)")
    if cfg.num_episodes < 2:
        raise ValueError(f"num_episodes={cfg.num_episodes}: need at least 2 (probe-train and held-out episodes)")
    if cfg.records:
        return _probe_records(cfg)
    results = {}
    for path in cfg.checkpoints:
        n, envs, seed = int(cfg.num_episodes), int(cfg.num_envs), int(cfg.seed)
        data = collect(path, cfg.split, n, envs, seed, cfg.device, progress=cfg.progress, precision=cfg.precision)
        label = str(path) if str(path) not in results else f"{path} ({len(results) + 1})"
        results[label] = fit_probes(data, float(cfg.train_fraction), int(cfg.seed))
    print(
        f"\nlinear probes on the GRU state, {cfg.num_episodes} episodes of split {cfg.split!r} per checkpoint "
        f"(held-out accuracy %, majority-class baseline in brackets):"
    )
    print(format_results(results))
    plot_confusions(results, cfg.out)
    print(f"wrote {cfg.out}")
    if cfg.json_out:
        with open(cfg.json_out, "w") as f:
            json.dump({k: plain_results(res) for k, res in results.items()}, f, indent=1)
        print(f"wrote {cfg.json_out}")


def _probe_records(cfg: DictConfig) -> None:
    """``multion probe records=<folder>``: probe each record's weights, then the grid's table."""
    from multion.experiments.probe import PROBE_SETTINGS, probe_grid

    out_dir = cfg.out_dir or os.path.normpath(str(cfg.records)) + "_probe"
    settings = {k: cfg[k] for k in PROBE_SETTINGS}
    table, path = probe_grid(str(cfg.records), out_dir, settings, cfg.device, progress=cfg.progress)
    print(f"\n{table}\nwrote {path}")

"""The commands that compare evaluations: ``multion compare`` (paired, on the same episodes) and
``multion lesion`` (a grid's weights under lesions, one lesion record each, and the study's table)."""

from __future__ import annotations

import os

from omegaconf import DictConfig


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
    import torch

    from multion.core.threads import NumbaThreads
    from multion.experiments.lesion_study import LESION_SETTINGS, lesion_table_markdown, read_study, run_study
    from multion.train.lesions import lesion_names

    out_dir = cfg.out_dir or os.path.normpath(str(cfg.records)) + "_lesions"
    order = [le.name for le in lesion_names(cfg.lesions)]
    if not cfg.table_only:
        if cfg.threads:
            torch.set_num_threads(int(cfg.threads))
        settings = {k: cfg[k] for k in LESION_SETTINGS}
        with NumbaThreads(int(cfg.threads)):
            run_study(
                str(cfg.records), out_dir, list(cfg.lesions), settings, cfg.device, cfg.shard, progress=cfg.progress
            )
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

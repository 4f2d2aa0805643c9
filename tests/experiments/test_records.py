"""Job records (``multion.experiments.records``): written by a sweep's finished jobs, skipped by a new
sweep of the same grid on a "fresh clone" (another sweep folder, another mlflow store), read back by
``multion table`` / ``multion plot`` without mlflow; and the weights file beside a record evaluated
with ``multion eval checkpoint=``."""

from __future__ import annotations

import json

import pytest
import torch

from multion.core.precision import resolve_precision
from multion.experiments.records import (
    RECORD_FORMAT,
    read_records,
    record_name,
    records_as_runs,
    training_curve,
    write_record,
)
from tests.experiments.test_sweep import TINY_SWEEP, run_sweep
from tests.run_multion import run_multion


@pytest.mark.slow  # two tiny jobs, a fresh clone, tables and plots: about 1 minute
def test_a_grid_writes_records_that_a_fresh_clone_skips_and_tables_read(tmp_path):
    rec_dir = tmp_path / "results" / "mini"
    grid = [o for o in TINY_SWEEP if not o.startswith("total_steps")] + [
        "total_steps=32",
        "seed=0,1",
        "sweep_name=mini",
        f"record_dir={rec_dir}",
        "record_weights=true",
    ]
    p = run_sweep([*grid, f"tracking.uri={tmp_path / 'mlruns'}", f"hydra.sweep.dir={tmp_path / 'sweep'}"], tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    names = sorted(f.name for f in rec_dir.iterdir())
    assert names == ["s0.json", "s0.weights.pt", "s1.json", "s1.weights.pt"], names
    rec = json.loads((rec_dir / "s0.json").read_text())
    assert rec["format"] == RECORD_FORMAT and rec["factors"] == {"seed": "0"} and rec["status"] == "FINISHED"
    assert rec["config"]["seed"] == 0 and rec["config"]["total_steps"] == 32 and rec["env_steps"] == 32
    assert len(rec["commit"]) == 40 or rec["commit"] == "unknown"
    assert rec["eval"]["split"] == "val" and rec["eval"]["episodes"] == 2 == len(rec["eval"]["per_episode"])
    assert set(rec["eval"]["per_episode"][0]) >= {"success", "spl", "found_log", "episode_id"}
    assert [s for s, _ in rec["curve"]["train/reward"]] == [16, 32]  # from the mlflow run, one point per update
    assert rec["weights"] == "s0.weights.pt" and rec["wall_s"] > 0
    # what precision=auto resolved to on this machine: the config alone does not say
    assert rec["machine"]["precision"] == resolve_precision(rec["config"]["precision"], torch.device("cpu"))

    # A fresh clone: no sweep folder, no mlflow store; the same grid skips the recorded jobs.
    p = run_sweep([*grid, f"tracking.uri={tmp_path / 'mlruns2'}", f"hydra.sweep.dir={tmp_path / 'sweep2'}"], tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert p.stdout.count("skipped (remove the record to train it again)") == 2, p.stdout[-3000:]
    assert "2 of 2 jobs finished" in p.stdout
    assert not (tmp_path / "sweep2" / "0" / "checkpoints").exists()  # nothing trained
    assert json.loads((rec_dir / "s0.json").read_text()) == rec  # the record is left as it was

    # The next stage of a chain cut at its boundary: each job from its own record's weights.
    rec2 = tmp_path / "results" / "next"
    nxt = [o for o in grid if not o.startswith(("record_dir", "sweep_name", "total_steps"))] + [
        "total_steps=16",
        "sweep_name=next",
        f"record_dir={rec2}",
        f"init_from=record:{rec_dir}",
    ]
    p = run_sweep([*nxt, f"tracking.uri={tmp_path / 'mlruns'}", f"hydra.sweep.dir={tmp_path / 'sweep3'}"], tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    for s in ("s0", "s1"):
        assert json.loads((rec2 / f"{s}.json").read_text())["config"]["init_from"] == str(rec_dir / f"{s}.weights.pt")

    # The table and the curves from the records alone.
    p = run_multion(["table", str(rec_dir)], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "records in" in p.stdout and "2 finished runs" in p.stdout
    rows = [ln for ln in p.stdout.splitlines() if ln.startswith("| no_map")]
    assert len(rows) == 1 and rows[0].endswith("| 2 |")  # one row, two seeds
    png = tmp_path / "curve.png"
    p = run_multion(["plot", str(rec_dir), "metric=train/reward", f"out={png}"], tmp_path)
    assert p.returncode == 0 and "1 curves, 2 runs" in p.stdout and png.read_bytes()[:4] == b"\x89PNG"

    # The fp16 weights beside a record evaluate like a checkpoint.
    p = run_multion(
        [
            "eval",
            f"checkpoint={rec_dir / 's1.weights.pt'}",
            "dataset.num_episodes=2",
            "num_envs=2",
            "progress=false",
            f"out={tmp_path / 'e.json'}",
        ],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert "no_map (s1.weights.pt, 32 steps)" in p.stdout and "episodes by goals found" in p.stdout


def test_a_record_keeps_the_precision_the_job_trained_in(tmp_path):
    config = {"seed": 0, "precision": "auto", "eval_split": "val"}
    result = {"status": "FINISHED", "env_steps": 16}
    path = write_record(str(tmp_path), "bf", config=config, result=result, precision="bf16", commit="c")
    rec = json.loads(open(path).read())
    assert rec["machine"]["precision"] == "bf16" and rec["config"]["precision"] == "auto"
    assert {"cpu", "cpu_flags", "cores", "torch_threads", "torch", "numba"} <= set(rec["machine"])
    from multion.core.machine import NUMERIC_CPU_FLAGS
    from multion.core.precision import cpu_flags

    assert rec["machine"]["cpu_flags"] == [f for f in NUMERIC_CPU_FLAGS if f in cpu_flags()]
    from multion.experiments.records import machine_label

    assert machine_label({"cpu": "X", "cpu_flags": ["avx2", "avx512_bf16"]}) == "X (avx512_bf16)"
    assert machine_label({"cpu": "X", "cpu_flags": []}) == "X (no AMX / AVX512-BF16)"
    assert machine_label({"cpu": "X"}) == "X"  # an older record: flags unknown
    # a record made afterwards from a run's files does not know it, and says nothing
    rec = json.loads(open(write_record(str(tmp_path), "later", config=config, result=result, commit="c")).read())
    assert "precision" not in rec["machine"]


def test_record_names_runs_and_curves_without_mlflow():
    assert (
        record_name({"agent": "no_map", "loss/aux": "[direction,distance,observed]", "seed": "1"})
        == "no_map-direction+distance+observed-s1"
    )
    assert record_name({"seed": "1", "task.max_steps": "300"}) == "s1-task.max_steps=300"
    assert record_name({}, fallback="a b/c") == "a_b_c"
    history = [{"step": 16, "train/reward": 0.5}, {"step": 32, "train/reward": 0.25}, {"step": 32, "train/reward": 0.3}]
    assert training_curve(history) == {"train/reward": [[16, 0.5], [32, 0.3]]}  # one point per step, the last
    runs = records_as_runs(
        [
            {
                "job": "s0",
                "factors": {"seed": "0"},
                "status": "FINISHED",
                "config": {"agent": {"name": "no_map"}, "seed": 0},
                "eval": {"summary": {"success": 0.5}},
            }
        ]
    )
    assert runs[0]["tags"]["factor.seed"] == "0" and runs[0]["tags"]["agent"] == "no_map"
    assert runs[0]["metrics"] == {"eval/success": 0.5}


def test_a_folder_without_records_is_named(tmp_path):
    (tmp_path / "table.json").write_text("{}")
    with pytest.raises(ValueError, match="holds no job record"):
        read_records(str(tmp_path))
    p = run_multion(["table", str(tmp_path)], tmp_path)
    assert p.returncode != 0 and "holds no job record" in p.stderr


def test_sweep_resume_on_a_fresh_clone_starts_a_grid_that_writes_records(tmp_path, monkeypatch, capsys):
    from multion.experiments import sweep_state

    monkeypatch.chdir(tmp_path)  # no ./multirun: a fresh clone
    args = ["-m", "ablation=learn_2on_base", "sweep_resume=latest"]
    assert sweep_state.resume_args(args) == ["-m", "ablation=learn_2on_base"]
    assert "the grid starts anew; its jobs with a record in record_dir are skipped" in capsys.readouterr().out
    assert sweep_state.resume_args(["-m", "seed=0,1", "record_dir=r", "sweep_resume=x"]) == [
        "-m",
        "seed=0,1",
        "record_dir=r",
    ]
    with pytest.raises(ValueError, match="no sweep directory, sweep name or sweep id 'x'"):  # no records: an error
        sweep_state.resume_args(["-m", "seed=0,1", "sweep_resume=x"])


def test_several_record_folders_are_kept_apart_as_grids(tmp_path):
    from multion.experiments.records import runs_of_record_dirs

    for grid, success in (("base", 0.5), ("cost", 0.25)):
        d = tmp_path / grid
        d.mkdir()
        (d / "s0.json").write_text(
            json.dumps(
                {
                    "format": RECORD_FORMAT,
                    "job": "s0",
                    "factors": {"seed": "0"},
                    "status": "FINISHED",
                    "config": {"agent": {"name": "no_map"}},
                    "eval": {"summary": {"success": success}},
                }
            )
        )
    runs = runs_of_record_dirs(f"{tmp_path / 'base'}:{tmp_path / 'cost'}")
    assert [(r["run_name"], r["tags"]["factor.grid"], r["metrics"]["eval/success"]) for r in runs] == [
        ("base/s0", "base", 0.5),
        ("cost/s0", "cost", 0.25),
    ]
    assert "factor.grid" not in runs_of_record_dirs(str(tmp_path / "base"))[0]["tags"]


def test_a_joined_grid_that_fixed_a_factor_the_other_sweeps_is_placed_by_its_value(tmp_path):
    """select_pnm_2on fixes loss/aux (one value, so not one of its records' factors) where table2_2on
    sweeps it: joined, its runs take the value of their overrides, not a blank cell."""
    from multion.experiments.records import runs_of_record_dirs

    aux = "loss/aux=[direction,distance,observed]"
    for grid, job, factors, overrides in (
        ("table2", "pnm-aux-s1", {"seed": "1", "loss/aux": "[direction,distance,observed]"}, ["seed=1", aux]),
        ("table2", "pnm-noaux-s1", {"seed": "1", "loss/aux": "[]"}, ["seed=1", "loss/aux=[]"]),
        ("select", "fine-s1", {"seed": "1"}, ["seed=1", aux, "ablation=select"]),
        ("select", "bare-s1", {"seed": "1"}, ["seed=1"]),  # no value to give: left out of the column
    ):
        _write(tmp_path / grid, job, factors, {"success": 0.5})
        rec = json.loads((tmp_path / grid / f"{job}.json").read_text())
        (tmp_path / grid / f"{job}.json").write_text(json.dumps({**rec, "overrides": overrides}))
    runs = {r["run_name"]: r["tags"] for r in runs_of_record_dirs(f"{tmp_path / 'table2'}:{tmp_path / 'select'}")}
    assert runs["select/fine-s1"]["factor.loss/aux"] == "[direction,distance,observed]"
    assert runs["table2/pnm-noaux-s1"]["factor.loss/aux"] == "[]"
    assert "factor.loss/aux" not in runs["select/bare-s1"]
    assert "factor.ablation" not in runs["select/fine-s1"]  # only factors some grid sweeps
    assert "factor.loss/aux" not in runs_of_record_dirs(str(tmp_path / "select"))[0]["tags"]  # one grid: as swept
    # a key the other grid sweeps and this one never set: the value its config ran with, if a scalar
    _write(tmp_path / "lr", "s1-lr", {"seed": "1", "ppo.lr": "5e-4"}, {"success": 0.5})
    rec = json.loads((tmp_path / "select" / "fine-s1.json").read_text())
    rec["config"] = {"ppo": {"lr": 0.00025}, "loss": {"aux": ["direction"]}}
    (tmp_path / "select" / "fine-s1.json").write_text(json.dumps(rec))
    runs = {r["run_name"]: r["tags"] for r in runs_of_record_dirs(f"{tmp_path / 'lr'}:{tmp_path / 'select'}")}
    assert runs["select/fine-s1"]["factor.ppo.lr"] == "0.00025" and runs["lr/s1-lr"]["factor.ppo.lr"] == "5e-4"
    assert "factor.ppo.lr" not in runs["select/bare-s1"]  # its config holds no ppo.lr


def test_init_from_a_record_names_what_is_missing(tmp_path):
    from multion.experiments.records import record_init_weights

    d = tmp_path / "stage1"
    with pytest.raises(ValueError, match="the folder does not exist"):
        record_init_weights(f"record:{d}", "s0")
    d.mkdir()
    (d / "s1.json").write_text(json.dumps({"format": RECORD_FORMAT, "job": "s1"}))
    with pytest.raises(ValueError, match=r"no record .*s0.json for this job \('s0'; its records: s1\)"):
        record_init_weights(f"record:{d}", "s0")
    with pytest.raises(ValueError, match="holds no weights .*record_weights=true"):
        record_init_weights(f"record:{d}", "s1")
    (d / "s1.json").write_text(json.dumps({"format": RECORD_FORMAT, "job": "s1", "weights": "s1.weights.pt"}))
    with pytest.raises(ValueError, match="which do not exist"):
        record_init_weights(f"record:{d}", "s1")
    (d / "s1.weights.pt").write_bytes(b"")
    assert record_init_weights(f"record:{d}", "s1") == str(d / "s1.weights.pt")


def test_copy_record_puts_a_shared_job_in_a_second_grid(tmp_path):
    from multion.experiments.records import copy_record, read_record, record_init_weights

    src_dir, dst_dir = tmp_path / "table2_2on", tmp_path / "table1_2on"
    src_dir.mkdir()
    job = "pnm-noaux-s0"
    (src_dir / f"{job}.json").write_text(
        json.dumps({"format": RECORD_FORMAT, "job": job, "weights": f"{job}.weights.pt", "note": "made afterwards."})
    )
    (src_dir / f"{job}.weights.pt").write_bytes(b"weights")
    path = copy_record(str(src_dir / f"{job}.json"), str(dst_dir), "the same composed config (a test checks it)")
    rec = read_record(path)
    assert path == str(dst_dir / f"{job}.json") and rec["job"] == job and rec["weights"] == f"{job}.weights.pt"
    copied = f"Copied into table1_2on from {src_dir / job}.json: the same composed config (a test checks it)"
    assert rec["note"] == f"made afterwards. {copied}"
    assert (dst_dir / f"{job}.weights.pt").read_bytes() == b"weights"
    # a next stage starts from the copy
    assert record_init_weights(f"record:{dst_dir}", job) == str(dst_dir / f"{job}.weights.pt")
    with pytest.raises(ValueError, match=r"exists already; copy_record never overwrites"):
        copy_record(str(src_dir / f"{job}.json"), str(dst_dir), "again")
    renamed = read_record(copy_record(str(src_dir / f"{job}.json"), str(dst_dir), "why", name="s0"))
    assert renamed["job"] == "s0" and renamed["weights"] == "s0.weights.pt" and (dst_dir / "s0.weights.pt").exists()
    with pytest.raises(ValueError, match=r"needs why="):
        copy_record(str(src_dir / f"{job}.json"), str(tmp_path / "x"), " ")
    (src_dir / f"{job}.weights.pt").unlink()
    with pytest.raises(ValueError, match=r"names weights .*which do not exist"):
        copy_record(str(src_dir / f"{job}.json"), str(tmp_path / "y"), "why")
    (src_dir / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match=r"bad.json is not a multion job record"):
        copy_record(str(src_dir / "bad.json"), str(tmp_path / "z"), "why")


def _write(d, job, factors, summary, per_episode=None):
    d.mkdir(exist_ok=True)
    ev = {"summary": summary, **({"per_episode": per_episode} if per_episode is not None else {})}
    rec = {"format": RECORD_FORMAT, "job": job, "factors": factors, "status": "FINISHED", "config": {}, "eval": ev}
    (d / f"{job}.json").write_text(json.dumps(rec))


def test_table_refuses_records_it_would_misreport(tmp_path):
    """A summary that contradicts the record's own episodes, a NaN metric, a NaN factor, and two grids'
    records in one folder are refused naming the record, through the real command too."""
    from multion.experiments.records import runs_of_record_dirs

    eps = [{"success": 1.0}, {"success": 0.0}, {"success": 0.0}, {"success": 1.0}]
    good = tmp_path / "good"
    _write(good, "s0", {"seed": "0"}, {"success": 0.5}, eps)
    _write(good, "s1", {"seed": "1"}, {"success": 0.50004}, eps)  # the records' rounding: kept
    assert len(runs_of_record_dirs(str(good))) == 2
    cases = [
        ("edited", {"seed": "0"}, {"success": 0.75}, eps, r"eval.summary.success=0.75, but its 4 per-episode results"),
        ("nan", {"seed": "0"}, {"success": float("nan")}, eps, r"eval.summary.success=nan is not a finite number"),
        ("nanseed", {"seed": "nan"}, {"success": 0.5}, eps, r"factor seed='nan' is empty or NaN"),
    ]
    for name, factors, summary, rows, message in cases:
        d = tmp_path / name
        _write(d, "s0", factors, summary, rows)
        with pytest.raises(ValueError, match=rf"record {d}/s0.json: {message}"):
            runs_of_record_dirs(str(d))
    mixed = tmp_path / "mixed"
    _write(mixed, "a", {"seed": "0"}, {"success": 0.5})
    _write(mixed, "b", {"seed": "0", "agent": "no_map"}, {"success": 0.5})
    with pytest.raises(ValueError, match=r"records are of different grids: a.json has factors seed, b.json has agent"):
        runs_of_record_dirs(str(mixed))
    p = run_multion(["table", str(tmp_path / "edited")], tmp_path)
    assert p.returncode != 0 and "per-episode results average 0.5" in p.stderr.splitlines()[-1]


def test_a_record_whose_fields_have_the_wrong_types_is_named(tmp_path):
    from multion.experiments.records import read_record

    base = {"format": RECORD_FORMAT, "job": "s0", "factors": {}, "config": {}, "eval": {"per_episode": []}}
    cases = [
        ({"job": 3}, "job is an integer, expected a string"),
        ({"eval": {"per_episode": "x"}}, "eval.per_episode is a string, expected a list"),
        ({"eval": {"summary": [1], "per_episode": []}}, "eval.summary is a list, expected an object or null"),
        ({"eval": {"per_episode": [{"success": 1.0}, 5]}}, r"eval.per_episode\[1\] is not an object"),
        ({"env_steps": True}, "env_steps is bool, expected an integer"),
        ({"eval": None}, "eval is null, expected an object"),
    ]
    for change, message in cases:
        path = tmp_path / "s0.json"
        path.write_text(json.dumps({**base, **change}))
        with pytest.raises(ValueError, match=rf"record {path} is damaged: {message}"):
            read_record(str(path))
        with pytest.raises(ValueError, match="is damaged"):
            read_records(str(tmp_path))
    path.write_text(json.dumps({k: v for k, v in base.items() if k != "job"}))
    with pytest.raises(ValueError, match="is damaged: it has no 'job'"):
        read_record(str(path))


def test_a_records_legs_become_leg_metrics():
    """records_as_runs: a record's per-leg success as eval/leg_<j> (from eval.legs, else counted from
    its episodes' FOUND logs); a record whose episodes have no FOUND log gives none."""
    from multion.experiments.records import records_as_runs

    def ep(end, found, wrong=None):
        return {"found_log": {"end": end, "found_steps": found, "wrong_found_goal": wrong}, "progress": len(found) / 2}

    # 4 2-ON episodes: 3 find goal 1 (3/4), 1 of those 3 finds goal 2 (1/3)
    episodes = [ep("success", [5, 9]), ep("time_limit", [4]), ep("wrong_found", [3], 1), ep("wrong_found", [], 1)]
    summary = {"success": 0.25}
    counted, given, bare = records_as_runs(
        [
            {"job": "a", "config": {}, "eval": {"summary": summary, "per_episode": episodes}},
            {
                "job": "b",
                "config": {},
                "eval": {"summary": summary, "legs": {"episodes": 4, "legs": [{"leg": 1, "p": 0.5}]}},
            },
            {"job": "c", "config": {}, "eval": {"summary": summary, "per_episode": [{"found_log": None}]}},
        ]
    )
    assert counted["metrics"]["eval/leg_1"] == pytest.approx(0.75)
    assert counted["metrics"]["eval/leg_2"] == pytest.approx(1 / 3)
    # and their ends: the step limit on leg 2, FOUND at goal 1's object before finding goal 0 and after
    assert counted["metrics"]["eval/end_time_limit"] == pytest.approx(0.25)
    assert counted["metrics"]["eval/end_wrong_found_at_later_goal"] == pytest.approx(0.5)
    assert counted["metrics"]["eval/end_wrong_found_at_found_goal"] == 0.0
    assert given["metrics"] == {"eval/success": 0.25, "eval/leg_1": 0.5}  # legs without ends: no end metrics
    assert bare["metrics"] == {"eval/success": 0.25}


def test_table_and_plot_of_records_keep_the_runs_where_names(tmp_path):
    """``where=`` narrows a table or a plot of record folders to some levels (stage A's two seeds
    beside a grid that has three), and a level that matches nothing is named with the valid ones."""
    d = tmp_path / "grid"
    for agent in ("no_map", "pnm"):
        for seed, success in ((0, 0.1), (1, 0.3), (2, 0.5)):
            job = f"{agent}-s{seed}"
            summary = {m: success + (agent == "pnm") * 0.2 for m in ("success", "progress", "spl", "ppl")}
            _write(d, job, {"agent": agent, "seed": str(seed)}, summary)
            rec = json.loads((d / f"{job}.json").read_text())
            rec["curve"] = {"train/success": [[0, 0.0], [100, success]]}
            (d / f"{job}.json").write_text(json.dumps(rec))
    p = run_multion(["table", str(d), "where={seed:[1,2]}"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "4 finished runs" in p.stdout
    rows = {ln.split("|")[1].strip(): ln.split("|")[2].strip() for ln in p.stdout.splitlines() if ln.startswith("| ")}
    assert rows["no_map"] == "40.0 ± 14.1" and rows["pnm"] == "60.0 ± 14.1"  # seeds 1, 2 only
    png = tmp_path / "c.png"
    p = run_multion(["plot", str(d), "where={agent:pnm,seed:0}", f"out={png}"], tmp_path)
    assert p.returncode == 0 and "1 curves, 1 runs" in p.stdout, p.stdout + p.stderr[-3000:]
    p = run_multion(["plot", str(d), "where={seed:[1,2]}", f"out={png}"], tmp_path)  # legend: the agent alone
    assert p.returncode == 0 and "2 curves, 4 runs (agent=no_map; agent=pnm)" in p.stdout, p.stderr[-3000:]
    p = run_multion(["plot", str(d), "where={seed:[1,2]}", "levels=[0.3,0.5]", "window=1", f"out={png}"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]  # the mean of 0.3 and 0.5 at step 100 is 0.4
    assert "| agent=no_map | 2 | 0.00 | never | 0.40 | – | 0.00 |" in p.stdout, p.stdout
    p = run_multion(["table", str(d), "where={seed:3}"], tmp_path)
    assert p.returncode != 0 and "seed=3 matches no run; the levels of seed: 0, 1, 2" in p.stderr
    p = run_multion(["table", str(d), "ends=true"], tmp_path)  # no FOUND logs: said, not a column of blanks
    assert p.returncode != 0 and "ends=true: no finished run of" in p.stderr and "FOUND logs" in p.stderr, p.stderr


def test_the_ends_columns_of_records_through_the_command(tmp_path):
    """``multion table <records> ends=true 'contrast=[agent]'``: each end's share of the episodes in %,
    mean over seeds, and its difference in the contrast."""

    def ep(success, end, found, wrong=None):
        log = {"end": end, "found_steps": found, "wrong_found_goal": wrong}
        return {"success": success, "progress": len(found) / 2, "spl": success, "ppl": 0.0, "found_log": log}

    ok, limit = ep(1.0, "success", [3, 7]), ep(0.0, "time_limit", [3])
    again = ep(0.0, "wrong_found", [3], 0)  # FOUND at goal 0's object after finding it
    d = tmp_path / "grid"
    cases = {"no_map": (ok, ok, limit, limit), "pnm": (ok, again, again, limit)}
    for agent, eps in cases.items():
        for seed in (0, 1):
            summary = {m: sum(e[m] for e in eps) / 4 for m in ("success", "progress", "spl", "ppl")}
            _write(d, f"{agent}-s{seed}", {"agent": agent, "seed": str(seed)}, summary, list(eps))
    p = run_multion(["table", str(d), "ends=true", "contrast=agent"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "| PPL | FOUND at a found goal | FOUND at a later goal | FOUND at no goal | step limit | seeds |" in p.stdout
    rows = {}  # the table's rows, then the contrast's
    for ln in p.stdout.splitlines():
        if ln.startswith("| "):
            rows.setdefault(ln.split("|")[1].strip(), []).append([c.strip() for c in ln.split("|")[2:-1]])
    cells = lambda agent: rows[agent][0]  # noqa: E731
    assert cells("no_map")[0] == "50.0 ± 0.0" and cells("no_map")[4:] == ["0.0 ± 0.0"] * 3 + ["50.0 ± 0.0", "2"]
    assert cells("pnm")[0] == "25.0 ± 0.0" and cells("pnm")[4:] == ["50.0 ± 0.0", *["0.0 ± 0.0"] * 2, "25.0 ± 0.0", "2"]
    assert "Δ FOUND at a found goal vs no_map" in p.stdout
    assert rows["pnm"][1][:1] == ["-25.0 [-25.0, -25.0]"] and "+50.0 [+50.0, +50.0]" in rows["pnm"][1]

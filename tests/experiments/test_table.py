"""Sweep tables from run records whose metrics are known (worked by hand), and bad input."""

import math

import pytest

from multion.experiments.table import TableError, mean_std, sweep_table, to_csv, to_latex, to_markdown
from tests.run_multion import run_multion


def run(name, aux, seed, success, status="FINISHED", **extra):
    m = {"eval/success": success, "eval/progress": success + 0.1, "eval/spl": success / 2, "eval/ppl": success / 4}
    m.update(extra)
    return {
        "run_id": f"id-{name}",
        "run_name": name,
        "status": status,
        "metrics": m,
        "tags": {
            "factor.loss/aux": aux,
            "factor.seed": str(seed),
            "agent": "proj_neural_map",
            "aux_losses": aux.strip("[]") or "none",
        },
    }


def test_mean_std_sample_std():
    assert mean_std([1.0]) == (1.0, 0.0)
    m, s = mean_std([20.0, 40.0])
    assert m == 30.0 and s == pytest.approx(14.142135, abs=1e-5)


def test_rows_grouped_over_seeds():
    runs = [
        run("a1", "[]", 1, 0.2),
        run("a2", "[]", 2, 0.4),
        run("b1", "[observed]", 1, 0.5),
        run("b2", "[observed]", 2, 0.5),
        run("b3", "[observed]", 3, 0.8),
        run("c", "[]", 3, 0.9, status="FAILED"),
    ]
    t = sweep_table(runs, sweep="s")
    assert t["columns"] == ["loss/aux"] and t["unfinished"] == ["c"]
    (ra, rb) = t["rows"]
    assert ra["key"] == ("[]",) and ra["n"] == 2
    assert ra["eval/success"][0] == pytest.approx(30.0) and ra["eval/success"][1] == pytest.approx(14.1421, abs=1e-3)
    assert ra["eval/progress"][0] == pytest.approx(40.0) and ra["eval/spl"][0] == pytest.approx(15.0)
    assert (
        rb["n"] == 3
        and rb["eval/success"][0] == pytest.approx(60.0)
        and rb["eval/success"][1] == pytest.approx(17.3205, abs=1e-3)
    )
    md = to_markdown(t, paper="aux_losses")
    assert "| [] | 30.0 ± 14.1 | 40.0 ± 14.1 | 15.0 ± 7.1 | 7.5 ± 3.5 | 2 | 21.8 / 38.6 / 15.4 / 27.0 |" in md
    assert "| [observed] | 60.0 ± 17.3 |" in md and "22.4 / 40.2 / 16.2 / 28.9" in md
    assert r"$30.0 \pm 14.1$" in to_latex(t) and "loss/aux" in to_latex(t)
    csv = to_csv(t).splitlines()
    assert csv[0].startswith("loss/aux,Success mean,Success std") and csv[1].startswith("[],30.0000,14.1421")


def test_a_row_of_one_run_shows_its_mean_without_a_spread():
    """One seed has no sample std: the cell is the mean alone (not "± 0.0"), the CSV's std empty."""
    t = sweep_table([run("a1", "[]", 1, 0.45), run("b1", "[observed]", 1, 0.2), run("b2", "[observed]", 2, 0.4)])
    md = to_markdown(t)
    assert "| [] | 45.0 | " in md and "± 0.0" not in md and "| [observed] | 30.0 ± 14.1 |" in md
    assert "$45.0$" in to_latex(t) and r"$30.0 \pm 14.1$" in to_latex(t)
    rows = to_csv(t).splitlines()
    assert rows[1].startswith("[],45.0000,,") and rows[2].startswith("[observed],30.0000,14.1421,")


def test_bad_sweeps_are_named():
    with pytest.raises(TableError, match=r"no finished run: a1 \(FAILED\), a2 \(RUNNING\)"):
        sweep_table([run("a1", "[]", 1, 0.1, status="FAILED"), run("a2", "[]", 2, 0.1, status="RUNNING")], sweep="s")
    broken = run("b1", "[]", 1, 0.3)
    del broken["metrics"]["eval/spl"]
    with pytest.raises(TableError, match=r"run 'b1' lacks 'eval/spl'"):
        sweep_table([run("a1", "[]", 1, 0.1), broken], sweep="s")


@pytest.mark.slow  # the table command on a store, as subprocesses: about 30 s
def test_table_command_on_a_store_with_known_metrics(tmp_path):
    """Runs logged into a temporary mlflow store with known eval metrics: the table's means and
    stds are the hand-computed ones, the newest sweep of the name wins, unfinished runs are named."""

    from multion.train.tracking import build_tracker

    store = str(tmp_path / "mlruns")

    def sweep(sweep_id, values):
        parent = build_tracker({"name": "mlflow", "uri": store})
        pid = parent.start(
            params={"sweep": "known"}, tags={"sweep": "known", "sweep_id": sweep_id, "multion.role": "sweep"}
        )
        for aux, seed, success, status in values:
            child = build_tracker({"name": "mlflow", "uri": store})
            child.start(
                params={"seed": seed},
                parent_run_id=pid,
                run_name=f"{aux}-{seed}",
                tags={
                    "factor.loss/aux": aux,
                    "factor.seed": str(seed),
                    "agent": "no_map",
                    "aux_losses": aux.strip("[]") or "none",
                },
            )
            if status == "FINISHED":
                child.log_metrics(
                    {
                        "eval/success": success,
                        "eval/progress": success,
                        "eval/spl": success / 2,
                        "eval/ppl": success / 2,
                    },
                    step=100,
                )
            child.end(status)
        parent.end("FINISHED")

    sweep("old", [("[]", 1, 0.9, "FINISHED")])
    sweep(
        "new",
        [
            ("[]", 1, 0.1, "FINISHED"),
            ("[]", 2, 0.3, "FINISHED"),
            ("[observed]", 1, 0.5, "FINISHED"),
            ("[observed]", 2, 0.7, "FINISHED"),
            ("[observed]", 3, 0.0, "FAILED"),
        ],
    )
    p = run_multion(
        [
            "table",
            "known",
            f"tracking.uri={store}",
            "format=csv",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert "4 finished runs, not finished: [observed]-3" in p.stdout
    rows = [ln for ln in p.stdout.splitlines() if ln.startswith("[")]
    # [] : success 10, 30 -> 20 +/- 14.1421; [observed]: 50, 70 -> 60 +/- 14.1421; SPL half of it
    assert rows[0].startswith("[],20.0000,14.1421,20.0000,14.1421,10.0000,7.0711")
    assert rows[1].startswith("[observed],60.0000,14.1421") and rows[1].endswith(",2")
    p = run_multion(
        [
            "table",
            "known",
            "sweep_id=old",
            f"tracking.uri={store}",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
        timeout=300,
    )
    assert "| [] | 90.0 | 90.0 | 45.0 | 45.0 | 1 |" in p.stdout  # one run: its spread is unknown
    # the effect of the auxiliary losses with its Welch interval, and the paper's Table 2 beside it
    p = run_multion(
        [
            "table",
            "known",
            f"tracking.uri={store}",
            "contrast=loss/aux",
            "paper=agents",
            f"out_dir={tmp_path / 'out'}",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert "| [] | 20.0 ± 14.1 | 20.0 ± 14.1 | 10.0 ± 7.1 | 10.0 ± 7.1 | 2 | 16.7 / 33.7 / 13.1 / 26.0 |" in p.stdout
    # Success and Progress: +40 +/- t(0.975, df 2) x 14.14 = 60.8; SPL and PPL (half): +20 +/- 30.4
    assert (
        "| [observed] | +40.0 [-20.8, +100.8] | +40.0 [-20.8, +100.8] | +20.0 [-10.4, +50.4] | +20.0 [-10.4, +50.4] "
        "| 0.333 | n/a | 2 vs 2 |" in p.stdout
    )
    assert "Welch" in (tmp_path / "out" / "contrast.md").read_text()


def test_welch_interval_by_hand():
    from multion.experiments.contrasts import welch_interval

    # a = [50, 70], b = [10, 30]: diff 40, se^2 = 200/2 + 200/2 = 200, df = 200^2 / (100^2 + 100^2) = 2,
    # t_{0.975, 2} = 4.302653 -> half width 4.302653 * 14.142136 = 60.8487
    d, lo, hi, df = welch_interval([50.0, 70.0], [10.0, 30.0])
    assert d == pytest.approx(40.0) and df == pytest.approx(2.0)
    assert lo == pytest.approx(40.0 - 60.8487, abs=1e-3) and hi == pytest.approx(40.0 + 60.8487, abs=1e-3)
    # unequal sizes: a = [1, 2, 3] (var 1), b = [0, 4] (var 8): se^2 = 1/3 + 4, df = se^4 / ((1/3)^2/2 + 4^2/1)
    d, lo, hi, df = welch_interval([1.0, 2.0, 3.0], [0.0, 4.0])
    se2 = 1 / 3 + 4
    assert d == pytest.approx(0.0) and df == pytest.approx(se2**2 / ((1 / 3) ** 2 / 2 + 16), rel=1e-9)
    from scipy import stats

    assert hi == pytest.approx(stats.t.ppf(0.975, df) * se2**0.5, rel=1e-9) and lo == pytest.approx(-hi)
    import math

    assert math.isnan(welch_interval([1.0], [2.0, 3.0])[1])  # one seed: no interval
    assert welch_interval([5.0, 5.0], [2.0, 2.0])[1:3] == (3.0, 3.0)


def agent_run(agent, aux, seed, s):
    """``run`` with an agent factor too."""
    x = run(f"{agent}{aux}{seed}", aux, seed, s)
    x["tags"]["factor.agent"] = agent
    return x


def test_contrasts_per_agent():
    from multion.experiments.contrasts import contrasts, contrasts_markdown

    runs = [
        agent_run("no_map", "[]", 0, 0.1),
        agent_run("no_map", "[]", 1, 0.3),
        agent_run("no_map", "[d]", 0, 0.5),
        agent_run("no_map", "[d]", 1, 0.7),
        agent_run("pnm", "[]", 0, 0.2),
        agent_run("pnm", "[d]", 0, 0.2),
        agent_run("pnm", "[d]", 1, 0.4),
    ]
    c = contrasts(runs, "loss/aux", sweep="s")
    assert c["baseline"] == "[]" and c["others"] == ["agent"]
    (a, b) = c["rows"]
    assert a["key"] == ("no_map",) and a["level"] == "[d]" and (a["n"], a["n_base"]) == (2, 2)
    assert a["eval/success"][0] == pytest.approx(40.0) and a["eval/success"][1] == pytest.approx(-20.8487, abs=1e-3)
    assert b["key"] == ("pnm",) and b["eval/success"][0] == pytest.approx(10.0)
    md = contrasts_markdown(c)
    assert (
        "| no_map | [d] | +40.0 [-20.8, +100.8] | 0.333 | n/a | 2 vs 2 |" in md
        and "| pnm | [d] | +10.0 [n/a: < 2 seeds] | 1 | n/a | 2 vs 1 |" in md
    )
    with pytest.raises(
        TableError, match=r"contrast='seedz' is not a factor of sweep 's'; its factors: agent, loss/aux"
    ):
        contrasts(runs, "seedz", sweep="s")
    with pytest.raises(
        TableError, match=r"contrast_baseline='\[x\]' is not a level of 'loss/aux'.*levels: \[\], \[d\]"
    ):
        contrasts(runs, "loss/aux", baseline="[x]", sweep="s")


def test_paper_table_names():
    from multion.experiments.table import paper_table

    assert paper_table(False, "x") is None and paper_table(True, "aux_losses") == "aux_losses"
    assert paper_table("agents", "table2_small") == "agents"
    with pytest.raises(TableError, match=r"paper=True: no published table 'table2_small'.*paper=agents"):
        paper_table(True, "table2_small")


def test_contrast_factors_and_both_contrasts_of_a_grid():
    from multion.experiments.contrasts import contrast_factors, contrasts, contrasts_markdown

    assert contrast_factors("loss/aux") == [("loss/aux", None)]
    assert contrast_factors("loss/aux", "[d]") == [("loss/aux", "[d]")]
    assert contrast_factors(["loss/aux", "agent"]) == [("loss/aux", None), ("agent", None)]
    assert contrast_factors(["loss/aux", "agent"], [None, "pnm"]) == [("loss/aux", None), ("agent", "pnm")]
    with pytest.raises(TableError, match=r"contrast_baseline='pnm' is one level for 2 factors \(loss/aux, agent\)"):
        contrast_factors(["loss/aux", "agent"], "pnm")
    with pytest.raises(TableError, match=r"has 1 levels for 2 factors"):
        contrast_factors(["loss/aux", "agent"], ["pnm"])
    with pytest.raises(TableError, match=r"contrast=\[\] is invalid; valid: a factor"):
        contrast_factors([])
    with pytest.raises(TableError, match=r"contrast=5 is invalid; valid: a factor"):
        contrast_factors(5)
    assert contrast_factors("seed", 1) == [("seed", "1")]
    from omegaconf import OmegaConf  # the CLI passes the override as it comes: a ListConfig

    cfg = OmegaConf.create({"contrast": ["loss/aux", "agent"], "base": [None, "pnm"]})
    assert contrast_factors(cfg.contrast, cfg.base) == [("loss/aux", None), ("agent", "pnm")]

    # the agent contrast per loss set: pnm - no_map, baseline no_map (the first level in sorted order)
    runs = [
        agent_run(a, "[]", seed, s)
        for a, seed, s in [("no_map", 0, 0.1), ("no_map", 1, 0.3), ("pnm", 0, 0.4), ("pnm", 1, 0.6)]
    ]
    (by_aux, by_agent) = (contrasts(runs, f, b, sweep="s") for f, b in contrast_factors(["loss/aux", "agent"]))
    assert by_aux["rows"] == []  # one loss set: nothing to compare
    assert by_agent["baseline"] == "no_map" and by_agent["others"] == ["loss/aux"]
    (row,) = by_agent["rows"]
    assert row["key"] == ("[]",) and row["level"] == "pnm"
    assert row["eval/success"][0] == pytest.approx(30.0) and row["eval/success"][1] == pytest.approx(-30.8487, abs=1e-3)
    md = contrasts_markdown([by_aux, by_agent])  # both tables, the note once at the end
    head = "| loss/aux | agent | Δ Success vs no_map [95 % CI] | perm. p (Success) | episodes-only CI (Success) |"
    assert md.count(head + " seeds |") == 1
    assert "| [] | pnm | +30.0 [-30.8, +90.8] | 0.333 | n/a | 2 vs 2 |" in md
    assert md.count("Welch's t-interval") == 1 and md.endswith("(it leaves out the seeds' spread).")
    # a difference that rounds to zero prints without a sign (never "-0.0"), the interval's ends keep theirs
    runs = [agent_run("pnm" if i % 2 else "no_map", "[]", i // 2, s) for i, s in enumerate([0.1, 0.1, 0.3, 0.2996])]
    near_zero = contrasts(runs, "agent", sweep="s")
    assert near_zero["rows"][0]["eval/success"][0] == pytest.approx(-0.02)
    assert "| [] | pnm | 0.0 [-60.8, +60.8] | 1 | n/a | 2 vs 2 |" in contrasts_markdown(near_zero)


def test_permutation_p_by_hand():
    """Three seeds against three: 20 ways to split six values; only the two extreme splits are as
    far apart as fully separated arms, so p = 2/20, the smallest such a grid can give."""
    from multion.experiments.contrasts import permutation_p

    assert permutation_p([1, 2, 3], [4, 5, 6]) == pytest.approx(0.1)
    assert permutation_p([4, 5, 6], [1, 2, 3]) == pytest.approx(0.1)  # two-sided
    assert permutation_p([1, 2, 3], [1, 2, 3]) == 1.0
    # [1, 2, 4] vs [3, 5, 6]: |7/3 - 14/3| = 7/3; splits at least that far apart: {1,2,3}/{4,5,6} (3),
    # {1,2,4}/{3,5,6} (7/3) and their mirror images -> 4 of 20
    assert permutation_p([1, 2, 4], [3, 5, 6]) == pytest.approx(0.2)
    assert math.isnan(permutation_p([], [1.0])) and math.isnan(permutation_p(list(range(12)), list(range(12))))


def test_provenance_and_a_contrast_whose_arms_ran_in_different_precisions():
    from multion.experiments.contrasts import contrasts, contrasts_markdown
    from multion.experiments.table import provenance

    def rec_run(aux, seed, s, precision, cpu, flags, commit):
        r = agent_run("no_map", aux, seed, s)
        r["record"] = {"machine": {"cpu": cpu, "cpu_flags": flags, "precision": precision}, "commit": commit}
        return r

    runs = [
        rec_run("[]", 0, 0.1, "fp32", "AMD EPYC", ["avx2"], "aaaaaaa1"),
        rec_run("[]", 1, 0.3, "fp32", "AMD EPYC", ["avx2"], "aaaaaaa1"),
        rec_run("[d]", 0, 0.5, "bf16", "AMD EPYC", ["avx2", "avx512_bf16"], "bbbbbbb2"),
        rec_run("[d]", 1, 0.7, "fp32", "Xeon", [], "aaaaaaa1"),
    ]
    assert provenance(runs) == (
        "provenance of 4 runs: machines AMD EPYC (no AMX / AVX512-BF16) ×2, AMD EPYC (avx512_bf16) ×1, "
        "Xeon (no AMX / AVX512-BF16) ×1; precisions fp32 ×3, bf16 ×1; commits aaaaaaa ×3, bbbbbbb ×1"
    )
    md = contrasts_markdown(contrasts(runs, "loss/aux", sweep="s"))
    assert "Warning: no_map [d] vs []: the arms ran in different precisions (bf16, fp32 against fp32)" in md
    same = [rec_run("[]", 0, 0.1, "fp32", "X", [], "c"), rec_run("[d]", 0, 0.5, "fp32", "X", [], "c")]
    assert "Warning" not in contrasts_markdown(contrasts(same, "loss/aux", sweep="s"))


def test_the_episodes_only_interval_by_hand():
    """Two seeds a side on the same 4 episodes: per-episode means A = (1, .5, 1, 0), B = (0, .5, 0, 0),
    differences (100, 0, 100, 0) points: mean 50, sd 57.735, half-width t(.975, 3) x 57.735 / 2."""
    from scipy import stats

    from multion.experiments.contrasts import episode_interval

    def run(successes):
        eps = [{"scene_id": "s", "episode_id": str(i), "success": v} for i, v in enumerate(successes)]
        return {"record": {"eval": {"per_episode": eps}}}

    a = [run([1, 1, 1, 0]), run([1, 0, 1, 0])]
    b = [run([0, 1, 0, 0]), run([0, 0, 0, 0])]
    half = float(stats.t.ppf(0.975, 3)) * 57.73502691896258 / 2
    lo, hi = episode_interval(a, b)
    assert lo == pytest.approx(50 - half) and hi == pytest.approx(50 + half)
    other = [run([1, 1, 1])]  # other episodes: no such interval
    assert all(math.isnan(v) for v in episode_interval(a, other))
    assert all(math.isnan(v) for v in episode_interval(a, [{"metrics": {}}]))  # not a record


def test_interaction_interval_by_hand():
    from multion.experiments.contrasts import interaction_interval

    # (2 - 0) - (1 - 0) = 1; variance 2/2 + 0 + 2/2 + 0 = 2; df = 2**2 / (1/1 + 1/1) = 2; t(0.975, 2) = 4.302653
    est, lo, hi, df = interaction_interval([1.0, 3.0], [0.0, 0.0], [0.0, 2.0], [0.0, 0.0])
    assert est == pytest.approx(1.0) and df == pytest.approx(2.0)
    assert lo == pytest.approx(1.0 - 4.302653 * math.sqrt(2.0), abs=1e-5)
    assert hi == pytest.approx(1.0 + 4.302653 * math.sqrt(2.0), abs=1e-5)
    assert math.isnan(interaction_interval([1.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0])[1])  # one seed: no interval
    assert interaction_interval([3.0, 3.0], [1.0, 1.0], [2.0, 2.0], [1.0, 1.0])[1:3] == (1.0, 1.0)


def test_interaction_of_two_factors_by_hand():
    """(pnm[d] - pnm[]) - (no_map[d] - no_map[]) = (30 - 30) - (60 - 20) = -40 points; every cell's
    two seeds differ by 20 points, so each s^2 / n is 100, se = 20, df = 400^2 / (4 * 100^2) = 4."""
    from scipy import stats

    from multion.experiments.contrasts import interactions, interactions_markdown

    runs = [
        agent_run(a, aux, seed, s)
        for a, aux, values in [
            ("no_map", "[]", (0.1, 0.3)),
            ("no_map", "[d]", (0.5, 0.7)),
            ("pnm", "[]", (0.2, 0.4)),
            ("pnm", "[d]", (0.2, 0.4)),
        ]
        for seed, s in enumerate(values)
    ]
    it = interactions(runs, "loss/aux", "agent", sweep="s")
    assert (it["baseline"], it["across_baseline"], it["others"]) == ("[]", "no_map", [])
    (row,) = it["rows"]
    est, lo, hi, df = row["eval/success"]
    half = stats.t.ppf(0.975, 4) * 20.0
    assert (row["level"], row["across_level"], row["n"]) == ("[d]", "pnm", [2, 2, 2, 2])
    assert est == pytest.approx(-40.0) and df == pytest.approx(4.0)
    assert (lo, hi) == (pytest.approx(-40.0 - half), pytest.approx(-40.0 + half))
    md = interactions_markdown(it)
    assert f"| [d] | pnm | -40.0 [{-40 - half:+.1f}, {-40 + half:+.1f}] | 2 / 2 / 2 / 2 |" in md
    # one seed in a cell: the estimate without an interval
    single = interactions(runs[:-1], "loss/aux", "agent", sweep="s")
    assert single["rows"][0]["eval/success"][0] == pytest.approx(-50.0)
    assert "[n/a: < 2 seeds]" in interactions_markdown(single)


def test_the_legs_columns_by_hand():
    """legs=true: a column per leg, named "goal 1", "goal 2 after 1", over the runs that have it;
    a row where some runs lack a leg says over how many it is ("k of n"), one where none has it "–";
    the strict set (every run has it) is what the contrasts compare."""
    from multion.experiments.table import leg_metrics

    legs = {"eval/leg_1": 0.8, "eval/leg_2": 0.5}
    runs = [
        run("a1", "[]", 1, 0.2, **legs),
        run("a2", "[]", 2, 0.4, **{"eval/leg_1": 0.6, "eval/leg_2": 0.25}),
        run("b1", "[observed]", 1, 0.5, **{"eval/leg_1": 0.9}),  # no episode reached leg 2
        run("b2", "[observed]", 2, 0.5),  # a record without FOUND logs
    ]
    assert leg_metrics(runs) == ["eval/leg_1", "eval/leg_2"]
    assert leg_metrics(runs, every=True) == []
    assert leg_metrics(runs[:2], every=True) == ["eval/leg_1", "eval/leg_2"]
    cols = ["eval/success", "eval/leg_1", "eval/leg_2"]
    t = sweep_table(runs, metrics=cols, partial=cols[1:])
    ra, rb = t["rows"]
    assert ra["eval/leg_1"][0] == pytest.approx(70.0) and ra["counts"] == {m: 2 for m in cols}
    assert rb["counts"] == {"eval/success": 2, "eval/leg_1": 1, "eval/leg_2": 0}
    md = to_markdown(t)
    assert "| loss/aux | Success | goal 1 | goal 2 after 1 | seeds |" in md
    assert "| [] | 30.0 ± 14.1 | 70.0 ± 14.1 | 37.5 ± 17.7 | 2 |" in md
    assert "| [observed] | 50.0 ± 0.0 | 90.0 (1 of 2) | – | 2 |" in md
    assert to_csv(t).splitlines()[2] == "[observed],50.0000,0.0000,90.0000,,,,2"
    with pytest.raises(TableError, match="lacks 'eval/leg_1'"):
        sweep_table(runs, metrics=cols)  # not partial: a missing leg is an error as any metric


def test_the_ends_columns_by_hand():
    """ends=true's columns: all four ends or none (a record without FOUND logs has none), named as a
    reader says them; every=True is what the contrasts compare."""
    from multion.experiments.table import END_METRICS, end_metrics, metric_name

    ends = {"eval/end_wrong_found_at_found_goal": 0.1, "eval/end_wrong_found_at_later_goal": 0.2}
    ends.update({"eval/end_wrong_found_at_no_goal": 0.0, "eval/end_time_limit": 0.3})
    runs = [run("a1", "[]", 1, 0.4, **ends), run("a2", "[]", 2, 0.4)]
    assert end_metrics(runs) == list(END_METRICS) and end_metrics(runs, every=True) == []
    assert end_metrics(runs[1:]) == []
    assert [metric_name(m) for m in END_METRICS] == [
        "FOUND at a found goal",
        "FOUND at a later goal",
        "FOUND at no goal",
        "step limit",
    ]
    t = sweep_table(runs, metrics=["eval/success", *END_METRICS], partial=list(END_METRICS))
    assert "| [] | 40.0 ± 0.0 | 10.0 (1 of 2) | 20.0 (1 of 2) | 0.0 (1 of 2) | 30.0 (1 of 2) | 2 |" in to_markdown(t)


def test_where_keeps_the_runs_of_the_levels_it_names():
    from multion.experiments.table import select_runs

    arms = (("a", "[]"), ("b", "[direction,distance]"))
    runs = [run(f"{a}{s}", aux, s, 0.1 * s) for a, aux in arms for s in (0, 1, 2)]
    for r in runs:
        r["tags"]["factor.ppo.lr"] = "2.5e-4" if r["run_name"] != "b2" else "5e-4"
    names = lambda where: [r["run_name"] for r in select_runs(runs, where)]  # noqa: E731
    assert names(None) == names({}) == ["a0", "a1", "a2", "b0", "b1", "b2"]
    assert names({"seed": [1, 2]}) == ["a1", "a2", "b1", "b2"]  # an int level matches the tag "1"
    assert names({"seed": 1, "loss/aux": "[]"}) == ["a1"]
    assert names({"loss/aux": [["direction", "distance"]]}) == ["b0", "b1", "b2"]  # a list in the list
    assert names({"loss/aux": "[direction,distance]", "seed": [0, 2]}) == ["b0", "b2"]
    assert names({"ppo.lr": 0.00025}) == ["a0", "a1", "a2", "b0", "b1"]  # 2.5e-4 spelled either way
    with pytest.raises(TableError, match=r"no run has the factor 'sed'; the factors: loss/aux, ppo.lr, seed"):
        select_runs(runs, {"sed": 1})
    with pytest.raises(TableError, match=r"seed=7 matches no run; the levels of seed: 0, 1, 2"):
        select_runs(runs, {"seed": [1, 7]})
    with pytest.raises(TableError, match=r"loss/aux=direction matches no run.*written in quotes"):
        select_runs(runs, {"loss/aux": ["direction", "distance"]})  # alternatives, not the list level
    with pytest.raises(TableError, match=r"no run takes all of these levels at once"):
        select_runs(runs, {"ppo.lr": 5e-4, "loss/aux": "[]"})
    with pytest.raises(TableError, match=r"expected a mapping of factor to level"):
        select_runs(runs, ["seed=1"])


def test_a_plots_legend_names_only_the_factors_that_vary():
    from multion.experiments.table import fixed_levels, row_label, varying_factors

    runs = [run(f"a{s}", "[observed]", s, 0.1) for s in (0, 1)] + [run("b0", "[]", 0, 0.2)]
    for r, agent in zip(runs, ("pnm", "pnm", "no_map")):
        r["tags"]["factor.agent"] = agent
    same_aux = runs[:2]
    assert fixed_levels(runs) == {} and fixed_levels(same_aux) == {"agent": "pnm", "loss/aux": "[observed]"}
    both = "agent=pnm loss/aux=[observed]"
    assert row_label(runs[0], runs) == row_label(runs[0], runs, varying_factors(runs)) == both
    runs[2]["tags"]["factor.loss/aux"] = "[observed]"
    assert fixed_levels(runs) == {"loss/aux": "[observed]"}
    assert row_label(runs[2], runs, varying_factors(runs)) == "agent=no_map"
    assert row_label(runs[2], runs) == "agent=no_map loss/aux=[observed]"  # a table keeps its columns
    assert row_label(same_aux[0], same_aux, varying_factors(same_aux)) == both  # one row: all

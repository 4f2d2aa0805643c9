"""Paired comparisons and per-leg success, against values computed by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from multion.experiments.paired import CompareError, compare, mcnemar, pair_rows, paired_interval, read_evaluation
from multion.train.evaluate import end_metric_values, leg_success
from tests.run_multion import run_multion


def ep(i, found, k=3, end=None, wrong_goal=None, length=100.0):
    """An episode row as ``evaluate`` gives it: ``found`` goals of ``k``."""
    success = float(found == k)
    end = end or ("success" if success else "time_limit")
    return {
        "success": success,
        "progress": found / k,
        "spl": 0.5 * success,
        "ppl": 0.5 * found / k,
        "episode_length": length,
        "episode_id": f"test_{i}",
        "scene_id": f"procedural/test/{i % 3}",
        "found_log": {"end": end, "found_steps": list(range(10, 10 * found + 1, 10)), "wrong_found_goal": wrong_goal},
    }


def test_mcnemar_exact_by_hand():
    # 2 episodes only A solves, 1 only B: p = 2 * P(X <= 1 | n = 3) = 2 * (1 + 3) / 8 = 1
    a, b = np.array([1, 1, 0, 0, 1]), np.array([1, 0, 0, 1, 0])
    assert mcnemar(a, b) == {"only_a": 2, "only_b": 1, "p": 1.0}
    # 6 against 0: p = 2 / 2^6 = 0.03125; 10 against 2 (n = 12): 2 * (1 + 12 + 66) / 4096
    assert mcnemar(np.ones(6), np.zeros(6))["p"] == pytest.approx(0.03125)
    a = np.r_[np.ones(10), np.zeros(2), np.ones(5)]
    b = np.r_[np.zeros(10), np.ones(2), np.ones(5)]
    assert mcnemar(a, b)["p"] == pytest.approx(2 * 79 / 4096)
    assert mcnemar(np.ones(4), np.ones(4))["p"] == 1.0  # nothing discordant


def test_paired_interval_by_hand():
    a = np.array([1.0, 1.0, 0.0, 0.0, 1.0])
    b = np.array([1.0, 0.0, 0.0, 1.0, 0.0])
    # d = (0, -1, 0, 1, -1): mean -0.2, sd sqrt(0.7), t(0.975, 4) = 2.7764451
    r = paired_interval(a, b)
    half = 2.7764451051977 * np.sqrt(0.7) / np.sqrt(5)
    assert r["diff"] == pytest.approx(-0.2) and r["n"] == 5
    assert r["low"] == pytest.approx(-0.2 - half) and r["high"] == pytest.approx(-0.2 + half)


def test_leg_success_by_hand():
    rows = [ep(0, 3), ep(1, 2), ep(2, 1, end="wrong_found", wrong_goal=2), ep(3, 0), ep(4, 0, end="wrong_found")]
    legs = leg_success(rows)
    assert legs["num_goals"] == 3
    assert [(g["reached"], g["found"]) for g in legs["legs"]] == [(5, 3), (3, 2), (2, 1)]
    assert [g["p"] for g in legs["legs"]] == pytest.approx([0.6, 2 / 3, 0.5])
    assert legs["ends"] == {
        "1": {"time_limit": 1, "wrong_found_at_no_goal": 1},
        "2": {"wrong_found_at_later_goal": 1},
        "3": {"time_limit": 1},
    }
    none = leg_success([ep(0, 0)], num_goals=2)
    assert [g["p"] for g in none["legs"]] == [0.0, None]


def test_end_metric_values_by_hand():
    """The legs' ends summed over the legs as shares of the episodes; with Success they sum to 1."""
    again, early = dict(end="wrong_found", wrong_goal=0), dict(end="wrong_found", wrong_goal=2)
    rows = [ep(0, 3), ep(1, 2), ep(2, 1, **again), ep(3, 0), ep(4, 1, **early)]
    legs = leg_success(rows)  # 1 success; time limit on legs 3 and 1; FOUND at goal 0 (found) and at goal 2 (later)
    assert end_metric_values(legs) == {
        "end_wrong_found_at_found_goal": pytest.approx(0.2),
        "end_wrong_found_at_later_goal": pytest.approx(0.2),
        "end_wrong_found_at_no_goal": 0.0,
        "end_time_limit": pytest.approx(0.4),
    }
    assert sum(end_metric_values(legs).values()) + 1 / 5 == pytest.approx(1.0)
    assert end_metric_values(leg_success([])) == {}  # no episodes, no shares
    assert end_metric_values({"episodes": 4, "legs": []}) == {}  # legs without their ends: unknown, not 0
    with pytest.raises(ValueError, match="unknown episode end 'crashed'"):
        end_metric_values({"episodes": 1, "ends": {"1": {"crashed": 1}}})


def test_compare_pairs_by_episode_and_compares_each_leg_on_the_episodes_both_reached():
    a = [ep(0, 3), ep(1, 3), ep(2, 1), ep(3, 2), ep(4, 0)]
    b = [ep(4, 1), ep(3, 2), ep(2, 0), ep(1, 3), ep(0, 1)]  # another order: paired by id
    res = compare(a, b)
    rows = {r["name"]: r for r in res["rows"]}
    assert res["n"] == 5
    s = rows["success"]  # a: 1 1 0 0 0, b: 0 1 0 0 0 (in a's order)
    assert (s["a"], s["b"], s["only_a"], s["only_b"]) == (0.4, 0.2, 1, 0)
    assert s["diff"] == pytest.approx(-0.2)
    g1 = rows["goal 1"]  # found >= 1: a 1 1 1 1 0, b 1 1 0 1 1
    assert (g1["n"], g1["only_a"], g1["only_b"]) == (5, 1, 1)
    g2 = rows["goal 2 after 1"]  # both found >= 1: episodes 0, 1, 3; found >= 2: a 1 1 1, b 0 1 1
    assert (g2["n"], g2["a"], g2["b"], g2["only_a"], g2["only_b"]) == (3, 1.0, 2 / 3, 1, 0)
    g3 = rows["goal 3 after 2"]  # both found >= 2: episodes 1, 3; found 3: a 1 0, b 1 0
    assert (g3["n"], g3["diff"], g3["p"]) == (2, 0.0, 1.0)
    assert "p" not in rows["progress"]  # not a 0/1 outcome: no McNemar
    assert (rows["FOUND at a found goal"]["diff"], rows["FOUND at a found goal"]["n"]) == (0.0, 5)  # no lapse
    again = dict(end="wrong_found", wrong_goal=0)  # B's episode 2 calls FOUND again at goal 0's object
    lapse = compare(a, [*b[:2], ep(2, 1, **again), *b[3:]])
    row = {r["name"]: r for r in lapse["rows"]}["FOUND at a found goal"]
    assert (row["a"], row["b"], row["only_a"], row["only_b"]) == (0.0, 0.2, 0, 1) and row["diff"] == pytest.approx(0.2)


def test_evaluations_of_other_episodes_are_refused_naming_them():
    with pytest.raises(CompareError, match=r"did not play the same episodes: 1 only in A \(procedural/test/2/test_2\)"):
        pair_rows([ep(0, 1), ep(2, 1)], [ep(0, 1), ep(1, 1)])
    with pytest.raises(CompareError, match="appears more than once"):
        pair_rows([ep(0, 1), ep(0, 1)], [ep(0, 1), ep(1, 1)])


def test_read_evaluation_takes_eval_files_and_records_and_names_a_bad_file(tmp_path):
    rows = [ep(0, 3), ep(1, 0)]
    (tmp_path / "eval.json").write_text(json.dumps({"agent": "x", "episodes": rows}))
    (tmp_path / "rec.json").write_text(
        json.dumps({"format": "multion-record-v1", "job": "j", "eval": {"per_episode": rows}})
    )
    assert read_evaluation(str(tmp_path / "eval.json")) == ("x", rows)
    assert read_evaluation(str(tmp_path / "rec.json")) == ("j", rows)
    (tmp_path / "bad.json").write_text(json.dumps({"summary": {}}))
    with pytest.raises(CompareError, match="bad.json: holds no per-episode results"):
        read_evaluation(str(tmp_path / "bad.json"))
    with pytest.raises(CompareError, match="nope.json: no such file"):
        read_evaluation(str(tmp_path / "nope.json"))


def test_the_compare_command(tmp_path):
    a = [ep(i, 3 if i < 6 else 0) for i in range(10)]
    b = [ep(i, 0) for i in range(10)]
    for name, rows in (("a", a), ("b", b)):
        (tmp_path / f"{name}.json").write_text(json.dumps({"agent": name, "episodes": rows}))
    p = run_multion(
        ["compare", f"evals=[{tmp_path / 'a.json'},{tmp_path / 'b.json'}]", f"out={tmp_path / 'c.md'}"], tmp_path
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert "| success | 60.0 | 0.0 |" in p.stdout and "| 6 | 0 | 0.0312 |" in p.stdout
    assert (tmp_path / "c.md").read_text().startswith("B: b against A: a, paired over 10 episodes")
    p = run_multion(["compare", f"evals=[{tmp_path / 'a.json'}]"], tmp_path)
    assert p.returncode != 0 and "give two or more evaluations" in p.stderr


def test_a_job_record_keeps_the_per_leg_success_of_its_evaluation(tmp_path):
    from multion.experiments.records import read_record, write_record

    rows = [ep(0, 3), ep(1, 2), ep(2, 0)]
    path = write_record(
        str(tmp_path),
        "job",
        config={"eval_split": "test", "tracking": {"name": "none"}},
        result={"status": "FINISHED", "eval": {"summary": {"success": 1 / 3}, "episodes": rows}},
    )
    legs = read_record(path)["eval"]["legs"]
    assert [(g["reached"], g["found"]) for g in legs["legs"]] == [(3, 2), (2, 2), (2, 1)]
    assert legs == json.loads(json.dumps(leg_success(rows)))

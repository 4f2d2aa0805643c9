"""Eval files that say what was played: the check of their config against their episodes, and
the completion of files written before ``multion eval`` recorded the env."""

from __future__ import annotations

import glob
import json
import os

import pytest

from multion.core.files import sha256_of
from multion.experiments.eval_provenance import checkpoint_named, complete, disagreements, main
from multion.pretrained import pretrained_path

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def row(i, found, end, length, split="val"):
    return {
        "episode_id": f"{split}_{i}",
        "success": 1.0 if end == "success" else 0.0,
        "episode_length": float(length),
        "found_log": {"end": end, "found_steps": list(range(1, found + 1)), "wrong_found_goal": None},
    }


def record(num_goals, max_steps, split="val"):
    rows = [row(0, 1, "success", 40), row(1, 0, "time_limit", 150), row(2, 0, "wrong_found_at_no_goal", 9)]
    return {
        "command": "multion eval checkpoint=pretrained:learn_1on dataset.split=val",
        "config": {"task": {"max_steps": max_steps}, "dataset": {"split": split, "num_goals": num_goals}},
        "episodes": rows,
    }


def test_a_config_that_the_episodes_contradict_is_named():
    assert disagreements(record(1, 150)) == []
    assert disagreements(record(3, 150)) == ["successful episodes found [1] goals, dataset.num_goals says 3"]
    assert disagreements(record(1, 500)) == ["episodes that hit the time limit ended before task.max_steps=500"]
    assert disagreements(record(1, 100)) == ["an episode lasted 150 steps, task.max_steps says 100"]
    assert disagreements(record(1, 150, split="test")) == ["episode ids of split(s) ['val'], dataset.split says 'test'"]
    assert disagreements({"episodes": []}) == [
        "the file names no dataset.num_goals",
        "the file names no task.max_steps",
    ]
    assert checkpoint_named(record(1, 150)) == "pretrained:learn_1on"


def test_completion_rebuilds_the_env_from_the_checkpoint_and_keeps_the_episodes(tmp_path):
    old = record(3, None)  # eval.yaml's defaults: 3 goals, and no task block
    old["config"] = {"checkpoint": "x.pt", "seed": 0, "dataset": {"split": "val", "num_episodes": 3, "num_goals": 3}}
    old["summary"] = {"success": 1 / 3}
    new = complete(old, "pretrained:learn_1on", "2026-12-24")
    assert new["dataset"]["num_goals"] == 1 and new["dataset"]["split"] == "val" and new["dataset"]["num_episodes"] == 3
    assert new["config"]["task"]["max_steps"] == 150 and new["config"]["agent"]["name"] == "no_map"
    assert new["config"]["checkpoint"] == "x.pt" and new["config"]["seed"] == 0
    assert new["checkpoint_sha256"] == sha256_of(pretrained_path("learn_1on"))
    assert new["machine"]["cpu"] == "unknown" and "pretrained:learn_1on" in new["provenance_note"]
    assert new["episodes"] == old["episodes"] and new["summary"] == old["summary"]
    assert disagreements(new) == []
    # the command line: rewrite a file, then check it
    path = tmp_path / "eval.json"
    path.write_text(json.dumps(old))
    assert main(["--check", str(path)]) == 1
    assert main(["--complete", f"pretrained:learn_1on={path}", "--check", str(path)]) == 0
    path.write_text(json.dumps(old))  # the checkpoint its command names
    assert main(["--complete", str(path), "--check", str(path)]) == 0
    del old["command"]
    path.write_text(json.dumps(old))
    with pytest.raises(SystemExit, match="names no checkpoint=; give it as CHECKPOINT=FILE"):
        main(["--complete", str(path)])


EVAL_FILES = [
    *glob.glob(os.path.join(ROOT, "docs", "results", "pretrained", "*.json")),
    *glob.glob(os.path.join(ROOT, "docs", "results", "explorers", "*.json")),
    os.path.join(ROOT, "docs", "results", "table2_3on_floors", "explorer.json"),  # its floors predate the fields
]


@pytest.mark.parametrize("path", sorted(EVAL_FILES), ids=lambda p: os.path.relpath(p, ROOT))
def test_every_committed_eval_file_says_what_it_played(path):
    with open(path) as f:
        rec = json.load(f)
    assert disagreements(rec) == []
    assert isinstance(rec["machine"], dict) and rec["machine"].get("cpu")  # what readers of the block expect
    if rec["config"].get("checkpoint"):  # a learned agent's: which weights
        assert len(rec["checkpoint_sha256"]) == 64

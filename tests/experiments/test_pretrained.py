"""The models shipped in ``multion.pretrained``: each file is a weights file that matches its index
entry, ``multion pretrained`` lists them, and one of them plays a few episodes through the CLI."""

from __future__ import annotations

import os

import pytest

from multion.pretrained import models, pretrained_path
from multion.train.checkpoint import load_checkpoint_file
from tests.run_multion import run_multion


def test_every_shipped_model_is_a_small_weights_file_matching_its_entry():
    found = models()
    assert "learn_1on" in found
    for name, entry in found.items():
        path = pretrained_path(name)
        assert os.path.getsize(path) < 10 * 2**20, name  # fp16 weights only: a few MB
        w = load_checkpoint_file(path)
        assert w["weights_only"] and w["agent_name"] == entry["agent"], name
        assert w["env_steps"] == entry["env_steps"], name
        assert sorted(w["config"]["loss"]["aux"]) == sorted(entry["aux_losses"]), name
        for split in ("val", "test"):
            fig = entry[split]
            assert 0 <= fig["success"] <= 1 and fig["episodes"] >= 100, (name, split)
        assert entry["record"].startswith("docs/results/"), name


def test_an_unknown_model_is_named_with_the_known_ones():
    with pytest.raises(ValueError, match=r"pretrained:learn_1 is not a shipped model; did you mean 'learn_1on'\?"):
        pretrained_path("learn_1")


@pytest.mark.slow  # three CLI runs with a model: about 30 s
def test_multion_pretrained_lists_and_a_model_plays_episodes(tmp_path):
    p = run_multion(["pretrained"], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "| pretrained:learn_1on | learn_1on | no_map | direction,distance,observed | 641024 |" in p.stdout
    p = run_multion(
        [
            "eval",
            "checkpoint=pretrained:learn_1on",
            "dataset.num_episodes=2",
            "num_envs=2",
            "progress=false",
            f"out={tmp_path / 'e.json'}",
        ],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert "no_map (pretrained:learn_1on, 641024 steps)" in p.stdout and "| Success |" in p.stdout
    import json

    from multion.core.files import sha256_of
    from multion.pretrained import pretrained_path

    ev = json.loads((tmp_path / "e.json").read_text())  # the shipped file's hash, not the spec's
    assert ev["checkpoint_sha256"] == sha256_of(pretrained_path("learn_1on"))
    p = run_multion(["eval", "checkpoint=pretrained:nosuch", "dataset.num_episodes=2"], tmp_path)
    assert p.returncode != 0 and "pretrained:nosuch is not a shipped model" in p.stderr

"""Linear probes: a linearly decodable label is decoded, a random one is not; the split is by
episode; the command on a tiny checkpoint."""

from __future__ import annotations

import json

import numpy as np

from multion.experiments.probe import confusion, probe
from tests.run_multion import run_multion


def synthetic(n_eps=40, steps=30, hidden=16, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n_eps * steps, hidden))
    observed = (x[:, 0] > 0).astype(np.int64)  # linear in the features
    direction = np.where(observed == 1, (x[:, 1] > 0).astype(np.int64) * 6 + (x[:, 2] > 0), -1)
    distance = np.where(observed == 1, rng.integers(0, 5, len(x)), -1)  # unrelated to the features
    return {
        "features": x,
        "observed": observed,
        "direction": direction,
        "distance": distance,
        "episode": np.repeat(np.arange(n_eps), steps),
    }


def test_decodable_labels_are_decoded_and_noise_is_not():
    res = probe(synthetic(), train_fraction=0.7, seed=0)
    assert res["observed"]["accuracy"] > 0.95 and res["observed"]["baseline"] < 0.6
    assert res["direction"]["accuracy"] > 0.9
    assert res["distance"]["accuracy"] < 0.35  # 5 balanced classes: chance is 0.2
    assert res["observed"]["test_steps"] == round(0.3 * 40) * 30  # 12 whole held-out episodes
    assert res["direction"]["confusion"].shape == (8, 8)  # classes 0, 1, 6, 7 occur: k = max + 1


def test_confusion_by_hand():
    m = confusion(np.array([0, 0, 1, 2, 2]), np.array([0, 1, 1, 2, 0]), 3)
    assert m.tolist() == [[1, 1, 0], [0, 1, 0], [1, 0, 1]]


def test_probe_command_on_a_tiny_checkpoint(tmp_path):
    from multion.train.trainer import Trainer
    from tests.train.test_trainer import tiny_cfg

    res = Trainer(tiny_cfg(tmp_path, total_steps=12)).train()
    p = run_multion(
        [
            "probe",
            f"checkpoints=[{res['checkpoint']}]",
            "num_episodes=4",
            "num_envs=2",
            "progress=false",
            f"out={tmp_path / 'p.png'}",
            f"json_out={tmp_path / 'p.json'}",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert "| observed acc (majority) |" in p.stdout
    data = json.loads((tmp_path / "p.json").read_text())
    assert set(next(iter(data.values()))) == {"observed", "direction", "distance"}
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"

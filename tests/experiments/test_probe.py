"""Linear probes: a linearly decodable label is decoded, a random one is not; the split is by
episode; the command on a tiny checkpoint."""

from __future__ import annotations

import json

import numpy as np

from multion.experiments.probe import L2_GRID, _fit_softmax, confusion, fit_linear_probe, probe, split_theta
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


def test_the_softmax_fit_is_the_optimum_of_its_penalised_loss():
    # torch's autograd of the same objective vanishes at scipy's solution: the analytic gradient
    # (which L-BFGS follows) is right, and the fit converged, from zeros or from a nearby optimum
    import torch

    rng = np.random.default_rng(1)
    x = rng.normal(size=(300, 6))
    y = (x[:, 0] + 0.5 * rng.normal(size=300) > 0).astype(np.int64) + (x[:, 1] > 1)
    for start in (None, _fit_softmax(x, y, 3, l2=1.0)):
        w, b = split_theta(_fit_softmax(x, y, 3, l2=0.1, start=start), 6, 3)
        wt = torch.tensor(w, requires_grad=True)
        bt = torch.tensor(b, requires_grad=True)
        loss = torch.nn.functional.cross_entropy(torch.tensor(x) @ wt + bt, torch.tensor(y)) + 0.05 * (wt * wt).sum()
        loss.backward()
        assert float(wt.grad.abs().max()) < 1e-4 and float(bt.grad.abs().max()) < 1e-4


def test_the_penalty_is_validated_over_episodes_so_memorising_them_does_not_pay():
    # 3 classes in two features; 100 more features mostly constant within an episode (as a GRU
    # state is): a weak penalty fits the 20 training episodes and loses on the 20 others; the
    # penalty chosen by cross-validation over whole episodes is about the best of the grid
    rng = np.random.default_rng(0)
    n_eps, steps, noise = 40, 25, 100
    y = rng.integers(0, 3, n_eps * steps)
    episode = np.repeat(np.arange(n_eps), steps)
    x = np.concatenate(
        [
            ((y == 1).astype(float) - (y == 2) + rng.normal(scale=0.7, size=len(y)))[:, None],
            ((y == 2).astype(float) + rng.normal(scale=0.7, size=len(y)))[:, None],
            np.repeat(rng.normal(size=(n_eps, noise)), steps, axis=0) * 3 + rng.normal(size=(len(y), noise)),
        ],
        axis=1,
    )
    train = episode < 20
    xs = (x - x[train].mean(0)) / x[train].std(0, ddof=1)
    held_out = {
        l2: (_fit_predict(xs, y, train, l2) == y[~train]).mean() for l2 in L2_GRID
    }  # each penalty's held-out accuracy, by hand
    predict, l2 = fit_linear_probe(x[train], y[train], 3, episode[train])
    validated = (predict(x[~train]) == y[~train]).mean()
    assert L2_GRID[0] < l2 < L2_GRID[-1]
    assert validated > held_out[L2_GRID[0]] + 0.05 and validated > max(held_out.values()) - 0.02


def _fit_predict(xs, y, train, l2):
    w, b = split_theta(_fit_softmax(xs[train], y[train], 3, l2), xs.shape[1], 3)
    return (xs[~train] @ w + b).argmax(1)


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

"""Linear probes: a linearly decodable label is decoded, a random one is not; the split is by
episode; the penalty is validated; the command on a tiny checkpoint; a grid's records probed into
files and a table, resumed."""

from __future__ import annotations

import json

import numpy as np
import pytest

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


# -- the probes of a grid's records (``multion probe records=``) -----------------------------------
SETTINGS = {"split": "val", "num_episodes": 4, "num_envs": 2, "train_fraction": 0.5, "seed": 0, "precision": "fp32"}


@pytest.fixture(scope="module")
def grid_records(tmp_path_factory):
    """Four tiny trained jobs (no_map, with and without the three losses, seeds 0 and 1) written as
    a grid's records with their weights, and one record without weights."""
    from multion.experiments.records import write_record
    from multion.train.trainer import Trainer
    from tests.train.test_trainer import tiny_cfg

    root = tmp_path_factory.mktemp("grid")
    rec_dir = root / "records"
    for aux, level in (((), "[]"), (("direction", "distance", "observed"), "[direction,distance,observed]")):
        for seed in (0, 1):
            cfg = tiny_cfg(root / f"{level}-{seed}", aux=aux, seed=seed, total_steps=24)
            res = Trainer(cfg).train()
            factors = {"loss/aux": level, "seed": str(seed)}
            name = f"{'aux' if aux else 'noaux'}-s{seed}"
            write_record(
                str(rec_dir), name, config=cfg, result=res, factors=factors, checkpoint=res["checkpoint"], weights=True
            )
    write_record(str(rec_dir), "no-weights", config=cfg, result=res, factors={"loss/aux": "[]", "seed": "2"})
    return rec_dir


def test_a_grid_of_records_is_probed_into_files_and_a_table_that_a_rerun_reads_back(grid_records, tmp_path):
    from multion.experiments.probe import PROBE_FORMAT, probe_grid, probe_records, read_probe_file

    out = tmp_path / "probes"
    table, path = probe_grid(str(grid_records), str(out), SETTINGS, progress=False)
    files = {f.name for f in out.iterdir()}
    assert files == {f"{n}.{e}" for n in ("aux-s0", "aux-s1", "noaux-s0", "noaux-s1") for e in ("json", "png")} | {
        "table.md"
    }
    probes = {n: read_probe_file(str(out / f"{n}.json")) for n in ("aux-s0", "aux-s1", "noaux-s0", "noaux-s1")}
    for n, p in probes.items():
        assert p["format"] == PROBE_FORMAT and p["job"] == n and p["settings"] == SETTINGS
        assert p["weights"].endswith(f"{n}.weights.pt") and set(p["probes"]) == {"observed", "direction", "distance"}
    rows = [line.split(" | ")[0] for line in table.splitlines() if line.startswith("| [")]
    assert rows == ["| []", *["| [direction,distance,observed]"] * 2]  # the table's two rows, the contrast's one
    assert "| loss/aux | observed acc | observed majority | observed above majority | direction acc |" in table
    assert "2 vs 2" in table
    assert (out / "table.md").read_text().endswith(table + "\n") and path == str(out / "table.md")

    # a rerun probes nothing again: it reads the files back and writes the same table
    before = {n: (out / f"{n}.json").stat().st_mtime_ns for n in probes}
    log = []
    probe_records(str(grid_records), str(out), SETTINGS, log=log.append)
    assert sum("probed already" in m for m in log) == 4 and any("no-weights" in m for m in log)
    assert {n: (out / f"{n}.json").stat().st_mtime_ns for n in probes} == before
    assert probe_grid(str(grid_records), str(out), SETTINGS, progress=False)[0] == table

    # other settings over the same files: refused, naming the file and both settings
    with pytest.raises(
        ValueError, match=r"aux-s0.json was probed with .*'num_episodes': 4.*'num_episodes': 6.*remove the file"
    ):
        probe_records(str(grid_records), str(out), dict(SETTINGS, num_episodes=6), log=log.append)


def test_the_probe_table_by_hand():
    # two loss sets x two seeds of made-up probe files: the means, stds and the Welch contrast
    from multion.experiments.probe import probe_runs, probe_table_markdown

    def probes(obs, direction):
        one = lambda acc: {"accuracy": acc, "baseline": 0.5}
        return {"observed": one(obs), "direction": one(direction), "distance": one(float("nan"))}

    records, files = [], []
    for level, accs in (("[]", [(0.5, 0.2), (0.7, 0.4)]), ("[d]", [(0.9, 0.5), (0.8, 0.7)])):
        for seed, (obs, direction) in enumerate(accs):
            job = f"{level}-s{seed}"
            records.append({"job": job, "factors": {"loss/aux": level, "seed": str(seed)}, "config": {"seed": seed}})
            files.append({"job": job, "probes": probes(obs, direction)})
    table = probe_table_markdown(probe_runs(files, records))
    lines = table.splitlines()
    assert lines[2] == (
        "| [] | 60.0 ± 14.1 | 50.0 ± 0.0 | 10.0 ± 14.1 | 30.0 ± 14.1 | 50.0 ± 0.0 | -20.0 ± 14.1 | n/a | 50.0 ± 0.0 "
        "| n/a | 2 |"
    )
    assert lines[3] == (
        "| [d] | 85.0 ± 7.1 | 50.0 ± 0.0 | 35.0 ± 7.1 | 60.0 ± 14.1 | 50.0 ± 0.0 | 10.0 ± 14.1 | n/a | 50.0 ± 0.0 "
        "| n/a | 2 |"
    )
    # observed: +25 points, se = sqrt(200/2 + 50/2) = 11.18, Welch df = 125^2 / (100^2 + 25^2) = 1.47
    from scipy import stats

    half = stats.t.ppf(0.975, 125**2 / (100**2 + 25**2)) * 125**0.5
    contrast = next(line for line in lines if line.startswith("| [d] | +25.0"))
    assert contrast.startswith(f"| [d] | +25.0 [{25 - half:+.1f}, {25 + half:+.1f}] | +30.0 [")
    # then the same three above the majority (a constant 50 here: the same differences)
    cells = contrast.split(" | ")
    assert cells[3] == cells[6] == "n/a" and cells[1] == cells[4] and cells[2] == cells[5]  # distance: no value


def test_a_folder_without_weights_has_nothing_to_probe(tmp_path):
    from multion.experiments.probe import probe_records
    from multion.experiments.records import write_record

    write_record(str(tmp_path / "r"), "s0", config={"seed": 0}, result={"status": "FINISHED"}, factors={"seed": "0"})
    with pytest.raises(ValueError, match=r"none of its 1 records holds weights .*record_weights=true"):
        probe_records(str(tmp_path / "r"), str(tmp_path / "p"), SETTINGS)


def test_probe_command_takes_checkpoints_or_records_not_both(tmp_path):
    p = run_multion(["probe", "checkpoints=[a.pt]", f"records={tmp_path}"], tmp_path)
    assert p.returncode != 0 and "give checkpoints=[one or more checkpoints] or records=" in p.stderr
    assert "both are given" in p.stderr

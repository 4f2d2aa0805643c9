"""Sweeps through Hydra's submitit launcher: ``hydra/launcher=local`` runs a two-job grid as
submitit processes (the SLURM launcher's code path, on this machine) into a temporary mlflow
store; ``hydra/launcher=slurm`` composes, and turns into the expected sbatch array script,
without a SLURM cluster; every config file is packaged."""

from __future__ import annotations

import configparser
import json
import os
import stat
from pathlib import Path

import pytest
from hydra import compose, initialize_config_module

from tests.experiments.test_sweep import TINY_SWEEP, finished_sweep
from tests.run_multion import run_multion

pytest.importorskip("hydra_plugins.hydra_submitit_launcher")

ROOT = Path(__file__).resolve().parents[2]
SLURM = "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
LOCAL = "hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher"


def _compose_hydra(overrides):
    from multion.cli.main import load_plugins

    load_plugins()
    with initialize_config_module("multion.configs", version_base=None):
        return compose("train", overrides=list(overrides), return_hydra_config=True)


def test_slurm_launcher_composes_with_multions_job_shape():
    c = _compose_hydra(["hydra/launcher=slurm", "ablation=agents_paper"])
    lc = c.hydra.launcher
    assert lc._target_ == SLURM and c.hydra.runtime.choices["hydra/launcher"] == "slurm"
    assert lc.partition is None  # the cluster's default partition
    assert (lc.nodes, lc.tasks_per_node, lc.gpus_per_node, lc.cpus_per_task) == (1, 1, 1, 10)
    assert lc.mem_gb == 32 and lc.timeout_min == 4320 and lc.array_parallelism == 8
    assert lc.max_num_timeout == 3  # a requeued job continues from its checkpoint (sweep_state)
    assert str(lc.submitit_folder) == f"{c.hydra.sweep.dir}/.submitit/%j"
    assert len(c.hydra.sweeper.params) == 8  # the ablation's grid is still there

    mine = _compose_hydra(
        [
            "hydra/launcher=slurm",
            "hydra.launcher.partition=gpu",
            "hydra.launcher.array_parallelism=4",
            "hydra.launcher.timeout_min=60",
            "hydra.launcher.mem_gb=16",
            "+hydra.launcher.additional_parameters={mail-type:END}",
        ]
    ).hydra.launcher
    assert (mine.partition, mine.array_parallelism, mine.timeout_min, mine.mem_gb) == ("gpu", 4, 60, 16)
    assert mine.additional_parameters == {"mail-type": "END"}

    local = _compose_hydra(["hydra/launcher=local"]).hydra.launcher
    assert local._target_ == LOCAL and local.gpus_per_node == 0 and local.timeout_min == 4320


@pytest.mark.parametrize("partition", [None, "a100q"], ids=["default_partition", "named_partition"])
def test_slurm_launcher_writes_the_expected_sbatch_array(tmp_path, monkeypatch, partition):
    """The sbatch script submitit would submit for the 24-job agents_paper grid (a stub ``srun`` on
    PATH: submitit's SLURM executor refuses to build without one), translated as the plugin does."""
    import submitit
    from hydra.utils import instantiate
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
    from omegaconf import OmegaConf
    from submitit.slurm.slurm import _make_sbatch_string

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "srun").write_text("#!/bin/sh\nexit 0\n")
    (bin_dir / "srun").chmod(stat.S_IRWXU)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    over = ["hydra/launcher=slurm", "ablation=agents_paper", f"hydra.sweep.dir={tmp_path / 'sweep'}"]
    if partition:
        over.append(f"hydra.launcher.partition={partition}")
    launcher = instantiate(_compose_hydra(over).hydra.launcher)  # what Hydra builds (resolved params)
    params = dict(launcher.params)
    # as BaseSubmititLauncher.launch does it
    executor = submitit.AutoExecutor(
        cluster="slurm", folder=params.pop("submitit_folder"), slurm_max_num_timeout=params.pop("max_num_timeout")
    )
    base = set(OmegaConf.structured(BaseQueueConf).keys())
    executor.update_parameters(**{k if k in base else f"slurm_{k}": v for k, v in params.items()})
    script = _make_sbatch_string(
        command="python -u -m submitit.core._submit x",
        folder=str(tmp_path / "sweep/.submitit/%j"),
        map_count=24,
        **executor._executor.parameters,
    )
    lines = {ln for ln in script.splitlines() if ln.startswith("#SBATCH")}
    for want in [
        "--array=0-23%8",
        "--gpus-per-node=1",
        "--cpus-per-task=10",
        "--ntasks-per-node=1",
        "--nodes=1",
        "--mem=32GB",
        "--time=4320",
        "--job-name=multion_train",
        "--signal=USR2@120",
    ]:
        assert f"#SBATCH {want}" in lines, (want, script)
    assert (f"#SBATCH --partition={partition}" in lines) if partition else not any("--partition" in ln for ln in lines)


def test_every_config_file_is_packaged():
    """setup.cfg's package_data globs cover every yaml under configs/ (hydra/launcher/*.yaml is 3 deep)."""
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    patterns = [p.strip() for p in cfg["options.package_data"]["multion.configs"].split(",")]
    covered = {p for pattern in patterns for p in (ROOT / "configs").glob(pattern)}
    files = set((ROOT / "configs").rglob("*.yaml"))
    assert ROOT / "configs" / "hydra" / "launcher" / "slurm.yaml" in files
    assert files - covered == set()


@pytest.mark.slow  # two submitit processes: about 1 minute on 2 idle cores
def test_submitit_local_sweep_parent_children_and_table(tmp_path):
    """Two jobs, each in its own submitit process, under the default sweep dir
    (multirun/${now:...}, resolved once in the submitting process and shared with the jobs)."""

    store = tmp_path / "mlruns"
    args = [*TINY_SWEEP, f"tracking.uri={store}", "seed=1,2", "sweep_name=subm", "hydra/launcher=local"]
    p = run_multion(["train", "-m", *args], tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "Submitit 'local' sweep output dir" in p.stdout + p.stderr
    assert "2 of 2 jobs finished" in p.stdout
    (sweep_dir,) = (tmp_path / "multirun").iterdir()

    jobs = json.loads((sweep_dir / "jobs.json").read_text())
    assert [j["status"] for j in jobs] == ["FINISHED", "FINISHED"]
    assert len({j["pid"] for j in jobs}) == 2  # two processes
    results = sorted(sweep_dir.glob(".submitit/*/*_result.pkl"))
    assert len(results) == 2  # submitit ran both
    for job in ("0", "1"):
        assert (sweep_dir / job / "checkpoints" / "latest.pt").is_file()

    parent, children = finished_sweep(store, "subm", 2)
    assert sorted(c["tags"]["factor.seed"] for c in children) == ["1", "2"]
    assert {c["run_id"] for c in children} == {j["run_id"] for j in jobs}
    for c in children:
        assert c["status"] == "FINISHED"
        assert {"eval/success", "eval/progress", "eval/spl", "eval/ppl"} <= set(c["metrics"])

    # the table: the seed is not a factor of a row, so the two seeds make one row over 2 seeds
    p = run_multion(["table", "subm", f"tracking.uri={store}"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "2 finished runs" in p.stdout
    rows = [ln for ln in p.stdout.splitlines() if ln.startswith("| no_map |")]
    assert len(rows) == 1 and rows[0].endswith("| 2 |"), p.stdout

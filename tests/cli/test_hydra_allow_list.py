"""What a user may set under ``hydra.*`` (``multion.cli.hydra_settings.HYDRA_SETTINGS`` / ``HYDRA_CHOICES``),
whichever flag chose the config: an override, a preset under ``--config-dir``, a file chosen with
``--config-path`` / ``--config-name``, a sweep's values.  Refusals go through the real ``multion``
command line (one line naming the key and where it came from, no traceback, nothing run or
emptied); the allowed settings of the docs still compose (``--cfg hydra``)."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import pytest

from multion.cli.main import load_plugins
from multion.cli.overrides import check
from tests.run_multion import run_multion

load_plugins()

VICTIM_TEXT = "this file must keep its content\n"


class _Payload:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _callback(root: Path) -> str:
    return (
        "hydra:\n  callbacks:\n    pwn:\n      _target_: torch.load\n"
        f"      f: {root / 'evil.pt'}\n      weights_only: false\n"
    )


def _indent(text: str, n: int) -> str:
    return "".join(" " * n + line + "\n" for line in text.splitlines())


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


@pytest.fixture(scope="module")
def user(tmp_path_factory):
    """A crafted pickle, a file that must not be emptied, and user config folders: ``cp`` (a primary
    config for ``--config-path``) and ``cd`` (presets and a logging option for ``--config-dir``)."""
    import torch

    root = tmp_path_factory.mktemp("hydra_allow_list")
    torch.save({"x": _Payload(str(root / "RAN"))}, root / "evil.pt")
    (root / "rerun.pickle").write_bytes(pickle.dumps(_Payload(str(root / "RAN"))))
    (root / "victim.txt").write_text(VICTIM_TEXT)
    handler = (
        "handlers:\n  file:\n    class: logging.FileHandler\n"
        f"    filename: {root / 'victim.txt'}\n    mode: w\n"
        "root:\n  handlers: [file]\n"
    )
    glob = "# @package _global_\n"
    _write(root / "cp" / "evil_callback.yaml", _callback(root))
    _write(root / "cd" / "preset" / "callback.yaml", glob + _callback(root))
    preload = f"hydra:\n  job:\n    env_set:\n      LD_PRELOAD: {root}/x.so\n"
    _write(root / "cd" / "preset" / "preload.yaml", glob + preload)
    _write(root / "cd" / "preset" / "logfile.yaml", glob + "hydra:\n  job_logging:\n" + _indent(handler, 4))
    _write(root / "cd" / "hydra" / "job_logging" / "mine.yaml", "version: 1\n" + handler)
    _write(root / "cd" / "preset" / "logchoice.yaml", glob + "defaults:\n  - override /hydra/job_logging: mine\n")
    _write(root / "cd" / "preset" / "setup.yaml", glob + f"hydra:\n  launcher:\n    setup: ['touch {root}/RAN']\n")
    _write(
        root / "cd" / "preset" / "params.yaml",
        glob + f"hydra:\n  sweeper:\n    params:\n      seed: 1,2\n      +hydra.job.env_set.LD_PRELOAD: {root}/x.so\n",
    )
    _write(root / "cd" / "preset" / "forged.yaml", glob + "hydra:\n  overrides:\n    hydra: [hydra.job.chdir=true]\n")
    _write(
        root / "cd" / "preset" / "mine.yaml",
        glob + f"hydra:\n  sweep:\n    dir: {root}/sweeps\n  job:\n    chdir: false\n  output_subdir: .hydra\n",
    )
    return root


REFUSED = [
    # (id, args ({root}: the fixture's folder), the key the line names, where it says it came from)
    (
        "callback in a --config-path/--config-name file",
        ["--config-path", "{root}/cp", "--config-name", "evil_callback"],
        "hydra.callbacks.pwn._target_='torch.load'",
        "cp/evil_callback.yaml",
    ),
    (
        "callback in a -cp/-cn file",
        ["-cp", "{root}/cp", "-cn", "evil_callback"],
        "hydra.callbacks.pwn._target_",
        "cp/evil_callback.yaml",
    ),
    (
        "callback in a --config-dir preset",
        ["--config-dir", "{root}/cd", "preset=callback"],
        "hydra.callbacks.pwn._target_",
        "cd/preset/callback.yaml",
    ),
    (
        "LD_PRELOAD override",
        ["hydra.job.env_set.LD_PRELOAD={root}/x.so"],
        "hydra.job.env_set.LD_PRELOAD",
        "the override 'hydra.job.env_set.LD_PRELOAD=",
    ),
    (
        "LD_PRELOAD in a --config-dir preset",
        ["--config-dir", "{root}/cd", "preset=preload"],
        "hydra.job.env_set.LD_PRELOAD",
        "cd/preset/preload.yaml",
    ),
    (
        "LD_PRELOAD in one value of a sweep",
        ["-m", "preset=none,preload", "--config-dir", "{root}/cd"],
        "hydra.job.env_set.LD_PRELOAD",
        "cd/preset/preload.yaml",
    ),
    (
        "file handler in a --config-dir preset",
        ["--config-dir", "{root}/cd", "preset=logfile"],
        "hydra.job_logging.handlers.file.",
        "cd/preset/logfile.yaml",
    ),
    (
        "file handler by overrides",
        ["hydra.job_logging.handlers.file.filename={root}/victim.txt", "+hydra.job_logging.handlers.file.mode=w"],
        "hydra.job_logging.handlers.file.filename",
        "the override",
    ),
    (
        "logging option of a --config-dir",
        ["--config-dir", "{root}/cd", "preset=logchoice"],
        "hydra/job_logging=mine",
        "cd/preset/logchoice.yaml",
    ),
    (
        "launcher setup lines in a file",
        ["hydra/launcher=slurm", "--config-dir", "{root}/cd", "preset=setup"],
        "hydra.launcher.setup",
        "cd/preset/setup.yaml",
    ),
    ("experimental rerun", ["--experimental-rerun", "{root}/rerun.pickle"], "--experimental-rerun", "unpickle"),
]


@pytest.mark.slow
@pytest.mark.parametrize("name,args,key,source", REFUSED, ids=[c[0] for c in REFUSED])
def test_refused_in_one_line_before_anything_runs(user, tmp_path, name, args, key, source):
    p = run_multion(["train", *(a.format(root=user) for a in args), f"hydra.run.dir={tmp_path}"], tmp_path)
    err = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode != 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert "Traceback" not in p.stderr and "HYDRA_FULL_ERROR" not in p.stderr, p.stderr[-3000:]
    assert len(err) == 1 and err[0].startswith("multion train: "), p.stderr[-3000:]
    assert key in err[0] and source.format(root=user) in err[0], err[0]
    assert not (user / "RAN").exists(), "a user config ran code"
    assert (user / "victim.txt").read_text() == VICTIM_TEXT, "a user config emptied a file"
    assert not list(tmp_path.iterdir()), "the refused command wrote files"


ALLOWED = [
    # (id, args, text the composed hydra config shows)
    ("sweep dir", ["hydra.sweep.dir={tmp}/sweeps"], "dir: {tmp}/sweeps"),
    ("joblib jobs", ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"], "n_jobs: 2"),
    (
        "slurm options",
        [
            "hydra/launcher=slurm",
            "hydra.launcher.partition=gpu",
            "hydra.launcher.setup=[module load cuda]",
            "+hydra.launcher.additional_parameters={{mail-type:END}}",
        ],
        "- module load cuda",
    ),
    ("a --config-dir preset", ["preset=mine", "--config-dir", "{root}/cd"], "dir: {root}/sweeps"),
]


@pytest.mark.slow
@pytest.mark.parametrize("name,args,shown", ALLOWED, ids=[c[0] for c in ALLOWED])
def test_allowed_settings_compose(user, tmp_path, name, args, shown):
    args = [a.format(root=user, tmp=tmp_path) for a in args]
    p = run_multion(["train", f"hydra.run.dir={tmp_path}", *args, "--cfg", "hydra"], tmp_path)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert shown.format(root=user, tmp=tmp_path) in p.stdout, p.stdout[-3000:]


DOCUMENTED = [
    # the sweeps of the docs (docs/experiments.md, docs/scaling_out.md, configs/hydra/launcher/*.yaml)
    ["-m", "ablation=aux_losses", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2"],
    ["-m", "ablation=table2_small", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "hydra.sweep.dir=/tmp/s"],
    ["-m", "ablation=agents_paper", "hydra/launcher=slurm", "hydra.launcher.partition=gpu", "device=auto"],
    ["-m", "ablation=agents", "hydra/launcher=local", "hydra.launcher.timeout_min=60", "hydra.launcher.mem_gb=16"],
    ["hydra/launcher=slurm", "hydra.launcher.gpus_per_node=null", "hydra.launcher.gres=gpu:1"],
    ["hydra/job_logging=disabled", "hydra/hydra_logging=none", "hydra.verbose=true", "hydra.job.chdir=true"],
    ["+hydra.callbacks.mine._target_=multion.experiments.sweep.SweepCallback", "~hydra.callbacks.sweep"],
]


@pytest.mark.parametrize("args", DOCUMENTED, ids=[" ".join(a) for a in DOCUMENTED])
def test_documented_settings_pass(args):
    check("train", args)


def test_packaged_sweeps_pass_the_composed_check(tmp_path):
    """The composed check (a user folder given) finds nothing to refuse in the package's own sweeps."""
    # recipe_1on_c sweeps +recipe_change, table2b_3on +arm (groups they add)
    for ablation in ("aux_losses", "recipe_1on_c", "table2b_3on"):
        check("train", ["--config-dir", str(tmp_path), "-m", f"ablation={ablation}", "hydra/launcher=slurm"])


@pytest.mark.parametrize(
    "args,match",
    [
        (["agent@hydra.job=no_map"], r"may not be placed under hydra\.\* \(@hydra\.job\)"),
        (["hydra={job: {env_set: {A: b}}}"], r"hydra\.job\.env_set\.A='b' \(from the override"),
        (["hydra.output_subdir=."], r"hydra\.output_subdir='\.'.*valid: null or one folder name"),
        (["hydra/launcher=submitit_slurm"], r"hydra/launcher=submitit_slurm .*valid: basic\|joblib\|local\|slurm"),
        (["+hydra.callbacks.x._target_=builtins.exec"], r"hydra\.callbacks\.x\._target_='builtins\.exec'"),
        (["hydra.job.env_copy=[HOME]"], r"hydra\.job\.env_copy=\['HOME'\].*allowed under hydra\.\*: hydra\.run\.dir"),
        (["+hydra.job.env_set.LD_PRELOAD=/x.so"], r"hydra\.job\.env_set\.LD_PRELOAD='/x\.so' \(from the override"),
        (["hydra.output_subdir=/tmp"], r"hydra\.output_subdir='/tmp' \(from the override"),
        (["hydra.launcher._target_=os.system"], r"hydra\.launcher\._target_='os\.system'.*hydra\.launcher\.<n_jobs\|"),
        (["hydra.searchpath=[file:///tmp]"], r"hydra\.searchpath=\['file:///tmp'\] \(from the override"),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else "",
)
def test_refused_overrides(args, match):
    with pytest.raises(ValueError, match=match):
        check("train", args)


@pytest.mark.parametrize(
    "args,match",
    [
        (["-m", "preset=params"], r"hydra\.job\.env_set\.LD_PRELOAD=.*from hydra\.sweeper\.params of .*preset/params"),
        (["preset=forged"], r"hydra\.overrides \(from .*preset/forged\.yaml\) may not be set by a user config"),
        (["preset=setup", "hydra/launcher=slurm"], r"hydra\.launcher\.setup \(from .*setup\.yaml\) is taken from the"),
    ],
    ids=["sweeper params", "forged overrides", "setup lines"],
)
def test_refused_in_user_files(user, args, match):
    with pytest.raises(ValueError, match=match):
        check("train", ["--config-dir", str(user / "cd"), *args])


def test_a_sweep_value_given_on_the_command_line_is_composed_as_its_job(user):
    with pytest.raises(ValueError, match=r"LD_PRELOAD.*from .*preset/preload\.yaml"):
        check("train", ["--config-dir", str(user / "cd"), "-m", "hydra.sweeper.params.preset='none,preload'"])
    check("train", ["--config-dir", str(user / "cd"), "-m", "preset=none,mine"])

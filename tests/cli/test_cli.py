"""The commands as a user runs them: config composition (presets), ``multion train`` tracked in a
temporary mlflow store (what landed there), ``multion eval checkpoint=`` and bad input."""

from __future__ import annotations

import functools
import json

import pytest
from hydra import compose, initialize_config_module

from multion.cli.main import load_plugins
from tests.run_multion import run_multion

load_plugins()

TINY = [
    "scene.min_rooms=2",
    "scene.max_rooms=2",
    "scene.min_area=30",
    "scene.max_area=40",
    "scene.num_train_scenes=2",
    "scene.num_val_scenes=1",
    "renderer.width=64",
    "renderer.height=64",
    "dataset.num_episodes=4",
    "dataset.max_distance=3",
    "task.max_steps=10",
    "agent.hidden_size=32",
    "ppo.num_steps=8",
    "ppo.epochs=1",
    "ppo.num_minibatches=2",
    "num_envs=2",
    "total_steps=32",
    "eval_episodes=3",
    "eval_envs=2",
    "threads=1",
    "progress=false",
    "checkpoint_every=1",
]


def compose_cfg(name: str, overrides):
    with initialize_config_module("multion.configs", version_base=None):
        return compose(name, overrides=list(overrides))


#: ``multion <args>`` in a subprocess, asserted to succeed unless ``ok=False``.
run_cli = functools.partial(run_multion, ok=True)


def test_preset_overrides_the_file_and_the_command_line_overrides_the_preset():
    base = compose_cfg("train", [])
    assert base.num_envs == 16 and base.dataset.num_goals == 1 and base.total_steps == 400_000
    assert base.ppo.max_grad_norm == 0.5 and not base.ppo.linear_decay and base.loss.aux_grad_mode == "separate"
    assert base.loss.aux_clip_every == 8
    paper = compose_cfg("train", ["preset=paper"])
    assert paper.dataset.num_episodes == 1000 and paper.task.max_steps == 2500 and paper.dataset.num_goals == 3
    # the reference's recipe comes with preset=paper for train (configs/recipe/paper.yaml)
    assert paper.ppo.max_grad_norm == 0.2 and paper.ppo.linear_decay and paper.loss.aux_grad_mode == "joint"
    assert paper.ppo.decay_steps == 614_400_000 and not paper.ppo.normalize_advantage and paper.eval_episodes == 1000
    assert paper.renderer.width == 256 and paper.scene.num_train_scenes == 61
    mine = compose_cfg("train", ["preset=paper", "task.max_steps=7"])
    assert mine.task.max_steps == 7
    learn = compose_cfg("train", ["preset=learn_1on"])
    assert learn.num_envs == 16 and learn.ppo.num_steps == 128 and learn.dataset.max_distance == 6.0
    assert learn.total_steps == 640_000  # the measured learning preset (docs/results.md)
    two = compose_cfg("train", ["preset=learn_2on", "agent=proj_neural_map_small"])
    assert two.dataset.num_goals == 2 and two.task.max_steps == 300 and two.scene.max_rooms == 3
    assert two.agent.name == "proj_neural_map" and (two.agent.map_size, two.agent.crop_size) == (32, 25)
    assert two.total_steps == 2_000_000 and not two.stages  # the measured 2-ON preset
    three = compose_cfg("train", ["preset=learn_3on"])
    assert three.dataset.num_goals == 3 and three.task.max_steps == 400
    # a chain: 2-ON for 1.5M env steps, then 3-ON from its weights for 1M (docs/multi_on.md)
    assert [(s.name, s.total_steps, s.get("dataset", {}).get("num_goals")) for s in three.stages] == [
        ("2on", 1_500_000, 2),
        ("3on", 1_000_000, None),
    ]
    assert three.stages[0].task.max_steps == 300
    ev = compose_cfg("eval", ["preset=paper"])
    assert ev.dataset.num_episodes == 1000 and ev.task.max_steps == 2500
    for name, goals, limit in (("learn_1on", 1, 150), ("learn_2on", 2, 300), ("learn_3on", 3, 400)):
        # eval shares the task of a learn preset; its training keys come with train only (recipe/)
        ev = compose_cfg("eval", [f"preset={name}"])
        assert (ev.dataset.num_goals, ev.task.max_steps, ev.scene.max_rooms) == (goals, limit, 3)
        assert "total_steps" not in ev and "ppo" not in ev
        tr = compose_cfg("train", [f"preset={name}"])
        assert (tr.dataset.num_goals, tr.eval_episodes, tr.ppo.num_steps, tr.checkpoint_every) == (goals, 200, 128, 20)


@pytest.mark.slow  # a train and two evals as subprocesses under mlflow: about 40 s
def test_train_then_eval_checkpoint_with_mlflow(tmp_path):
    from multion.train.tracking import metric_history, read_runs, resolve_tracking_uri

    store = tmp_path / "mlruns"
    p = run_cli(
        [
            "train",
            *TINY,
            f"tracking.uri={store}",
            "run_name=cli_test",
            "seed=3",
            f"checkpoint_dir={tmp_path / 'ckpt'}",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
    )
    out = p.stdout
    assert "| random |" in out and "no_map + aux direction,distance,observed" in out
    assert "trained 32 env steps in 2 updates" in out

    runs = read_runs(str(store), "multion")
    assert len(runs) == 1
    run = runs[0]
    assert run["status"] == "FINISHED" and run["run_name"] == "cli_test"
    tags = run["tags"]
    assert tags["agent"] == "no_map" and tags["seed"] == "3" and tags["aux_losses"] == "direction,distance,observed"
    assert "git_commit" in tags
    assert run["params"]["agent.hidden_size"] == "32" and run["params"]["ppo.num_steps"] == "8"
    m = run["metrics"]
    for key in [
        "train/fps",
        "train/lr",
        "loss/policy_loss",
        "loss/value_loss",
        "loss/entropy",
        "aux/direction/loss",
        "aux/direction/accuracy",
        "aux/distance/accuracy",
        "aux/observed/accuracy",
        "eval/success",
        "eval/spl",
        "eval/progress",
        "eval/ppl",
        "eval/end_time_limit",
        "eval/end_wrong_found_at_found_goal",
    ]:
        assert key in m, f"metric {key} missing; logged: {sorted(m)}"
    ends = [v for k, v in m.items() if k.startswith("eval/end_")]  # with Success, every episode once
    assert len(ends) == 4 and sum(ends) + m["eval/success"] == pytest.approx(1.0)
    assert [s for s, _ in metric_history(str(store), run["run_id"], "loss/policy_loss")] == [16, 32]

    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=resolve_tracking_uri(str(store))[0])
    top = {a.path for a in client.list_artifacts(run["run_id"])}
    assert {"config.yaml", "checkpoints", "eval"} <= top
    assert [a.path for a in client.list_artifacts(run["run_id"], "checkpoints")] == ["checkpoints/ckpt_000002.pt"]
    # the final evaluation's report page (multion report of eval.json, no replay), beside it and logged
    assert [a.path for a in client.list_artifacts(run["run_id"], "eval")] == ["eval/eval.json", "eval/report.html"]
    page = (tmp_path / "ckpt" / "report.html").read_text()
    eval_rows = json.loads((tmp_path / "ckpt" / "eval.json").read_text())["episodes"]
    assert "<html" in page.lower() and page.count('<tr class="ep" ') == len(eval_rows) > 0

    ckpt = tmp_path / "ckpt" / "latest.pt"
    out_json = tmp_path / "ev.json"
    p = run_cli(
        [
            "eval",
            f"checkpoint={ckpt}",
            "dataset.num_episodes=3",
            "num_envs=2",
            f"out={out_json}",
            "progress=false",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
    )
    assert "no_map (latest.pt, 32 steps)" in p.stdout and "| Success |" in p.stdout
    data = json.loads(out_json.read_text())
    assert len(data["episodes"]) == 3 and set(data["summary"]) >= {"success", "spl", "progress", "ppl"}

    # resume= alone continues the run with its own config (tiny sizes, store, checkpoint dir);
    # the command line's overrides still apply on top (eval_episodes=0).
    first = tmp_path / "ckpt" / "ckpt_000001.pt"
    p = run_cli(["train", f"resume={first}", "eval_episodes=0", f"hydra.run.dir={tmp_path}"], tmp_path)
    assert "trained 32 env steps in 2 updates" in p.stdout and "| random |" not in p.stdout
    runs = read_runs(str(store), "multion")
    assert len(runs) == 1 and runs[0]["run_id"] == run["run_id"]  # appended to the same run


@pytest.mark.slow  # three tiny training runs: about 40 s
def test_resume_tracks_where_this_command_says_not_where_the_checkpoint_does(tmp_path):
    """A checkpoint that names a tracking server (someone else's, say) is resumed into this command's
    own store, as a new run there, with one line saying so; nothing is sent to the server."""
    import torch

    from multion.train.tracking import read_runs
    from multion.train.trainer import Trainer
    from tests.train.test_trainer import tiny_cfg

    res = Trainer(tiny_cfg(tmp_path / "a", total_steps=12)).train()
    ckpt = torch.load(res["checkpoint"], weights_only=False)
    ckpt["config"]["tracking"] = {"name": "mlflow", "uri": "http://192.0.2.1:5000", "experiment": "theirs"}
    ckpt["run_id"] = "0123456789abcdef0123456789abcdef"
    torch.save(ckpt, tmp_path / "shared.pt")
    store = tmp_path / "mine"
    args = ["train", f"resume={tmp_path / 'shared.pt'}", "progress=false", f"hydra.run.dir={tmp_path}"]
    p = run_cli([*args, "total_steps=24", f"tracking.uri={store}"], tmp_path)
    assert "trained 24 env steps" in p.stdout and "http://192.0.2.1" not in p.stdout
    assert "mlflow run 0123456789abcdef0123456789abcdef of the checkpoint is not in" in p.stdout
    assert len(read_runs(str(store), "theirs")) == 1  # a new run in this command's store (experiment: the checkpoint's)
    p = run_cli([*args, "total_steps=36"], tmp_path)  # no tracking named: this command's default store
    assert "resume: the checkpoint was tracked at http://192.0.2.1:5000; this run is tracked as this command says" in (
        p.stdout
    )
    assert "trained 36 env steps" in p.stdout and len(read_runs(str(tmp_path / "mlruns"), "multion")) == 1


def test_a_resume_writes_into_the_folder_of_its_checkpoint(tmp_path):
    """A copied run folder, resumed, writes into the copy: the original's files are untouched, even
    though the copy's checkpoint names the original's folder; checkpoint_dir= still chooses."""
    import shutil

    from multion.train.trainer import Trainer
    from tests.train.test_trainer import tiny_cfg

    Trainer(tiny_cfg(tmp_path / "base", total_steps=12)).train()
    original = tmp_path / "base" / "ckpt"
    shutil.copytree(original, tmp_path / "copy")
    before = {f.name: f.read_bytes() for f in original.iterdir() if f.is_file()}
    args = ["train", f"resume={tmp_path / 'copy' / 'latest.pt'}", "progress=false", f"hydra.run.dir={tmp_path}"]
    p = run_cli([*args, "total_steps=24"], tmp_path)
    assert "trained 24 env steps" in p.stdout
    assert f"writing into {tmp_path / 'copy'}, its own folder" in p.stdout
    assert f"resume: checkpoints and eval.json go to {tmp_path / 'copy'}" in p.stdout
    assert f"checkpoints -> {tmp_path / 'copy'}" in p.stdout  # the trainer says it before the first update
    assert {f.name: f.read_bytes() for f in original.iterdir() if f.is_file()} == before
    import torch

    assert torch.load(tmp_path / "copy" / "latest.pt", weights_only=False)["env_steps"] == 24
    p = run_cli([*args, "total_steps=36", f"checkpoint_dir={tmp_path / 'elsewhere'}"], tmp_path)
    assert "trained 36 env steps" in p.stdout and (tmp_path / "elsewhere" / "latest.pt").is_file()


def test_a_resumed_chain_stage_writes_into_its_chain_folder(tmp_path, monkeypatch, capsys):
    """A stage's checkpoint, <chain>/<i>-<name>/latest.pt, resumes into <chain> (the chain makes the
    stage folders below it), whatever folder the checkpoint's config names."""
    from multion.cli import train_command

    monkeypatch.setattr(train_command, "overridden_paths", lambda: [])
    chain = tmp_path / "copied_chain"
    stages = [{"name": "1on", "total_steps": 10}, {"total_steps": 20}]
    base = {
        "stages": stages,
        "stage": 1,
        "stage_base": {"checkpoint_dir": "/elsewhere"},
        "checkpoint_dir": "/x/1-stage1",
    }
    train_command._resume_into_its_folder(base, str(chain / "1-stage1" / "latest.pt"))
    assert base["checkpoint_dir"] == str(chain) and base["stage_base"]["checkpoint_dir"] == str(chain)
    assert f"resume: checkpoints and eval.json go to {chain}" in capsys.readouterr().out
    # a stage checkpoint outside its stage folder: that folder is the chain's
    base = {"stages": stages, "stage": 1, "stage_base": {"checkpoint_dir": "/elsewhere"}}
    train_command._resume_into_its_folder(base, str(tmp_path / "loose" / "latest.pt"))
    assert base["stage_base"]["checkpoint_dir"] == str(tmp_path / "loose")


def test_bad_input_is_named(tmp_path):
    p = run_cli(["train", "agent=no_mapp", f"hydra.run.dir={tmp_path}"], tmp_path, ok=False)
    assert p.returncode == 2 and "valid: explorer, follower, no_map, " in p.stderr
    assert "did you mean 'no_map'?" in p.stderr
    p = run_cli(["eval", f"checkpoint={tmp_path / 'nope.pt'}", f"hydra.run.dir={tmp_path}"], tmp_path, ok=False)
    assert p.returncode != 0 and "does not exist" in (p.stdout + p.stderr)
    p = run_cli(["trian"], tmp_path, ok=False)
    assert p.returncode == 2 and "Did you mean 'train'" in p.stderr


def test_episodes_command_writes_a_file_that_eval_reads(tmp_path):
    from multion.sim.episodes.files import load_episodes

    out = tmp_path / "val.json.gz"
    p = run_cli(
        [
            "episodes",
            "scene.min_rooms=2",
            "scene.max_rooms=2",
            "scene.min_area=30",
            "scene.max_area=40",
            "scene.num_val_scenes=1",
            "dataset.num_episodes=3",
            "dataset.num_goals=2",
            "progress=false",
            f"out={out}",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
    )
    assert "3 2-ON episodes of split 'val' on 1 scenes" in p.stdout
    eps = load_episodes(str(out))
    assert len(eps) == 3 and all(e.num_goals == 2 and e.scene_id == "procedural/val/0" for e in eps)
    p = run_cli(
        [
            "eval",
            "agent=follower",
            f"dataset.path={out}",
            "dataset.num_episodes=3",
            "scene.min_rooms=2",
            "scene.max_rooms=2",
            "scene.min_area=30",
            "scene.max_area=40",
            "scene.num_val_scenes=1",
            "progress=false",
            f"out={tmp_path / 'e.json'}",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
    )
    assert "| follower | 100.0 | 100.0 |" in p.stdout
    from multion.core.files import sha256_of

    ev = json.loads((tmp_path / "e.json").read_text())
    assert ev["episodes_sha256"] == sha256_of(str(out)) and "checkpoint_sha256" not in ev  # which episodes


def test_group_options_are_checked_before_composition():
    from multion.cli.overrides import check

    check("train", ["agent=oracle_map", "loss/aux=[],[observed]", "seed=1,2", "ppo.lr=1e-4", "loss/aux=null"])
    with pytest.raises(
        ValueError, match=r"loss/aux='directoin'.*valid: direction, distance, observed.*did you mean 'direction'"
    ):
        check("train", ["-m", "loss/aux=[observed],[directoin]"])
    with pytest.raises(ValueError, match=r"agent='nomap'.*did you mean 'no_map'"):
        check("train", ["agent=no_map,nomap"])
    with pytest.raises(ValueError, match=r"sensors='dept'"):
        check("eval", ["sensors=[rgb,dept]"])
    presets = "learn_1on, learn_2on, learn_2on_large, learn_3on, learn_3on_large, none, paper"
    with pytest.raises(ValueError, match=rf"preset='papr'.*{presets}"):
        check("train", ["preset=papr"])


def test_output_folders_are_made_and_checked_before_the_work(tmp_path):
    from multion.cli.schema import ConfigError, check_outputs

    check_outputs("eval", {"out": str(tmp_path / "a" / "b" / "e.json")})
    check_outputs("table", {"out_dir": str(tmp_path / "tables")})
    assert (tmp_path / "a" / "b").is_dir() and (tmp_path / "tables").is_dir()
    assert sorted(p.name for p in (tmp_path / "a" / "b").iterdir()) == []  # the write check leaves nothing
    with pytest.raises(ConfigError, match=r"out=.*: .* is a folder; give a file path"):
        check_outputs("plot", {"out": str(tmp_path)})
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match=r"strip=.*file/s.png: cannot write in .*file"):
        check_outputs("video", {"out": str(tmp_path / "v.gif"), "strip": str(tmp_path / "file" / "s.png")})


def test_an_out_of_memory_error_names_the_largest_sizes_of_the_command_line():
    """Whatever allocation fails, the one line says it is memory and names the command line's
    largest numeric values (the likely cause), not 'internal error'."""
    from multion.cli.main import describe_error

    err = MemoryError("Unable to allocate 298. GiB for an array with shape (200000, 200000) and data type int64")
    msg, code = describe_error("train", err, ["agent=no_map", "num_envs=4", "renderer.width=900", "ppo.lr=1e-4"])
    assert code == 1 and msg.startswith("out of memory: Unable to allocate 298. GiB")
    assert "the largest sizes on the command line: renderer.width=900, num_envs=4" in msg
    assert "internal error" not in msg and "ppo.lr" not in msg
    assert describe_error("eval", MemoryError(), [])[0].startswith("out of memory: an allocation failed.")

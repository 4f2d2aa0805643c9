"""Fine-tuning (``init_from``), weights files and curricula (``stages``): tiny trainers, exact checks."""

import os

import numpy as np
import pytest
import torch

from multion.train.chain import chain_base, planned_steps, run_chain, stage_configs
from multion.train.checkpoint import load_checkpoint_file
from multion.train.trainer import Trainer
from multion.train.weights_file import export_weights
from tests.train.test_trainer import tiny_cfg


def _params(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny no_map run of 48 steps: its final checkpoint and its weights."""
    tmp = tmp_path_factory.mktemp("src")
    t = Trainer(tiny_cfg(tmp))
    res = t.train()
    return res["checkpoint"], _params(t.agent), _params(t.aux_losses)


def test_init_from_loads_the_weights_only(tmp_path, trained):
    ckpt, model, aux = trained
    t = Trainer(tiny_cfg(tmp_path, init_from=ckpt))
    for k, v in t.agent.state_dict().items():
        assert torch.equal(v, model[k]), k
    for k, v in t.aux_losses.state_dict().items():
        assert torch.equal(v, aux[k]), k
    assert t.init_info == {"source": ckpt, "env_steps": 48, "aux": True}
    assert t.update == 0 and t.env_steps == 0 and not t.optimizer.state  # fresh optimizer and counters
    res = t.train()
    assert res["status"] == "FINISHED" and t.env_steps == 48  # its own schedule, from 0


def test_init_from_with_another_loss_set_keeps_the_agent_and_starts_fresh_heads(tmp_path, trained):
    ckpt, model, _ = trained
    with pytest.warns(
        RuntimeWarning,
        match=r"auxiliary heads \(direction, distance, observed\) are not this "
        r"run's \(direction\): the heads start fresh",
    ):
        t = Trainer(tiny_cfg(tmp_path, aux=("direction",), init_from=ckpt))
    assert all(torch.equal(v, model[k]) for k, v in t.agent.state_dict().items())
    assert t.init_info["aux"] is False


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("agent", {"name": "oracle_map", "hidden_size": 32}, r"holds agent 'no_map'; this run trains 'oracle_map'"),
        ("agent", {"name": "no_map", "hidden_size": 16}, r"do not fit this run's agent \(.* is .* there, .* here\)"),
        (
            "renderer",
            {"name": "open3d", "width": 48, "height": 48},
            r"trained on rgb observations of shape 64x64; this run's are 48x48",
        ),
    ],
)
def test_an_incompatible_init_from_is_refused_naming_both(tmp_path, trained, key, value, message):
    cfg = dict(tiny_cfg(tmp_path, init_from=trained[0]), **{key: value})
    with pytest.raises(ValueError, match=message):
        Trainer(cfg)


def test_a_weights_file_is_fp16_small_and_loads_back_as_the_same_agent(tmp_path, trained):
    ckpt_path, model, _ = trained
    ckpt = load_checkpoint_file(ckpt_path)
    path = export_weights(ckpt, str(tmp_path / "w.pt"), info={"preset": "test"})
    assert os.path.getsize(path) < os.path.getsize(ckpt_path) / 2
    raw = torch.load(path, weights_only=True)
    assert all(v.dtype == torch.float16 for v in raw["model"].values() if v.is_floating_point())
    w = load_checkpoint_file(path)
    assert w["weights_only"] and w["info"] == {"preset": "test"} and w["env_steps"] == 48
    for k, v in model.items():  # fp32 again, equal to the fp16 rounding of the trained weights
        assert w["model"][k].dtype == v.dtype and torch.equal(w["model"][k], v.half().to(v.dtype)), k
    t = Trainer(tiny_cfg(tmp_path, init_from=path))
    assert all(torch.equal(v, w["model"][k]) for k, v in t.agent.state_dict().items())
    with pytest.raises(ValueError, match="is a weights file .* cannot be resumed; start from it with init_from="):
        Trainer(tiny_cfg(tmp_path / "r")).train(resume=path)


STAGES = [
    {"name": "one", "total_steps": 24, "dataset": {"num_goals": 1}},
    {"name": "two", "total_steps": 36, "dataset": {"num_goals": 2}, "task": {"max_steps": 20}},
]


def test_stage_configs_override_the_job_and_rebuild_from_any_stage(tmp_path):
    cfg = tiny_cfg(tmp_path, stages=STAGES, eval_episodes=3)
    a, b = stage_configs(cfg)
    assert (a["dataset"]["num_goals"], a["task"]["max_steps"], a["eval_episodes"], a["stage"]) == (1, 12, 0, 0)
    assert (b["dataset"]["num_goals"], b["task"]["max_steps"], b["eval_episodes"], b["stage"]) == (2, 20, 3, 1)
    assert b["stage_base"] == {
        "dataset.num_goals": 1,
        "task.max_steps": 12,
        "total_steps": 48,
        "init_from": None,
        "checkpoint_dir": cfg["checkpoint_dir"],
        "run_name": None,
    }
    assert stage_configs(b) == [a, b]  # a stage's own config (its checkpoint's) gives back the chain
    assert chain_base(b) == {**cfg, "stages": STAGES, "init_from": None, "run_name": None}
    assert [planned_steps(c) for c in (a, b)] == [24, 36]  # whole updates of 2 envs x 6 steps


@pytest.mark.parametrize(
    "stages, message",
    [
        ([{"name": "x"}], r"stages\[0\] has no total_steps"),
        ([{"total_steps": 12, "agent": {"name": "oracle_map"}}], r"stages\[0\]\.agent cannot be set per stage"),
        ([{"total_steps": 12}, {"total_steps": 12, "init_from": "a.pt"}], r"stages\[1\]\.init_from cannot be set"),
        (
            [{"total_steps": 12, "dataset": {"num_goal": 2}}],
            r"stages\[0\]\.dataset\.num_goal: the job's config has no such key; keys of dataset: .*num_goals",
        ),
        (["2on"], r"stages\[0\]='2on' is invalid: valid: a mapping"),
    ],
)
def test_a_bad_stage_is_refused_naming_it(tmp_path, stages, message):
    with pytest.raises(ValueError, match=message):
        stage_configs(tiny_cfg(tmp_path, stages=stages))


def test_a_chain_trains_each_stage_from_the_last_ones_weights_and_resumes_at_its_stage(tmp_path):
    cfg = tiny_cfg(tmp_path, stages=STAGES, checkpoint_dir=str(tmp_path / "chain"))
    trainer, res = run_chain(cfg)
    assert [(s["name"], s["env_steps"], s["status"]) for s in res["stages"]] == [
        ("one", 24, "FINISHED"),
        ("two", 36, "FINISHED"),
    ]
    one, two = (load_checkpoint_file(str(tmp_path / "chain" / d / "final.pt")) for d in ("0-one", "1-two"))
    assert (one["env_steps"], two["env_steps"]) == (24, 36)  # each stage its own steps and schedule
    assert (one["config"]["dataset"]["num_goals"], two["config"]["dataset"]["num_goals"]) == (1, 2)
    assert two["config"]["init_from"] == str(tmp_path / "chain" / "0-one" / "final.pt")
    latest = load_checkpoint_file(str(tmp_path / "chain" / "latest.pt"))
    assert latest["config"]["stage"] == 1 and latest["env_steps"] == 36
    # the last stage's checkpoint keeps the curve of the whole chain (a resume without mlflow keeps it)
    assert [p["step"] for p in two["curve"]] == [h["step"] for h in res["history"]] == [12, 24, 36, 48, 60]
    assert [(p["from_step"], p["to_step"]) for p in res["parts"]] == [(0, 24), (24, 60)]  # one per stage

    # The same chain stopped after stage 0 and two updates of stage 1, then resumed from latest.pt,
    # ends with the same weights as the run straight through.
    cfg2 = tiny_cfg(tmp_path, stages=STAGES, checkpoint_dir=str(tmp_path / "chain2"))
    first = stage_configs(cfg2)[0]
    t = Trainer(dict(first, checkpoint_dir=str(tmp_path / "chain2" / "0-one")))
    t.latest_dir = str(tmp_path / "chain2")
    t.train()
    import shutil

    shutil.copyfile(t.last_checkpoint, tmp_path / "chain2" / "0-one" / "final.pt")
    second = dict(
        stage_configs(cfg2)[1],
        checkpoint_dir=str(tmp_path / "chain2" / "1-two"),
        init_from=str(tmp_path / "chain2" / "0-one" / "final.pt"),
    )
    t = Trainer(second)
    t.latest_dir = str(tmp_path / "chain2")
    t.train(stop_after_updates=2)  # checkpoint_every=2: written after update 2 of 3
    resumed = load_checkpoint_file(str(tmp_path / "chain2" / "latest.pt"))
    assert resumed["config"]["stage"] == 1 and resumed["env_steps"] == 24
    trainer2, res2 = run_chain(resumed["config"], resume=str(tmp_path / "chain2" / "latest.pt"))
    assert [s["status"] for s in res2["stages"]] == ["FINISHED", "FINISHED"] and trainer2.env_steps == 36
    for k, v in trainer2.agent.state_dict().items():
        assert torch.equal(v, trainer.agent.state_dict()[k]), k


def test_a_chain_logs_one_run_at_the_chains_env_steps(tmp_path):
    uri = str(tmp_path / "mlruns")
    cfg = tiny_cfg(
        tmp_path,
        stages=STAGES,
        checkpoint_dir=str(tmp_path / "chain"),
        tracking={"name": "mlflow", "uri": uri, "experiment": "chain"},
    )
    _, res = run_chain(cfg)
    import mlflow

    from multion.train.tracking import resolve_tracking_uri

    client = mlflow.tracking.MlflowClient(resolve_tracking_uri(uri)[0])
    runs = client.search_runs([client.get_experiment_by_name("chain").experiment_id])
    assert len(runs) == 1 and runs[0].info.run_id == res["run_id"] and runs[0].info.status == "FINISHED"
    steps = [m.step for m in client.get_metric_history(res["run_id"], "train/stage")]
    stage = [m.value for m in client.get_metric_history(res["run_id"], "train/stage")]
    assert steps == [12, 24, 36, 48, 60] and stage == [0, 0, 1, 1, 1]
    assert np.isfinite([m.value for m in client.get_metric_history(res["run_id"], "train/fps")]).all()


@pytest.mark.parametrize(
    "stages, message",
    [
        ("[{total_steps: 5, dataset: {num_goal: 2}}]", r"stages\[0\]: Key 'num_goal' not in 'DatasetConfig'"),
        ("[{total_steps: -5}]", r"stages\[0\]\.total_steps=-5 is invalid; valid: an integer >= 1"),
        ("[{total_steps: 5}, {total_steps: 5, seed: 3}]", r"stages\[1\]\.seed cannot be set per stage"),
    ],
)
def test_the_command_line_check_names_a_bad_stage(stages, message):
    from hydra import compose, initialize_config_module

    from multion.cli.main import load_plugins
    from multion.cli.schema import ConfigError, validate

    load_plugins()
    with initialize_config_module("multion.configs", version_base=None):
        validate("train", compose("train", overrides=["preset=learn_3on"]), [])  # the preset's own chain is valid
        with pytest.raises(ConfigError, match=message):
            validate("train", compose("train", overrides=[f"stages={stages}"]), [])

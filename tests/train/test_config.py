"""The typed training config (``multion.train.config.TrainConfig``): one set of defaults and rules
for the command line and a ``Trainer`` built from a dict, refusals that name the key, and a trainer
that reads attributes rather than ``.get(key, default)``."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest

from multion.train.config import ENV_KEYS, TRAIN_RULES, LossConfig, PPOConfig, TrainConfig


def test_a_dict_becomes_typed_with_the_commands_defaults():
    t = TrainConfig.from_config({"total_steps": 64, "ppo": {"num_steps": 8}, "scene": {"name": "procedural"}})
    assert isinstance(t.ppo, PPOConfig) and t.ppo.num_steps == 8 and t.ppo.epochs == PPOConfig().epochs
    assert isinstance(t.loss, LossConfig) and t.total_steps == 64
    # the defaults are the train command's: the same class is its schema
    assert (t.num_envs, t.eval_envs, t.eval_episodes, t.keep_checkpoints) == (4, 4, 20, 3)
    from multion.agents import NoMapAgentConfig
    from multion.losses import DirectionLossConfig, PpoLossConfig
    from multion.train.tracking.tracker import NullTrackerConfig

    # the plugins' fields are their registered configs, not mappings
    assert t.agent == NoMapAgentConfig() and t.tracking == NullTrackerConfig() and t.loss.rl == PpoLossConfig()
    assert TrainConfig.from_config(t) is t
    t = TrainConfig.from_config({"agent": {"name": "no_map", "hidden_size": 16}, "loss": {"aux": {"direction": {}}}})
    assert t.agent == NoMapAgentConfig(hidden_size=16) and t.loss.aux == {"direction": DirectionLossConfig()}


def test_a_plugin_key_that_does_not_exist_is_named():
    with pytest.raises(Exception, match="hidden_sizee"):
        TrainConfig.from_config({"agent": {"name": "no_map", "hidden_sizee": 16}})
    with pytest.raises(Exception, match="unknown auxiliary loss 'directoin'"):
        TrainConfig.from_config({"loss": {"aux": {"directoin": {}}}})


def test_the_command_schema_is_the_typed_config_and_the_worlds_keys():
    from multion.cli.schema import COMMAND_RULES, EnvSchema, TrainCommandConfig

    names = {f.name for f in dataclasses.fields(TrainCommandConfig)}
    assert names == {f.name for f in dataclasses.fields(TrainConfig)} | {f.name for f in dataclasses.fields(EnvSchema)}
    assert set(ENV_KEYS) <= {f.name for f in dataclasses.fields(EnvSchema)}
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig) if f.default is not dataclasses.MISSING}
    for f in dataclasses.fields(TrainCommandConfig):
        if f.name in defaults and f.name != "num_envs":
            assert f.default == defaults[f.name], f.name
    assert all(rule in COMMAND_RULES["train"] for rule in TRAIN_RULES)  # stated once, in train/


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"keep_checkpoints": 0}, r"keep_checkpoints=0 is invalid; valid: null or an integer >= 1"),
        ({"ppo": {"gamma": 1.5}}, r"ppo.gamma=1.5 is invalid; valid: a number in \(0, 1\]"),
        ({"eval_split": "dev"}, r"eval_split='dev' is invalid; valid: one of train, val, test"),
        ({"precision": "fp16"}, r"precision='fp16' is invalid; valid: auto, fp32, bf16"),
        ({"totl_steps": 5}, r"unknown key\(s\) \['totl_steps'\] in the train config; valid keys: .*'total_steps'"),
        ({"ppo": {"epoch": 2}}, r"unknown key\(s\) \['epoch'\] in ppo"),
    ],
)
def test_bad_keys_and_values_are_named(bad, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig.from_config(bad)


def test_the_trainer_reads_attributes_not_dict_keys():
    """No ``c.get(...)`` / ``self.c.get(...)`` and no ``c[...]`` read in ``multion/train/trainer.py``:
    the composed dict ``c`` only goes to the env builder and into checkpoints."""
    src = Path(__file__).resolve().parents[2] / "multion" / "train" / "trainer.py"
    tree = ast.parse(src.read_text(encoding="utf-8"))

    def is_c(node):
        return (isinstance(node, ast.Name) and node.id == "c") or (
            isinstance(node, ast.Attribute) and node.attr == "c" and isinstance(node.value, ast.Name)
        )

    reads = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get":
            if is_c(node.func.value):
                reads.append(node.lineno)
        if isinstance(node, ast.Subscript) and is_c(node.value) and isinstance(node.ctx, ast.Load):
            reads.append(node.lineno)
    assert reads == [], f"dict-style config reads at lines {reads}"


# -- one front door: a field a Trainer cannot honour is refused, not ignored -------------------
def test_a_trainer_refuses_a_chain_and_the_fields_it_does_not_act_on(tmp_path):
    from multion.train.trainer import CALLER_FIELDS, Trainer, check_honoured
    from tests.train.test_trainer import tiny_cfg

    with pytest.raises(ValueError, match=r"stages: a Trainer trains one stage, and this config is a chain of 2"):
        Trainer(tiny_cfg(tmp_path, stages=[{"total_steps": 12}, {"total_steps": 12}]))
    for name, value in (("record_dir", str(tmp_path)), ("record_weights", True), ("sweep_name", "grid")):
        with pytest.raises(ValueError, match=rf"{name}=.*: a Trainer does not act on it \(.*\); leave it unset here"):
            Trainer(tiny_cfg(tmp_path, **{name: value}))
        check_honoured(TrainConfig.from_config({name: value}), handled=tuple(CALLER_FIELDS))  # the CLI acts on it
    # a stage of a chain (run_chain builds it) carries the chain's stages: it is one stage
    check_honoured(TrainConfig.from_config({"stages": [{"total_steps": 12}], "stage": 0}))


def test_resume_in_the_config_resumes(tmp_path):
    from multion.train.checkpoint import load_checkpoint_file
    from multion.train.trainer import Trainer
    from tests.train.test_trainer import tiny_cfg

    first = Trainer(tiny_cfg(tmp_path, total_steps=12, checkpoint_dir=str(tmp_path / "a"))).train()["checkpoint"]
    again = Trainer(tiny_cfg(tmp_path, total_steps=24, checkpoint_dir=str(tmp_path / "a"), resume=first))
    result = again.train()  # no resume= argument: the config's
    assert again.update == 2 and load_checkpoint_file(result["checkpoint"])["step_base"] == [0, 0]
    assert [h["step"] for h in result["history"]] == [24]  # only the update after the resume ran here

"""The README's plugin examples (examples/*.py) are complete: they register, train through the
CLI with MULTION_PLUGINS, and the README shows them verbatim."""

from __future__ import annotations

from pathlib import Path

from tests.cli.test_cli import TINY as CLI_TINY
from tests.run_multion import run_multion

ROOT = Path(__file__).resolve().parents[1]
OVERRIDE = {
    "scene.num_train_scenes": 1,
    "dataset.num_episodes": 2,
    "agent.hidden_size": 16,
    "ppo.num_steps": 4,
    "ppo.num_minibatches": 1,
    "total_steps": 8,
    "eval_episodes": 0,
    "tracking": "none",
}
EXAMPLES = ROOT / "examples"

# the CLI tests' tiny experiment, smaller still, untracked
TINY = [o for o in CLI_TINY if o.split("=")[0] not in OVERRIDE] + [f"{k}={v}" for k, v in OVERRIDE.items()]


def test_readme_shows_the_examples_verbatim():
    readme = (ROOT / "README.md").read_text()
    for name in ["heading_loss.py", "pose_agent.py"]:
        assert (EXAMPLES / name).read_text().strip() in readme, f"README does not show examples/{name} as it is"


def test_plugins_train_through_the_cli(tmp_path):
    p = run_multion(
        [
            "train",
            *TINY,
            "agent=no_map_pose",
            "loss/aux=[direction,heading]",
            f"checkpoint_dir={tmp_path / 'ck'}",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
        ok=True,
        timeout=600,
        env={"PYTHONPATH": str(EXAMPLES), "MULTION_PLUGINS": "heading_loss,pose_agent"},
    )
    assert "trained 8 env steps in 1 updates" in p.stdout
    import torch

    ck = torch.load(tmp_path / "ck" / "latest.pt", weights_only=False)
    assert ck["agent_name"] == "no_map_pose"
    assert any(k.startswith("heading.head") for k in ck["aux"]) and any(k.startswith("pose.") for k in ck["model"])


def test_plugins_doc_shows_the_contract_examples_verbatim():
    doc = (ROOT / "docs" / "plugins.md").read_text()
    for name in ["frame_stack_agent.py", "inverse_dynamics_loss.py"]:
        assert (EXAMPLES / name).read_text().strip() in doc, f"docs/plugins.md does not show examples/{name} as it is"


def test_a_bare_policy_agent_and_an_action_conditioned_loss_train_and_evaluate(tmp_path):
    """The agent inherits nothing of the built-ins (its state "history" is (B, K, E), envs on dim 0,
    cut into 2 minibatches of 1 env), the loss reads actions and episode starts."""
    plugins = {"PYTHONPATH": str(EXAMPLES), "MULTION_PLUGINS": "frame_stack_agent,inverse_dynamics_loss"}
    small = [o for o in TINY if not o.startswith(("ppo.num_minibatches", "agent.hidden_size"))]
    p = run_multion(
        [
            "train",
            *small,
            "agent=frame_stack",
            "agent.frames=3",
            "ppo.num_minibatches=2",
            "loss/aux=[inverse_dynamics,observed]",
            f"checkpoint_dir={tmp_path / 'ck'}",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
        ok=True,
        timeout=600,
        env=plugins,
    )
    assert "trained 8 env steps in 1 updates" in p.stdout
    import torch

    ck = torch.load(tmp_path / "ck" / "latest.pt", weights_only=False)
    assert ck["agent_name"] == "frame_stack" and tuple(ck["storage"]["initial_state"]["history"].shape) == (2, 3, 64)
    assert any(k.startswith("inverse_dynamics.head") for k in ck["aux"])
    e = run_multion(
        [
            "eval",
            f"checkpoint={tmp_path / 'ck' / 'latest.pt'}",
            "dataset.num_episodes=2",
            "num_envs=1",
            "progress=false",
            f"out={tmp_path / 'e.json'}",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
        ok=True,
        timeout=600,
        env=plugins,
    )
    assert "| frame_stack" in e.stdout
    import json

    played = json.loads((tmp_path / "e.json").read_text())
    assert played["config"]["agent"]["name"] == "frame_stack" and len(played["episodes"]) == 2


def test_unknown_plugin_module_is_named(tmp_path):
    p = run_multion(["train", "--cfg", "job"], tmp_path, timeout=300, env={"MULTION_PLUGINS": "no_such_plugin_module"})
    assert p.returncode != 0 and "no_such_plugin_module" in (p.stdout + p.stderr)

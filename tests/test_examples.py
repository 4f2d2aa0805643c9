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


def evaluate_latest(tmp_path, plugins):
    """``multion eval`` of ``tmp_path/ck/latest.pt`` on 2 episodes: (its stdout, its eval file)."""
    import json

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
    return e.stdout, json.loads((tmp_path / "e.json").read_text())


def test_plugins_doc_shows_the_contract_examples_verbatim():
    doc = (ROOT / "docs" / "plugins.md").read_text()
    for name in ["frame_stack_agent.py", "inverse_dynamics_loss.py", "grid_world_simulator.py"]:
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
    out, played = evaluate_latest(tmp_path, plugins)
    assert "| frame_stack" in out
    assert played["config"]["agent"]["name"] == "frame_stack" and len(played["episodes"]) == 2


def test_a_simulator_that_is_not_the_built_in_one_trains_and_evaluates(tmp_path):
    """The grid world (its own motion and renderer, no subclass of Simulator) under the Multi-ON
    task: the follower solves its episodes, an agent trains and is evaluated in it."""
    plugins = {"PYTHONPATH": str(EXAMPLES), "MULTION_PLUGINS": "grid_world_simulator"}
    follower = run_multion(
        [
            "eval",
            "agent=follower",
            "simulator=grid_world",
            "dataset.num_episodes=3",
            "num_envs=1",
            "progress=false",
            f"out={tmp_path / 'follower.json'}",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
        ok=True,
        timeout=600,
        env=plugins,
    )
    assert "| follower | 100.0 |" in follower.stdout, follower.stdout
    p = run_multion(
        ["train", *TINY, "simulator=grid_world", f"checkpoint_dir={tmp_path / 'ck'}", f"hydra.run.dir={tmp_path}"],
        tmp_path,
        ok=True,
        timeout=600,
        env=plugins,
    )
    assert "trained 8 env steps in 1 updates" in p.stdout
    _, played = evaluate_latest(tmp_path, plugins)
    assert played["config"]["simulator"]["name"] == "grid_world" and len(played["episodes"]) == 2


def test_unknown_plugin_module_is_named(tmp_path):
    p = run_multion(["train", "--cfg", "job"], tmp_path, timeout=300, env={"MULTION_PLUGINS": "no_such_plugin_module"})
    assert p.returncode != 0 and "no_such_plugin_module" in (p.stdout + p.stderr)


def test_the_grid_worlds_renderer_sees_a_wall_and_a_goal_where_they_are():
    """By hand: a 5 x 5 m room of 5 cm cells centred on multiples of 5 cm, its border blocked; the
    agent at its centre looks along -z at the wall 2.475 m away (the blocked row 0 ends at
    z = 0.025; rays step 1 cm, so the first blocked sample is at 2.48 m); a goal cylinder
    1 m in front of it is seen at 1 m minus its radius, in its class, in the middle columns."""
    import importlib.util

    import numpy as np

    from multion.sim.navigation import NavGrid, NavigationConfig
    from multion.sim.scene import GOAL_COLORS_U8, GOAL_RADIUS, GoalObject
    from multion.sim.simulator import SIMULATORS

    if "grid_world" not in SIMULATORS:
        spec = importlib.util.spec_from_file_location("grid_world_example", EXAMPLES / "grid_world_simulator.py")
        spec.loader.exec_module(importlib.util.module_from_spec(spec))
    cls = SIMULATORS.get("grid_world")
    nav = np.ones((100, 100), bool)
    nav[0, :] = nav[-1, :] = nav[:, 0] = nav[:, -1] = False
    grid = NavGrid(nav, origin=(0.0, 0.0), cell_size=0.05, floor_height=0.0, scene_id="test/room")
    sim = cls.build(
        [None],
        2,
        navigation=NavigationConfig(),
        renderer=None,
        sensors={},
        navgrids=[grid],
        oracle=None,
        cfg=SIMULATORS.make_config("grid_world", {"ray_step": 0.01}),
    )
    for env in range(2):
        sim.set_agent(env, 0, [2.5, 0.0, 2.5], 0.0)
    sim.set_objects(1, [GoalObject(3, [2.5, 0.0, 1.5])])
    out = sim.render()
    mid = slice(31, 33)  # the two columns either side of the optical axis
    wall = out.depth[0, 20, mid]  # a row above the horizon: the wall
    assert np.allclose(wall, 2.48 * np.cos(0.5 / (32 / np.tan(np.radians(79.0) / 2))), atol=1e-5), wall
    seen = out.depth[1, 32, mid]  # the horizon row: the cylinder
    assert np.allclose(seen, 1.0 - GOAL_RADIUS, atol=0.005), seen
    assert (out.class_id[1, 32, mid] == 3).all() and (out.object_index[1, 32, mid] == 0).all()
    assert (out.rgb[1, 32, 32] == GOAL_COLORS_U8[3]).all() and (out.class_id[0] == -1).all()
    assert sim.last_rgb() is out.rgb
    collided = sim.step([1, 1])  # forward: 0.25 m along -z, free
    assert not collided.any() and np.allclose(sim.positions[:, 2], 2.25)

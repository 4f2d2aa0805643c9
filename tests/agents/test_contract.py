"""The agent contract (``multion.agents.policy``): every built-in agent and the bare-``Policy``
example pass ``check_policy``; each way of breaking it is named; a class that leaves a part out is
refused when it is registered or built; an agent that computes in fp32 only is never told bf16."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch import nn

from multion.agents import AGENTS
from multion.agents.build import build_agent
from multion.agents.policy import Policy, PolicyOutput, StateSpec, check_policy
from multion.core.registry import RegistryError

ROOT = Path(__file__).resolve().parents[2]


def obs_space(size: int = 64) -> spaces.Dict:
    """One env's observations, bounded so that samples are what a sensor could give."""
    return spaces.Dict(
        {
            "rgb": spaces.Box(0, 255, (size, size, 3), np.uint8),
            "depth": spaces.Box(0.0, 1.0, (size, size, 1), np.float32),
            "target_class": spaces.Box(0, 5, (1,), np.int64),
            "previous_action": spaces.Box(0, 4, (1,), np.int64),
            "gps": spaces.Box(-5.0, 5.0, (2,), np.float32),
            "compass": spaces.Box(-3.14, 3.14, (1,), np.float32),
            "oracle_map": spaces.Box(0, 2, (50, 50, 2), np.uint8),  # occupancy and object codes
            "oracle_ego_map": spaces.Box(0, 2, (50, 50, 1), np.uint8),
        }
    )


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(f"multion_example_{name}", ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # registers it (once per test session: the registry is global)
    return module


@pytest.fixture(scope="module")
def frame_stack():
    if "frame_stack" not in AGENTS:
        load_example("frame_stack_agent")
    return AGENTS.get("frame_stack")


@pytest.mark.parametrize("name", ["no_map", "proj_neural_map", "oracle_map", "oracle_ego_map"])
def test_every_built_in_agent_keeps_the_contract(name):
    torch.manual_seed(0)
    agent = build_agent({"name": name, "hidden_size": 32}, obs_space())
    check_policy(agent, obs_space())
    assert agent.feature_size == 32 and set(agent.state_spec()) == set(agent.initial_state(2))


def test_the_bare_policy_example_keeps_the_contract(frame_stack):
    torch.manual_seed(0)
    agent = build_agent({"name": "frame_stack", "hidden_size": 24, "frames": 3}, obs_space())
    assert isinstance(agent, frame_stack) and not hasattr(agent, "gru")
    check_policy(agent, obs_space(), steps=5)
    assert agent.state_spec() == {"history": StateSpec(batch_dim=0)}
    assert agent.supported_precisions == ("fp32",) and agent.gru_impl == "none"


# -- agents that break it, each named ----------------------------------------------------------
class Stacked(Policy):
    """A (B, 16) "history" whose layout is declared by ``dim``; ``reset`` says if a start clears it."""

    def __init__(self, dim: int = 0, reset: bool = True, leak: bool = False):
        super().__init__()
        self.dim, self.reset, self.leak = dim, reset, leak
        self.feature_size = 16
        self.enc = nn.Linear(2, 16)
        self.actor, self.critic = nn.Linear(16, 4), nn.Linear(16, 1)

    def initial_state(self, batch_size, device=torch.device("cpu")):
        return {"history": torch.zeros(batch_size, 16, device=device)}

    def state_spec(self):
        return {"history": StateSpec(batch_dim=self.dim)}

    def forward(self, obs, state, episode_start):
        h, feats = state["history"], []
        x = self.enc(obs["gps"].float())
        for t in range(episode_start.shape[0]):
            if self.reset:
                h = h * (~episode_start[t]).float()[:, None]
            h = 0.5 * h + x[t] if not self.leak else h + x[t] * (t + 1)
            feats.append(h)
        f = torch.stack(feats)
        if self.leak and f.shape[0] > 1:
            f = f * 1.5  # a sequence computes something else than its steps
        return PolicyOutput(self.actor(f), self.critic(f).squeeze(-1), f, {"history": h})


def test_a_state_declared_on_the_wrong_dim_is_named():
    with pytest.raises(ValueError, match=r"state 'history' has shape \(3, 16\) for 3 envs .* batch_dim=1 alone"):
        check_policy(Stacked(dim=1), obs_space())
    check_policy(Stacked(dim=0), obs_space())


def test_a_state_an_episode_start_does_not_reset_is_named():
    with pytest.raises(
        ValueError, match=r"an episode start does not reset the state it declares reset='zeros' \(history\)"
    ):
        check_policy(Stacked(reset=False), obs_space())


def test_a_sequence_that_differs_from_its_steps_is_named():
    with pytest.raises(ValueError, match="forward over a sequence differs from stepping it one step at a time"):
        check_policy(Stacked(leak=True), obs_space())


def test_a_class_that_leaves_a_part_out_is_refused_when_registered():
    class NoSpec(Policy):
        def initial_state(self, batch_size, device=torch.device("cpu")):
            return {}

        def forward(self, obs, state, episode_start):
            raise AssertionError

    with pytest.raises(
        RegistryError, match=r"agent 'test_no_spec': .*NoSpec is refused: it does not implement state_spec\(\)"
    ):
        AGENTS.register("test_no_spec")(NoSpec)

    class NotAPolicy(nn.Module):
        learned = True

    with pytest.raises(RegistryError, match="a learned agent must subclass multion.agents.policy.Policy"):
        AGENTS.register("test_not_a_policy")(NotAPolicy)
    assert "test_no_spec" not in AGENTS and "test_not_a_policy" not in AGENTS


def test_an_agent_without_feature_size_is_refused_when_built():
    from dataclasses import dataclass

    @dataclass
    class Cfg:
        name: str = "test_featureless"

    @AGENTS.register("test_featureless", Cfg)
    class Featureless(Stacked):
        def __init__(self, cfg, observation_space, seed=None, camera=None):
            super().__init__()
            del self.feature_size

    try:
        with pytest.raises(ValueError, match=r"agent 'test_featureless': feature_size is None; set self.feature_size"):
            build_agent({"name": "test_featureless"}, obs_space())
    finally:
        AGENTS._classes.pop("test_featureless")
        AGENTS._configs.pop("test_featureless")


def test_an_fp32_agent_is_never_told_bf16(monkeypatch):
    from multion.core.precision import precision_for

    monkeypatch.setenv("MULTION_CPU_BF16", "1")  # a machine where auto is bf16
    cpu = torch.device("cpu")
    assert precision_for("auto", cpu, ("fp32", "bf16"), "agent 'no_map'").name == "bf16"
    assert precision_for("auto", cpu, ("fp32",), "agent 'frame_stack'").name == "fp32"
    with pytest.raises(
        ValueError, match=r"precision=bf16: agent 'frame_stack' computes in fp32 only; use precision=fp32 or auto"
    ):
        precision_for("bf16", cpu, ("fp32",), "agent 'frame_stack'")


# -- every kind refuses a class that leaves its required part out ---------------------------------
def test_every_kind_refuses_a_class_without_its_required_part():
    from multion.losses.base import AUX_LOSSES, RL_LOSSES, AuxLoss, RLLoss
    from multion.metrics.base import METRICS, Metric
    from multion.sim.render.base import RENDERERS, Renderer
    from multion.sim.scene import SCENE_SOURCES, SceneSource
    from multion.sim.sensors import SENSORS, Sensor
    from multion.sim.simulator import SIMULATORS, SimulatorBase

    cases = [
        (AUX_LOSSES, AuxLoss, "forward()"),
        (RL_LOSSES, RLLoss, "forward()"),
        (METRICS, Metric, "compute()"),
        (RENDERERS, Renderer, "render()"),
        (SCENE_SOURCES, SceneSource, "scene_ids(), load()"),
        (SENSORS, Sensor, "observation_space(), get()"),
        (SIMULATORS, SimulatorBase, "does not implement "),
    ]
    for registry, base, names in cases:
        empty = type(f"Empty{base.__name__}", (base,), {})
        with pytest.raises(RegistryError) as e:
            registry.register("test_empty_plugin")(empty)
        text = str(e.value)
        assert "\n" not in text and f"{registry.kind} 'test_empty_plugin': " in text and names in text, text
        assert "is refused: it does not implement" in text, text
        assert "test_empty_plugin" not in registry

"""Simulators are plugins: ``simulator=<name>`` picks a registered class (docs/plugins.md: "Add a simulator")."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from multion.core.registry import RegistryError
from multion.sim.envs.env import make_vector_env
from multion.sim.simulator import SIMULATORS, BatchedSimulatorConfig, Simulator

SMALL = {
    "scene": {
        "name": "procedural",
        "min_rooms": 2,
        "max_rooms": 2,
        "min_area": 30,
        "max_area": 40,
        "num_train_scenes": 1,
    },
    "dataset": {"num_episodes": 2, "max_distance": 3.0},
    "renderer": {"name": "auto", "width": 16, "height": 16},
}


@dataclass
class CountingSimulatorConfig:
    name: str = "counting"
    max_objects: int = 8
    """Goal-object slots per env."""


@SIMULATORS.register("counting", CountingSimulatorConfig)
class CountingSimulator(Simulator):
    """The batched simulator, counting its renders (a plugin in a few lines)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.renders = 0

    def render(self):
        self.renders += 1
        return super().render()


def test_the_default_is_the_batched_simulator_with_its_typed_config():
    env = make_vector_env(SMALL, num_envs=2, split="train")
    assert type(env.sim) is Simulator and isinstance(env.cfg.simulator, BatchedSimulatorConfig)


def test_a_registered_simulator_is_picked_by_name_and_gets_its_own_config():
    env = make_vector_env({**SMALL, "simulator": {"name": "counting", "max_objects": 3}}, num_envs=2, split="train")
    assert isinstance(env.sim, CountingSimulator)
    assert env.sim.cfg == CountingSimulatorConfig(max_objects=3)
    assert env.sim.object_classes.shape == (2, 3)
    env.reset(seed=0)
    n = env.sim.renders
    env.step(np.array([1, 2]))
    assert env.sim.renders > n


def test_an_unknown_simulator_or_key_is_refused_with_the_known_names():
    with pytest.raises(RegistryError, match="batched"):
        make_vector_env({**SMALL, "simulator": {"name": "batchd"}}, num_envs=1, split="train")
    with pytest.raises(RegistryError, match="max_objects"):
        make_vector_env({**SMALL, "simulator": {"name": "batched", "max_object": 3}}, num_envs=1, split="train")


def test_a_simulator_must_implement_the_interface():
    """SimulatorBase is abstract: a plugin that leaves out a method the task calls is refused when
    it is built, naming the method."""
    import pytest

    from multion.sim.simulator import SimulatorBase

    class Half(SimulatorBase):
        def step(self, actions):
            return None

    with pytest.raises(TypeError, match="abstract method.*observe"):
        Half()

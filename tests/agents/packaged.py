"""An agent built from one of the package's agent configs (``configs/agent/<name>.yaml``), for the
tests of those configs."""

from __future__ import annotations

import functools

from hydra import compose, initialize_config_module

from multion.agents import AGENTS
from multion.core.registry import config_to_dict


@functools.lru_cache(maxsize=None)
def composed_agent(config: str) -> dict:
    """``agent=<config>``'s composed agent config (composed once per config: each composition takes
    seconds)."""
    from multion.cli.main import load_plugins

    load_plugins()  # the schema's config groups (tracking, ...) in hydra's ConfigStore
    with initialize_config_module("multion.configs", version_base=None):
        return config_to_dict(compose("train", overrides=[f"agent={config}"]).agent)


def packaged_agent(config: str, obs_shapes, **overrides):
    """The agent of ``agent=<config>`` with a hidden size of 32 and ``overrides``, seed 0."""
    values = {**composed_agent(config), "hidden_size": 32, **overrides}
    return AGENTS.get(values["name"])(AGENTS.make_config(values["name"], values), obs_shapes=obs_shapes, seed=0)

"""The agent registry. Learned agents (torch modules) and non-learned reference agents both
register here under one snake_case name, picked by ``agent=<name>`` in a config."""

from __future__ import annotations

from multion.agents.policy import agent_class_problem
from multion.core.registry import Registry

AGENTS: Registry = Registry("agent", group="agent", contract=agent_class_problem)
"""Learned agents subclass ``multion.agents.policy.Policy`` and implement its contract; reference
agents have ``act`` and ``reset`` (``agent_class_problem``): anything else is refused here."""

"""multion.agents: the agent registry and the agents (learned and reference)."""

from multion.agents.base import AGENTS

__all__ = ["AGENTS"]

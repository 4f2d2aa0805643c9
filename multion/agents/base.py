"""The agent registry. Learned agents (torch modules) and non-learned reference agents both
register here under one snake_case name, picked by ``agent=<name>`` in a config."""

from __future__ import annotations

from multion.core.registry import Registry

AGENTS: Registry = Registry("agent", group="agent")

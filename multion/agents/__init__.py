"""multion.agents: the agent registry and the agents (learned and reference).

Importing the package registers every agent: ``random`` and ``follower`` (non-learned,
``reference``), and the learned ``no_map``, ``oracle_map``, ``oracle_ego_map`` and
``proj_neural_map`` (``Policy`` subclasses built on ``nets.RecurrentActorCritic``).

May import ``multion.core`` and ``multion.sim`` types; never ``multion.train``,
``multion.experiments`` or ``multion.cli``.
"""

from multion.agents import base, explorer, no_map, oracle_map, policy, proj_neural_map, reference  # noqa: F401  (registration)
from multion.agents.base import AGENTS
from multion.agents.nets import RecurrentActorCritic, check_sensors
from multion.agents.no_map import NoMapAgent, NoMapAgentConfig
from multion.agents.oracle_map import (
    OracleEgoMapAgent,
    OracleEgoMapAgentConfig,
    OracleMapAgent,
    OracleMapAgentConfig,
)
from multion.agents.policy import Policy, PolicyOutput
from multion.agents.proj_neural_map import ProjNeuralMapAgent, ProjNeuralMapAgentConfig

__all__ = [
    "AGENTS",
    "NoMapAgent",
    "NoMapAgentConfig",
    "OracleEgoMapAgent",
    "OracleEgoMapAgentConfig",
    "OracleMapAgent",
    "OracleMapAgentConfig",
    "Policy",
    "PolicyOutput",
    "ProjNeuralMapAgent",
    "ProjNeuralMapAgentConfig",
    "RecurrentActorCritic",
    "check_sensors",
]

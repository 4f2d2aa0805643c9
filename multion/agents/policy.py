"""The interface every learned agent implements (a recurrent actor-critic ``torch.nn.Module``).

Observations arrive as a dict of tensors with leading dims (T, B): T time steps of B envs (the
rollout uses T = 1, the PPO update replays whole env sequences).  The recurrent state is a dict
of tensors with the batch on dim 0 for everything except GRU hidden states ``(layers, B, H)``;
``episode_start[t, b]`` zeroes env b's state (GRU hidden *and* any map) before step t is
processed, so nothing leaks from one episode into the next.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Dict, Tuple

import torch
from torch import nn

State = Dict[str, torch.Tensor]


@dataclass
class PolicyOutput:
    """Per-step outputs over (T, B)."""

    logits: torch.Tensor
    """(T, B, A) action logits."""
    value: torch.Tensor
    """(T, B) state values."""
    features: torch.Tensor
    """(T, B, H) GRU outputs (what the auxiliary heads read)."""
    state: State
    """Recurrent state after the last step."""


class Policy(nn.Module):
    """Base of the learned agents.

    Subclasses set ``required_sensors`` (checked when the experiment is built) and implement
    ``initial_state`` and ``forward``.
    """

    required_sensors: ClassVar[Tuple[str, ...]] = ()
    learned: ClassVar[bool] = True
    hidden_size: int

    def initial_state(self, batch_size: int, device: torch.device = torch.device("cpu")) -> State:
        """Zero recurrent state for ``batch_size`` envs."""
        raise NotImplementedError

    def forward(self, obs: Dict[str, torch.Tensor], state: State, episode_start: torch.Tensor) -> PolicyOutput:
        """Run T steps for B envs; ``episode_start`` is a (T, B) bool tensor."""
        raise NotImplementedError

    @torch.inference_mode()
    def act(
        self, obs: Dict[str, torch.Tensor], state: State, episode_start: torch.Tensor, deterministic: bool = False
    ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, State]:
        """One step for B envs (obs without the T dim): (actions, log_probs, values, new_state).

        Runs in ``torch.inference_mode``: its outputs are inference tensors, which may be read,
        copied and cloned (the rollout storage clones the state it keeps), not saved for a backward."""
        out = self.forward({k: v.unsqueeze(0) for k, v in obs.items()}, state, episode_start.unsqueeze(0))
        dist = torch.distributions.Categorical(logits=out.logits[0])
        actions = out.logits[0].argmax(-1) if deterministic else dist.sample()
        return actions, dist.log_prob(actions), out.value[0], out.state

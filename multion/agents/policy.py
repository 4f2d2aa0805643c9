"""The contract of every learned agent (a recurrent actor-critic ``torch.nn.Module``).

Observations arrive as a dict of tensors with leading dims (T, B): T time steps of B envs (the
rollout uses T = 1, the PPO update replays whole env sequences).  The recurrent state is a dict of
tensors whose layout the agent declares (``state_spec``: each tensor's batch dim and what an
episode start does to it); nothing is inferred from a tensor's name.  ``episode_start[t, b]``
resets env b's state before step t is processed, so nothing leaks from one episode into the next.

What the framework calls on an agent, and nothing else (``Policy``): ``initial_state``,
``state_spec``, ``forward`` (and ``act``, built on it), ``set_precision``, ``set_gru_impl``,
``feature_size`` and ``required_sensors``.  ``check_policy`` runs an agent through that contract
on a small batch (the built-in agents and the examples pass it in the suite).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Dict, Mapping, Optional, Tuple

import numpy as np
import torch
from torch import nn

from multion.core.precision import precision_for

State = Dict[str, torch.Tensor]

#: What an episode start does to a state tensor: ``zeros``: env b's slice is zero before the step
#: (GRU hidden states, maps); ``none``: the agent's forward keeps it (a step counter it resets itself).
STATE_RESETS = ("zeros", "none")


@dataclass(frozen=True)
class StateSpec:
    """The layout of one recurrent state tensor."""

    batch_dim: int = 0
    """The dim that holds the B envs (1 for a GRU hidden state (layers, B, H))."""
    reset: str = "zeros"
    """What an episode start does to env b's slice (``STATE_RESETS``)."""

    def __post_init__(self) -> None:
        if self.batch_dim < 0:
            raise ValueError(f"StateSpec.batch_dim must be >= 0, got {self.batch_dim}")
        if self.reset not in STATE_RESETS:
            raise ValueError(f"StateSpec.reset={self.reset!r} is invalid: valid: {', '.join(STATE_RESETS)}")


def batch_dims(spec: Mapping[str, Any]) -> Dict[str, int]:
    """``{key: batch dim}`` of a state spec (``StateSpec`` values, or plain ints)."""
    return {k: int(v.batch_dim if isinstance(v, StateSpec) else v) for k, v in spec.items()}


@dataclass
class PolicyOutput:
    """Per-step outputs over (T, B)."""

    logits: torch.Tensor
    """(T, B, A) action logits."""
    value: torch.Tensor
    """(T, B) state values."""
    features: torch.Tensor
    """(T, B, F) features, F = the agent's ``feature_size`` (what the auxiliary heads read: the
    GRU outputs of the built-in agents)."""
    state: State
    """Recurrent state after the last step."""


class Policy(nn.Module):
    """The base of the learned agents: everything the framework calls on one.

    A subclass sets ``required_sensors`` (checked when the experiment is built) and
    ``feature_size`` (in ``__init__``: the size of ``PolicyOutput.features``, which the auxiliary
    heads read), and implements ``initial_state``, ``state_spec`` and ``forward``; one that leaves
    a method out is refused when it is registered (``AGENTS``), one without ``feature_size`` when it
    is built.  ``set_precision`` and ``set_gru_impl`` have defaults: an agent that does not override
    them computes in fp32 (``supported_precisions``) and has no GRU implementation to choose.
    """

    required_sensors: ClassVar[Tuple[str, ...]] = ()
    learned: ClassVar[bool] = True
    supported_precisions: ClassVar[Tuple[str, ...]] = ("fp32",)
    """The precisions ``set_precision`` honours (``multion.core.precision``)."""
    feature_size: int
    precision_in_use: str = "fp32"
    """The precision the framework set (``precision_for`` of the config's, then ``set_precision``):
    what records and eval files report."""
    gru_impl: str = "none"
    """How the PPO update runs a GRU over a sequence (``set_gru_impl``); ``none``: no GRU."""

    def initial_state(self, batch_size: int, device: torch.device = torch.device("cpu")) -> State:
        """Zero recurrent state for ``batch_size`` envs (every key of ``state_spec``)."""
        raise NotImplementedError

    def state_spec(self) -> Dict[str, StateSpec]:
        """The layout of each tensor ``initial_state`` returns, by key."""
        raise NotImplementedError

    def forward(self, obs: Dict[str, torch.Tensor], state: State, episode_start: torch.Tensor) -> PolicyOutput:
        """Run T steps for B envs; ``episode_start`` is a (T, B) bool tensor."""
        raise NotImplementedError

    def set_precision(self, precision: Any) -> "Policy":
        """Compute in ``precision`` (a ``multion.core.precision.Precision``); the default computes in
        fp32 whatever it is told (``supported_precisions`` says so to the trainer)."""
        return self

    def set_gru_impl(self, impl: str) -> None:
        """How the PPO update runs the agent's GRU (``multion.agents.gru.GRU_IMPLS``); the default:
        no GRU, nothing to choose."""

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


def apply_precision(agent: Any, name: str, device: torch.device, who: str) -> Any:
    """Tell ``agent`` the precision it computes in for the config value ``name`` (``precision_for``
    of its ``supported_precisions``), and record it as its ``precision_in_use``; returns the
    resolved ``multion.core.precision.Precision``."""
    chosen = precision_for(name, device, tuple(agent.supported_precisions), who)
    agent.set_precision(chosen)
    agent.precision_in_use = chosen.name
    return chosen


# -- the contract, checked -------------------------------------------------------------------------
#: What a learned agent must implement itself (``Policy``'s versions raise NotImplementedError).
POLICY_METHODS = ("initial_state", "state_spec", "forward")


def agent_class_problem(cls: type) -> Optional[str]:
    """What a registered agent class lacks (``None``: nothing): a learned agent subclasses
    ``Policy`` and implements ``POLICY_METHODS``; a reference agent has ``act`` and ``reset``."""
    if not getattr(cls, "learned", False):
        missing = [m for m in ("act", "reset") if not callable(getattr(cls, m, None))]
        return f"a non-learned agent needs {', '.join(missing)}(...)" if missing else None
    if not issubclass(cls, Policy):
        return "a learned agent must subclass multion.agents.policy.Policy (or set learned = False)"
    missing = [m for m in POLICY_METHODS if getattr(cls, m) is getattr(Policy, m)]
    if missing:
        return f"it does not implement {', '.join(f'{m}()' for m in missing)} (Policy's contract)"
    return None


def check_feature_size(agent: Any, name: str) -> None:
    """Refuse an agent instance without a positive int ``feature_size``, naming it."""
    size = getattr(agent, "feature_size", None)
    if not isinstance(size, int) or isinstance(size, bool) or size < 1:
        raise ValueError(
            f"agent {name!r}: feature_size is {size!r}; set self.feature_size in __init__ to the size of "
            "PolicyOutput.features (what the auxiliary heads read)"
        )


def _sample_obs(space: Any, steps: int, envs: int, seed: int) -> Dict[str, torch.Tensor]:
    space.seed(seed)
    per_step = [[space.sample() for _ in range(envs)] for _ in range(steps)]
    return {k: torch.as_tensor(np.stack([np.stack([o[k] for o in row]) for row in per_step])) for k in space.spaces}


def _scrambled(state: State, seed: int) -> State:
    g = torch.Generator().manual_seed(seed)
    out = {}
    for k, v in state.items():
        if v.is_floating_point():
            noise = torch.randn(v.shape, generator=g)
        else:
            noise = torch.randint(1, 5, v.shape, generator=g)
        out[k] = noise.to(device=v.device, dtype=v.dtype)
    return out


def check_policy(agent: Policy, observation_space: Any, steps: int = 3, envs: int = 3, seed: int = 0) -> None:
    """Run ``agent`` through its contract on random observations of ``observation_space`` (a
    gymnasium ``Dict``) and raise ``ValueError`` naming the first part that does not hold:

    - ``feature_size`` is set; ``state_spec()`` and ``initial_state()`` name the same keys, and each
      tensor holds the envs on its declared batch dim (and only there: built for ``envs`` and
      ``envs + 2`` envs, its shapes differ on that dim alone);
    - ``forward`` gives logits (T, B, A), values (T, B), features (T, B, feature_size) and a state
      of the initial state's keys and shapes;
    - an episode start resets every ``reset="zeros"`` tensor: from any state, a first step gives
      what it gives from the initial state;
    - a sequence gives what stepping one step at a time gives (the PPO update replays sequences of
      what was acted step by step).
    """
    name = getattr(type(agent), "registry_name", type(agent).__name__)

    def fail(what: str) -> ValueError:
        return ValueError(f"agent {name!r} breaks the Policy contract: {what}")

    check_feature_size(agent, name)
    spec = agent.state_spec()
    if not isinstance(spec, Mapping) or not all(isinstance(v, StateSpec) for v in spec.values()):
        raise fail(f"state_spec() must return {{key: StateSpec}}, got {spec!r}")
    small, large = agent.initial_state(envs), agent.initial_state(envs + 2)
    if set(small) != set(spec):
        raise fail(f"initial_state() holds {sorted(small)}, state_spec() declares {sorted(spec)}")
    for k, v in small.items():
        d = spec[k].batch_dim
        w = large[k]
        differ = [i for i in range(v.dim()) if v.shape[i] != w.shape[i]] if v.dim() == w.dim() else None
        if differ != [d]:
            raise fail(
                f"state {k!r} has shape {tuple(v.shape)} for {envs} envs and {tuple(w.shape)} for {envs + 2}: "
                f"its envs are not on the declared batch_dim={d} alone"
            )
    was_training = agent.training
    agent.eval()
    try:
        with torch.no_grad():
            obs = _sample_obs(observation_space, steps, envs, seed)
            starts = torch.zeros(steps, envs, dtype=torch.bool)
            starts[0] = True
            out = agent(obs, small, starts)
            T, B = steps, envs
            if out.logits.dim() != 3 or tuple(out.logits.shape[:2]) != (T, B):
                raise fail(f"forward's logits have shape {tuple(out.logits.shape)}, want ({T}, {B}, actions)")
            if tuple(out.value.shape) != (T, B):
                raise fail(f"forward's value has shape {tuple(out.value.shape)}, want ({T}, {B})")
            if tuple(out.features.shape) != (T, B, agent.feature_size):
                raise fail(
                    f"forward's features have shape {tuple(out.features.shape)}, want ({T}, {B}, "
                    f"feature_size={agent.feature_size})"
                )
            bad = {k: tuple(v.shape) for k, v in out.state.items() if k not in small or v.shape != small[k].shape}
            if set(out.state) != set(small) or bad:
                raise fail(f"forward's state {sorted(out.state)} {bad or ''} differs from initial_state()'s layout")
            scrambled = {**small, **{k: v for k, v in _scrambled(small, seed).items() if spec[k].reset == "zeros"}}
            again = agent(obs, scrambled, starts)
            if not torch.allclose(again.logits, out.logits, atol=1e-5) or not torch.allclose(
                again.value, out.value, atol=1e-5
            ):
                resets = [k for k in spec if spec[k].reset == "zeros"]
                raise fail(
                    f"an episode start does not reset the state it declares reset='zeros' ({', '.join(resets)}): "
                    "the first step's output depends on the state before it"
                )
            state, logits = small, []
            for t in range(T):
                step = agent({k: v[t : t + 1] for k, v in obs.items()}, state, starts[t : t + 1])
                state = step.state
                logits.append(step.logits)
            if not torch.allclose(torch.cat(logits), out.logits, atol=1e-4):
                raise fail("forward over a sequence differs from stepping it one step at a time")
    finally:
        agent.train(was_training)

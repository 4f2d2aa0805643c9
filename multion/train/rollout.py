"""Rollout storage, GAE and the linear schedules of the PPO loop.

GAE is Schulman et al. 2016 ("High-Dimensional Continuous Control Using Generalized Advantage
Estimation"); the recurrent minibatches follow habitat-lab / DD-PPO: each minibatch holds WHOLE
env sequences (all T steps of a subset of envs, in order, with each env's recurrent state at
the start of the rollout), so the policy replays them exactly as they were acted.

Time layout: ``obs[t]`` is what the agent saw before acting ``actions[t]``; ``rewards[t]`` and
``dones[t]`` are the outcome of that action; ``obs[T]`` (and ``values[T]``, the bootstrap
value) belong to the first step of the next rollout.  ``episode_start[t]`` marks ``obs[t]`` as
the first observation of an episode (the policy then zeroes the env's state before step t);
with auto-resetting envs ``episode_start[t + 1] == dones[t]``.

Recurrent state and its batch dimension: the agent declares each state tensor's layout
(``Policy.state_spec``: ``{key: StateSpec(batch_dim=...)}``, e.g. 1 for a GRU hidden state
``(layers, B, H)``, 0 for a map ``(B, C, M, M)``); the storage is given that spec and indexes each
tensor on its declared dim.  Nothing is inferred from a key's name: a state tensor without a
declared layout is refused, and the storage checks that the declared dim has size ``num_envs``.
"""

from __future__ import annotations

from typing import Dict, Iterator, Mapping, Optional, Tuple, Union

import numpy as np
import torch
from gymnasium import spaces

from multion.agents.policy import PolicyOutput, batch_dims
from multion.core.memory import available_memory, format_bytes
from multion.losses.base import LossBatch

Array = Union[np.ndarray, torch.Tensor]
State = Dict[str, torch.Tensor]

ADV_EPS = 1e-5
"""Added to the std when normalising advantages (habitat's EPS_PPO)."""


# -- schedules and GAE --------------------------------------------------------------------------
def linear_decay(initial: float, step: float, total_steps: float) -> float:
    """``initial * (1 - step / total_steps)`` (habitat's linear lr / clip decay), floored at 0."""
    if total_steps <= 0:
        raise ValueError(f"total_steps must be > 0, got {total_steps}")
    return float(initial) * max(0.0, 1.0 - float(step) / float(total_steps))


def gae(rewards: Array, values: Array, dones: Array, gamma: float, lam: float) -> Tuple[Array, Array]:
    """Generalised advantage estimation over a rollout (numpy or torch in, the same out).

    Args:
        rewards: (T, N) rewards of the T actions.
        values: (T + 1, N) value estimates; ``values[T]`` bootstraps the last step.
        dones: (T, N) the episode ended at step t: no bootstrap from ``values[t + 1]`` and no
            advantage flows back across the boundary.
        gamma, lam: discount and GAE lambda.

    Returns:
        ``(advantages, returns)``, both (T, N), with ``returns = advantages + values[:T]``.
    """
    T = rewards.shape[0]
    if values.shape[0] != T + 1 or dones.shape[0] != T:
        raise ValueError(
            f"gae needs rewards (T, N), values (T + 1, N), dones (T, N); got {tuple(rewards.shape)}, "
            f"{tuple(values.shape)}, {tuple(dones.shape)}"
        )
    if isinstance(values, torch.Tensor):
        rewards = torch.as_tensor(rewards, dtype=values.dtype, device=values.device)
        not_done = 1.0 - torch.as_tensor(dones, device=values.device).to(values.dtype)
        advantages = torch.zeros_like(rewards)
        last = torch.zeros_like(values[0])
    else:
        values = np.asarray(values, dtype=np.result_type(values, np.float32))
        rewards = np.asarray(rewards, dtype=values.dtype)
        not_done = 1.0 - np.asarray(dones).astype(values.dtype)
        advantages = np.zeros_like(rewards)
        last = np.zeros_like(values[0])
    for t in reversed(range(T)):
        delta = rewards[t] + gamma * values[t + 1] * not_done[t] - values[t]
        last = delta + gamma * lam * not_done[t] * last
        advantages[t] = last
    return advantages, advantages + values[:T]


def add_truncation_bootstrap(rewards: Array, truncated: Array, final_values: Array, gamma: float) -> Array:
    """``rewards + gamma * final_values`` where ``truncated``, ``rewards`` elsewhere (numpy or torch).

    The standard correction for time-limit cuts (Pardo et al. 2018, "Time Limits in Reinforcement
    Learning"): a step whose episode was cut by the time limit (truncated, not terminated) keeps
    ``dones = True`` for ``gae`` (nothing flows across the reset), and its reward-to-go gets the
    discounted value of the observation it ended in.  All arrays have one shape ((N,) for one
    step, (T, N) for a rollout); ``final_values`` is read only where ``truncated``.
    """
    if isinstance(rewards, torch.Tensor):
        fv = torch.as_tensor(final_values, device=rewards.device).to(rewards.dtype)
        cut = torch.as_tensor(truncated, device=rewards.device).bool()
        return torch.where(cut, rewards + gamma * fv, rewards)
    rewards = np.asarray(rewards)
    return np.where(np.asarray(truncated, bool), rewards + gamma * np.asarray(final_values, rewards.dtype), rewards)


# -- recurrent state helpers ----------------------------------------------------------------
def state_batch_dim(key: str, batch_dims: Mapping[str, int]) -> int:
    """The dim holding the envs in state tensor ``key``, as its agent declared it (``batch_dims``:
    ``{key: dim}``, from ``multion.agents.policy.batch_dims(agent.state_spec())``)."""
    if key not in batch_dims:
        raise ValueError(
            f"state {key!r} has no declared layout (declared: {', '.join(sorted(batch_dims)) or 'none'}); "
            "the agent's state_spec() must name every tensor its initial_state() returns"
        )
    return int(batch_dims[key])


def select_state(state: Mapping[str, torch.Tensor], envs: torch.Tensor, batch_dims: Mapping[str, int]) -> State:
    """The state of the envs ``envs`` (an index tensor), each entry indexed on its batch dim."""
    return {k: v.index_select(state_batch_dim(k, batch_dims), envs.to(v.device)) for k, v in state.items()}


def _torch_dtype(np_dtype) -> torch.dtype:
    return torch.from_numpy(np.zeros(0, dtype=np_dtype)).dtype


def _as_tensor(x) -> torch.Tensor:
    """A tensor view of ``x`` (``torch.from_numpy`` shares memory; ``copy_`` does the rest)."""
    if isinstance(x, torch.Tensor):
        return x
    arr = np.asarray(x)
    if not arr.flags.writeable or arr.dtype == object:  # from_numpy warns on read-only arrays
        arr = np.array(arr)
    return torch.from_numpy(arr)


def rollout_nbytes(num_steps: int, num_envs: int, observation_space: spaces.Dict) -> int:
    """Bytes of the buffers of a ``RolloutStorage(num_steps, num_envs, observation_space, ...)``
    once ``compute`` has run (its recurrent state aside): the observations (T + 1, N) of every
    space's shape and dtype; actions (int64), log-probs, rewards, advantages, returns (float32) and
    dones (bool) of (T, N); values (float32) and episode starts (bool) of (T + 1, N)."""
    T, N = int(num_steps), int(num_envs)
    obs = sum(int(np.prod(s.shape)) * np.dtype(s.dtype).itemsize for s in observation_space.spaces.values())
    return (T + 1) * N * (obs + 4 + 1) + T * N * (8 + 4 + 4 + 4 + 4 + 1)


#: Share of the available memory the rollout's buffers may take (the rest: the update's activations,
#: the envs, the network).
ROLLOUT_MEMORY_SHARE = 0.5


def check_rollout_fits(
    num_steps: int, num_envs: int, observation_space: spaces.Dict, device: str, available: Optional[int] = None
) -> None:
    """Refuse, before anything is allocated, a rollout whose buffers need more than
    ``ROLLOUT_MEMORY_SHARE`` of ``device``'s available memory (``available`` bytes, measured when
    None; unknown memory passes), naming ``ppo.num_steps`` and the largest value that fits."""
    have = available_memory(str(device)) if available is None else int(available)
    need = rollout_nbytes(num_steps, num_envs, observation_space)
    if have is None or need <= ROLLOUT_MEMORY_SHARE * have:
        return
    per_step = rollout_nbytes(2, num_envs, observation_space) - rollout_nbytes(1, num_envs, observation_space)
    fits = int((ROLLOUT_MEMORY_SHARE * have - rollout_nbytes(0, num_envs, observation_space)) // per_step)
    raise ValueError(
        f"ppo.num_steps={num_steps} with num_envs={num_envs}: the rollout's buffers need {format_bytes(need)} "
        f"({format_bytes(per_step)} per step of all envs), more than {ROLLOUT_MEMORY_SHARE:.0%} of the "
        f"{format_bytes(have)} of {device} memory available; ppo.num_steps <= {max(fits, 0)} fits"
    )


class RolloutStorage:
    """Fixed-size buffers of one rollout of T steps of N envs, on ``device``.

    Args:
        num_steps: T, steps per env per rollout.
        num_envs: N.
        observation_space: the env's ``gymnasium.spaces.Dict`` (per-env spaces); each key gets
            a buffer (T + 1, N, *shape) of the space's dtype (uint8 images stay uint8).
        state: the policy's ``initial_state(num_envs)``; cloned, it is the state at t = 0.
        state_spec: the policy's ``state_spec()`` (``{key: StateSpec}``, or ``{key: batch dim}``):
            where each state tensor holds its envs.
        device: where the buffers live.

    Buffers: ``obs[k]`` (T+1, N, ...), ``actions`` (T, N) long, ``log_probs`` (T, N),
    ``values`` (T+1, N), ``rewards`` (T, N), ``dones`` (T, N) bool, ``episode_start``
    (T+1, N) bool, ``advantages`` and ``returns`` (T, N) after ``compute``, ``initial_state``.
    """

    def __init__(
        self,
        num_steps: int,
        num_envs: int,
        observation_space: spaces.Dict,
        state: Mapping[str, torch.Tensor],
        state_spec: Mapping[str, object],
        device: Union[str, torch.device] = "cpu",
    ):
        if num_steps < 1 or num_envs < 1:
            raise ValueError(f"num_steps and num_envs must be >= 1, got {num_steps} and {num_envs}")
        self.num_steps, self.num_envs = int(num_steps), int(num_envs)
        self.stats_fn = None
        """Optional ``f(advantages) -> (mean, std)`` for their normalisation (default: this rollout's)."""
        self.device = torch.device(device)
        self.batch_dims = batch_dims(state_spec)
        """``{state key: the dim holding the envs}``, from ``state_spec``."""
        T, N, dev = self.num_steps, self.num_envs, self.device
        self.obs: Dict[str, torch.Tensor] = {}
        for key, space in observation_space.spaces.items():
            if space.dtype is None:
                raise TypeError(f"observation {key!r}: space {space} has no dtype to store")
            self.obs[key] = torch.zeros((T + 1, N, *space.shape), dtype=_torch_dtype(space.dtype), device=dev)
        self.actions = torch.zeros(T, N, dtype=torch.long, device=dev)
        self.log_probs = torch.zeros(T, N, device=dev)
        self.values = torch.zeros(T + 1, N, device=dev)
        self.rewards = torch.zeros(T, N, device=dev)
        self.dones = torch.zeros(T, N, dtype=torch.bool, device=dev)
        self.episode_start = torch.ones(T + 1, N, dtype=torch.bool, device=dev)
        self.advantages: Optional[torch.Tensor] = None
        self.returns: Optional[torch.Tensor] = None
        self.initial_state: State = {}
        self._set_state(state)

    # -- filling ------------------------------------------------------------------------------
    def _set_state(self, state: Mapping[str, torch.Tensor]) -> None:
        new = {}
        for k, v in state.items():
            dim = state_batch_dim(k, self.batch_dims)
            if v.dim() <= dim or v.shape[dim] != self.num_envs:
                raise ValueError(
                    f"state {k!r} of shape {tuple(v.shape)} should hold {self.num_envs} envs on dim {dim}, "
                    "the batch_dim its agent's state_spec() declares"
                )
            new[k] = v.detach().to(self.device).clone()
        self.initial_state = new

    def _put(self, buf: torch.Tensor, t: int, x) -> None:
        src = _as_tensor(x)
        buf[t].copy_(src.reshape(buf[t].shape) if src.numel() == buf[t].numel() else src)

    def set_first(self, obs: Mapping[str, Array], episode_start: Optional[Array] = None) -> None:
        """Store the first observation (``obs[0]``); ``episode_start`` defaults to all True."""
        self._check_keys(obs)
        for k, buf in self.obs.items():
            self._put(buf, 0, obs[k])
        self._put(self.episode_start, 0, True if episode_start is None else episode_start)

    def insert(
        self,
        t: int,
        actions: Array,
        log_probs: Array,
        values: Array,
        rewards: Array,
        dones: Array,
        next_obs: Mapping[str, Array],
        next_episode_start: Optional[Array] = None,
    ) -> None:
        """Store step t (action, its log-prob, V(obs[t]), reward, done) and ``obs[t + 1]``.

        ``next_episode_start`` (does ``next_obs`` start an episode?) defaults to ``dones``.
        """
        if not 0 <= t < self.num_steps:
            raise IndexError(f"step {t} outside the rollout of {self.num_steps} steps")
        self._put(self.actions, t, actions)
        self._put(self.log_probs, t, log_probs)
        self._put(self.values, t, values)
        self._put(self.rewards, t, rewards)
        self._put(self.dones, t, dones)
        self._check_keys(next_obs)
        for k, buf in self.obs.items():
            self._put(buf, t + 1, next_obs[k])
        self._put(self.episode_start, t + 1, dones if next_episode_start is None else next_episode_start)

    def _check_keys(self, obs: Mapping[str, Array]) -> None:
        missing = sorted(set(self.obs) - set(obs))
        if missing:
            raise KeyError(f"observation keys {missing} missing (storage holds {sorted(self.obs)}, got {sorted(obs)})")

    # -- returns ------------------------------------------------------------------------------
    def compute(self, next_value: Array, gamma: float, lam: float) -> None:
        """Set ``values[T] = next_value`` (V(obs[T])) and fill ``advantages`` and ``returns``."""
        self._put(self.values, self.num_steps, next_value)
        self.advantages, self.returns = gae(self.rewards, self.values, self.dones, gamma, lam)

    @torch.no_grad()
    def final_values(
        self, policy, final_obs: Mapping[str, Array], state: Mapping[str, torch.Tensor], cut: np.ndarray
    ) -> torch.Tensor:
        """(N,) V(final observation) of the envs in ``cut`` ((N,) bool; 0 elsewhere), in one
        batched forward pass of ``policy`` over those envs, for ``add_truncation_bootstrap``.

        ``state`` must be the recurrent state the policy returned when acting this step: the
        state *before* the reset of those envs (their next episode starts from a zeroed state
        only at the next step), which has seen the whole cut episode.  ``episode_start`` is
        False, since the final observation continues that episode (a zeroed state would value it
        as if the agent had just appeared there).  The pass runs on copies of those envs' state
        (``select_state``) and samples nothing, so the RNG streams and exact resume are unchanged.
        """
        envs = np.flatnonzero(np.asarray(cut, bool))
        idx = torch.from_numpy(envs).to(self.device)
        obs = {
            k: _as_tensor(np.asarray(final_obs[k])[envs]).to(device=self.device, dtype=buf.dtype)[None]
            for k, buf in self.obs.items()
        }
        start = torch.zeros(1, len(envs), dtype=torch.bool, device=self.device)
        out = policy(obs, select_state(state, idx, self.batch_dims), start)
        values = torch.zeros(self.num_envs, dtype=out.value.dtype, device=self.device)
        values[idx] = out.value[0]
        return values

    def normalized_advantages(self, normalize: bool = True) -> torch.Tensor:
        """Advantages normalised over the whole rollout: (A - mean) / (std + 1e-5) (``stats_fn``'s
        mean and std when set); ``normalize=False``: the raw advantages (``stats_fn`` not called)."""
        if self.advantages is None:
            raise RuntimeError("call compute(next_value, gamma, lam) before asking for advantages")
        adv = self.advantages
        if not normalize:
            return adv
        if self.stats_fn is not None:  # e.g. the mean and std over all ranks' rollouts
            mean, std = self.stats_fn(adv)
        else:
            mean, std = adv.mean(), adv.std()
        return (adv - mean) / (std + ADV_EPS)

    def recurrent_minibatches(
        self, num_minibatches: int, generator: Optional[torch.Generator] = None, normalize_advantage: bool = True
    ) -> Iterator[Dict[str, object]]:
        """One epoch of minibatches, each holding whole env sequences.

        The envs are randomly permuted (``generator``, a CPU ``torch.Generator``) and split
        into ``num_minibatches`` groups of ``num_envs // num_minibatches``.  Each minibatch is
        a dict: ``obs`` {k: (T, B, ...)}, ``state`` (those envs' state at t = 0),
        ``episode_start`` (T, B), ``actions``, ``old_log_probs``, ``old_values``,
        ``advantages`` (normalised over the whole rollout unless ``normalize_advantage=False``),
        ``returns``, ``rewards``, ``dones`` (all (T, B)) and
        ``env_indices`` (B,).
        """
        if num_minibatches < 1 or self.num_envs % num_minibatches != 0:
            raise ValueError(
                f"num_envs ({self.num_envs}) must be divisible by num_minibatches ({num_minibatches}) "
                f"for recurrent minibatches of whole env sequences"
            )
        advantages = self.normalized_advantages(normalize_advantage)
        assert self.returns is not None
        T = self.num_steps
        perm = torch.randperm(self.num_envs, generator=generator)
        for envs in perm.chunk(num_minibatches):
            idx = envs.to(self.device)
            yield {
                "obs": {k: v[:T].index_select(1, idx) for k, v in self.obs.items()},
                "state": select_state(self.initial_state, idx, self.batch_dims),
                "episode_start": self.episode_start[:T].index_select(1, idx),
                "actions": self.actions.index_select(1, idx),
                "rewards": self.rewards.index_select(1, idx),
                "dones": self.dones.index_select(1, idx),
                "old_log_probs": self.log_probs.index_select(1, idx),
                "old_values": self.values[:T].index_select(1, idx),
                "advantages": advantages.index_select(1, idx),
                "returns": self.returns.index_select(1, idx),
                "env_indices": idx,
            }

    def after_update(self, final_state: Mapping[str, torch.Tensor]) -> None:
        """Start the next rollout: ``obs[T] -> obs[0]``, ``episode_start[T] -> [0]`` and
        ``final_state`` (the state after acting the last step) becomes the state at t = 0."""
        T = self.num_steps
        for buf in self.obs.values():
            buf[0].copy_(buf[T])
        self.episode_start[0].copy_(self.episode_start[T])
        self._set_state(final_state)
        self.advantages = self.returns = None

    # -- checkpoints --------------------------------------------------------------------------
    def state_dict(self) -> Dict[str, object]:
        """What the next rollout reads: ``obs[0]``, ``episode_start[0]`` and ``initial_state``.

        Meant for checkpoints taken between updates (after ``after_update``); the rest of the
        buffers is rewritten by the next rollout, so it is not saved (it can be large).
        Tensors are cloned to the CPU.
        """
        return {
            "obs": {k: v[0].detach().cpu().clone() for k, v in self.obs.items()},
            "episode_start": self.episode_start[0].cpu().clone(),
            "initial_state": {k: v.detach().cpu().clone() for k, v in self.initial_state.items()},
        }

    def load_state_dict(self, sd: Mapping[str, object]) -> None:
        """Restore ``state_dict``'s output; keys and shapes must fit this storage."""
        obs = sd["obs"]
        if set(obs) != set(self.obs):
            raise ValueError(f"stored observation keys {sorted(obs)} differ from this storage's {sorted(self.obs)}")
        for k, buf in self.obs.items():
            if tuple(obs[k].shape) != tuple(buf[0].shape):
                raise ValueError(
                    f"stored observation {k!r} has shape {tuple(obs[k].shape)}, expected {tuple(buf[0].shape)}"
                )
            buf[0].copy_(obs[k])
        self.episode_start[0].copy_(sd["episode_start"])
        state = sd["initial_state"]
        if set(state) != set(self.initial_state):
            raise ValueError(
                f"stored state keys {sorted(state)} differ from this storage's {sorted(self.initial_state)}"
            )
        self._set_state(state)
        self.advantages = self.returns = None


def loss_batch(mb: Mapping[str, object], out: PolicyOutput, clip: float) -> LossBatch:
    """The ``LossBatch`` of a minibatch (``recurrent_minibatches``' dict) and the policy's output on
    it: what the RL loss and the auxiliary losses receive."""
    return LossBatch(
        obs=mb["obs"],  # type: ignore[arg-type]
        logits=out.logits,
        values=out.value,
        features=out.features,
        actions=mb["actions"],  # type: ignore[arg-type]
        old_log_probs=mb["old_log_probs"],  # type: ignore[arg-type]
        old_values=mb["old_values"],  # type: ignore[arg-type]
        advantages=mb["advantages"],  # type: ignore[arg-type]
        returns=mb["returns"],  # type: ignore[arg-type]
        rewards=mb["rewards"],  # type: ignore[arg-type]
        dones=mb["dones"],  # type: ignore[arg-type]
        episode_start=mb["episode_start"],  # type: ignore[arg-type]
        clip=float(clip),
    )

"""GAE (hand-worked and against a slow reference), linear decay, and RolloutStorage: whole-env
recurrent minibatches, advantage normalisation, after_update, compact dtypes, and a replay of
a toy recurrent policy that must reproduce the acted log-probs exactly."""

import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch import nn

from multion.agents.policy import Policy, PolicyOutput, StateSpec
from multion.train.rollout import (
    RolloutStorage,
    add_truncation_bootstrap,
    check_rollout_fits,
    gae,
    linear_decay,
    rollout_nbytes,
    select_state,
    state_batch_dim,
)


# -- GAE ------------------------------------------------------------------------------------
def test_gae_hand_worked_example():
    # T = 3, one env, gamma = 0.9, lam = 0.8
    # rewards [1, 0, 2], values [0.5, 1.0, 0.2, 0.7] (values[3] bootstraps), dones [F, T, F]
    # t = 2: not done: delta = 2 + 0.9 * 0.7 - 0.2 = 2.43;             A2 = 2.43
    # t = 1: done:     delta = 0 + 0 (no bootstrap) - 1.0 = -1.0;      A1 = -1.0 (nothing flows back)
    # t = 0: not done: delta = 1 + 0.9 * 1.0 - 0.5 = 1.4;              A0 = 1.4 + 0.9 * 0.8 * (-1.0) = 0.68
    # returns = A + values[:3] = [0.68 + 0.5, -1.0 + 1.0, 2.43 + 0.2] = [1.18, 0.0, 2.63]
    rewards = np.array([[1.0], [0.0], [2.0]])
    values = np.array([[0.5], [1.0], [0.2], [0.7]])
    dones = np.array([[False], [True], [False]])
    adv, ret = gae(rewards, values, dones, 0.9, 0.8)
    np.testing.assert_allclose(adv[:, 0], [0.68, -1.0, 2.43], atol=1e-12)
    np.testing.assert_allclose(ret[:, 0], [1.18, 0.0, 2.63], atol=1e-12)
    # the same with torch tensors
    adv_t, ret_t = gae(torch.tensor(rewards), torch.tensor(values), torch.tensor(dones), 0.9, 0.8)
    assert isinstance(adv_t, torch.Tensor)
    np.testing.assert_allclose(adv_t.numpy()[:, 0], [0.68, -1.0, 2.43], atol=1e-12)
    np.testing.assert_allclose(ret_t.numpy()[:, 0], [1.18, 0.0, 2.63], atol=1e-12)


def test_truncation_bootstrap_hand_worked_example():
    # The rollout of test_gae_hand_worked_example in two envs (gamma = 0.9, lam = 0.8): both end
    # their episode at t = 1 (dones [F, T, F]); env 0 was cut by the time limit with
    # V(final obs) = 2.0, env 1 terminated (its final value, NaN here, must not be read).
    # env 0: r1 += 0.9 * 2.0 -> 1.8; the episode is still cut for GAE:
    #   t = 2: delta = 2 + 0.9 * 0.7 - 0.2 = 2.43;                 A2 = 2.43
    #   t = 1: delta = 1.8 + 0 (done) - 1.0 = 0.8;                 A1 = 0.8 (nothing flows back)
    #   t = 0: delta = 1 + 0.9 * 1.0 - 0.5 = 1.4;                  A0 = 1.4 + 0.72 * 0.8 = 1.976
    #   returns = [1.976 + 0.5, 0.8 + 1.0, 2.43 + 0.2] = [2.476, 1.8, 2.63]
    # env 1: unchanged: A = [0.68, -1.0, 2.43], returns [1.18, 0.0, 2.63]
    rewards = np.array([[1.0, 1.0], [0.0, 0.0], [2.0, 2.0]])
    values = np.array([[0.5, 0.5], [1.0, 1.0], [0.2, 0.2], [0.7, 0.7]])
    dones = np.array([[False, False], [True, True], [False, False]])
    truncated = np.array([[False, False], [True, False], [False, False]])
    final_values = np.array([[0.0, 0.0], [2.0, np.nan], [0.0, 0.0]])
    boot = add_truncation_bootstrap(rewards, truncated, final_values, 0.9)
    np.testing.assert_allclose(boot, [[1.0, 1.0], [1.8, 0.0], [2.0, 2.0]], atol=1e-12)
    adv, ret = gae(boot, values, dones, 0.9, 0.8)
    np.testing.assert_allclose(adv[:, 0], [1.976, 0.8, 2.43], atol=1e-12)
    np.testing.assert_allclose(ret[:, 0], [2.476, 1.8, 2.63], atol=1e-12)
    np.testing.assert_allclose(adv[:, 1], [0.68, -1.0, 2.43], atol=1e-12)
    np.testing.assert_allclose(ret[:, 1], [1.18, 0.0, 2.63], atol=1e-12)
    # torch, one step at a time (as the trainer calls it): the same numbers
    rows = [
        add_truncation_bootstrap(
            torch.tensor(rewards[t]), torch.tensor(truncated[t]), torch.tensor(final_values[t]), 0.9
        )
        for t in range(3)
    ]
    adv_t, ret_t = gae(torch.stack(rows), torch.tensor(values), torch.tensor(dones), 0.9, 0.8)
    np.testing.assert_allclose(adv_t.numpy(), adv, atol=1e-12)
    np.testing.assert_allclose(ret_t.numpy(), ret, atol=1e-12)


def slow_gae(rewards, values, dones, gamma, lam):
    """A_t = sum_l (gamma lam)^l delta_{t+l}, summed forward until the episode ends."""
    T, N = rewards.shape
    adv = np.zeros((T, N))
    for n in range(N):
        for t in range(T):
            total, scale = 0.0, 1.0
            for u in range(t, T):
                boot = 0.0 if dones[u, n] else gamma * values[u + 1, n]
                total += scale * (rewards[u, n] + boot - values[u, n])
                if dones[u, n]:
                    break
                scale *= gamma * lam
            adv[t, n] = total
    return adv, adv + values[:T]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gae_matches_slow_reference_on_random_data(seed):
    rng = np.random.default_rng(seed)
    T, N = 17, 5
    rewards = rng.normal(size=(T, N))
    values = rng.normal(size=(T + 1, N))
    dones = rng.random((T, N)) < 0.2
    ref_adv, ref_ret = slow_gae(rewards, values, dones, 0.99, 0.95)
    adv, ret = gae(rewards, values, dones, 0.99, 0.95)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-10, atol=1e-10)
    adv_t, ret_t = gae(torch.tensor(rewards), torch.tensor(values), torch.tensor(dones), 0.99, 0.95)
    np.testing.assert_allclose(adv_t.numpy(), ref_adv, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ret_t.numpy(), ref_ret, rtol=1e-10, atol=1e-10)


def test_gae_shape_error():
    with pytest.raises(ValueError, match="T \\+ 1"):
        gae(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2), bool), 0.9, 0.9)


def test_linear_decay():
    assert linear_decay(0.2, 0, 100) == pytest.approx(0.2)
    assert linear_decay(0.2, 25, 100) == pytest.approx(0.15)
    assert linear_decay(2.5e-4, 100, 100) == 0.0
    assert linear_decay(2.5e-4, 150, 100) == 0.0  # never negative
    with pytest.raises(ValueError):
        linear_decay(1.0, 0, 0)


# -- storage --------------------------------------------------------------------------------
T, N, L, H = 5, 6, 2, 3

SPACE = spaces.Dict(
    {
        "rgb": spaces.Box(0, 255, (4, 4, 3), np.uint8),
        "depth": spaces.Box(0.0, 1.0, (4, 4, 1), np.float32),
        "target_class": spaces.Box(0, 7, (1,), np.int64),
    }
)


def make_obs(t):
    """Observation at step t: every value encodes (t, env) as 10 * t + env."""
    code = 10 * t + np.arange(N)
    return {
        "rgb": np.broadcast_to(code[:, None, None, None], (N, 4, 4, 3)).astype(np.uint8),
        "depth": np.broadcast_to(code[:, None, None, None], (N, 4, 4, 1)).astype(np.float32),
        "target_class": code[:, None].astype(np.int64),
    }


def make_state(offset=0.0):
    env = torch.arange(N, dtype=torch.float32) + offset
    return {
        "hidden": env[None, :, None].expand(L, N, H).clone(),  # GRU hidden: batch on dim 1
        "map": env[:, None, None].expand(N, 2, 2).clone(),  # a map: batch on dim 0
    }


SPEC = {"hidden": StateSpec(batch_dim=1), "map": StateSpec(batch_dim=0)}


def filled_storage(seed=0):
    rng = np.random.default_rng(seed)
    st = RolloutStorage(T, N, SPACE, make_state(), SPEC)
    st.set_first(make_obs(0), np.ones(N, bool))
    for t in range(T):
        dones = rng.random(N) < 0.3
        st.insert(
            t,
            actions=np.full(N, t) * 100 + np.arange(N),
            log_probs=torch.full((N,), -float(t)),
            values=torch.tensor(rng.normal(size=N), dtype=torch.float32),
            rewards=rng.normal(size=N).astype(np.float32),
            dones=dones,
            next_obs=make_obs(t + 1),
            next_episode_start=dones,
        )
    st.compute(torch.zeros(N), 0.99, 0.95)
    return st


def test_buffers_keep_compact_dtypes_and_shapes():
    st = filled_storage()
    assert st.obs["rgb"].dtype == torch.uint8 and st.obs["rgb"].shape == (T + 1, N, 4, 4, 3)
    assert st.obs["depth"].dtype == torch.float32 and st.obs["target_class"].dtype == torch.int64
    assert st.actions.dtype == torch.long and st.dones.dtype == torch.bool and st.episode_start.dtype == torch.bool
    assert st.values.shape == (T + 1, N) and st.episode_start.shape == (T + 1, N)
    assert st.advantages.shape == (T, N) and torch.allclose(st.returns, st.advantages + st.values[:T])
    assert torch.equal(st.dones, st.episode_start[1:])
    mb = next(st.recurrent_minibatches(2, torch.Generator().manual_seed(0)))
    assert mb["obs"]["rgb"].dtype == torch.uint8


def test_rollout_nbytes_is_what_the_storage_allocates():
    st = filled_storage()  # compute has run: advantages and returns exist
    tensors = [*st.obs.values(), st.actions, st.log_probs, st.values, st.rewards, st.dones, st.episode_start]
    held = sum(t.nbytes for t in tensors + [st.advantages, st.returns])
    assert rollout_nbytes(T, N, SPACE) == held
    # per env step: 48 + 64 + 8 bytes of observations, 5 of value + start, 25 of the rest
    assert rollout_nbytes(T, N, SPACE) == (T + 1) * N * (48 + 64 + 8 + 5) + T * N * 25


def test_a_rollout_over_half_the_memory_is_refused_naming_what_fits():
    need = rollout_nbytes(1000, N, SPACE)
    check_rollout_fits(1000, N, SPACE, "cpu", available=2 * need)  # exactly half: fits
    with pytest.raises(ValueError, match=r"ppo.num_steps=1000 with num_envs=6: .* ppo.num_steps <= (\d+) fits") as e:
        check_rollout_fits(1000, N, SPACE, "cpu", available=need)
    fits = int(e.value.args[0].rsplit("<= ", 1)[1].split()[0])
    assert rollout_nbytes(fits, N, SPACE) <= need / 2 < rollout_nbytes(fits + 1, N, SPACE)


def test_minibatches_hold_whole_env_sequences():
    st = filled_storage()
    seen = []
    for mb in st.recurrent_minibatches(3, torch.Generator().manual_seed(1)):
        envs = mb["env_indices"].tolist()
        assert len(envs) == N // 3
        seen += envs
        for j, n in enumerate(envs):
            # its T steps, in order
            assert mb["obs"]["target_class"][:, j, 0].tolist() == [10 * t + n for t in range(T)]
            assert torch.all(
                mb["obs"]["rgb"][:, j]
                == torch.tensor([10 * t + n for t in range(T)], dtype=torch.uint8)[:, None, None, None]
            )
            assert mb["actions"][:, j].tolist() == [100 * t + n for t in range(T)]
            assert torch.equal(mb["episode_start"][:, j], st.episode_start[:T, n])
            assert torch.equal(mb["old_values"][:, j], st.values[:T, n])
            assert torch.equal(mb["old_log_probs"][:, j], st.log_probs[:, n])
            assert torch.equal(mb["returns"][:, j], st.returns[:, n])
            # its own initial state
            assert torch.all(mb["state"]["hidden"][:, j] == n) and torch.all(mb["state"]["map"][j] == n)
        assert mb["state"]["hidden"].shape == (L, N // 3, H) and mb["state"]["map"].shape == (N // 3, 2, 2)
        assert mb["obs"]["depth"].shape == (T, N // 3, 4, 4, 1)
    assert sorted(seen) == list(range(N))  # each env in exactly one minibatch per epoch
    # the permutation follows the generator
    order = lambda s: [
        i for mb in st.recurrent_minibatches(3, torch.Generator().manual_seed(s)) for i in mb["env_indices"].tolist()
    ]
    assert order(5) == order(5)
    assert any(order(s) != list(range(N)) for s in range(5))


def test_advantages_normalised_over_the_whole_rollout():
    st = filled_storage()
    expected = (st.advantages - st.advantages.mean()) / (st.advantages.std() + 1e-5)
    full = torch.zeros(T, N)
    for mb in st.recurrent_minibatches(2, torch.Generator().manual_seed(0)):
        full[:, mb["env_indices"]] = mb["advantages"]
        # a minibatch is not normalised on its own
    assert torch.allclose(full, expected, atol=1e-6)
    assert full.mean().abs() < 1e-5 and (full.std() - 1).abs() < 1e-3
    assert not torch.allclose(st.advantages, full)  # the raw advantages are kept


def test_advantages_raw_when_normalisation_is_off_and_stats_fn_only_when_on():
    st = filled_storage()
    calls = []

    def stats(adv):  # stands for the all-ranks mean / std of a data-parallel run
        calls.append(adv.shape)
        return torch.tensor(1.0), torch.tensor(2.0)

    st.stats_fn = stats
    full = torch.zeros(T, N)
    for mb in st.recurrent_minibatches(2, torch.Generator().manual_seed(0), normalize_advantage=False):
        full[:, mb["env_indices"]] = mb["advantages"]
    assert torch.equal(full, st.advantages) and calls == []
    for mb in st.recurrent_minibatches(2, torch.Generator().manual_seed(0)):
        full[:, mb["env_indices"]] = mb["advantages"]
    assert torch.allclose(full, (st.advantages - 1.0) / (2.0 + 1e-5)) and calls == [(T, N)]


def test_indivisible_minibatches_and_missing_compute_are_errors():
    st = filled_storage()
    with pytest.raises(ValueError, match=r"num_envs \(6\).*num_minibatches \(4\)"):
        next(st.recurrent_minibatches(4))
    fresh = RolloutStorage(T, N, SPACE, make_state(), SPEC)
    with pytest.raises(RuntimeError, match="compute"):
        next(fresh.recurrent_minibatches(2))


def test_after_update_carries_last_obs_and_state():
    st = filled_storage()
    last_start = st.episode_start[T].clone()
    st.after_update(make_state(offset=100.0))
    assert st.obs["target_class"][0, :, 0].tolist() == [10 * T + n for n in range(N)]
    assert torch.all(st.obs["rgb"][0] == st.obs["rgb"][T])
    assert torch.equal(st.episode_start[0], last_start)
    assert torch.all(st.initial_state["hidden"][:, 2] == 102) and torch.all(st.initial_state["map"][4] == 104)


def test_state_is_copied_and_batch_dims_checked():
    state = make_state()
    st = RolloutStorage(T, N, SPACE, state, SPEC)
    state["hidden"].fill_(-1)  # the storage keeps its own copy
    assert torch.all(st.initial_state["hidden"][:, 1] == 1)
    assert st.batch_dims == {"hidden": 1, "map": 0}
    # the declared dim, whatever the name: a "history" (B, 16) is cut on dim 0, a (16, B) "h" on dim 1
    assert state_batch_dim("history", {"history": 0}) == 0 and state_batch_dim("h", {"h": 1}) == 1
    with pytest.raises(ValueError, match="'map'.*on dim 0, the batch_dim its agent's state_spec"):
        RolloutStorage(T, N, SPACE, {"map": torch.zeros(2, N)}, {"map": StateSpec(0)})
    with pytest.raises(ValueError, match="state 'extra' has no declared layout"):
        RolloutStorage(T, N, SPACE, {"extra": torch.zeros(N)}, {"map": StateSpec(0)})
    st = RolloutStorage(T, N, SPACE, {"history": torch.arange(N).float()[:, None].expand(N, 16)}, {"history": 0})
    assert select_state(st.initial_state, torch.tensor([3]), st.batch_dims)["history"].tolist() == [[3.0] * 16]
    st = RolloutStorage(T, N, SPACE, {"map": torch.arange(N).float()[None].expand(2, N)}, {"map": StateSpec(1)})
    assert select_state(st.initial_state, torch.tensor([3]), st.batch_dims)["map"].tolist() == [[3.0], [3.0]]


# -- replay of a toy recurrent policy ---------------------------------------------------------
class ToyGruPolicy(Policy):
    """GRU over a tiny encoding + a dim-0 step counter state; follows the Policy interface."""

    feature_size = 8

    def __init__(self):
        super().__init__()
        self.enc = nn.Linear(2, 8)
        self.gru = nn.GRU(8, 8)
        self.pi = nn.Linear(8, 4)
        self.v = nn.Linear(8, 1)

    def initial_state(self, batch_size, device=torch.device("cpu")):
        return {"hidden": torch.zeros(1, batch_size, 8, device=device), "steps": torch.zeros(batch_size, device=device)}

    def state_spec(self):
        return {"hidden": StateSpec(batch_dim=1), "steps": StateSpec(batch_dim=0)}

    def forward(self, obs, state, episode_start):
        h, steps = state["hidden"], state["steps"]
        outs = []
        for t in range(episode_start.shape[0]):
            keep = (~episode_start[t]).float()
            h, steps = h * keep[None, :, None], steps * keep + 1
            x = torch.stack([obs["depth"][t].float().mean((1, 2, 3)), steps / 10], -1)
            y, h = self.gru(torch.tanh(self.enc(x))[None], h)
            outs.append(y[0])
        f = torch.stack(outs)
        return PolicyOutput(self.pi(f), self.v(f)[..., 0], f, {"hidden": h, "steps": steps})


def test_replaying_minibatches_reproduces_the_acted_log_probs():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    policy = ToyGruPolicy()
    state = policy.initial_state(N)
    st = RolloutStorage(T, N, SPACE, state, policy.state_spec())
    obs = {k: v.copy() for k, v in make_obs(0).items()}
    obs["depth"] = rng.random((N, 4, 4, 1)).astype(np.float32)
    st.set_first(obs)
    for rollout in range(2):  # the second rollout starts from after_update's state
        for t in range(T):
            cur = {k: v[t] for k, v in st.obs.items()}
            actions, logp, values, state = policy.act(cur, state, st.episode_start[t])
            dones = rng.random(N) < 0.25
            nxt = dict(obs, depth=rng.random((N, 4, 4, 1)).astype(np.float32))
            st.insert(t, actions, logp, values, rng.normal(size=N), dones, nxt, dones)
        with torch.no_grad():
            next_value = policy({k: v[T : T + 1] for k, v in st.obs.items()}, state, st.episode_start[T : T + 1]).value[
                0
            ]
        st.compute(next_value, 0.99, 0.95)
        for mb in st.recurrent_minibatches(3, torch.Generator().manual_seed(rollout)):
            out = policy(mb["obs"], mb["state"], mb["episode_start"])
            logp = torch.distributions.Categorical(logits=out.logits).log_prob(mb["actions"])
            assert torch.allclose(logp, mb["old_log_probs"], atol=1e-5)
            assert torch.allclose(out.value, mb["old_values"], atol=1e-5)
        st.after_update(state)


def test_state_dict_round_trip_restores_what_the_next_rollout_reads():
    st = filled_storage()
    st.after_update(make_state(offset=50.0))
    sd = st.state_dict()
    other = RolloutStorage(T, N, SPACE, make_state(), SPEC)
    other.load_state_dict(sd)
    for k in SPACE.spaces:
        assert torch.equal(other.obs[k][0], st.obs[k][0]) and other.obs[k].dtype == st.obs[k].dtype
    assert torch.equal(other.episode_start[0], st.episode_start[0])
    for k in st.initial_state:
        assert torch.equal(other.initial_state[k], st.initial_state[k])
    sd["initial_state"]["hidden"].fill_(-7)  # a copy, not a view
    assert torch.all(st.initial_state["hidden"][:, 1] == 51)
    bad = dict(sd, obs={k: v for k, v in sd["obs"].items() if k != "rgb"})
    with pytest.raises(ValueError, match="observation keys"):
        other.load_state_dict(bad)

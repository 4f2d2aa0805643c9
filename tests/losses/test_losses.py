"""PPO loss (hand-computed cases), the auxiliary heads (masking, accuracy, empty batches),
the weight schedule and a user-registered toy auxiliary loss."""

import dataclasses
import math

import pytest
import torch
from torch import nn

import multion.sim.task.sensors  # noqa: F401  (registers the label sensors)
from multion.core.registry import RegistryError
from multion.losses import (
    AUX_LOSSES,
    RL_LOSSES,
    AuxLoss,
    DirectionLoss,
    DistanceLoss,
    LossBatch,
    ObservedLoss,
    PpoLoss,
    PpoLossConfig,
    label_vector,
    masked_cross_entropy,
    weight_at,
)
from multion.sim.sensors import SENSORS


# -- PPO ------------------------------------------------------------------------------------
def ppo(**kw):
    return PpoLoss(PpoLossConfig(**kw))


def test_ppo_ratio_one_zero_advantage_gives_zero_policy_loss():
    torch.manual_seed(0)
    logits = torch.randn(6, 4)
    actions = torch.randint(0, 4, (6,))
    logp = torch.distributions.Categorical(logits=logits).log_prob(actions)
    values = torch.randn(6)
    loss, logs = ppo().objective(logits, values, actions, logp, values, torch.zeros(6), values, clip=0.2)
    assert logs["policy_loss"] == pytest.approx(0.0, abs=1e-7)
    assert logs["value_loss"] == pytest.approx(0.0, abs=1e-7)  # returns == values
    assert logs["approx_kl"] == pytest.approx(0.0, abs=1e-7)
    assert logs["clip_fraction"] == 0.0
    # total = 0 + 0.5 * 0 - 0.01 * entropy
    assert loss.item() == pytest.approx(-0.01 * logs["entropy"], abs=1e-7)


def test_ppo_clipped_surrogate_hand_computed():
    # Two actions, uniform logits -> log pi(a) = log 0.5 for every sample.
    # old log-probs chosen so that the ratios are r = 1.5, 0.5, 1.1, 0.5, with advantages
    # A = +1, +1, -1, -1 and clip eps = 0.2:
    #   r=1.5, A=+1: min(1.5, 1.2)   =  1.2   (clipped: no gradient)
    #   r=0.5, A=+1: min(0.5, 0.8)   =  0.5   (unclipped, pessimistic side)
    #   r=1.1, A=-1: min(-1.1, -1.1) = -1.1   (inside the range)
    #   r=0.5, A=-1: min(-0.5, -0.8) = -0.8   (clipped: no gradient)
    # policy loss = -mean(1.2, 0.5, -1.1, -0.8) = -(-0.2 / 4) = 0.05
    # clip fraction = |r - 1| > 0.2 for 1.5, 0.5, 0.5 -> 3/4
    # approx kl = mean((r - 1) - log r) = mean(0.5 - log 1.5, -0.5 - log 0.5, 0.1 - log 1.1, -0.5 - log 0.5)
    ratios = torch.tensor([1.5, 0.5, 1.1, 0.5])
    adv = torch.tensor([1.0, 1.0, -1.0, -1.0])
    logits = torch.zeros(4, 2, requires_grad=True)
    actions = torch.tensor([0, 1, 0, 1])
    old_logp = math.log(0.5) - torch.log(ratios)
    values = torch.zeros(4)
    loss, logs = ppo(entropy_coef=0.0, value_coef=0.0).objective(
        logits, values, actions, old_logp, values, adv, values, clip=0.2
    )
    assert logs["policy_loss"] == pytest.approx(0.05, abs=1e-6)
    assert logs["clip_fraction"] == pytest.approx(0.75)
    kl = [r - 1 - math.log(r) for r in (1.5, 0.5, 1.1, 0.5)]
    assert logs["approx_kl"] == pytest.approx(sum(kl) / 4, abs=1e-6)
    assert loss.item() == pytest.approx(0.05, abs=1e-6)
    loss.backward()
    grad_rows = logits.grad.abs().sum(-1)
    assert grad_rows[0] == 0 and grad_rows[3] == 0  # clipped samples give no gradient
    assert grad_rows[1] > 0 and grad_rows[2] > 0


def test_ppo_clip_argument_overrides_config():
    # Same r = 1.5, A = +1 sample: clip 0.2 -> -1.2; clip 0.6 (inactive for r = 1.5) -> -1.5.
    logits, actions = torch.zeros(1, 2), torch.tensor([0])
    old_logp = torch.tensor([math.log(0.5) - math.log(1.5)])
    z, adv = torch.zeros(1), torch.ones(1)
    loss_fn = ppo(entropy_coef=0.0)
    assert loss_fn.objective(logits, z, actions, old_logp, z, adv, z, clip=0.2)[1]["policy_loss"] == pytest.approx(
        -1.2, abs=1e-6
    )
    assert loss_fn.objective(logits, z, actions, old_logp, z, adv, z, clip=0.6)[1]["policy_loss"] == pytest.approx(
        -1.5, abs=1e-6
    )
    assert loss_fn.objective(logits, z, actions, old_logp, z, adv, z)[1]["policy_loss"] == pytest.approx(-1.2, abs=1e-6)


def test_ppo_value_clipping_hand_computed():
    # clip 0.2, old values (1.0, 1.0), new values (2.0, 1.1), returns (3.0, 0.0):
    #   sample 0: unclipped (2.0 - 3.0)^2 = 1.0; V_clip = 1.0 + clamp(1.0, +-0.2) = 1.2,
    #             (1.2 - 3.0)^2 = 3.24; max = 3.24
    #   sample 1: unclipped (1.1 - 0.0)^2 = 1.21; V_clip = 1.1 (change 0.1 inside); max = 1.21
    #   value loss = 0.5 * mean(3.24, 1.21) = 1.1125
    # without clipping: 0.5 * mean(1.0, 1.21) = 0.5 * 1.105 = 0.5525
    logits, actions, logp = torch.zeros(2, 3), torch.tensor([0, 1]), torch.full((2,), -math.log(3))
    old_v, new_v, ret = torch.tensor([1.0, 1.0]), torch.tensor([2.0, 1.1], requires_grad=True), torch.tensor([3.0, 0.0])
    adv = torch.zeros(2)
    loss, logs = ppo(entropy_coef=0.0).objective(logits, new_v, actions, logp, old_v, adv, ret, clip=0.2)
    assert logs["value_loss"] == pytest.approx(1.1125, abs=1e-6)
    assert loss.item() == pytest.approx(0.5 * 1.1125, abs=1e-6)
    loss.backward()
    # sample 0's clipped branch wins and is flat in V: no gradient; sample 1: 0.5 * 0.5 * 2 * 1.1 / 2
    assert new_v.grad[0].item() == 0.0
    assert new_v.grad[1].item() == pytest.approx(0.5 * 0.5 * 2 * 1.1 / 2, abs=1e-6)
    _, logs = ppo(clip_value_loss=False).objective(logits, new_v, actions, logp, old_v, adv, ret, clip=0.2)
    assert logs["value_loss"] == pytest.approx(0.5525, abs=1e-6)


def test_ppo_entropy_of_uniform_logits_and_total():
    A = 5
    logits, actions = torch.zeros(3, A), torch.tensor([0, 2, 4])
    logp = torch.full((3,), -math.log(A))
    v, ret = torch.zeros(3), torch.tensor([1.0, -1.0, 2.0])
    loss, logs = ppo().objective(logits, v, actions, logp, v, torch.zeros(3), ret, clip=0.2)
    assert logs["entropy"] == pytest.approx(math.log(A), abs=1e-6)
    # value loss: V unchanged so clipping is inactive: 0.5 * mean(1, 1, 4) = 1.0
    assert logs["value_loss"] == pytest.approx(1.0, abs=1e-6)
    assert loss.item() == pytest.approx(0.0 + 0.5 * 1.0 - 0.01 * math.log(A), abs=1e-6)
    assert logs["total_loss"] == pytest.approx(loss.item())


def test_ppo_registered():
    assert RL_LOSSES.get("ppo") is PpoLoss
    cfg = RL_LOSSES.make_config("ppo", {"clip": 0.1})
    assert cfg == PpoLossConfig(clip=0.1)
    assert RL_LOSSES.build("ppo", cfg).cfg.clip == 0.1


# -- auxiliary losses -----------------------------------------------------------------------
H = 8


def build(name, **overrides):
    return AUX_LOSSES.build(name, AUX_LOSSES.make_config(name, overrides), H, 4)


@pytest.mark.parametrize(
    "name,cls,key,classes",
    [
        ("direction", DirectionLoss, "direction_label", 12),
        ("distance", DistanceLoss, "distance_label", 36),
    ],
)
def test_direction_distance_count_only_observed_steps(name, cls, key, classes):
    torch.manual_seed(1)
    loss_fn = build(name)
    assert isinstance(loss_fn, cls) and loss_fn.head.out_features == classes
    labels = torch.tensor([[3], [-1], [7], [-1], [0], [11]])
    observed = labels.reshape(-1) >= 0
    feats = torch.randn(6, H, requires_grad=True)
    loss, logs = loss_fn.head_loss(feats, {key: labels})
    expected = nn.functional.cross_entropy(loss_fn.head(feats[observed]), labels.reshape(-1)[observed])
    assert loss.item() == pytest.approx(expected.item(), abs=1e-6)
    assert logs["count"] == 4 and logs["loss"] == pytest.approx(loss.item())
    # Changing the unobserved steps' features (hence their logits) does not change the loss ...
    feats2 = feats.detach().clone()
    feats2[~observed] = 100 * torch.randn(2, H)
    assert loss_fn.head_loss(feats2, {key: labels})[0].item() == pytest.approx(loss.item(), abs=1e-6)
    # ... and they get no gradient.
    loss.backward()
    assert torch.all(feats.grad[~observed] == 0) and torch.all(feats.grad[observed].abs().sum(-1) > 0)


def test_accuracy_on_counted_steps():
    loss_fn = build("direction")
    with torch.no_grad():
        loss_fn.head.weight.zero_()
        loss_fn.head.bias.zero_()
        loss_fn.head.bias[3] = 1.0  # argmax is always class 3
    labels = torch.tensor([3, 3, 5, -1, -1])  # counted: 3, 3, 5 -> 2 right of 3
    _, logs = loss_fn.head_loss(torch.randn(5, H), {"direction_label": labels})
    assert logs["accuracy"] == pytest.approx(2 / 3) and logs["count"] == 3
    # the unobserved steps would be "wrong" if they counted, and would be 2/5


def test_observed_counts_every_step():
    loss_fn = build("observed")
    assert isinstance(loss_fn, ObservedLoss) and loss_fn.head.out_features == 2
    with torch.no_grad():
        loss_fn.head.weight.zero_()
        loss_fn.head.bias.copy_(torch.tensor([0.0, 1.0]))  # always predicts "observed"
    labels = torch.tensor([[0], [1], [1], [0]])
    loss, logs = loss_fn.head_loss(torch.randn(4, H), {"observed_label": labels})
    assert logs["count"] == 4 and logs["accuracy"] == pytest.approx(0.5)
    # CE with logits (0, 1): -log softmax = log(1 + e) - 1 for class 1, log(1 + e) for class 0
    expected = math.log(1 + math.e) - 0.5
    assert loss.item() == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("name,key", [("direction", "direction_label"), ("distance", "distance_label")])
def test_all_unobserved_minibatch_gives_zero_with_working_backward(name, key):
    loss_fn = build(name)
    feats = torch.randn(5, H, requires_grad=True)
    loss, logs = loss_fn.head_loss(feats, {key: torch.full((5, 1), -1)})
    assert loss.item() == 0.0 and logs["count"] == 0 and logs["accuracy"] == 0.0
    assert loss.requires_grad
    (loss * loss_fn.weight).backward()
    assert torch.all(feats.grad == 0)
    assert loss_fn.head.weight.grad is not None and torch.all(loss_fn.head.weight.grad == 0)


def test_label_out_of_range_and_missing_sensor_are_explained():
    loss_fn = build("direction", num_bins=4)
    with pytest.raises(ValueError, match="num_bins"):
        loss_fn.head_loss(torch.randn(2, H), {"direction_label": torch.tensor([1, 9])})
    with pytest.raises(KeyError, match="direction_label"):
        loss_fn.head_loss(torch.randn(2, H), {"distance_label": torch.tensor([1, 2])})


@pytest.mark.parametrize("name,key,classes", [("direction", "direction_label", 12), ("distance", "distance_label", 36)])
def test_num_bins_other_than_the_sensors_classes_is_refused_before_training(name, key, classes):
    from gymnasium import spaces

    space = spaces.Dict({key: spaces.Box(-1, classes - 1, (1,), dtype="int64")})
    build(name, num_bins=classes).check_observation_space(space, f"loss.aux.{name}")  # the default: fits
    build("observed").check_observation_space(spaces.Dict({"observed_label": spaces.Box(0, 2, (1,), "int64")}), "x")
    with pytest.raises(
        ValueError,
        match=rf"loss.aux.{name}.num_bins=5 is invalid: the {key} sensor gives "
        rf"{classes} classes \(labels 0..{classes - 1}\); set loss.aux.{name}.num_bins={classes}",
    ):
        build(name, num_bins=5).check_observation_space(space, f"loss.aux.{name}")


def test_weight_schedule():
    assert weight_at(0.25, 0, None) == 0.25
    assert weight_at(0.25, 10**9, None) == 0.25
    assert weight_at(0.25, 79_999_999, 80_000_000) == 0.25  # before
    assert weight_at(0.25, 80_000_000, 80_000_000) == 0.0  # at
    assert weight_at(0.25, 90_000_000, 80_000_000) == 0.0  # after
    assert build("distance").weight == 0.25 and build("distance", weight=0.5).weight == 0.5


@pytest.mark.parametrize("name", ["observed", "direction", "distance"])
def test_aux_heads_are_initialised_as_the_reference_or_as_torch(name):
    # The reference (habitat_baselines/rl/ppo/policy.py, fc_seen / fc_direction / fc_distance):
    # nn.init.orthogonal_ (gain 1) and a zero bias; init=torch keeps nn.Linear's own.
    def make(**over):
        return AUX_LOSSES.build(name, AUX_LOSSES.make_config(name, over), 64, 4)

    torch.manual_seed(0)
    assert make().cfg.init == "orthogonal"
    head = make().head
    w = head.weight.detach()  # (classes, 64) with classes <= 64: orthonormal rows
    assert torch.allclose(w @ w.T, torch.eye(w.shape[0]), atol=1e-5)
    assert torch.equal(head.bias.detach(), torch.zeros_like(head.bias))
    plain = make(init="torch").head
    assert plain.bias.detach().abs().sum() > 0
    assert not torch.allclose(plain.weight.detach() @ plain.weight.detach().T, torch.eye(w.shape[0]), atol=1e-2)
    with pytest.raises(ValueError, match=rf"loss.aux.{name}.init='xavier' is invalid: valid: orthogonal, torch"):
        make(init="xavier")


def test_every_registered_aux_loss_config_matches_constructor():
    # docs/architecture.md, rule 4 and rule 7: config built by name, first field the name, required sensors exist.
    for name in AUX_LOSSES.names():
        cfg_cls = AUX_LOSSES.config_class(name)
        first = dataclasses.fields(cfg_cls)[0]
        assert first.name == "name" and first.default == name
        loss_fn = build(name)
        assert isinstance(loss_fn, AuxLoss) and loss_fn.cfg == cfg_cls() and loss_fn.uuid == name
    for name in ("observed", "direction", "distance"):
        cls = AUX_LOSSES.get(name)
        assert cls.required_sensors and set(cls.required_sensors) <= set(SENSORS.names())
        assert AUX_LOSSES.config_class(name)().weight == 0.25
    with pytest.raises(RegistryError, match="did you mean 'direction'"):
        AUX_LOSSES.get("directoin")


# -- a user-defined auxiliary loss: one file, one decorator ----------------------------------
@dataclasses.dataclass
class ToyProgressLossConfig:
    name: str = "test_toy_progress"
    weight: float = 0.1
    """Weight of this loss."""
    max_goals: int = 3
    """Goals per episode."""


@AUX_LOSSES.register("test_toy_progress", ToyProgressLossConfig)
class ToyProgressLoss(AuxLoss):
    """Goals found so far (0..max_goals - 1), from the GRU features."""

    required_sensors = ("progress_label",)

    def __init__(self, cfg, feature_size, num_actions):
        super().__init__(cfg, feature_size, num_actions)
        self.head = nn.Linear(feature_size, cfg.max_goals)

    def forward(self, batch):
        labels = label_vector(batch.flat_obs, "progress_label", batch.num_steps * batch.num_envs)
        return masked_cross_entropy(self.head(batch.flat_features), labels)


def batch_of(features, obs, **over):
    """A LossBatch around (T, B, F) ``features`` and (T, B, ...) ``obs`` (the rest zeros)."""
    T, B = features.shape[:2]
    z = torch.zeros(T, B)
    fields = dict(
        obs=obs,
        logits=torch.zeros(T, B, 4),
        values=z,
        features=features,
        actions=torch.zeros(T, B, dtype=torch.long),
        old_log_probs=z,
        old_values=z,
        advantages=z,
        returns=z,
        rewards=z,
        dones=torch.zeros(T, B, dtype=torch.bool),
        episode_start=torch.zeros(T, B, dtype=torch.bool),
        clip=0.2,
    )
    fields.update(over)
    return LossBatch(**fields)


def test_user_registered_aux_loss_trains():
    torch.manual_seed(0)
    loss_fn = build("test_toy_progress")
    assert isinstance(loss_fn, ToyProgressLoss) and loss_fn.weight == 0.1
    feats = torch.randn(4, 8, H)
    labels = (feats[..., 0] > 0).long() + (feats[..., 1] > 0).long()  # learnable from the features
    batch = batch_of(feats, {"progress_label": labels[..., None]})
    opt = torch.optim.Adam(loss_fn.parameters(), lr=0.05)
    first, _ = loss_fn(batch)
    for _ in range(100):
        opt.zero_grad()
        loss, logs = loss_fn(batch)
        (weight_at(loss_fn.weight, 0, None) * loss).backward()
        opt.step()
    assert loss.item() < 0.5 * first.item() and logs["count"] == 32 and logs["accuracy"] > 0.8


# -- one batch for every loss: the numbers of the flat-step formulas ------------------------------
def test_the_losses_on_a_batch_give_the_numbers_of_their_flat_formulas():
    """A fixed (T, B) minibatch through ``forward(batch)`` gives exactly what the flat-step
    formulas (``PpoLoss.objective``, ``head_loss``) give on its T * B steps in (T, B) order."""
    g = torch.Generator().manual_seed(3)
    T, B = 3, 4
    logits = torch.randn(T, B, 4, generator=g)
    values, old_values = torch.randn(T, B, generator=g), torch.randn(T, B, generator=g)
    actions = torch.randint(0, 4, (T, B), generator=g)
    old_logp = torch.log_softmax(torch.randn(T, B, 4, generator=g), -1).gather(-1, actions[..., None])[..., 0]
    adv, ret = torch.randn(T, B, generator=g), torch.randn(T, B, generator=g)
    feats = torch.randn(T, B, H, generator=g)
    labels = torch.randint(-1, 12, (T, B, 1), generator=g)
    batch = batch_of(
        feats,
        {"direction_label": labels},
        logits=logits,
        values=values,
        actions=actions,
        old_log_probs=old_logp,
        old_values=old_values,
        advantages=adv,
        returns=ret,
        clip=0.15,
    )
    p = ppo()
    got, got_logs = p(batch)
    f = lambda x: x.reshape(T * B, *x.shape[2:])  # noqa: E731
    want, want_logs = p.objective(f(logits), f(values), f(actions), f(old_logp), f(old_values), f(adv), f(ret), 0.15)
    assert got.item() == want.item() and got_logs == want_logs
    d = build("direction")
    got, got_logs = d(batch)
    want, want_logs = d.head_loss(f(feats), {"direction_label": f(labels)})
    assert got.item() == want.item() and got_logs == want_logs
    assert batch.num_steps == T and batch.num_envs == B and batch.flat(feats).shape == (T * B, H)


def test_a_loss_that_leaves_forward_out_is_refused_at_registration():
    from multion.core.registry import RegistryError

    class NoForward(AuxLoss):
        pass

    with pytest.raises(RegistryError, match=r"auxiliary loss 'test_no_forward': .*NoForward is refused: it does not "):
        AUX_LOSSES.register("test_no_forward")(NoForward)
    assert "test_no_forward" not in AUX_LOSSES

    class NoObjective(torch.nn.Module):
        def forward(self, batch):
            return batch

    with pytest.raises(RegistryError, match="rl loss 'test_bare_rl': NoObjective must subclass RLLoss"):
        RL_LOSSES.register("test_bare_rl")(NoObjective)

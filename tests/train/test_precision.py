"""``precision=auto|fp32|bf16``: parity of bf16 with fp32 on a fixed minibatch, determinism, the
fp32 fallback and what ``auto`` resolves to."""

from __future__ import annotations

import math

import pytest
import torch

from multion.core import precision
from multion.core.precision import PRECISIONS, Precision, cpu_has_native_bf16, resolve_precision
from multion.train.trainer import Trainer
from tests.train.test_trainer import losses, tiny_cfg

LOSS_RTOL = 0.02
"""bf16 losses are within 2 % of fp32's (a bf16 mantissa has 8 bits: 0.4 % per rounding)."""
GRAD_COSINE = 0.99
"""Each parameter tensor's bf16 gradient has cosine similarity >= this with its fp32 gradient."""


def test_auto_resolves_by_the_cpu_flags(monkeypatch):
    cpu = torch.device("cpu")
    monkeypatch.setenv("MULTION_CPU_BF16", "1")
    assert resolve_precision("auto", cpu) == "bf16"
    monkeypatch.setenv("MULTION_CPU_BF16", "0")
    assert resolve_precision("auto", cpu) == "fp32"
    assert resolve_precision("bf16", cpu) == "bf16"  # asked for explicitly: honoured (emulated if need be)
    assert Precision.resolve("fp32", cpu).dtype is None
    assert Precision.resolve("bf16", cpu).dtype is torch.bfloat16
    monkeypatch.delenv("MULTION_CPU_BF16")
    for flags, native in (
        ({"avx512f", "avx2"}, False),
        ({"avx512f", "avx512_bf16"}, True),
        ({"amx_bf16"}, True),
        (set(), False),
    ):
        monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset(flags))
        assert cpu_has_native_bf16() is native
        assert resolve_precision("auto", cpu) == ("bf16" if native else "fp32")
    with pytest.raises(ValueError, match=r"precision='half' is invalid: valid: " + ", ".join(PRECISIONS)):
        resolve_precision("half", cpu)


def full_size_cfg(tmp_path, agent: str, precision: str):
    """The default network sizes (hidden 512 or 768, 64 x 64 images), tiny envs and rollout."""
    cfg = tiny_cfg(
        tmp_path, agent=agent, precision=precision, num_envs=4, ppo={"num_steps": 16, "epochs": 1, "num_minibatches": 2}
    )
    cfg["agent"] = {"name": agent}
    return cfg


def minibatch_terms_and_grads(trainer: Trainer, precision: str):
    """The objective's terms on the trainer's first minibatch, and each parameter's gradient."""
    trainer.agent.set_precision(Precision.resolve(precision, trainer.device))
    mb = next(trainer.storage.recurrent_minibatches(2, torch.Generator().manual_seed(0)))
    terms, _ = trainer.minibatch_terms(mb, 0.2, 0)
    params = [p for p in trainer.params if p.requires_grad]
    total = sum(terms.values())
    grads = torch.autograd.grad(total, params, allow_unused=True)
    names = [n for n, _ in trainer.agent.named_parameters()] + [
        f"aux.{n}" for n, _ in trainer.aux_losses.named_parameters()
    ]
    return {k: float(v.detach()) for k, v in terms.items()}, dict(zip(names, grads))


@pytest.mark.parametrize("agent", ["no_map", "proj_neural_map", "oracle_map", "oracle_ego_map"])
def test_bf16_losses_and_gradients_match_fp32_on_a_fixed_minibatch(tmp_path, agent):
    t = Trainer(full_size_cfg(tmp_path, agent, "fp32"))
    obs, _ = t.env.reset(seed=0)
    t.storage.set_first(obs, torch.ones(t.num_envs, dtype=torch.bool))
    t.collect_rollout()
    terms32, grads32 = minibatch_terms_and_grads(t, "fp32")
    terms16, grads16 = minibatch_terms_and_grads(t, "bf16")
    assert terms32.keys() == terms16.keys() and len(terms32) == 4  # PPO and the three aux losses
    for k in terms32:
        assert math.isclose(terms16[k], terms32[k], rel_tol=LOSS_RTOL, abs_tol=1e-4), (k, terms16[k], terms32[k])
    checked = 0
    for name, g32 in grads32.items():
        g16 = grads16[name]
        if g32 is None or float(g32.norm()) == 0.0:
            assert g16 is None or float(g16.norm()) == 0.0, name
            continue
        cos = float(torch.nn.functional.cosine_similarity(g16.flatten(), g32.flatten(), dim=0))
        assert cos >= GRAD_COSINE, f"{name}: cosine {cos:.4f}"
        checked += 1
    assert checked >= 10


def test_bf16_runs_are_deterministic_and_differ_from_fp32(tmp_path):
    a = Trainer(tiny_cfg(tmp_path / "a", precision="bf16")).train()["history"]
    b = Trainer(tiny_cfg(tmp_path / "b", precision="bf16")).train()["history"]
    c = Trainer(tiny_cfg(tmp_path / "c", precision="fp32")).train()["history"]
    assert losses(a) == losses(b)
    assert losses(a) != losses(c)  # bf16 really ran


def test_the_trainer_resolves_auto_to_fp32_without_native_bf16(tmp_path, monkeypatch):
    monkeypatch.setenv("MULTION_CPU_BF16", "0")
    t = Trainer(tiny_cfg(tmp_path, precision="auto"))
    assert t.precision.name == "fp32" and t.agent.visual.precision.dtype is None
    monkeypatch.setenv("MULTION_CPU_BF16", "1")
    t = Trainer(tiny_cfg(tmp_path / "b", precision="auto", agent="oracle_map"))
    assert t.precision.name == "bf16"
    assert t.agent.visual.precision.dtype is torch.bfloat16 and t.agent.map_encoder.precision.dtype is torch.bfloat16


def test_bf16_acting_returns_float32_and_inference_tensors(tmp_path):
    t = Trainer(tiny_cfg(tmp_path, precision="bf16", agent="proj_neural_map"))
    obs, _ = t.env.reset(seed=0)
    t.storage.set_first(obs, torch.ones(t.num_envs, dtype=torch.bool))
    obs_t = {k: v[0] for k, v in t.storage.obs.items()}
    actions, log_probs, values, state = t.agent.act(
        obs_t, t.agent.initial_state(t.num_envs), t.storage.episode_start[0]
    )
    assert log_probs.dtype == values.dtype == torch.float32
    assert all(v.dtype == torch.float32 for v in state.values())
    assert values.is_inference()

"""Integrity of checkpoints and weights files (``multion.train.integrity``): bytes flipped on disk
inside a tensor's data are refused naming the file and the tensor, NaN weights are refused naming
the tensor, a file written before seals existed still loads, and weights that do not fit the
agent their config builds are refused naming the file (not torch's raw error)."""

from __future__ import annotations

import struct
import zipfile

import numpy as np
import pytest
import torch

from multion.train.checkpoint import load_checkpoint_file
from multion.train.integrity import array_digest, check_seal, checksums, seal
from multion.train.trainer import Trainer
from multion.train.weights_file import export_weights
from tests.train.test_trainer import tiny_cfg


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("integrity")
    res = Trainer(tiny_cfg(tmp, total_steps=12)).train()
    return res["checkpoint"]


def _flip_in_member(path, member_suffix=None, n=64):
    """Flip ``n`` bytes in the middle of the data of the zip member (the largest data member, or
    the first whose name ends with ``member_suffix``) in place, as a bad disk or copy would."""
    with zipfile.ZipFile(path) as z:
        infos = [i for i in z.infolist() if "/data/" in i.filename]
        info = (
            next(i for i in infos if i.filename.endswith(member_suffix))
            if member_suffix
            else max(infos, key=lambda i: i.file_size)
        )
    with open(path, "r+b") as f:
        f.seek(info.header_offset)
        header = f.read(30)
        name_len, extra_len = struct.unpack("<HH", header[26:30])
        start = info.header_offset + 30 + name_len + extra_len + info.file_size // 2 - n // 2
        f.seek(start)
        data = bytearray(f.read(n))
        f.seek(start)
        f.write(bytes(b ^ 0xFF for b in data))
    return info.filename


def test_digest_sees_dtype_shape_and_every_byte():
    a = torch.arange(6, dtype=torch.float32)
    assert array_digest(a) == array_digest(a.clone())
    assert array_digest(a) != array_digest(a.reshape(2, 3))
    assert array_digest(a) != array_digest(a.to(torch.float64))
    b = a.clone()
    b.view(torch.uint8)[5] ^= 1  # one bit of one value
    assert array_digest(a) != array_digest(b)
    assert array_digest(torch.tensor(1.5)) != array_digest(torch.tensor(2.5))  # 0-d tensors
    assert array_digest(torch.ones(3, dtype=torch.bfloat16)) != array_digest(torch.ones(3, dtype=torch.float16))
    assert array_digest(np.arange(3)) == array_digest(np.arange(3))


def test_seal_names_the_changed_missing_and_added_tensor():
    payload = seal({"model": {"w": torch.ones(3), "b": torch.zeros(2)}, "rng": {"np": np.arange(4)}})
    assert set(payload["checksums"]) == {"model.w", "model.b", "rng.np"}
    check_seal(payload, "f.pt")
    payload["model"]["w"][1] = 2.0
    with pytest.raises(ValueError, match=r"checkpoint f.pt is corrupt: tensor model.w differs from its checksum"):
        check_seal(payload, "f.pt")
    payload["model"]["w"][1] = 1.0
    del payload["model"]["b"]
    with pytest.raises(ValueError, match="tensor model.b is missing"):
        check_seal(payload, "f.pt")
    payload["model"]["b"], payload["model"]["extra"] = torch.zeros(2), torch.zeros(1)
    with pytest.raises(ValueError, match="tensor model.extra is not in its checksums"):
        check_seal(payload, "f.pt")
    check_seal({"model": {"w": torch.ones(1)}}, "old.pt")  # no checksums: a file from before seals


def test_a_checkpoint_is_sealed_and_bytes_flipped_on_disk_are_refused(trained, tmp_path):
    ckpt = load_checkpoint_file(trained)
    assert ckpt["checksums"] == checksums(ckpt) and any(k.startswith("model.") for k in ckpt["checksums"])
    assert any(k.startswith("optimizer.") for k in ckpt["checksums"])
    bad = tmp_path / "flipped.pt"
    bad.write_bytes(open(trained, "rb").read())
    _flip_in_member(str(bad))
    with pytest.raises(ValueError, match=rf"checkpoint {bad} is corrupt: tensor \S+ differs from its checksum"):
        load_checkpoint_file(str(bad))


def test_the_tensor_that_changed_is_named(trained, tmp_path):
    """An independent route to the same corruption: one value of one weight changed, the file saved
    again without a new seal; the error names that weight."""
    payload = torch.load(trained, weights_only=False)
    name = next(k for k, v in payload["model"].items() if v.is_floating_point() and v.numel() > 100)
    payload["model"][name].view(-1)[7] += 1.0
    bad = tmp_path / "edited.pt"
    torch.save(payload, bad)
    with pytest.raises(ValueError, match=rf"tensor model\.{name} differs from its checksum"):
        load_checkpoint_file(str(bad))


def test_nan_weights_are_refused_naming_the_tensor(trained, tmp_path):
    payload = torch.load(trained, weights_only=False)
    name = next(k for k, v in payload["model"].items() if v.is_floating_point())
    payload["model"][name].view(-1)[:3] = float("nan")
    bad = tmp_path / "nan.pt"
    torch.save(seal(payload), bad)  # sealed as it is: a run that diverged before it saved
    with pytest.raises(ValueError, match=rf"non-finite weights: 3 of the \d+ values of model\.{name} are NaN"):
        load_checkpoint_file(str(bad))


def test_a_file_from_before_seals_still_loads(trained, tmp_path):
    payload = torch.load(trained, weights_only=False)
    del payload["checksums"]
    old = tmp_path / "old.pt"
    torch.save(payload, old)
    assert "checksums" not in load_checkpoint_file(str(old))


def test_a_weights_file_is_sealed_too(trained, tmp_path):
    path = export_weights(load_checkpoint_file(trained), str(tmp_path / "w.weights.pt"))
    assert load_checkpoint_file(path)["weights_only"]
    _flip_in_member(path)
    with pytest.raises(ValueError, match="is corrupt: tensor model.* differs from its checksum"):
        load_checkpoint_file(path)


def test_weights_that_do_not_fit_their_agent_are_refused_naming_the_file(trained, tmp_path):
    from multion.sim.envs.env import make_vector_env
    from multion.train.checkpoint import checkpoint_env_config, load_policy

    payload = torch.load(trained, weights_only=False)
    name = next(k for k, v in payload["model"].items() if v.dim() == 2)
    payload["model"][name] = payload["model"][name][:, :-1].clone()
    bad = tmp_path / "resized.pt"
    torch.save(seal(payload), bad)
    ckpt = load_checkpoint_file(str(bad))
    env = make_vector_env(checkpoint_env_config(ckpt, {"num_episodes": 1}), num_envs=1, progress=False)
    try:
        with pytest.raises(ValueError, match=rf"checkpoint {bad}: its no_map weights do not fit .*{name} is"):
            load_policy(ckpt, env, torch.device("cpu"), "fp32")
    finally:
        env.close()


# -- counts that must agree ------------------------------------------------------------------------
def test_a_checkpoint_carries_counts_that_agree(trained):
    ckpt = load_checkpoint_file(trained)
    per = ckpt["config"]["ppo"]["num_steps"] * ckpt["num_envs"] * ckpt["world_size"]
    assert ckpt["steps_per_update"] == per == 6 * 2 * 1
    assert ckpt["step_base"] == [0, 0] and ckpt["env_steps"] == ckpt["update"] * per == 12


@pytest.mark.parametrize(
    "edit, says",
    [
        (
            {"update": 5},
            "env_steps 12 but update 5 gives 60 (12 env steps per update since update 0 at 0 env steps)",
        ),
        ({"env_steps": 13}, "env_steps 13 but update 1 gives 12"),
        (
            {"steps_per_update": 24},
            "steps_per_update 24 but its config's ppo.num_steps=6 x num_envs=2 x 1 rank(s) = 12",
        ),
        ({"num_envs": 4}, "num_envs 4 but its config's num_envs=2"),
        ({"world_size": 2}, "world_size 2 but the states of 1 rank(s)"),
        ({"agent_name": "proj_neural_map"}, "agent_name 'proj_neural_map' but its config's agent.name='no_map'"),
        ({"step_base": [3, 0]}, "env_steps 12 but update 1 gives"),
        ({"update": -1, "env_steps": -12}, "negative counts (update -1, env_steps -12)"),
    ],
)
def test_counts_that_disagree_are_refused_naming_the_file_and_the_fields(trained, tmp_path, edit, says):
    payload = torch.load(trained, weights_only=False)
    payload.update(edit)  # not a tensor: the seal does not cover it, the counts check does
    bad = tmp_path / "edited.pt"
    torch.save(payload, bad)
    with pytest.raises(ValueError) as e:
        load_checkpoint_file(str(bad))
    text = str(e.value)
    assert text.startswith(f"checkpoint {bad} is inconsistent: ") and says in text, text
    assert text.endswith("It was edited or damaged; resume from another checkpoint of the run")


def test_a_checkpoint_from_before_step_base_loads_and_its_resume_counts_from_there(trained, tmp_path):
    payload = torch.load(trained, weights_only=False)
    del payload["step_base"], payload["steps_per_update"]
    old = tmp_path / "old.pt"
    torch.save(payload, old)
    assert load_checkpoint_file(str(old))["update"] == 1
    tr = Trainer(tiny_cfg(tmp_path, total_steps=36, checkpoint_dir=str(tmp_path / "again")))
    res = tr.train(resume=str(old))
    new = load_checkpoint_file(res["checkpoint"])
    assert new["step_base"] == [1, 12] and new["update"] == 3 and new["env_steps"] == 36


def test_a_resume_on_other_envs_moves_the_step_base(trained, tmp_path):
    tr = Trainer(tiny_cfg(tmp_path, total_steps=60, num_envs=4, checkpoint_dir=str(tmp_path / "four")))
    res = tr.train(resume=trained)  # 12 env steps per update -> 24
    new = load_checkpoint_file(res["checkpoint"])
    assert new["steps_per_update"] == 24 and new["step_base"] == [1, 12]
    assert new["update"] == 4 and new["env_steps"] == 12 + 3 * 24  # 72 planned: whole updates of 24

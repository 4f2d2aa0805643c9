"""A checkpoint is data: a crafted ``.pt`` whose unpickling would run code is refused, naming the
type it holds, and nothing in it runs; a damaged one names what it lacks."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
import torch

from multion.train.checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_KEYS, load_checkpoint_file


class _Payload:
    """Unpickling this creates a file (what a hostile checkpoint would do: run anything)."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def plain_checkpoint() -> dict:
    """What a real checkpoint holds, in kind: tensors, numpy RNG state, python RNG state, plain values."""
    import random

    return {
        "format": CHECKPOINT_FORMAT,
        "config": {"agent": {"name": "no_map"}},
        "agent_name": "no_map",
        "model": {"w": torch.zeros(2)},
        "aux": {},
        "optimizer": {"state": {}, "param_groups": []},
        "update": 1,
        "env_steps": 8,
        "rng": {
            "torch": torch.get_rng_state(),
            "numpy": np.random.get_state(),
            "python": random.getstate(),
            "generator": torch.Generator().get_state(),
        },
        "env": {"positions": np.zeros((2, 3)), "flags": np.ones(2, bool), "step": np.int64(3)},
        "storage": {},
        "windows": {"episodes": [], "rewards": [], "episode_reward": np.zeros(2)},
    }


def test_plain_checkpoint_loads(tmp_path):
    path = tmp_path / "ok.pt"
    torch.save(plain_checkpoint(), path)
    ckpt = load_checkpoint_file(str(path))
    assert ckpt["env_steps"] == 8 and ckpt["rng"]["numpy"][0] == "MT19937"
    np.random.set_state(ckpt["rng"]["numpy"])  # the states restore as they were saved


def test_a_checkpoint_of_millions_of_small_objects_is_refused_before_unpickling(tmp_path, monkeypatch):
    """4M small ints in the pickle (about 20 MB, the shape of a memory bomb) against the 16 MiB bound;
    unpickling never starts (torch.load is not called)."""
    bomb = plain_checkpoint()
    bomb["windows"]["episodes"] = list(range(4_000_000))
    path = tmp_path / "bomb.pt"
    torch.save(bomb, path)
    monkeypatch.setattr(torch, "load", lambda *a, **k: pytest.fail("torch.load ran"))
    with pytest.raises(ValueError, match=r"bomb.pt is refused: its pickle holds 1\d.\d MiB, more than the 16.0 MiB"):
        load_checkpoint_file(str(path))
    monkeypatch.setattr("multion.core.memory.available_memory", lambda device: 1000)
    small = tmp_path / "small.pt"
    torch.save(plain_checkpoint(), small)
    with pytest.raises(ValueError, match=r"small.pt expands to .* more than the 1000 B of memory available"):
        load_checkpoint_file(str(small))


@pytest.mark.parametrize("where", ["top", "config", "rng"])
def test_crafted_checkpoint_is_refused_and_runs_nothing(tmp_path, where):
    marker = tmp_path / "ran"
    ckpt = plain_checkpoint()
    if where == "top":
        ckpt["extra"] = _Payload(str(marker))
    elif where == "config":
        ckpt["config"]["agent"]["hidden_size"] = _Payload(str(marker))
    else:
        ckpt["rng"]["python"] = _Payload(str(marker))
    path = tmp_path / "evil.pt"
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match=r"evil.pt is refused: it holds posix.system.*nothing in it was run"):
        load_checkpoint_file(str(path))
    assert not marker.exists()


def test_crafted_legacy_pickle_is_refused(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "legacy.pt"
    with open(path, "wb") as f:
        pickle.dump({"format": CHECKPOINT_FORMAT, "x": _Payload(str(marker))}, f, protocol=2)
    with pytest.raises(ValueError, match="legacy.pt is refused"):
        load_checkpoint_file(str(path))
    assert not marker.exists()


def test_missing_keys_and_format_are_named(tmp_path):
    ckpt = plain_checkpoint()
    del ckpt["optimizer"]
    ckpt["update"] = "one"
    torch.save(ckpt, tmp_path / "part.pt")
    with pytest.raises(ValueError, match=r"missing key\(s\) optimizer; wrong type of update"):
        load_checkpoint_file(str(tmp_path / "part.pt"))
    torch.save({"state_dict": {}}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not a multion checkpoint"):
        load_checkpoint_file(str(tmp_path / "foreign.pt"))
    assert set(CHECKPOINT_KEYS) >= {"config", "model", "rng", "env"}

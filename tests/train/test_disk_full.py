"""A full disk: the write that fails leaves no temporary file, the last good checkpoint stays, and
the run ends in one line naming the path, the free space and the ``resume=`` line."""

from __future__ import annotations

import errno
import os

import pytest
import torch

from multion.core.files import DiskFullError, atomic_path, is_disk_full
from multion.train.checkpoint import load_checkpoint_file
from multion.train.trainer import Trainer
from tests.train.test_trainer import tiny_cfg

#: What torch's zip writer raises when the disk fills (PyTorch 2.x, ``inline_container.cc``).
TORCH_FULL = (
    "[enforce fail at inline_container.cc:664] . unexpected pos 1472 vs 1360; "
    "PytorchStreamWriter failed writing file data/3: file write failed"
)


def test_what_counts_as_a_full_disk():
    assert is_disk_full(OSError(errno.ENOSPC, "No space left on device"))
    assert is_disk_full(OSError(errno.EDQUOT, "Disk quota exceeded"))
    assert is_disk_full(RuntimeError(TORCH_FULL))
    assert is_disk_full(Exception("(sqlite3.OperationalError) database or disk is full"))  # an mlflow store
    assert not is_disk_full(OSError(errno.EACCES, "Permission denied"))
    assert not is_disk_full(RuntimeError("shape mismatch"))


def test_atomic_path_replaces_on_success_and_removes_its_temporary_file_on_failure(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("old")
    with atomic_path(str(path)) as tmp:
        with open(tmp, "w") as f:
            f.write("new")
    assert path.read_text() == "new"
    with pytest.raises(DiskFullError, match=r"could not write the job record .*a.txt: no space left on its disk \("):
        with atomic_path(str(path), "job record") as tmp:
            with open(tmp, "w") as f:
                f.write("half")
            raise OSError(errno.ENOSPC, "No space left on device")
    with pytest.raises(ValueError, match="other"):
        with atomic_path(str(path)) as tmp:
            open(tmp, "w").close()
            raise ValueError("other")
    assert path.read_text() == "new" and os.listdir(tmp_path) == ["a.txt"]


def test_a_disk_that_fills_during_training_keeps_the_last_checkpoint_and_names_the_resume(tmp_path, monkeypatch):
    cfg = tiny_cfg(tmp_path, checkpoint_every=2)  # checkpoints after updates 2 and 4
    save, calls = torch.save, []

    def filling(obj, f, *a, **k):
        calls.append(f)
        if len(calls) == 2:  # the second checkpoint: half written, then the disk is full
            with open(f, "wb") as out:
                out.write(b"PK\x03\x04 half")
            raise RuntimeError(TORCH_FULL)
        return save(obj, f, *a, **k)

    monkeypatch.setattr(torch, "save", filling)
    with pytest.raises(SystemExit) as e:
        Trainer(cfg).train()
    monkeypatch.setattr(torch, "save", save)
    text = str(e.value.code)
    kept = os.path.join(cfg["checkpoint_dir"], "ckpt_000002.pt")
    assert "\n" not in text
    assert text.startswith("training stopped: could not write the checkpoint ") and "ckpt_000004.pt" in text
    assert f"the last checkpoint is kept: {kept}; free space and continue with: multion train resume={kept}" in text
    assert sorted(os.listdir(cfg["checkpoint_dir"])) == ["ckpt_000002.pt", "latest.pt"]  # no .tmp, no lock
    assert load_checkpoint_file(kept)["update"] == 2


def test_a_store_that_fails_under_training_ends_it_in_one_line_keeping_the_checkpoint(tmp_path, monkeypatch):
    from multion.train.tracking import TrackingStoreError

    cfg = tiny_cfg(tmp_path, checkpoint_every=2)
    tr = Trainer(cfg)
    log = tr.tracker.log_metrics

    def failing(metrics, step):
        if tr.update >= 3:
            raise TrackingStoreError("the mlflow store sqlite:///x/mlflow.db failed under run r: x no longer exists")
        return log(metrics, step)

    monkeypatch.setattr(tr.tracker, "log_metrics", failing)
    monkeypatch.setattr(tr.tracker, "end", lambda status="FINISHED": (_ for _ in ()).throw(TrackingStoreError("end")))
    with pytest.raises(SystemExit) as e:
        tr.train()
    kept = os.path.join(cfg["checkpoint_dir"], "ckpt_000002.pt")
    assert str(e.value.code) == (
        "training stopped: the mlflow store sqlite:///x/mlflow.db failed under run r: x no longer exists; "
        f"the last checkpoint is kept: {kept}; continue with: multion train resume={kept}"
    )

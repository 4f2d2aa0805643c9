"""A pending file (``mlflow_pending_<run>.jsonl``) is untrusted input: a crafted one cannot upload
files from outside the run's folder, log to another run, forge mlflow's tags, flip a finished run's
status or point the replay at a store of its choosing.  Each refusal names the line, and nothing is
sent.  A genuine file still replays (into a local store given with ``uri``)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from multion.train.tracking import (
    PENDING_PREFIX,
    MlflowTracker,
    MlflowTrackerConfig,
    PendingFileError,
    read_runs,
    replay_pending,
)

RUN = "0123456789abcdef0123456789abcdef"
SERVER = "http://127.0.0.1:9"  # the discard port: nothing answers


def write(folder: Path, ops, run_id: str = RUN) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{PENDING_PREFIX}{run_id}.jsonl"
    with open(path, "w") as f:
        for op in ops:
            f.write((op if isinstance(op, str) else json.dumps({"run_id": run_id, "uri": SERVER, **op})) + "\n")
    return path


def metrics(step: int = 1):
    return {"op": "log_batch", "metrics": [["train/fps", 1.0, 1700000000000, step]]}


CRAFTED = {
    "passwd": (
        {"op": "log_artifact", "local_path": "/etc/passwd", "artifact_path": "x"},
        r":2: local_path='/etc/passwd' is outside the run's folder",
    ),
    "other run": ({"op": "log_batch", "run_id": "f" * 32, "metrics": []}, r":2: run_id='f{32}', but the file is run"),
    "mlflow tag": ({"op": "log_batch", "tags": [["mlflow.user", "someone"]]}, r":2: tag 'mlflow.user' is mlflow's own"),
    "parent tag": ({"op": "log_batch", "tags": [["mlflow.parentRunId", "f" * 32]]}, r":2: tag 'mlflow.parentRunId'"),
    "unknown op": ({"op": "delete_run"}, r":2: op='delete_run' is not a logging call"),
    "extra field": (
        {"op": "log_text", "text": "x", "artifact_file": "a.txt", "code": "rm"},
        r":2: log_text has unexpected field\(s\) code",
    ),
    "escape path": (
        {"op": "log_text", "text": "x", "artifact_file": "../../other/a.txt"},
        r":2: artifact_file='../../other/a.txt' is not a relative",
    ),
    "abs path": ({"op": "log_dict", "obj": {}, "artifact_file": "/tmp/a.json"}, r":2: artifact_file='/tmp/a.json'"),
    "other uri": (
        {"op": "log_batch", "uri": "sqlite:////tmp/multion_forged.db", "metrics": []},
        r":2: uri='sqlite:////tmp/multion_forged.db' differs",
    ),
    "bad status": ({"op": "set_terminated", "status": "DELETED", "end_time": 1}, r":2: status='DELETED'"),
    "bad metric": ({"op": "log_batch", "metrics": [["m", "1; drop", 1, 1]]}, r":2: metric 'm' must be"),
}


@pytest.mark.parametrize("case", sorted(CRAFTED))
def test_crafted_call_is_refused_with_its_line(tmp_path, case):
    op, match = CRAFTED[case]
    path = write(tmp_path / "ckpt", [metrics(), op])
    with pytest.raises(PendingFileError, match=match):
        replay_pending(str(path))
    assert path.exists() and not path.with_name(path.name + ".uploaded").exists()


def test_symlink_out_of_the_folder_and_a_forged_store_are_refused(tmp_path):
    folder = tmp_path / "ckpt"
    folder.mkdir()
    (folder / "link.pt").symlink_to("/etc/passwd")
    path = write(folder, [{"op": "log_artifact", "local_path": str(folder / "link.pt"), "artifact_path": None}])
    with pytest.raises(PendingFileError, match=":1: local_path=.*link.pt' is outside the run's folder"):
        replay_pending(str(path))
    db = tmp_path / "forged" / "x.db"
    path = write(tmp_path / "c2", [dict(metrics(), uri=f"sqlite:///{db}")])
    with pytest.raises(PendingFileError, match=r":1: uri='sqlite:///.*' is not an mlflow server"):
        replay_pending(str(path))
    assert not db.parent.exists()  # no database was created at the file's path of choice


def test_file_name_and_first_record_fix_the_run(tmp_path):
    path = write(tmp_path, [metrics()])
    wrong = path.with_name("notes.jsonl")
    os.replace(path, wrong)
    with pytest.raises(PendingFileError, match="not a pending file name"):
        replay_pending(str(wrong))
    path = write(tmp_path, [metrics()], run_id="a" * 32)
    renamed = path.with_name(f"{PENDING_PREFIX}{'b' * 32}.jsonl")
    os.replace(path, renamed)
    with pytest.raises(PendingFileError, match=":1: run_id='a{32}', but the file is run 'b{32}'"):
        replay_pending(str(renamed))
    path = write(tmp_path / "broken", [metrics(), "{not json", metrics(2)])
    with pytest.raises(PendingFileError, match=":2: not JSON"):
        replay_pending(str(path))


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return str(tmp_path_factory.mktemp("mlruns"))


def test_a_finished_run_is_not_flipped_and_a_genuine_file_replays(store, tmp_path):
    tr = MlflowTracker(MlflowTrackerConfig(uri=store, experiment="pending_safety"))
    run_id = tr.start(params={"seed": 0})
    tr.end("FINISHED")
    folder = tmp_path / "ckpt"
    art = folder / "ckpt_000001.pt"
    write(folder, [])
    art.write_bytes(b"w" * 10)
    ops = [
        metrics(8),
        {"op": "log_artifact", "local_path": str(art), "artifact_path": "checkpoints"},
        {"op": "set_terminated", "status": "FAILED", "end_time": 1},
    ]
    path = write(folder, ops, run_id=run_id)
    with pytest.raises(PendingFileError, match=r":3: set_terminated FAILED of run .* already shows FINISHED"):
        replay_pending(str(path), uri=store)
    path = write(folder, ops[:2], run_id=run_id)
    res = replay_pending(str(path), uri=store)
    assert res["calls"] == 2 and res["metrics"] == 1
    run = [r for r in read_runs(store, "pending_safety") if r["run_id"] == run_id][0]
    assert run["status"] == "FINISHED" and run["metrics"]["train/fps"] == 1.0


def test_resume_refuses_a_crafted_file_in_the_checkpoint_folder(store, tmp_path):
    folder = tmp_path / "ckpt"
    tr = MlflowTracker(MlflowTrackerConfig(uri=store, experiment="pending_safety"))
    run_id = tr.start(params={"checkpoint_dir": str(folder)})
    tr.end("KILLED")
    write(folder, [{"op": "log_artifact", "local_path": "/etc/passwd", "artifact_path": "x"}], run_id=run_id)
    again = MlflowTracker(MlflowTrackerConfig(uri=store, experiment="pending_safety"))
    with pytest.raises(PendingFileError, match=":1: local_path='/etc/passwd' is outside the run's folder"):
        again.start(params={"checkpoint_dir": str(folder)}, run_id=run_id)

"""One tracking server: a real ``mlflow server`` (sqlite backend, local artifact destination) that
the tests start on a free loopback port, stop and start again on the same port and database.

- two ``multion train`` jobs log to it at the same time and both runs are complete;
- the server goes away mid-run: the tracker keeps the calls (memory + pending file), says so once,
  sends them when the server is back, and every metric step lands in the run;
- the server is still away at ``end()``: the pending file stays and ``replay_pending`` uploads it.

Starting the server costs 10-40 s on this 2-core machine (mlflow's schema migrations on a new
database, then uvicorn), so one server serves the whole module.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from multion.train.tracking import (
    PENDING_PREFIX,
    MlflowTracker,
    MlflowTrackerConfig,
    metric_history,
    read_runs,
    replay_pending,
)
from tests.cli.test_cli import TINY
from tests.run_multion import multion_argv, multion_env

pytestmark = pytest.mark.slow

START_TIMEOUT_S = 240


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class MlflowServer:
    """``mlflow server`` with a sqlite store and a local artifact destination under ``root``."""

    def __init__(self, root: Path, port: int):
        self.root, self.port = root, port
        self.db = root / "mlflow.db"
        self.artifacts = root / "artifacts"
        self.proc: subprocess.Popen | None = None
        self.starts = 0

    @property
    def uri(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _stderr_tail(self) -> str:
        path = self.root / f"server{self.starts}.err"
        return path.read_text(errors="replace")[-4000:] if path.exists() else "(no stderr file)"

    def start(self) -> None:
        assert self.proc is None, "server already running"
        self.starts += 1
        cmd = [
            sys.executable,
            "-m",
            "mlflow",
            "server",
            "--backend-store-uri",
            f"sqlite:///{self.db}",
            "--artifacts-destination",
            str(self.artifacts),
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--workers",
            "1",
        ]
        # No job runner (it starts ~8 huey consumers that this test does not need).
        env = dict(os.environ, MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false")
        with (
            open(self.root / f"server{self.starts}.out", "w") as out,
            open(self.root / f"server{self.starts}.err", "w") as err,
        ):
            self.proc = subprocess.Popen(
                cmd, stdout=out, stderr=err, env=env, cwd=self.root, start_new_session=True
            )  # its own group: uvicorn is a child
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if self.proc.poll() is not None:
                code, self.proc = self.proc.returncode, None
                pytest.fail(
                    f"mlflow server exited with code {code} before answering on {self.uri}/health; "
                    f"stderr:\n{self._stderr_tail()}"
                )
            try:
                with urllib.request.urlopen(f"{self.uri}/health", timeout=2) as r:
                    if r.status == 200 and r.read().strip() == b"OK":
                        return
            except OSError:
                pass
            if time.monotonic() > deadline:
                self.stop()
                pytest.fail(
                    f"mlflow server did not answer on {self.uri}/health within {START_TIMEOUT_S} s; "
                    f"stderr:\n{self._stderr_tail()}"
                )
            time.sleep(0.5)

    def stop(self, kill: bool = False) -> None:
        """Stop the server's process group (``kill``: SIGKILL at once, as a crash would)."""
        if self.proc is None:
            return
        pgid = self.proc.pid
        try:
            os.killpg(pgid, signal.SIGKILL if kill else signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(pgid, signal.SIGKILL)
                self.proc.wait(timeout=30)
        except ProcessLookupError:
            pass
        # uvicorn (a child in the same group) may outlive the parent for a moment.
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                os.killpg(pgid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.2)
        self.proc = None
        with socket.socket() as s:
            assert s.connect_ex(("127.0.0.1", self.port)) != 0, f"{self.uri} still answers after stop"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = MlflowServer(tmp_path_factory.mktemp("mlflow_server"), _free_port())
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture
def live(server):
    """The module's server, running (a test before may have left it stopped)."""
    if server.proc is None:
        server.start()
    return server


def _steps_values(uri, run_id, key):
    hist = metric_history(uri, run_id, key)
    return [s for s, _ in hist], [v for _, v in hist]


def _run(uri, run_id):
    from mlflow import MlflowClient

    return MlflowClient(tracking_uri=uri).get_run(run_id)


def _artifacts(uri, run_id, path=None):
    from mlflow import MlflowClient

    return sorted(a.path for a in MlflowClient(tracking_uri=uri).list_artifacts(run_id, path))


# -- two jobs, one server -------------------------------------------------------------------------
def test_two_concurrent_train_jobs_log_to_one_server(live, tmp_path):
    env = multion_env()
    procs = []
    for i in range(2):
        args = [
            *multion_argv(["train"]),
            *TINY,
            f"tracking.uri={live.uri}",
            "tracking.experiment=two_jobs",
            f"run_name=job{i}",
            f"seed={i}",
            f"checkpoint_dir={tmp_path / f'ckpt{i}'}",
            f"hydra.run.dir={tmp_path / f'hydra{i}'}",
        ]
        procs.append(
            subprocess.Popen(args, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        )
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, out[-3000:] + err[-3000:]
        assert "trained 32 env steps in 2 updates" in out
        assert "unreachable" not in err, err[-3000:]

    runs = {r["run_name"]: r for r in read_runs(live.uri, "two_jobs")}
    assert sorted(runs) == ["job0", "job1"]
    for i in range(2):
        run = runs[f"job{i}"]
        assert run["status"] == "FINISHED"
        assert run["tags"]["seed"] == str(i) and run["tags"]["agent"] == "no_map"
        assert run["params"]["agent.hidden_size"] == "32" and run["params"]["seed"] == str(i)
        assert run["params"]["checkpoint_dir"] == str(tmp_path / f"ckpt{i}")
        for key in ("train/fps", "loss/policy_loss", "eval/success", "eval/spl"):
            assert key in run["metrics"], f"{key} missing from job{i}: {sorted(run['metrics'])}"
        assert _steps_values(live.uri, run["run_id"], "train/fps")[0] == [16, 32]
        assert _steps_values(live.uri, run["run_id"], "eval/success")[0] == [32]
        eval_json = json.loads((tmp_path / f"ckpt{i}" / "eval.json").read_text())
        assert run["metrics"]["eval/success"] == pytest.approx(eval_json["summary"]["success"])
        assert _artifacts(live.uri, run["run_id"], "checkpoints") == ["checkpoints/ckpt_000002.pt"]
        assert {"config.yaml", "checkpoints", "eval"} <= set(_artifacts(live.uri, run["run_id"]))
        # The artifact went through the server into its --artifacts-destination folder.
        stored = list(live.artifacts.rglob(f"{run['run_id']}/artifacts/checkpoints/ckpt_000002.pt"))
        assert len(stored) == 1
        assert stored[0].read_bytes() == (tmp_path / f"ckpt{i}" / "ckpt_000002.pt").read_bytes()
        assert not list((tmp_path / f"ckpt{i}").glob(f"{PENDING_PREFIX}*"))


# -- the server goes away mid-run -----------------------------------------------------------------
def _tracker(uri, experiment, **kw) -> MlflowTracker:
    return MlflowTracker(MlflowTrackerConfig(uri=uri, experiment=experiment, **kw))


def test_server_down_mid_run_then_back(live, tmp_path, capsys):
    ckpt = tmp_path / "ckpt.pt"
    ckpt.write_bytes(b"weights" * 100)
    tr = _tracker(live.uri, "outage", pending_dir=str(tmp_path / "pending"), retry_interval_s=2.0)
    run_id = tr.start(params={"ppo": {"lr": 0.1}, "seed": 4}, tags={"agent": "no_map"})
    for step in (1, 2, 3):
        tr.log_metrics({"train/fps": 100.0 + step, "loss/value": step / 10}, step=step)

    live.stop(kill=True)
    t0 = time.monotonic()
    tr.log_metrics({"train/fps": 104.0, "loss/value": 0.4}, step=4)  # fails: ~3 s of mlflow retries
    first = time.monotonic() - t0
    assert first < 15, f"the first call to a dead server took {first:.1f} s"
    t0 = time.monotonic()
    tr.log_metrics({"train/fps": 105.0, "loss/value": 0.5}, step=5)  # kept: no network at all
    tr.log_artifact(str(ckpt), "checkpoints")
    tr.set_tags({"phase": "offline"})
    assert time.monotonic() - t0 < 1.0
    time.sleep(2.1)  # past retry_interval_s: the next call tries once (no mlflow retries) and fails
    t0 = time.monotonic()
    tr.log_metrics({"train/fps": 106.0, "loss/value": 0.6}, step=6)
    assert time.monotonic() - t0 < 2.0

    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "unreachable" in ln]
    assert len(lines) == 1, err
    assert live.uri in lines[0] and "training continues" in lines[0] and "Connection refused" in lines[0]
    pending = tmp_path / "pending" / f"{PENDING_PREFIX}{run_id}.jsonl"
    assert tr.pending_file == pending and str(pending) in lines[0]
    ops = [json.loads(ln) for ln in pending.read_text().splitlines()]
    assert [op["op"] for op in ops] == ["log_batch", "log_batch", "log_artifact", "log_batch", "log_batch"]
    assert [m[3] for op in ops for m in op.get("metrics", []) if m[0] == "train/fps"] == [4, 5, 6]
    assert len(tr.pending) == 5

    live.start()  # same port, same sqlite database
    tr.log_metrics({"train/fps": 107.0, "loss/value": 0.7}, step=7)  # > retry_interval_s: all sent
    assert tr.pending == [] and not pending.exists()
    assert "reachable again: sent the 6 kept call(s)" in capsys.readouterr().err
    tr.log_metrics({"train/fps": 108.0, "loss/value": 0.8}, step=8)
    tr.end()

    steps, values = _steps_values(live.uri, run_id, "train/fps")
    assert steps == [1, 2, 3, 4, 5, 6, 7, 8]
    assert values == [101.0, 102.0, 103.0, 104.0, 105.0, 106.0, 107.0, 108.0]
    assert _steps_values(live.uri, run_id, "loss/value")[1] == pytest.approx([s / 10 for s in range(1, 9)])
    run = _run(live.uri, run_id)
    assert run.info.status == "FINISHED"
    assert run.data.tags["phase"] == "offline" and run.data.params["ppo.lr"] == "0.1"
    assert _artifacts(live.uri, run_id, "checkpoints") == ["checkpoints/ckpt.pt"]


def test_server_still_down_at_end_then_replay(live, tmp_path, capsys):
    ckpt_dir = tmp_path / "ckpt"
    ckpt_dir.mkdir()
    (ckpt_dir / "ckpt_000002.pt").write_bytes(b"w" * 1000)
    # No pending_dir: the pending file goes next to the run's checkpoints (params' checkpoint_dir).
    tr = _tracker(live.uri, "outage_end", retry_interval_s=3600)
    run_id = tr.start(params={"checkpoint_dir": str(ckpt_dir), "seed": 1})
    tr.log_metrics({"train/fps": 10.0}, step=16)
    live.stop(kill=True)
    tr.log_metrics({"train/fps": 20.0}, step=32)
    tr.log_metrics({"eval/success": 0.5}, step=32)
    tr.log_artifact(str(ckpt_dir / "ckpt_000002.pt"), "checkpoints")
    t0 = time.monotonic()
    tr.end("FINISHED")  # one more try (mlflow's 2 retries), then the file stays
    assert time.monotonic() - t0 < 15

    pending = ckpt_dir / f"{PENDING_PREFIX}{run_id}.jsonl"
    err = capsys.readouterr().err
    assert err.count("unreachable") == 2, err  # once when it went away, once at the end
    end_line = [ln for ln in err.splitlines() if "at the end of run" in ln][0]
    assert f"python -m multion.train.tracking replay {pending}" in end_line
    assert "4 calls (metrics of step 32, 1 artifact, the final status)" in end_line
    ops = [json.loads(ln) for ln in pending.read_text().splitlines()]
    assert [op["op"] for op in ops] == ["log_batch", "log_batch", "log_artifact", "set_terminated"]
    assert all(op["run_id"] == run_id and op["uri"] == live.uri for op in ops)

    # Still down: the replay fails, says so, and keeps every call for the next try.
    with pytest.raises(RuntimeError, match=r"stopped at call 1 of 4.*run the replay again"):
        replay_pending(str(pending))
    assert len(pending.read_text().splitlines()) == 4

    live.start()
    run = _run(live.uri, run_id)
    assert run.info.status == "RUNNING" and _steps_values(live.uri, run_id, "train/fps")[0] == [16]
    res = replay_pending(str(pending))
    assert res == {"run_id": run_id, "uri": live.uri, "calls": 4, "metrics": 2, "skipped": []}
    assert not pending.exists() and pending.with_name(pending.name + ".uploaded").exists()

    assert _steps_values(live.uri, run_id, "train/fps") == ([16, 32], [10.0, 20.0])
    assert _steps_values(live.uri, run_id, "eval/success") == ([32], [0.5])
    run = _run(live.uri, run_id)
    assert run.info.status == "FINISHED" and run.info.end_time == ops[-1]["end_time"]
    assert _artifacts(live.uri, run_id, "checkpoints") == ["checkpoints/ckpt_000002.pt"]

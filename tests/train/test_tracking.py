"""Tests of multion.train.tracking against a temporary local mlflow store (never the real cwd).

Creating a fresh sqlite store costs ~3 s on an idle machine (mlflow runs ~70 alembic schema
migrations; much more on a loaded one), so the tests share one module-scoped store, each with its
own experiment.
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from pathlib import Path

import pytest
import yaml

from multion.train.tracking import (
    TRACKERS,
    MlflowTracker,
    MlflowTrackerConfig,
    NullTracker,
    Tracker,
    build_tracker,
    flatten_config,
    git_commit,
    metric_history,
    read_runs,
    resolve_tracking_uri,
    run_tags,
)

NESTED = {
    "agent": {"name": "ppo", "hidden": 512},
    "ppo": {"clip": 0.2, "epochs": 4, "lr": 2.5e-4},
    "sensors": ["rgb", "depth"],
    "aux": {"losses": [{"name": "direction", "weight": 0.5}]},
    "seed": 3,
    "note": None,
}


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("mlflow_store") / "mlruns"


def _tracker(store: Path, experiment: str, **kw) -> MlflowTracker:
    return build_tracker({"name": "mlflow", "uri": str(store), "experiment": experiment, **kw})


def _client(store: Path):
    from mlflow import MlflowClient

    return MlflowClient(tracking_uri=resolve_tracking_uri(str(store))[0])


def _history(client, run_id, key):
    return [(m.step, m.value) for m in sorted(client.get_metric_history(run_id, key), key=lambda m: m.step)]


# -- pure helpers -----------------------------------------------------------------------------
def test_flatten_config():
    flat = flatten_config(NESTED)
    assert flat["ppo.clip"] == 0.2
    assert flat["agent.name"] == "ppo"
    assert flat["sensors"] == "rgb,depth"
    assert flat["aux.losses.0.weight"] == 0.5
    assert flat["note"] is None

    @dataclasses.dataclass
    class Cfg:
        name: str = "x"
        dims: tuple = (1, 2)

    assert flatten_config({"a": Cfg()}) == {"a.name": "x", "a.dims": "1,2"}
    assert flatten_config({"empty": {}, "none": []}) == {"empty": "{}", "none": ""}


def test_run_tags():
    cfg = {
        "agent": {"name": "no_map", "hidden_size": 512},
        "seed": 7,
        "scene": {"name": "procedural"},
        "loss": {"rl": {"name": "ppo"}, "aux": {"distance": {"name": "distance"}, "direction": {"name": "direction"}}},
        "dataset": {"num_goals": 3},
    }
    assert run_tags(cfg) == {
        "agent": "no_map",
        "seed": "7",
        "scene": "procedural",
        "rl_loss": "ppo",
        "aux_losses": "direction,distance",
        "num_goals": "3",
    }
    assert run_tags({"loss": {"aux": {}}}) == {"aux_losses": "none"}
    assert run_tags(None) == {}


def test_registry_and_build():
    assert set(TRACKERS.names()) >= {"mlflow", "none"}
    assert isinstance(build_tracker(None), NullTracker)
    assert isinstance(build_tracker({"name": "none"}), NullTracker)
    t = build_tracker({"name": "mlflow", "uri": "http://localhost:5000", "experiment": "e"})
    assert isinstance(t, MlflowTracker) and t.config.uri == "http://localhost:5000"
    assert isinstance(build_tracker(MlflowTrackerConfig(experiment="e")), MlflowTracker)
    with pytest.raises(LookupError):
        build_tracker({"name": "mlfow"})
    with pytest.raises(LookupError):
        build_tracker({"name": "mlflow", "experimnt": "x"})


def test_git_commit_is_a_sha_or_unknown():
    sha = git_commit()
    assert sha == "unknown" or (len(sha) == 40 and all(c in "0123456789abcdef" for c in sha))


# -- null tracker -----------------------------------------------------------------------------
def test_null_tracker_is_a_noop(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a.txt").write_text("x")
    for tracker in (build_tracker({"name": "none"}), Tracker()):
        with tracker:
            assert tracker.start(params=NESTED, tags={"a": "b"}, run_name="r") is None
            tracker.log_metrics({"train/reward": 1.0, "bad": math.nan}, step=1)
            tracker.log_artifact(str(tmp_path / "a.txt"))
            tracker.log_dict({"a": 1}, "a.json")
            tracker.set_tags({"x": "y"})
        tracker.end("FAILED")
        assert tracker.run_id is None and not tracker.enabled
    assert read_runs(str(tmp_path / "no_store"), "multion") == []
    assert read_runs("", "multion") == []  # no ./mlruns: nothing read, nothing created
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


# -- mlflow tracker ---------------------------------------------------------------------------
def test_default_uri_is_mlruns_in_cwd(store, monkeypatch):
    # The first mlflow test: it creates the module's store as ``<cwd>/mlruns`` (a store costs a
    # few seconds of schema migrations, so the later tests reuse it through its explicit path).
    cwd = store.parent
    monkeypatch.chdir(cwd)
    t = build_tracker({"name": "mlflow"})
    assert t.config.uri == ""
    t.start(params={"a": {"b": 1}}, tags={"agent": "x"})
    t.log_metrics({"train/reward": 1.0}, step=0)
    t.end()
    assert (cwd / "mlruns" / "mlflow.db").is_file()
    assert any((cwd / "mlruns" / "artifacts").rglob("config.yaml"))
    assert sorted(os.listdir(cwd)) == ["mlruns"]
    rows = read_runs("", "multion")
    assert [r["run_id"] for r in rows] == [t.run_id]
    assert rows[0]["params"]["a.b"] == "1"


def test_run_logs_params_tags_metrics_artifacts(store, tmp_path):
    tracker = _tracker(store, "basic")
    run_id = tracker.start(params=NESTED, tags={"agent": "ppo", "seed": 3}, run_name="r0")
    assert run_id == tracker.run_id
    for step in (0, 128, 256):
        tracker.log_metrics(
            {"train/reward": step / 128, "loss/value": 1.0 / (step + 1), "aux/direction/accuracy": 0.5},
            step=step,
        )
    extra = tmp_path / "notes.txt"
    extra.write_text("hello")
    tracker.log_artifact(str(extra))
    tracker.log_artifact(str(extra), artifact_path="sub")
    tracker.log_dict({"success": [1, 0]}, "eval/summary.json")
    tracker.set_tags({"phase": "train"})
    tracker.end()

    client = _client(store)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert run.info.run_name == "r0"
    assert run.data.params["ppo.clip"] == "0.2"
    assert run.data.params["sensors"] == "rgb,depth"
    tags = run.data.tags
    assert tags["agent"] == "ppo" and tags["seed"] == "3" and tags["phase"] == "train"
    assert tags["git_commit"] == git_commit()
    assert tags["multion_version"]
    assert _history(client, run_id, "train/reward") == [(0, 0.0), (128, 1.0), (256, 2.0)]
    assert [s for s, _ in _history(client, run_id, "aux/direction/accuracy")] == [0, 128, 256]
    assert metric_history(str(store), run_id, "loss/value")[-1] == (256, pytest.approx(1 / 257))

    arts = {a.path for a in client.list_artifacts(run_id)}
    assert {"config.yaml", "notes.txt", "sub", "eval"} <= arts
    local = Path(client.download_artifacts(run_id, "config.yaml", str(tmp_path)))
    assert yaml.safe_load(local.read_text()) == NESTED
    # The artifacts live inside the store folder, not in the current directory.
    assert run.info.artifact_uri.startswith((store / "artifacts").as_uri())

    rows = read_runs(str(store), "basic")
    assert len(rows) == 1 and rows[0]["run_id"] == run_id
    assert rows[0]["metrics"]["train/reward"] == 2.0
    assert rows[0]["params"]["agent.hidden"] == "512"
    assert read_runs(str(store), "basic", "tags.agent = 'sac'") == []
    assert read_runs(str(store), "no_such_experiment") == []


def test_failed_status_and_context_manager(store):
    t = _tracker(store, "status")
    with pytest.raises(ZeroDivisionError):
        with t:
            t.start(params={"a": 1})
            _ = 1 / 0
    t2 = _tracker(store, "status")
    t2.start(params={"a": 2})
    t2.end("KILLED")
    t2.end("FINISHED")  # already ended: no-op
    with pytest.raises(RuntimeError, match="ended"):
        t2.log_metrics({"x": 1.0}, step=0)
    with pytest.raises(RuntimeError, match="start"):
        _tracker(store, "status").log_metrics({"x": 1.0}, step=0)
    client = _client(store)
    assert client.get_run(t.run_id).info.status == "FAILED"
    assert client.get_run(t2.run_id).info.status == "KILLED"
    with pytest.raises(ValueError):
        t3 = _tracker(store, "status")
        t3.start()
        t3.end("DONE")
    t3.end()


def test_resume_appends_to_the_same_run(store, capsys):
    first = _tracker(store, "resume")
    run_id = first.start(params=NESTED, tags={"agent": "ppo"})
    first.log_metrics({"train/reward": 1.0}, step=10)
    first.end("KILLED")

    again = _tracker(store, "resume")
    assert again.start(params={**NESTED, "resume": True}, tags={"agent": "ppo"}, run_id=run_id) == run_id
    again.log_metrics({"train/reward": 2.0}, step=20)
    again.end()

    client = _client(store)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert run.data.tags["resumed"] == "true"
    assert run.data.params["resume"] == "True" and run.data.params["ppo.clip"] == "0.2"
    assert _history(client, run_id, "train/reward") == [(10, 1.0), (20, 2.0)]
    assert len(read_runs(str(store), "resume")) == 1

    with pytest.warns(RuntimeWarning, match="differ"):
        third = _tracker(store, "resume")
        third.start(params={**NESTED, "seed": 4}, run_id=run_id)
    third.end()
    assert client.get_run(run_id).data.params["seed"] == "3"
    # A run id the store does not hold (a checkpoint from another store): a new run here, said in one line.
    other = _tracker(store, "resume")
    new_id = other.start(params={"a": 1}, run_id="0" * 32)
    other.end()
    assert new_id != "0" * 32 and len(read_runs(str(store), "resume")) == 2
    assert f"mlflow run {'0' * 32} of the checkpoint is not in" in capsys.readouterr().out


def test_a_resume_from_an_older_checkpoint_does_not_log_held_points_twice(store):
    """Killed at step 36 after a checkpoint at 24: the resumed run replays 36 (the same values, a
    deterministic run) and goes on; each step is held once."""
    first = _tracker(store, "replay")
    run_id = first.start(params=NESTED)
    for step in (12, 24, 36):
        first.log_metrics({"train/reward": step / 10, "loss/value": -step}, step=step)
    first.end("KILLED")
    again = _tracker(store, "replay")
    again.start(params=NESTED, run_id=run_id)
    for step in (36, 48):
        again.log_metrics({"train/reward": step / 10, "loss/value": -step, "eval/success": 0.5}, step=step)
    again.end()
    client = _client(store)
    assert _history(client, run_id, "train/reward") == [(12, 1.2), (24, 2.4), (36, 3.6), (48, 4.8)]
    assert [s for s, _ in _history(client, run_id, "loss/value")] == [12, 24, 36, 48]
    assert _history(client, run_id, "eval/success") == [(36, 0.5), (48, 0.5)]  # a key it did not hold


def test_parent_run(store):
    parent = _tracker(store, "nested")
    pid = parent.start(params={"sweep": 1})
    child = _tracker(store, "nested")
    child.start(params={"a": 1}, parent_run_id=pid)
    child.end()
    parent.end()
    assert _client(store).get_run(child.run_id).data.tags["mlflow.parentRunId"] == pid


def test_two_trackers_do_not_mix(store):
    a, b = _tracker(store, "two"), _tracker(store, "two")
    ra = a.start(params={"who": "a"}, tags={"agent": "a"})
    rb = b.start(params={"who": "b"}, tags={"agent": "b"})
    assert ra != rb
    for step in range(3):
        a.log_metrics({"train/reward": float(step)}, step=step)
        b.log_metrics({"train/reward": 10.0 + step}, step=step)
    b.end("FAILED")
    a.log_metrics({"train/reward": 3.0}, step=3)
    a.end()
    client = _client(store)
    assert _history(client, ra, "train/reward") == [(0, 0.0), (1, 1.0), (2, 2.0), (3, 3.0)]
    assert _history(client, rb, "train/reward") == [(0, 10.0), (1, 11.0), (2, 12.0)]
    assert client.get_run(ra).data.params["who"] == "a" and client.get_run(ra).info.status == "FINISHED"
    assert client.get_run(rb).data.tags["agent"] == "b" and client.get_run(rb).info.status == "FAILED"
    import mlflow

    assert mlflow.active_run() is None  # no global run state was touched


def test_nan_metric_skipped_with_one_warning(store):
    t = _tracker(store, "nan")
    t.start(params={})
    with pytest.warns(RuntimeWarning, match="non-finite") as rec:
        t.log_metrics({"train/reward": math.nan, "loss/value": 0.5, "x": math.inf}, step=0)
    assert len([w for w in rec if issubclass(w.category, RuntimeWarning)]) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        t.log_metrics({"train/reward": math.nan, "loss/value": 0.25}, step=1)  # no second warning
    t.end()
    client = _client(store)
    assert _history(client, t.run_id, "train/reward") == []
    assert _history(client, t.run_id, "loss/value") == [(0, 0.5), (1, 0.25)]


def test_many_params_and_long_values(store):
    params = {f"group{i}": {f"k{j}": j for j in range(30)} for i in range(8)}  # 240 params
    params["long"] = "x" * 10000
    t = _tracker(store, "many")
    t.start(params=params)
    t.end()
    got = _client(store).get_run(t.run_id).data.params
    assert len(got) == 241 and got["group7.k29"] == "29"
    assert len(got["long"]) == 6000


# -- experiments and runs a person can tell apart in `mlflow ui` ----------------------------------
def test_run_names():
    from multion.train.tracking.naming import aux_set_name, job_run_name, run_name_of

    cfg = {
        "agent": {"name": "no_map"},
        "seed": 3,
        "loss": {"aux": {"observed": {"name": "observed"}, "direction": {"name": "direction"}}},
    }
    assert run_name_of(cfg) == "no_map-direction+observed-s3"
    assert run_name_of({"agent": {"name": "oracle_map"}, "loss": {"aux": {}}, "seed": 0}) == "oracle_map-noaux-s0"
    assert run_name_of({"agent": "x"}) == "x-noaux-s0" and run_name_of({"seed": 1}) is None
    assert [aux_set_name(a) for a in ("[]", "[distance,direction]", ["observed"], None)] == [
        "noaux",
        "direction+distance",
        "observed",
        "noaux",
    ]
    # a sweep job: its factors, agent / aux / seed first (in the single run's order), then the rest
    assert job_run_name({"seed": "2", "loss/aux": "[direction,distance]"}) == "direction+distance-s2"
    assert job_run_name({"loss/aux": "[]", "agent": "no_map", "seed": "1"}) == "no_map-noaux-s1"
    assert job_run_name({"ppo.max_grad_norm": "0.5", "+seed": "0"}) == "s0-ppo.max_grad_norm=0.5"
    assert job_run_name({}) is None  # nothing swept: named as a single run
    # an arm (+arm=: an agent with its own recipe) is named where the agent is, so that a grid of
    # arms names its jobs (and records) as a grid of agents does
    arm = {"seed": "3", "loss/aux": "[direction,distance,observed]", "+arm": "no_map"}
    assert job_run_name(arm) == "no_map-direction+distance+observed-s3"


def test_experiment_kind_is_custom_model_development(store):
    from multion.train.tracking import EXPERIMENT_KIND

    key, kind = EXPERIMENT_KIND
    assert (key, kind) == ("mlflow.experimentKind", "custom_model_development")
    client = _client(store)
    t = _tracker(store, "kind_new")  # created by the tracker
    t.start(params={})
    t.end()
    assert client.get_experiment_by_name("kind_new").tags[key] == kind
    run_ids = {}
    for name, before, after in [
        ("kind_old", None, kind),  # made elsewhere: tagged when opened
        ("kind_inferred", "genai_development_inferred", kind),
        ("kind_chosen", "genai_development", "genai_development"),
    ]:  # a choice stays
        client.create_experiment(name, tags={key: before} if before else None)
        t = _tracker(store, name)
        run_ids[name] = t.start(params={})
        t.end()
        assert client.get_experiment_by_name(name).tags[key] == after
    exp = client.get_experiment_by_name("kind_old")
    client.delete_experiment_tag(exp.experiment_id, key)
    t = _tracker(store, "kind_old")
    t.start(run_id=run_ids["kind_old"])  # resuming opens it too
    t.end()
    assert client.get_experiment_by_name("kind_old").tags[key] == kind


def test_trainer_names_its_run(store, tmp_path):
    from multion.train.trainer import Trainer
    from tests.train.test_trainer import tiny_cfg

    client = _client(store)
    tracking = {"name": "mlflow", "uri": str(store), "experiment": "named"}
    for over, want in [({"seed": 3}, "no_map-noaux-s3"), ({"run_name": "mine"}, "mine")]:
        res = Trainer(tiny_cfg(tmp_path / want, aux=(), total_steps=12, tracking=tracking, **over)).train()
        run = client.get_run(res["run_id"])
        assert run.info.run_name == want
        assert "diag/explained_variance" in run.data.metrics and "diag/clip_factor" in run.data.metrics
    assert client.get_experiment_by_name("named").tags["mlflow.experimentKind"] == "custom_model_development"


def test_which_stores_are_remote():
    """A checkpoint naming a remote store is not resumed into it unless the command says so; a
    folder or a database file of this machine is local (``multion train resume=``)."""
    from multion.train.tracking import is_remote_uri

    for uri in ("http://host:5000", "https://x.org/mlflow", "postgresql://u@db/mlflow", "databricks://p"):
        assert is_remote_uri(uri), uri
    for uri in ("", None, "./mlruns", "/abs/mlruns", "file:///tmp/mlruns", "sqlite:///runs.db", "SQLITE:///a.db"):
        assert not is_remote_uri(uri), uri


def _open_store(uri: str, barrier) -> str:
    from multion.train.tracking.store import mlflow_client, resolve_tracking_uri

    tracking_uri, _ = resolve_tracking_uri(uri)
    barrier.wait()  # every process opens the new store at the same moment
    client = mlflow_client(tracking_uri)
    return str(len(client.search_experiments()))


@pytest.mark.slow  # four processes importing mlflow: about a minute
def test_processes_opening_one_new_store_at_once_all_succeed(tmp_path):
    """Two sweeps started together in one folder both create ./mlruns' tables (mlflow does it on
    open); the lock beside the database serialises that ("table ... already exists" otherwise)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")
    barrier = ctx.Manager().Barrier(4)
    with ProcessPoolExecutor(4, mp_context=ctx) as pool:
        found = list(pool.map(_open_store, [str(tmp_path / "mlruns")] * 4, [barrier] * 4))
    assert found == ["1"] * 4  # each sees the store whole: its Default experiment


def test_a_store_deleted_under_a_run_is_named_in_one_error(tmp_path):
    import shutil

    from multion.train.tracking import TrackingStoreError

    t = _tracker(tmp_path / "mlruns", "gone")
    t.start(params={"a": 1})
    t.log_metrics({"x": 1.0}, step=1)
    shutil.rmtree(tmp_path / "mlruns")
    with pytest.raises(
        TrackingStoreError,
        match=r"mlflow store sqlite:///.*mlflow.db failed under run \w+: .*"
        r"mlflow.db no longer exists \(deleted or moved while the run trained\)",
    ):
        t.log_metrics({"x": 2.0}, step=2)

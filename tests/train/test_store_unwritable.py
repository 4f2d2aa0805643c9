"""A tracking store that cannot be written (its disk full, its folder read-only) ends a command in
one line naming the store, the reason and what to do; what mlflow logs goes to the library log,
not to the terminal."""

from __future__ import annotations

import errno
import logging
import sqlite3

import pytest

from multion.train.tracking import TrackingStoreError
from multion.train.tracking.store import store_failure, unwritable_store_error, write_failure
from tests.cli.test_cli import TINY
from tests.run_multion import run_multion


def sqlite_error(text: str) -> Exception:
    """What mlflow's sqlite store raises: SQLAlchemy's OperationalError around sqlite3's."""
    from sqlalchemy.exc import OperationalError

    return OperationalError("INSERT INTO experiments ...", {}, sqlite3.OperationalError(text))


def test_what_says_a_store_cannot_be_written():
    assert write_failure(sqlite_error("database or disk is full")) == "the disk is full"
    assert write_failure(sqlite_error("attempt to write a readonly database")) == "it is read-only"
    assert write_failure(OSError(errno.ENOSPC, "No space left on device")) == "the disk is full"
    assert write_failure(OSError(errno.EROFS, "Read-only file system")) == "it is read-only"
    try:  # found through the chain, as mlflow's MlflowException raised from SQLAlchemy's
        try:
            raise sqlite_error("database or disk is full")
        except Exception as inner:
            raise RuntimeError("MlflowException: (sqlite3.OperationalError) ...") from inner
    except RuntimeError as outer:
        assert write_failure(outer) == "the disk is full"
    assert write_failure(sqlite_error("no such table: runs")) is None
    assert write_failure(OSError(errno.EACCES, "Permission denied")) is None


def test_the_messages_name_the_store_the_reason_and_the_way_out(tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    e = unwritable_store_error(uri, sqlite_error("database or disk is full"))
    assert isinstance(e, TrackingStoreError)
    assert str(e) == (
        f"tracking.uri={uri}: the mlflow store cannot be written (the disk is full: {tmp_path}); "
        "free space there, point tracking.uri at another folder, or use tracking=none"
    )
    ro = unwritable_store_error(uri, sqlite_error("attempt to write a readonly database"))
    assert "(it is read-only: " in str(ro) and "make it writable" in str(ro)
    assert unwritable_store_error(uri, sqlite_error("no such table: runs")) is None
    assert unwritable_store_error("http://host:5000", sqlite_error("database or disk is full")) is None
    (tmp_path / "mlflow.db").write_bytes(b"")
    mid = store_failure(uri, "r1", sqlite_error("database or disk is full"))
    assert str(mid).startswith(
        f"the mlflow store {uri} failed under run r1: it cannot be written any more (the disk is full: {tmp_path}; "
    )


def test_a_store_full_when_a_run_starts_is_refused_in_one_line(tmp_path, monkeypatch):
    import mlflow

    from multion.train.tracking.tracker import MlflowTracker, MlflowTrackerConfig

    def full(*a, **k):
        raise sqlite_error("database or disk is full")

    monkeypatch.setattr(mlflow, "MlflowClient", full)
    t = MlflowTracker(MlflowTrackerConfig(uri=str(tmp_path / "store")))
    with pytest.raises(TrackingStoreError) as e:
        t.start(params={"a": 1})
    assert str(e.value) == (
        f"tracking.uri=sqlite:///{tmp_path}/store/mlflow.db: the mlflow store cannot be written "
        f"(the disk is full: {tmp_path}/store); free space there, point tracking.uri at another folder, "
        "or use tracking=none"
    )


def test_a_store_folder_that_cannot_be_made_is_named_by_the_cli(tmp_path):
    (tmp_path / "a_file").write_text("not a folder")
    p = run_multion(
        ["train", *TINY, "total_steps=16", f"tracking.uri={tmp_path}/a_file/store", f"checkpoint_dir={tmp_path}/ck"],
        cwd=tmp_path,
    )
    assert p.returncode == 1
    last = p.stderr.strip().splitlines()
    assert len(last) == 1, p.stderr
    assert last[0] == (
        f"multion train: tracking.uri={tmp_path}/a_file/store: cannot make the mlflow store's folder "
        f"{tmp_path}/a_file/store (Not a directory); point tracking.uri at a folder this user can write, "
        "or use tracking=none"
    )


@pytest.fixture
def library_loggers():
    """The library loggers' handlers and flags, restored after the test (route_library_logs changes them)."""
    from multion.cli import library_log

    names = [n for n in list(logging.root.manager.loggerDict) if n.split(".", 1)[0] in library_log.LIBRARY_LOGGERS]
    names = {*names, *library_log.LIBRARY_LOGGERS}
    saved = {n: (list(logging.getLogger(n).handlers), logging.getLogger(n).propagate) for n in names}
    level = logging.getLogger("mlflow").level
    yield library_log
    for n, (handlers, propagate) in saved.items():
        logger = logging.getLogger(n)
        logger.handlers[:] = handlers
        logger.propagate = propagate
    logging.getLogger("mlflow").setLevel(level)
    if library_log._handler is not None:
        library_log._handler.close()
    library_log._handler = None


def test_library_records_go_to_the_log_not_the_terminal(tmp_path, monkeypatch, capfd, library_loggers):
    log = tmp_path / "logs" / "lib.log"
    monkeypatch.setenv("MULTION_LOG", str(log))
    monkeypatch.delenv("MLFLOW_CONFIGURE_LOGGING", raising=False)
    assert library_loggers.route_library_logs("train") == log
    logging.getLogger("mlflow.store.db.utils").info("Creating initial MLflow database tables...")
    assert library_loggers.library_note() == ""  # INFO is kept in the log without a note
    logging.getLogger("mlflow.store.db.utils").error("SQLAlchemy database error. The following exception is caught.")
    logging.getLogger("sqlalchemy.engine").warning("a pool warning")
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    text = log.read_text()
    assert "INFO mlflow.store.db.utils: Creating initial MLflow database tables..." in text
    assert "ERROR mlflow.store.db.utils: SQLAlchemy database error." in text
    assert "WARNING sqlalchemy.engine: a pool warning" in text
    assert library_loggers.library_note() == f" (library messages: {log})"
    import os

    assert os.environ["MLFLOW_CONFIGURE_LOGGING"] == "false"  # mlflow imported later leaves the routing alone

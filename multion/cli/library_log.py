"""What the libraries under a command log (mlflow, its database layer, HTTP retries) goes to a log
file, not to the terminal: a command's own output and its last line say what happened, and a
failing store's hundred lines of SQLAlchemy traceback above that line said it again, worse.

    multion train ...        # mlflow's INFO / WARNING / ERROR records -> the library log
    multion train --debug    # unchanged: the libraries log to the terminal, as they would

The log is ``$MULTION_LOG`` when set, else ``~/.cache/multion/logs/<command>-<time>-<pid>.log``
(``$XDG_CACHE_HOME`` replaces ``~/.cache``).  It is created only when a library writes to it; a
failing command's one-line error names it when a library logged a warning or an error there
(``library_note``).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Optional

#: The loggers routed: mlflow's own, the database layer its sqlite store runs on, HTTP retries,
#: git (mlflow reads the commit) and huey (mlflow's task queue).
LIBRARY_LOGGERS = ("mlflow", "alembic", "sqlalchemy", "urllib3", "git", "huey")

_handler: Optional[logging.FileHandler] = None


def log_path(command: str) -> Path:
    """Where this process's library log goes (``$MULTION_LOG``, else the cache folder)."""
    explicit = os.environ.get("MULTION_LOG", "")
    if explicit:
        return Path(explicit).expanduser()
    cache = Path(os.environ.get("XDG_CACHE_HOME", "") or Path.home() / ".cache")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return cache / "multion" / "logs" / f"{command}-{stamp}-{os.getpid()}.log"


class _LazyFileHandler(logging.FileHandler):
    """A FileHandler whose folder is made at its first record (``delay=True`` opens the file then);
    ``worst``: the highest level it has written."""

    worst = logging.NOTSET

    def emit(self, record: logging.LogRecord) -> None:
        self.worst = max(self.worst, record.levelno)
        if self.stream is None:
            try:
                Path(self.baseFilename).parent.mkdir(parents=True, exist_ok=True)
            except OSError:
                return  # no log rather than a second failure on top of the first
        super().emit(record)


def route_library_logs(command: str) -> Path:
    """Send the records of ``LIBRARY_LOGGERS`` to this process's library log, never to the terminal.

    mlflow configures its logger with a terminal handler when it is imported; with
    ``MLFLOW_CONFIGURE_LOGGING=false`` (set here, for this process and the jobs it starts) it
    leaves the logger alone.  Returns the log's path."""
    global _handler
    os.environ["MLFLOW_CONFIGURE_LOGGING"] = "false"
    path = log_path(command)
    if _handler is None or Path(_handler.baseFilename) != path.resolve():
        if _handler is not None:
            _handler.close()
        _handler = _LazyFileHandler(path, delay=True, encoding="utf-8")
        _handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    # mlflow puts terminal handlers on some child loggers too (sqlalchemy.engine): off with them all
    children = [n for n in list(logging.root.manager.loggerDict) if n.split(".", 1)[0] in LIBRARY_LOGGERS]
    for name in {*LIBRARY_LOGGERS, *children}:
        logger = logging.getLogger(name)
        for h in list(logger.handlers):
            if isinstance(h, logging.StreamHandler) and not isinstance(h, logging.FileHandler):
                logger.removeHandler(h)
                logger.propagate = True  # up to its library's logger, which writes the file
    for name in LIBRARY_LOGGERS:
        logger = logging.getLogger(name)
        if _handler not in logger.handlers:
            logger.addHandler(_handler)
        logger.propagate = False
        if name == "mlflow" and logger.level in (logging.NOTSET, logging.WARNING):
            logger.setLevel(logging.INFO)  # what mlflow would show on the terminal, kept
    return path


def library_note() -> str:
    """`` (library messages: <log>)`` when a library logged a warning or an error to this process's
    log, else ``""`` (mlflow's INFO lines, such as the creation of a store's tables, are kept
    there without a note)."""
    if _handler is None or _handler.stream is None or _handler.worst < logging.WARNING:
        return ""
    _handler.flush()
    return f" (library messages: {_handler.baseFilename})"

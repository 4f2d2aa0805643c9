"""Running the ``multion`` command as a user does, in a subprocess, for the end-to-end tests.

The environment is the test's own, with no user plugin modules (``MULTION_PLUGINS`` empty) and
without ``HYDRA_FULL_ERROR`` (which would turn a one-line error into a traceback).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Dict, Optional, Sequence


def multion_argv(args: Sequence[str]) -> list:
    """The command line of ``multion <args>`` (for ``subprocess.Popen``)."""
    return [sys.executable, "-m", "multion", *map(str, args)]


def multion_env(extra: Optional[Dict[str, str]] = None) -> dict:
    env = dict(os.environ, MULTION_PLUGINS="")
    # what mlflow logs goes to one file for the suite (multion.cli.library_log), not ~/.cache
    env.setdefault("MULTION_LOG", os.path.join(tempfile.gettempdir(), "multion-tests-library.log"))
    env.pop("HYDRA_FULL_ERROR", None)
    env.update(extra or {})
    return env


def run_multion(
    args: Sequence[str], cwd: Path, ok: bool = False, timeout: float = 900, env: Optional[Dict[str, str]] = None
) -> subprocess.CompletedProcess:
    """``multion <args>`` in ``cwd``, its output captured; ``ok``: assert that it succeeded, showing
    the end of its output when it did not. ``env``: variables set on top of ``multion_env``."""
    p = subprocess.run(
        multion_argv(args), cwd=cwd, capture_output=True, text=True, env=multion_env(env), timeout=timeout
    )
    if ok:
        assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return p

"""OpenMP's idle threads sleep in a multion process (``OMP_WAIT_POLICY=PASSIVE``) unless the user
chose otherwise; set before torch reads it, passed on to the processes a command starts."""

from __future__ import annotations

import os
import subprocess
import sys

PRINT = "import os, sys; {first}import multion; print(os.environ.get('OMP_WAIT_POLICY'))"


def policy_after_import(first: str = "", **env: str) -> str:
    clean = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run(
        [sys.executable, "-c", PRINT.format(first=first)], env={**clean, **env}, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_importing_multion_makes_idle_threads_sleep():
    assert policy_after_import() == "PASSIVE"


def test_the_users_choice_is_kept():
    assert policy_after_import(OMP_WAIT_POLICY="ACTIVE") == "ACTIVE"


def test_nothing_is_set_once_torch_has_read_it():
    assert policy_after_import(first="import torch; ") == "None"

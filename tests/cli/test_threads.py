"""One ``threads`` key sizes the thread pools of every command that plays episodes."""

from __future__ import annotations

import json

import numba
import pytest
import torch

from multion.core.threads import apply_threads
from tests.run_multion import run_multion


def test_apply_threads_sizes_torch_and_numba_and_zero_keeps_them():
    before = torch.get_num_threads(), numba.get_num_threads()
    try:
        apply_threads(1)
        assert (torch.get_num_threads(), numba.get_num_threads()) == (1, 1)
        apply_threads(0)  # their defaults stay as they are
        assert (torch.get_num_threads(), numba.get_num_threads()) == (1, 1)
    finally:
        torch.set_num_threads(before[0])
        numba.set_num_threads(before[1])


@pytest.mark.parametrize("threads", [1, 2])
def test_multion_eval_runs_with_the_threads_it_is_given(tmp_path, threads):
    out = tmp_path / "eval.json"
    args = ["eval", "agent=random", "dataset.num_episodes=2", "num_envs=2", f"threads={threads}", f"out={out}"]
    run_multion(args, tmp_path, ok=True)
    rec = json.loads(out.read_text())
    assert rec["machine"]["torch_threads"] == threads
    # the file says with what code, from what command line and how long it took
    assert rec["command"] == "multion " + " ".join(args)
    assert rec["commit"] == "unknown" or len(rec["commit"]) == 40
    assert rec["timing"]["env_steps"] == sum(r["episode_length"] for r in rec["episodes"])


def test_a_negative_thread_count_is_refused_naming_the_key(tmp_path):
    p = run_multion(["report", "agent=random", "threads=-2"], tmp_path)
    assert p.returncode != 0 and "threads=-2 is invalid; valid: an integer >= 0" in p.stdout + p.stderr

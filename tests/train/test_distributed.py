"""Data-parallel training on this CPU with ``torchrun --nproc_per_node=2`` and gloo: the ranks'
averaged gradient against one process on the same data, parameters identical on all ranks
after several updates, disjoint scene shares, N -> M resume, and a killed rank ending the job
with a clear message and the last checkpoint intact."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from multion.core.sharding import shard
from multion.train import distributed
from multion.train.checkpoint import load_checkpoint_file
from multion.train.trainer import Trainer
from tests.cli.test_cli import TINY, compose_cfg
from tests.train.dist_worker import load_rollout_slice, synced_gradient

WORKER = Path(__file__).with_name("dist_worker.py")
ROOT = Path(__file__).resolve().parents[2]
# the lr / clip decay on (the main job's recipe keeps them constant): its schedule must survive N -> M resume
# fp32: the gradients of 2 ranks x 8 envs and of 1 x 16 are compared to 1e-4, which bf16 convolutions
# (precision=auto on a CPU with AMX) do not keep across batch shapes
BASE = [
    *TINY,
    "tracking=none",
    "eval_episodes=0",
    "dataset.num_episodes=16",
    "ppo.num_minibatches=1",
    "ppo.linear_decay=true",
    "precision=fp32",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def torchrun(args, nproc: int = 2, timeout: float = 600, **kw) -> subprocess.Popen:
    env = dict(os.environ, MULTION_PLUGINS="", PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        f"--nproc_per_node={nproc}",
        f"--master_port={free_port()}",
        *args,
    ]
    # its own session, so that a failed test can end the launcher and its workers together (killing
    # the launcher alone leaves the ranks training on, orphaned)
    return subprocess.Popen(
        cmd,
        cwd=kw.get("cwd", ROOT),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def kill_group(p: subprocess.Popen) -> None:
    """End a ``torchrun`` launcher and every rank it started."""
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    p.wait()


def finish(p: subprocess.Popen, timeout: float = 600) -> str:
    try:
        out, _ = p.communicate(timeout=timeout)
    finally:
        kill_group(p)
    assert p.returncode == 0, out[-4000:]
    return out


def write_cfg(path: Path, overrides) -> Path:
    cfg = compose_cfg("train", overrides)
    path.write_text(json.dumps(OmegaConf.to_container(cfg, resolve=True)))
    return path


# -- without a process group ---------------------------------------------------------------------
def test_launch_info_reads_torchrun_and_slurm_variables():
    assert distributed.launch_info({}) == distributed.LaunchInfo(0, 1, 0, "single")
    assert distributed.launch_info({"RANK": "3", "WORLD_SIZE": "4", "LOCAL_RANK": "1"}) == distributed.LaunchInfo(
        3, 4, 1, "torchrun"
    )
    assert distributed.launch_info(
        {"SLURM_PROCID": "5", "SLURM_NTASKS": "8", "SLURM_LOCALID": "1"}
    ) == distributed.LaunchInfo(5, 8, 1, "slurm")
    with pytest.raises(ValueError, match="rank 4 of world size 4"):
        distributed.launch_info({"RANK": "4", "WORLD_SIZE": "4"})
    with pytest.raises(ValueError, match="SLURM_NTASKS='x'"):
        distributed.launch_info({"SLURM_PROCID": "0", "SLURM_NTASKS": "x"})


def test_bad_distributed_config_is_named():
    from multion.train.config import TrainConfig

    with pytest.raises(ValueError, match=r"distributed.backend='mpi' is invalid; valid: auto, gloo, nccl"):
        distributed.DistributedConfig(backend="mpi")
    with pytest.raises(ValueError, match=r"distributed.timeout_s=0 is invalid; valid: a number > 0"):
        distributed.DistributedConfig(timeout_s=0)
    with pytest.raises(ValueError, match=r"distributed.backend='mpi' is invalid"):  # from a composed config
        TrainConfig.from_config({"distributed": {"backend": "mpi"}})
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['bakend'\] in distributed"):
        TrainConfig.from_config({"distributed": {"bakend": "gloo"}})


def test_shard_gives_disjoint_scene_subsets_covering_everything():
    keys = ["a", "a", "b", "c", "b", "d", "c"]
    parts = [shard(keys, keys, r, 2) for r in range(2)]
    assert parts == [[0, 1, 3, 6], [2, 4, 5]]  # scenes a, c | b, d
    assert sorted(parts[0] + parts[1]) == list(range(len(keys)))
    # fewer scenes than ranks: episodes dealt one by one
    assert [shard(keys[:2], ["a", "a"], r, 2) for r in range(2)] == [[0], [1]]


# -- torchrun, 2 ranks, gloo -----------------------------------------------------------------------
@pytest.mark.slow
def test_two_ranks_of_8_envs_give_the_gradient_of_one_rank_of_16(tmp_path):
    cfg16 = compose_cfg("train", [*BASE, "num_envs=16", "loss/aux=[observed]"])
    trainer = Trainer(cfg16)
    obs, _ = trainer.env.reset(seed=0)
    trainer.storage.set_first(obs)
    trainer.collect_rollout()
    st = trainer.storage
    data = {
        "obs": {k: v.clone() for k, v in st.obs.items()},
        **{
            k: getattr(st, k).clone()
            for k in ("actions", "log_probs", "values", "rewards", "dones", "episode_start", "advantages", "returns")
        },
        "initial_state": {k: v.clone() for k, v in st.initial_state.items()},
        "model": trainer.agent.state_dict(),
        "aux": trainer.aux_losses.state_dict(),
    }
    torch.save(data, tmp_path / "rollout.pt")
    # The one-process reference, through the same code path.
    load_rollout_slice(trainer, data, slice(0, 16))
    want, want_loss = synced_gradient(trainer)
    trainer.env.close()

    cfg = write_cfg(tmp_path / "cfg.json", [*BASE, "num_envs=8", "loss/aux=[observed]"])
    finish(torchrun([str(WORKER), "grad", str(cfg), str(tmp_path / "rollout.pt"), str(tmp_path)]))
    got = [torch.load(tmp_path / f"grad_rank{r}.pt") for r in range(2)]
    assert set(got[0]["grads"]) == set(want)
    for name, g in want.items():
        assert torch.equal(got[0]["grads"][name], got[1]["grads"][name]), name  # one averaged gradient
        torch.testing.assert_close(got[0]["grads"][name], g, rtol=1e-4, atol=1e-6, msg=name)
    assert any(g.abs().sum() > 0 for g in want.values())
    assert got[0]["loss"] == pytest.approx(want_loss, rel=1e-5)


@pytest.mark.slow
def test_ranks_stay_identical_and_a_two_rank_checkpoint_resumes_on_two_exactly_and_on_one(tmp_path):
    ckpt_dir = tmp_path / "ckpt"
    # 2 ranks x 2 envs x 8 steps = 32 env steps per update; a 4-update run stopped after 3.
    overrides = [*BASE, "num_envs=2", "total_steps=128", f"checkpoint_dir={ckpt_dir}", "checkpoint_every=1"]
    cfg = write_cfg(tmp_path / "cfg.json", overrides)
    finish(torchrun([str(WORKER), "train", str(cfg), str(tmp_path), "stop=3"]))
    ranks = [torch.load(tmp_path / f"train_rank{r}.pt", weights_only=False) for r in range(2)]
    for k, v in ranks[0]["after"].items():
        assert torch.equal(v, ranks[1]["after"][k]), k
    assert any(not torch.equal(v, ranks[0]["before"][k]) for k, v in ranks[0]["after"].items())
    assert ranks[0]["update"] == ranks[1]["update"] == 3 and ranks[0]["env_steps"] == 96
    assert not set(ranks[0]["scenes"]) & set(ranks[1]["scenes"])  # each rank its own scenes
    assert ranks[0]["history"][-1]["train/lr"] == ranks[1]["history"][-1]["train/lr"]
    ckpt = load_checkpoint_file(str(ckpt_dir / "latest.pt"))
    assert ckpt["world_size"] == 2 and len(ckpt["other_ranks"]) == 1 and ckpt["update"] == 3
    assert not (ckpt_dir / "latest.pt.tmp").exists()
    for k, v in ckpt["model"].items():
        assert torch.equal(v, ranks[0]["after"][k]), k

    # 2 ranks -> 2 ranks continues exactly: 3 updates + resume to 4 = 4 updates without a stop.
    resumed = write_cfg(tmp_path / "resumed.json", [*overrides, f"checkpoint_dir={tmp_path / 'resumed'}"])
    straight = write_cfg(tmp_path / "straight.json", [*overrides, f"checkpoint_dir={tmp_path / 'straight'}"])
    finish(
        torchrun([str(WORKER), "train", str(resumed), str(tmp_path), f"resume={ckpt_dir / 'latest.pt'}", "tag=resumed"])
    )
    finish(torchrun([str(WORKER), "train", str(straight), str(tmp_path), "tag=straight"]))
    a, b = (torch.load(tmp_path / f"{tag}_rank0.pt", weights_only=False) for tag in ("resumed", "straight"))
    assert a["env_steps"] == b["env_steps"] == 128
    assert a["history"][-1]["loss/policy_loss"] == b["history"][-1]["loss/policy_loss"]
    for k, v in b["after"].items():
        assert torch.equal(v, a["after"][k]), k

    # 2 ranks -> 1: the learning state carries over exactly; the schedule goes on in env steps.
    one = Trainer(compose_cfg("train", [*overrides, f"checkpoint_dir={tmp_path / 'one'}"]))
    one.load_checkpoint(str(ckpt_dir / "latest.pt"))
    for k, v in one.agent.state_dict().items():
        assert torch.equal(v, ckpt["model"][k]), k
    assert (
        one.env_steps == 96 and one.optimizer.state_dict()["state"][0]["step"] == ckpt["optimizer"]["state"][0]["step"]
    )
    result = Trainer(compose_cfg("train", [*overrides, f"checkpoint_dir={tmp_path / 'one'}"])).train(
        resume=str(ckpt_dir / "latest.pt")
    )
    assert result["status"] == "FINISHED"
    # 1 rank x 2 envs x 8 steps = 16 per update: 96 -> 128 is two more updates.
    assert [h["env_steps"] for h in result["history"]] == [112, 128]
    assert result["history"][0]["train/lr"] == pytest.approx(2.5e-4 * (1 - 96 / 128))


def _rank_pid(rank: int, marker: str, timeout: float = 120) -> int:
    """The pid of the torchrun worker of ``rank`` whose command line holds ``marker``."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
                environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
            except OSError:
                continue
            if marker in cmdline and f"RANK={rank}".encode() in environ:  # whole entries
                return int(pid)
        time.sleep(0.5)
    raise AssertionError(f"no rank-{rank} worker with {marker!r} in its command line")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="finds the rank's process through /proc")
def test_killing_a_rank_ends_the_job_clearly_and_keeps_the_last_checkpoint(tmp_path):
    ckpt_dir = tmp_path / "killed"
    p = torchrun(
        [
            "-m",
            "multion",
            "train",
            *BASE,
            "num_envs=2",
            "total_steps=10000000",
            f"checkpoint_dir={ckpt_dir}",
            "checkpoint_every=1",
        ]
    )
    try:
        deadline = time.time() + 300
        # the newest numbered checkpoint, not ckpt_000002.pt itself: keep_checkpoints rotates the
        # older ones out, on a fast machine within the half second between two looks
        while max((int(c.stem.split("_")[1]) for c in ckpt_dir.glob("ckpt_*.pt")), default=0) < 2:
            assert p.poll() is None, p.stdout.read()[-4000:]
            assert time.time() < deadline, "no second checkpoint within 300 s"
            time.sleep(0.5)
        os.kill(_rank_pid(1, str(ckpt_dir)), signal.SIGKILL)
        out, _ = p.communicate(timeout=300)
    finally:
        kill_group(p)  # the launcher, and any rank still running if the test failed
    assert p.returncode != 0
    assert "training stopped: rank 0:" in out, out[-4000:]
    assert "the last checkpoint is intact" in out and f"resume={ckpt_dir / 'latest.pt'}" in out
    ckpt = load_checkpoint_file(str(ckpt_dir / "latest.pt"))
    assert ckpt["update"] >= 2 and ckpt["world_size"] == 2


@pytest.mark.slow
def test_ranks_from_slurm_variables_train_together(tmp_path):
    """What ``srun --ntasks=2 python -m multion train ...`` gives each task: SLURM_PROCID /
    SLURM_NTASKS / SLURM_LOCALID and the launch node's address, no torchrun variables."""
    cfg = write_cfg(
        tmp_path / "cfg.json", [*BASE, "num_envs=2", "total_steps=32", f"checkpoint_dir={tmp_path / 'ckpt'}"]
    )
    base = {
        k: v
        for k, v in os.environ.items()
        if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
    }
    port = free_port()
    procs = [
        subprocess.Popen(
            [sys.executable, str(WORKER), "train", str(cfg), str(tmp_path)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=dict(
                base,
                SLURM_PROCID=str(r),
                SLURM_NTASKS="2",
                SLURM_LOCALID=str(r),
                SLURM_NTASKS_PER_NODE="2",
                SLURM_LAUNCH_NODE_IPADDR="127.0.0.1",
                MASTER_PORT=str(port),
                MULTION_PLUGINS="",
                PYTHONPATH=str(ROOT),
                OMP_NUM_THREADS="1",
            ),
        )
        for r in range(2)
    ]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs[0][-3000:] + outs[1][-3000:]
    assert "data-parallel training: 2 ranks (slurm, gloo)" in outs[0]
    ranks = [torch.load(tmp_path / f"train_rank{r}.pt", weights_only=False) for r in range(2)]
    assert ranks[0]["env_steps"] == 32 and all(
        torch.equal(v, ranks[1]["after"][k]) for k, v in ranks[0]["after"].items()
    )

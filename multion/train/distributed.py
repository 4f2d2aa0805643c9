"""Data-parallel training (DD-PPO style) as a launch mode of the one trainer.

Launched by ``torchrun`` (``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` / ``MASTER_ADDR`` /
``MASTER_PORT``) or by SLURM's ``srun`` (``SLURM_PROCID`` / ``SLURM_NTASKS`` / ``SLURM_LOCALID``,
with ``MASTER_ADDR`` from the environment or ``SLURM_LAUNCH_NODE_IPADDR``), every rank steps its
own envs on its own share of the scenes with its own seed offset.  After each backward pass the
gradients of all ranks are averaged with one all-reduce of one flat buffer (the loss travels in
the same buffer, so every rank sees a non-finite loss at once); the advantages are normalised
with the mean and std of all ranks' rollouts, so 2 ranks x 8 envs compute the gradient that
1 rank x 16 envs computes on the same data.  Statistics are averaged over ranks (episode
statistics weighted by each rank's episode count); only rank 0 logs and writes checkpoints.

Why not ``DistributedDataParallel``: the objective spans two modules (the agent and the
auxiliary heads), some parameters get no gradient on some minibatches (an auxiliary head whose
label is absent), and the update is a handful of minibatches, so the overlap DDP buys by
bucketing is small; one coalesced all-reduce per minibatch is what DDP computes, with no
``find_unused_parameters`` and the same code for gloo and nccl.
"""

from __future__ import annotations

import atexit
import dataclasses
import datetime
import os
import signal
from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import torch
import torch.distributed as dist

from multion.core.plugins import load_all
from multion.core.rules import check_rules, one_of
from multion.sim.envs.config import EnvConfig

BACKENDS = ("auto", "gloo", "nccl")

#: The value rules of ``distributed.*``.
DISTRIBUTED_RULES = [("backend", one_of("distributed.backend", BACKENDS)), ("timeout_s", ">0")]


@dataclass
class DistributedConfig:
    """Data-parallel training (active when launched with more than one rank)."""

    backend: str = "auto"
    """Collective backend: auto (nccl on CUDA, gloo on CPU), gloo or nccl."""
    timeout_s: float = 300.0
    """How long a collective waits for the other ranks before the job fails."""

    def __post_init__(self) -> None:
        check_rules(DISTRIBUTED_RULES, vars(self), prefix="distributed.")


@dataclass
class LaunchInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    source: str = "single"  # torchrun, slurm or single


def launch_info(environ: Optional[Mapping[str, str]] = None) -> LaunchInfo:
    """Rank, world size and local rank from torchrun's or SLURM's environment variables."""
    env = os.environ if environ is None else environ

    def integer(key: str) -> int:
        try:
            return int(env[key])
        except ValueError:
            raise ValueError(f"environment variable {key}={env[key]!r} is not an integer") from None

    if "WORLD_SIZE" in env and "RANK" in env:
        info = LaunchInfo(
            integer("RANK"), integer("WORLD_SIZE"), integer("LOCAL_RANK") if "LOCAL_RANK" in env else 0, "torchrun"
        )
    elif "SLURM_PROCID" in env and "SLURM_NTASKS" in env:
        info = LaunchInfo(
            integer("SLURM_PROCID"),
            integer("SLURM_NTASKS"),
            integer("SLURM_LOCALID") if "SLURM_LOCALID" in env else 0,
            "slurm",
        )
    else:
        return LaunchInfo()
    if info.world_size < 1 or not 0 <= info.rank < info.world_size:
        raise ValueError(f"{info.source} environment gives rank {info.rank} of world size {info.world_size}")
    return info


class RankStopped(SystemExit):
    """This rank was told to stop (SIGTERM: torchrun stops every rank when one fails)."""


class Distributed:
    """The process group of one training job (a no-op object when there is one rank)."""

    def __init__(self, info: LaunchInfo, backend: str, device: torch.device):
        self.rank, self.world_size, self.local_rank = info.rank, info.world_size, info.local_rank
        self.source = info.source
        self.backend = backend
        self.device = device

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    # -- collectives (identity with one rank) --------------------------------------------------
    def all_reduce_sum_(self, t: torch.Tensor) -> torch.Tensor:
        if self.enabled:
            dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return t

    def average_gradients(self, params: Sequence[torch.nn.Parameter], loss: torch.Tensor) -> float:
        """Average the gradients of ``params`` over ranks in place; the mean loss of all ranks.

        A parameter without a gradient on this rank counts as a zero gradient (and gets one).
        """
        if not self.enabled:
            return float(loss.detach())
        for p in params:
            if p.grad is None:
                p.grad = torch.zeros_like(p)
        flat = torch.cat([p.grad.reshape(-1) for p in params] + [loss.detach().reshape(1).to(params[0].grad.dtype)])
        self.all_reduce_sum_(flat).div_(self.world_size)
        offset = 0
        for p in params:
            n = p.numel()
            p.grad.copy_(flat[offset : offset + n].view_as(p.grad))
            offset += n
        return float(flat[-1])

    def mean_std(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Mean and (unbiased) std of the elements of ``x`` on all ranks together."""
        if not self.enabled:
            return x.mean(), x.std()
        xd = x.double()
        s = self.all_reduce_sum_(torch.stack([xd.sum(), (xd * xd).sum(), xd.new_tensor(float(x.numel()))]))
        n = s[2]
        mean = s[0] / n
        var = (s[1] - n * mean * mean) / (n - 1)
        return mean.to(x.dtype), var.clamp_min(0).sqrt().to(x.dtype)

    def reduce_means(self, values: Mapping[str, float]) -> Dict[str, float]:
        """The mean over ranks of each value (every rank must pass the same keys)."""
        if not self.enabled:
            return dict(values)
        keys = sorted(values)
        t = self.all_reduce_sum_(torch.tensor([float(values[k]) for k in keys], dtype=torch.float64))
        return {k: float(v) / self.world_size for k, v in zip(keys, t.tolist())}

    def reduce_weighted(
        self, values: Mapping[str, float], weight: float, keys: Sequence[str]
    ) -> Tuple[Dict[str, float], float]:
        """For each of ``keys``: sum over ranks of ``weight * value`` / total weight, and the total
        weight; the dict is empty where the total weight is 0 (no rank has any episodes yet)."""
        if not self.enabled:
            return ({k: float(values[k]) for k in keys} if weight > 0 else {}), float(weight)
        vec = [float(weight)] + [float(weight) * float(values.get(k, 0.0)) if weight > 0 else 0.0 for k in keys]
        t = self.all_reduce_sum_(torch.tensor(vec, dtype=torch.float64)).tolist()
        if t[0] <= 0:
            return {}, 0.0
        return {k: v / t[0] for k, v in zip(keys, t[1:])}, t[0]

    def max(self, *values: float) -> List[float]:
        """The maximum over ranks of each value (one collective for all of them)."""
        if not self.enabled:
            return [float(v) for v in values]

        t = torch.tensor([float(v) for v in values], dtype=torch.float64)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return t.tolist()

    def broadcast_module_(self, module: torch.nn.Module) -> None:
        """Copy rank 0's parameters and buffers to every rank."""
        if not self.enabled:
            return

        for t in list(module.parameters()) + list(module.buffers()):
            dist.broadcast(t.data, src=0)

    def gather_objects(self, obj) -> Optional[List]:
        """Every rank's ``obj`` on rank 0 (``None`` elsewhere)."""
        if not self.enabled:
            return [obj]

        out = [None] * self.world_size if self.is_main else None
        dist.gather_object(obj, out, dst=0)
        return out

    def broadcast_object(self, obj):
        """Rank 0's ``obj`` on every rank."""
        if not self.enabled:
            return obj

        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()

    def close(self) -> None:
        if self.enabled:
            if dist.is_initialized():
                dist.destroy_process_group()


def setup(
    dc: Optional[DistributedConfig] = None,
    device: Optional[torch.device] = None,
    environ: Optional[Mapping[str, str]] = None,
) -> Distributed:
    """Join the job's process group when launched with more than one rank.

    ``dc``: the typed ``distributed.*`` config (``TrainConfig.distributed``; None: the defaults).
    ``device``: the trainer's device; with CUDA each rank takes ``cuda:<local rank>``.
    """
    dc = dc or DistributedConfig()
    device = device or torch.device("cpu")
    info = launch_info(environ)
    if info.world_size == 1:
        return Distributed(info, "none", device)

    env = os.environ if environ is None else environ
    if device.type == "cuda":
        device = torch.device("cuda", info.local_rank)
        torch.cuda.set_device(device)
    backend = dc.backend if dc.backend != "auto" else ("nccl" if device.type == "cuda" else "gloo")
    if backend == "nccl" and device.type != "cuda":
        raise ValueError(
            "distributed.backend=nccl needs CUDA (device=cuda or device=auto on a GPU machine); "
            "use distributed.backend=gloo or auto on CPU"
        )
    if info.source == "slurm":
        # srun sets no rendezvous address: the launch node's, unless the user set one.
        os.environ.setdefault("MASTER_ADDR", env.get("SLURM_LAUNCH_NODE_IPADDR", "127.0.0.1"))
        os.environ.setdefault("MASTER_PORT", str(29500 + int(env.get("SLURM_JOB_ID", "0")) % 1000))
    if not dist.is_initialized():
        dist.init_process_group(
            backend,
            init_method="env://",
            rank=info.rank,
            world_size=info.world_size,
            timeout=datetime.timedelta(seconds=dc.timeout_s),
        )
    d = Distributed(info, backend, device)
    # A script that never calls close(): the group is left at exit, not torn down with gloo's
    # threads still running (which can abort the process: "terminate called without an active
    # exception").
    atexit.register(d.close)
    signal.signal(signal.SIGTERM, _stop_on_sigterm(d.rank))
    return d


def _stop_on_sigterm(rank: int):
    def handler(signum, frame):  # noqa: ARG001
        raise RankStopped(f"rank {rank}: stopped by SIGTERM (torchrun / SLURM stop every rank when one fails)")

    return handler


def lost_rank_message(error: BaseException, d: Distributed, checkpoint_dir: str) -> Optional[str]:
    """The message a rank stops with when the job lost a rank (``None``: not that kind of error)."""
    if not d.enabled:
        return None
    dist_error = getattr(torch.distributed, "DistError", RuntimeError)
    if isinstance(error, RankStopped):
        reason = str(error)
    elif isinstance(error, dist_error) or (isinstance(error, RuntimeError) and "gloo" in str(error).lower()):
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        reason = f"rank {d.rank}: lost contact with another rank (it failed or was killed): {first}"
    else:
        return None
    latest = os.path.join(checkpoint_dir, "latest.pt")
    keep = (
        f"the last checkpoint is intact: {latest} (continue with resume={latest})"
        if os.path.isfile(latest)
        else "no checkpoint had been written yet"
    )
    return f"training stopped: {reason}. The job ends; {keep}"


# -- ranks sharing one machine ----------------------------------------------------------------
RANK_SEED_STRIDE = 10_007
"""Rank r of a data-parallel job seeds its envs, actions and minibatches with seed + r * this."""


def share_of_cores() -> int:
    """CPU threads per rank when ``LOCAL_WORLD_SIZE`` ranks share this machine."""
    local = int(os.environ.get("LOCAL_WORLD_SIZE", os.environ.get("SLURM_NTASKS_PER_NODE", "1")) or 1)
    return max(1, (os.cpu_count() or 1) // max(1, local))


def rank_env_config(config: Any, local_rank: int) -> Any:
    """The world's config for one rank of a data-parallel job on a shared machine: the renderer gets
    its share of the cores (unless set) and, when it renders on CUDA, this rank's GPU."""
    load_all()
    env = EnvConfig.from_config(config)
    r, changes = env.renderer, {}
    if hasattr(r, "num_threads") and not r.num_threads:
        changes["num_threads"] = share_of_cores()
    if str(getattr(r, "device", "CPU:0")).upper().startswith("CUDA"):
        changes["device"] = f"CUDA:{local_rank}"
    return env.replace(renderer=dataclasses.replace(r, **changes)) if changes else env

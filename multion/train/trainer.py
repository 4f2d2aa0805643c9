"""PPO training of a recurrent Multi-ON agent with auxiliary losses (Marza et al. 2022, Sec. IV).

The loop reads top to bottom (cleanrl style): rollout -> GAE -> recurrent PPO update (+ the
auxiliary heads on the GRU features) -> log -> checkpoint.  Reference values (docs/architecture.md):
16 envs, 128-step rollouts, 2 epochs x 4 minibatches of whole env sequences, Adam 2.5e-4
(eps 1e-5), clip 0.2 with linear decay of lr and clip, gamma 0.99, GAE lambda 0.95, max grad
norm 0.2.

Where the defaults differ from the reference's multinav config (``ppo_multinav.yaml``), a
``ppo.*`` key gives the reference's behaviour (``ppo.decay_steps=614400000
ppo.normalize_advantage=false ppo.bootstrap_truncated=false``):

- ``decay_steps``: the reference decays lr and clip over ``NUM_UPDATES: 300000`` updates of
  16 x 128 steps (614.4 M env steps), so in its 70 M steps they barely decay; by default here
  they reach 0 at the run's planned steps.
- ``normalize_advantage``: the reference's multinav config sets ``use_normalized_advantage:
  False``; normalised here by default (over all ranks' rollouts in a data-parallel run).
- ``bootstrap_truncated``: off by default, as in the reference (a time-limit cut is treated as
  terminal).  On: for envs cut by the time limit at step t, ``rewards[t] += gamma *
  V(final_obs)`` with ``dones[t]`` still True for GAE; V is one batched forward pass at that
  step in the state *before* the reset (``RolloutStorage.final_values`` says why).

Exact resume: a checkpoint holds the whole learning state and every rank's RNGs, envs and rollout
position, so ``resume=<path>`` continues as if the run had never stopped (``trainer_state``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import time
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import torch
from tqdm.auto import tqdm

from multion.agents.build import build_agent
from multion.agents.gru import resolve_gru_impl
from multion.agents.policy import apply_precision
from multion.core.build import check_required_sensors
from multion.core.files import DiskFullError
from multion.core.registry import config_to_dict
from multion.losses import AUX_LOSSES, RL_LOSSES, weight_at
from multion.sim.envs.env import make_vector_env
from multion.train import distributed
from multion.train.acting import resolve_device
from multion.train.checkpoint import (
    CHECKPOINT_FORMAT,
    acquire_checkpoint_lock,
    check_resumable,
    load_checkpoint_file,
    release_checkpoint_lock,
)
from multion.train.config import TrainConfig, planned_env_steps
from multion.train.diagnostics import rollout_diagnostics, rollout_sums
from multion.train.distributed import RANK_SEED_STRIDE, rank_env_config, share_of_cores
from multion.train.evaluate import evaluate_trainer
from multion.train.gradients import minibatch_gradient, sum_terms
from multion.train.rollout import (
    RolloutStorage,
    add_truncation_bootstrap,
    check_rollout_fits,
    linear_decay,
    loss_batch,
)
from multion.train.stops import StopSignals, TrainingStopped
from multion.train.tracking import NullTracker, TrackingStoreError, build_tracker, run_name_of, run_tags
from multion.train.trainer_state import (
    EpisodeWindows,
    RunProgress,
    refresh_latest,
    rng_state,
    seed_everything,
    set_rng_state,
    write_checkpoint,
)
from multion.train.update_logs import UpdateLogs, iteration_logs, progress_postfix
from multion.train.weights import apply_init, observation_shapes


class NonFiniteLossError(RuntimeError):
    pass


#: ``TrainConfig`` fields a ``Trainer`` does not act on itself, and what does: a caller that does
#: names them in ``Trainer(..., handled=...)``; set without it, they are refused, not ignored.
CALLER_FIELDS = {
    "record_dir": "the job record is written by `multion train` (multion.cli.train_command.train)",
    "record_weights": "the record's weights are written by `multion train` with its record",
    "sweep_name": "a sweep's parent run is named by `multion train -m`",
}


def check_honoured(cfg: TrainConfig, handled: Sequence[str] = ()) -> None:
    """Refuse a config a ``Trainer`` would not honour: a chain (``stages``, outside one of its
    stages) and any of ``CALLER_FIELDS`` set that the caller does not handle."""
    if cfg.stages and cfg.stage is None:
        raise ValueError(
            f"stages: a Trainer trains one stage, and this config is a chain of {len(cfg.stages)}; run it "
            "with multion.train.chain.run_chain(config) or `multion train stages=...`"
        )
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    for name, who in CALLER_FIELDS.items():
        value = getattr(cfg, name)
        if value != defaults[name] and name not in handled:
            raise ValueError(f"{name}={value!r}: a Trainer does not act on it ({who}); leave it unset here")


class Trainer:
    """One training run: ``Trainer(cfg).train()``; ``cfg`` is the composed ``train`` config."""

    def __init__(
        self,
        config: Any,
        tracker: Any = None,
        tags: Optional[Dict[str, str]] = None,
        parent_run_id: Optional[str] = None,
        handled: Sequence[str] = (),
    ):
        self.cfg = cfg = TrainConfig.from_config(config)
        check_honoured(cfg, handled)
        """The run's typed config (every key it reads; the world's keys go to the env as they are)."""
        c = config_to_dict(config)
        self.c = c
        """The composed config as given (the env is built from it; checkpoints and records keep it)."""
        self.agent_name = cfg.agent.name
        self.ppo = cfg.ppo
        self.loss_cfg = cfg.loss
        self.aux_until_step = cfg.loss.aux_until_step
        self.device = resolve_device(cfg.device)
        # A launch mode, not a second trainer: with torchrun / srun each rank runs this trainer
        # on its own envs, and the ranks meet in the gradient all-reduce (core.distributed).
        self.dist = distributed.setup(cfg.distributed, self.device)
        self.device = self.dist.device
        self.rank = self.dist.rank
        self.seed = int(cfg.seed)
        self.rank_seed = self.seed + RANK_SEED_STRIDE * self.rank
        self.total_steps = int(cfg.total_steps)
        self.num_envs = int(cfg.num_envs)
        """Envs stepped by this rank (the job steps ``num_envs x world_size``)."""
        if self.num_envs % self.ppo.num_minibatches:
            raise ValueError(
                f"num_envs={self.num_envs} is not divisible by ppo.num_minibatches={self.ppo.num_minibatches}: "
                "minibatches hold whole env sequences"
            )
        seed_everything(self.seed)
        threads = int(cfg.threads)
        if not threads and self.dist.enabled and self.device.type == "cpu":
            threads = share_of_cores()  # N ranks on one machine: no oversubscription by default
        if threads:
            torch.set_num_threads(threads)
        env_cfg: Any = c
        if self.dist.enabled:  # each rank its share of the cores, and its own GPU for a CUDA renderer
            env_cfg = rank_env_config(c, self.dist.local_rank)
        self.is_main = self.dist.is_main
        progress = bool(cfg.progress) and self.is_main

        # -- experiment: env, agent, losses (all sensor needs checked before any step) --------
        self.env = make_vector_env(
            env_cfg,
            num_envs=self.num_envs,
            split=cfg.train_split,
            shuffle=True,
            progress=progress,
            shard=(self.rank, self.dist.world_size) if self.dist.enabled else None,
            final_obs=self.ppo.bootstrap_truncated,
        )
        sensors = list(self.env.single_observation_space.spaces)
        self.agent = build_agent(cfg.agent, self.env.single_observation_space, self.env.camera).to(self.device)
        self.precision = apply_precision(self.agent, cfg.precision, self.device, f"agent {self.agent_name!r}")
        """The agent's precision on this machine (a runtime fact: the config keeps ``auto``)."""
        self.agent.set_gru_impl(resolve_gru_impl(cfg.gru_impl, self.device.type))
        self.rl_loss = RL_LOSSES.get(cfg.loss.rl.name)(cfg.loss.rl).to(self.device)
        self.aux_losses = torch.nn.ModuleDict()
        for key, aux_cfg in cfg.loss.aux.items():
            cls = AUX_LOSSES.get(aux_cfg.name)
            check_required_sensors("auxiliary loss", key, cls.required_sensors, sensors)
            self.aux_losses[key] = cls(aux_cfg, self.agent.feature_size, int(self.env.single_action_space.n))
            self.aux_losses[key].check_observation_space(self.env.single_observation_space, f"loss.aux.{key}")
        self.init_info: Optional[Dict[str, Any]] = None  # what init_from loaded (weights only)
        if cfg.init_from and not cfg.resume:  # a resumed run's checkpoint holds its weights
            self.init_info = apply_init(
                cfg.init_from, self.agent, self.aux_losses, self.agent_name, observation_shapes(c)
            )
        self.aux_losses.to(self.device)
        # Every rank starts from rank 0's weights, then draws its own actions and episodes.
        self.dist.broadcast_module_(self.agent)
        self.dist.broadcast_module_(self.aux_losses)
        if self.dist.enabled:
            seed_everything(self.rank_seed)
        self.params = list(self.agent.parameters()) + list(self.aux_losses.parameters())
        self.optimizer = torch.optim.Adam(self.params, lr=self.ppo.lr, eps=self.ppo.eps)
        check_rollout_fits(self.ppo.num_steps, self.num_envs, self.env.single_observation_space, str(self.device))
        self.storage = RolloutStorage(
            self.ppo.num_steps,
            self.num_envs,
            self.env.single_observation_space,
            self.agent.initial_state(self.num_envs, self.device),
            state_spec=self.agent.state_spec(),
            device=self.device,
        )
        if self.dist.enabled and self.ppo.normalize_advantage:  # normalised over all ranks' rollouts
            self.storage.stats_fn = self.dist.mean_std
        self.generator = torch.Generator().manual_seed(self.rank_seed)
        self.steps_per_update = self.ppo.num_steps * self.num_envs * self.dist.world_size
        """Env steps of one update, all ranks together."""
        self.planned_steps = planned_env_steps(self.total_steps, self.steps_per_update)
        self.num_updates = self.planned_steps // self.steps_per_update
        """Where training stops: whole updates >= total_steps.  Counted in env steps, so that a run
        resumed on another number of ranks keeps its schedule."""
        self.decay_steps = int(self.ppo.decay_steps) if self.ppo.decay_steps is not None else self.planned_steps
        """Env steps at which the lr / clip schedules reach 0 (``ppo.decay_steps``, else planned_steps)."""
        self.progress = RunProgress()
        """The counters, the curve before this process and the run's stretches (checkpointed)."""
        self.windows = EpisodeWindows.new(int(cfg.stats_window), self.num_envs)
        """The last episodes this rank finished (checkpointed per rank)."""
        folder = cfg.checkpoint_dir or os.path.join("checkpoints", time.strftime("%Y-%m-%d_%H-%M-%S"))
        self.checkpoint_dir = self.dist.broadcast_object(folder)  # rank 0's clock names it
        c["checkpoint_dir"] = cfg.checkpoint_dir = self.checkpoint_dir
        if not self.is_main:  # only rank 0 logs
            tracker = NullTracker()
        self.tracker = tracker if tracker is not None else build_tracker(cfg.tracking)
        self.extra_tags = dict(tags or {})
        self.parent_run_id = parent_run_id
        self.last_checkpoint: Optional[str] = None
        self.history: List[Dict[str, float]] = []  # this process's updates (train())
        self.latest_dir: Optional[str] = None
        """Where ``latest.pt`` goes; None: ``checkpoint_dir`` (a chain: the chain's folder)."""
        self.continue_run_id: Optional[str] = None
        """An mlflow run this run continues (a chain's later stages): its params are not logged again."""
        self._null_tracker = isinstance(self.tracker, NullTracker)

    @property
    def update(self) -> int:
        """Updates done (read-only: ``progress`` counts them)."""
        return self.progress.update

    @property
    def env_steps(self) -> int:
        """Env steps done by this stage, all ranks together (read-only: ``progress`` counts them)."""
        return self.progress.env_steps

    # -- rollout ------------------------------------------------------------------------------
    def collect_rollout(self) -> Dict[str, float]:
        st = self.storage
        state = st.initial_state
        self.agent.eval()
        t0 = time.perf_counter()
        ended = wrong = 0  # episodes that ended in this rollout, and those by a wrong FOUND
        for t in range(self.ppo.num_steps):
            obs_t = {k: v[t] for k, v in st.obs.items()}
            actions, log_probs, values, state = self.agent.act(obs_t, state, st.episode_start[t])
            obs, reward, term, trunc, infos = self.env.step(actions.cpu().numpy())
            done = term | trunc
            self.windows.add(reward)
            if "final_info" in infos:
                fin, mask = infos["final_info"], infos["_final_info"]
                ended += int(np.count_nonzero(mask))
                wrong += int(np.count_nonzero(mask & self.env.task.ended_by_wrong_found))
                for i in np.flatnonzero(mask):
                    self.windows.end(i, {k: float(fin[k][i]) for k in self.env.metrics})
            rewards = torch.from_numpy(reward).to(self.device)
            cut = trunc & ~term
            if self.ppo.bootstrap_truncated and cut.any():  # rewards[t] += gamma V(final obs); done stays
                rewards = add_truncation_bootstrap(
                    rewards,
                    torch.from_numpy(cut).to(self.device),
                    st.final_values(self.agent, infos["final_obs"], state, cut),
                    self.ppo.gamma,
                )
            st.insert(
                t,
                actions,
                log_probs,
                values,
                rewards,
                torch.from_numpy(done).to(self.device),
                obs,
                torch.from_numpy(done).to(self.device),
            )
        with torch.no_grad():
            obs_t = {k: v[self.ppo.num_steps] for k, v in st.obs.items()}
            _, _, next_value, _ = self.agent.act(obs_t, state, st.episode_start[self.ppo.num_steps])
        st.compute(next_value, self.ppo.gamma, self.ppo.gae_lambda)
        self._final_state = state
        self.progress.env_steps += self.steps_per_update  # all ranks stepped in lockstep
        rollout_time = time.perf_counter() - t0
        sums = rollout_sums(st.values[: self.ppo.num_steps], st.returns, st.actions, ended, wrong)
        return {
            "rollout_time": rollout_time,
            **rollout_diagnostics(self.dist.all_reduce_sum_(sums.to(self.device)).cpu()),
        }

    def minibatch_loss(self, mb: Dict[str, Any], clip: float, data_step: int):
        """The objective on one minibatch (PPO + weighted auxiliary losses) and its logs."""
        terms, logs = self.minibatch_terms(mb, clip, data_step)
        return sum_terms(terms), logs

    def minibatch_terms(self, mb: Dict[str, Any], clip: float, data_step: int):
        """The objective's terms on one minibatch, ``{"ppo": .., "aux/<name>": weight x loss}`` (weights
        > 0 only; ``sum_terms`` adds them up), and its logs."""
        out = self.agent(mb["obs"], mb["state"], mb["episode_start"])
        batch = loss_batch(mb, out, clip)
        total, logs = self.rl_loss(batch)
        logs = {f"loss/{k}": float(v) for k, v in logs.items()}
        terms = {"ppo": total}
        for name, aux in self.aux_losses.items():
            w = weight_at(aux.weight, data_step, self.aux_until_step)
            a_loss, a_logs = aux(batch)
            if w > 0:
                terms[f"aux/{name}"] = w * a_loss
            for k, v in a_logs.items():
                logs[f"aux/{name}/{k}"] = float(v)
            logs[f"aux/{name}/weight"] = float(w)
        return terms, logs

    # -- update -------------------------------------------------------------------------------
    def update_policy(self, clip: float) -> Dict[str, float]:
        self.agent.train()
        update_logs = UpdateLogs()
        count = 0
        # The weights apply at the step count the rollout started from (the data's age).
        data_step = self.env_steps - self.steps_per_update
        every = self.ppo.diagnostics_every
        # Per-loss gradient norms (extra backward passes) on the first minibatch of every N-th update.
        diag_update = bool(every) and self.update % every == 0
        clip_every, factors = self.loss_cfg.aux_clip_every, None
        t0 = time.perf_counter()
        for _ in range(self.ppo.epochs):
            for mb in self.storage.recurrent_minibatches(
                self.ppo.num_minibatches, self.generator, normalize_advantage=self.ppo.normalize_advantage
            ):
                terms, logs = self.minibatch_terms(mb, clip, data_step)
                total = sum_terms(terms)
                self.optimizer.zero_grad(set_to_none=True)
                # The ranks' mean gradient (clipped as loss.aux_grad_mode says), and their mean
                # loss: a non-finite loss on any rank stops every rank at the same minibatch.
                measure = count % clip_every == 0
                total_value, grad_logs = minibatch_gradient(
                    self.params,
                    terms,
                    total,
                    max_norm=self.ppo.max_grad_norm,
                    mode=self.loss_cfg.aux_grad_mode,
                    aux_max_norm=self.loss_cfg.aux_max_grad_norm,
                    dist=self.dist,
                    per_loss=diag_update and count == 0,
                    factors=None if measure else factors,
                )
                if measure and "diag/clip_factor_aux" in grad_logs:
                    factors = (grad_logs["diag/clip_factor"], grad_logs["diag/clip_factor_aux"])
                if not math.isfinite(total_value):
                    raise NonFiniteLossError(
                        f"non-finite loss at update {self.update} (env step {self.env_steps}): "
                        + ", ".join(f"{k}={v:.4g}" for k, v in logs.items())
                    )
                self.optimizer.step()
                logs["loss/total"] = float(total.detach())
                logs.update(grad_logs)
                update_logs.add(logs)
                count += 1
        self.storage.after_update(self._final_state)
        out = update_logs.means(self.dist)
        out["update_time"] = time.perf_counter() - t0
        return out

    # -- checkpoints (what they hold and how they restore a run) --------------------------------
    def rank_state(self) -> Dict[str, Any]:
        """What only this rank knows: its RNGs, its envs mid-episode, its next rollout's start, its
        episode windows."""
        return {
            "rng": rng_state(self.generator),
            "env": self.env.get_state(),
            "storage": self.storage.state_dict(),
            "windows": self.windows.state_dict(),
        }

    def load_rank_state(self, part: Dict[str, Any]) -> None:
        """Restore one rank's part of a checkpoint (``rank_state``'s dict)."""
        set_rng_state(part["rng"], self.generator)
        self.env.set_state(part["env"])
        self.storage.load_state_dict(part["storage"])
        self.windows.load_state_dict(part["windows"])

    def state_dict(self, rank_states: Optional[List[Dict[str, Any]]] = None) -> Dict[str, Any]:
        """A checkpoint's contents: the shared state, rank 0's state at the top level and the other
        ranks' under ``other_ranks`` (``rank_states``: every rank's, rank 0 first; default this rank's
        alone). A checkpoint written by another number of ranks or envs per rank restores the
        learning state exactly and starts the episodes afresh (``load_checkpoint``)."""
        ranks = rank_states if rank_states is not None else [self.rank_state()]
        return {
            "format": CHECKPOINT_FORMAT,
            "config": self.c,
            "agent_name": self.agent_name,
            "model": self.agent.state_dict(),
            "aux": self.aux_losses.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "steps_per_update": self.steps_per_update,
            **self.progress.state_dict(self.history, self.precision.name),
            **ranks[0],
            "world_size": len(ranks),
            "num_envs": self.num_envs,
            "other_ranks": ranks[1:],
            "run_id": getattr(self.tracker, "run_id", None),
        }

    def save_checkpoint(self, name: Optional[str] = None) -> Optional[str]:
        """Write ``<checkpoint_dir>/<name or ckpt_<update>.pt>`` and refresh ``latest.pt`` (in
        ``latest_dir`` if set), then prune to ``keep_checkpoints``. Every rank must call it (it
        gathers their states); rank 0 writes and returns the path, the others return None."""
        ranks = self.dist.gather_objects(self.rank_state())
        if not self.is_main:
            return None
        path = os.path.join(self.checkpoint_dir, name or f"ckpt_{self.update:06d}.pt")
        write_checkpoint(self.state_dict(ranks), path)
        self.last_checkpoint = path  # whole on disk: a failure from here on keeps it
        refresh_latest(path, self.latest_dir or self.checkpoint_dir, self.cfg.keep_checkpoints)
        return path

    def load_checkpoint(self, path: str) -> None:
        """Restore this run from ``path``: exactly, when it was written by as many ranks x envs per
        rank as this run has; else the learning state exactly and fresh episodes."""
        ckpt = load_checkpoint_file(path)
        check_resumable(ckpt, path)
        if ckpt["agent_name"] != self.agent_name:
            raise ValueError(
                f"checkpoint {path} holds agent {ckpt['agent_name']!r}, this run trains {self.agent_name!r}"
            )
        try:
            self.agent.load_state_dict(ckpt["model"])
            self.aux_losses.load_state_dict(ckpt["aux"])
        except RuntimeError as e:
            raise ValueError(f"checkpoint {path} does not fit this agent / aux-loss config: {e}") from None
        self.optimizer.load_state_dict(ckpt["optimizer"])
        world, envs = int(ckpt.get("world_size", 1)), int(ckpt.get("num_envs", self.num_envs))
        same_shape = world == self.dist.world_size and envs == self.num_envs
        self.progress.load_state_dict(ckpt, same_shape)
        if same_shape:
            self.load_rank_state(ckpt if self.rank == 0 else ckpt["other_ranks"][self.rank - 1])
            return
        # N ranks -> M ranks (or other envs per rank): the learning state carries over exactly;
        # the episodes in flight belonged to envs that no longer exist, so each rank starts anew.
        if self.is_main:
            print(
                f"checkpoint {path} was written by {world} rank(s) x {envs} envs; resuming on "
                f"{self.dist.world_size} rank(s) x {self.num_envs} envs: model, optimizer, step count and "
                "schedules restored, episodes start afresh"
            )
        seed = self.rank_seed + self.update
        seed_everything(seed)
        self.generator.manual_seed(seed)
        obs, _ = self.env.reset(seed=seed)
        self.storage.set_first(obs, torch.ones(self.num_envs, dtype=torch.bool))

    # -- the loop -----------------------------------------------------------------------------
    def train(self, resume: Optional[str] = None, stop_after_updates: Optional[int] = None) -> Dict[str, Any]:
        """Train to ``total_steps`` (``stop_after_updates`` stops early, as a kill would), from the
        checkpoint ``resume`` (default: the config's ``resume``) when one is given.

        The run holds its checkpoint folder's lock (``LOCK_FILE``) throughout: a second run given
        the same folder is refused.  A one-process run stopped by SIGTERM or Ctrl-C finishes the
        update in progress, writes a checkpoint, ends its mlflow run KILLED and raises
        ``TrainingStopped`` naming the ``resume=`` checkpoint; an exception ends it FAILED.
        """
        resume = resume if resume is not None else self.cfg.resume  # the config's resume= resumes
        lock = acquire_checkpoint_lock(self.checkpoint_dir) if self.is_main else None
        try:
            return self._train(resume, stop_after_updates)
        finally:
            release_checkpoint_lock(lock)

    def _train(self, resume: Optional[str], stop_after_updates: Optional[int]) -> Dict[str, Any]:
        c = self.c
        if resume:
            self.load_checkpoint(resume)
        else:
            obs, _ = self.env.reset(seed=self.rank_seed)
            self.storage.set_first(obs, torch.ones(self.num_envs, dtype=torch.bool))
        self.progress.begin_part()
        if self.is_main:  # before the first update: where this run writes
            print(f"checkpoints -> {os.path.abspath(self.checkpoint_dir)}")
        if self.dist.enabled and self.is_main:
            print(
                f"data-parallel training: {self.dist.world_size} ranks ({self.dist.source}, {self.dist.backend}) x "
                f"{self.num_envs} envs = {self.num_envs * self.dist.world_size} envs"
            )
        self.tracker.start(
            params=None if self.continue_run_id else c,
            tags={**run_tags(c), "precision": self.precision.name, "gru_impl": self.agent.gru_impl, **self.extra_tags},
            run_name=self.cfg.run_name or run_name_of(c),
            parent_run_id=self.parent_run_id,
            run_id=self.continue_run_id or (self.progress.resumed_run_id if resume else None),
        )
        history: List[Dict[str, float]] = []
        self.history = history  # checkpoints keep its curve
        every = int(self.cfg.checkpoint_every)
        bar = tqdm(
            total=self.planned_steps,
            initial=min(self.env_steps, self.planned_steps),
            unit="step",
            desc=f"train {self.agent_name}",
            disable=not (self.cfg.progress and self.is_main),
            dynamic_ncols=True,
        )
        status = "FINISHED"
        stop = StopSignals(enabled=not self.dist.enabled).install()  # data-parallel: distributed's handler
        try:
            done_updates = 0
            while self.env_steps < self.planned_steps:
                step = self.env_steps if self.ppo.linear_decay else 0
                lr = linear_decay(self.ppo.lr, step, self.decay_steps)
                for g in self.optimizer.param_groups:
                    g["lr"] = lr
                clip = linear_decay(self.rl_loss.cfg.clip, step, self.decay_steps)

                t0 = time.perf_counter()
                r = self.collect_rollout()
                u = self.update_policy(clip)
                self.progress.update += 1
                done_updates += 1
                # The job is as fast as its slowest rank.
                dt, rollout_time, update_time = self.dist.max(
                    time.perf_counter() - t0, r["rollout_time"], u["update_time"]
                )

                times = (dt, rollout_time, update_time)
                logs = iteration_logs(r, u, self.steps_per_update, times, lr, clip, self.update, self.cfg.stage)
                logs.update(self.episode_stats())
                self.tracker.log_metrics(logs, step=self.progress.global_step)
                history.append(dict(logs, env_steps=self.env_steps, step=self.progress.global_step))
                bar.update(self.steps_per_update)
                bar.set_postfix(progress_postfix(logs))
                if self.update % every == 0 or self.env_steps >= self.planned_steps:
                    self.save_checkpoint()
                elif stop.signum is not None:
                    self.save_checkpoint()  # stopped by a signal: the state after this update
                if stop.signum is not None:
                    status = "KILLED"
                    break
                if stop_after_updates is not None and done_updates >= stop_after_updates:
                    status = "KILLED"
                    break
        except NonFiniteLossError as e:
            stop.restore()
            status = "FAILED"
            keep = self.last_checkpoint or "(none written yet)"
            bar.close()
            self.tracker.end(status)
            raise SystemExit(f"training stopped: {e}. Last good checkpoint kept: {keep}") from None
        except (DiskFullError, TrackingStoreError) as e:
            stop.restore()
            bar.close()
            try:  # the store may be the failure (gone, or on the same full disk): its error would hide this one
                self.tracker.end("FAILED")
            except Exception:  # noqa: BLE001
                pass
            keep = self.last_checkpoint
            fix = "free space and " if isinstance(e, DiskFullError) else ""
            then = f"; {fix}continue with: multion train resume={keep}" if keep else f"; {fix}rerun"
            raise SystemExit(
                f"training stopped: {e}; the last checkpoint is kept: {keep or '(none written yet)'}{then}"
            ) from None
        except BaseException as e:
            stop.restore()
            if self.dist.enabled:  # torchrun's SIGTERM to every rank must not cut this message short
                signal.signal(signal.SIGTERM, signal.SIG_IGN)
            # Stopped (Ctrl-C, a signal, a lost rank): KILLED; any other exception: FAILED.
            status = "KILLED" if isinstance(e, (KeyboardInterrupt, SystemExit)) else "FAILED"
            bar.close()
            self.tracker.end(status)
            lost = distributed.lost_rank_message(e, self.dist, self.checkpoint_dir)
            if lost:
                raise SystemExit(lost) from None
            raise
        bar.close()
        self.dist.close()  # every rank is done with collectives: rank 0 evaluates alone
        if not self.is_main:
            return {"history": history, "checkpoint": None, "status": status, "run_id": None, "rank": self.rank}
        if self.last_checkpoint:
            self.tracker.log_artifact(self.last_checkpoint, "checkpoints")
        result = {
            "history": history,
            "history_before": list(self.progress.past_curve),  # the curve points before this process's updates
            "parts": self.progress.parts(self.precision.name),  # each stretch of the run, where it ran
            "checkpoint": self.last_checkpoint,
            "status": status,
            "run_id": getattr(self.tracker, "run_id", None),
        }
        stop.immediate = True  # nothing left to checkpoint: a signal now stops at once
        try:
            if status == "FINISHED" and int(self.cfg.eval_episodes) > 0:
                t_eval = time.time()
                result["eval"] = self.evaluate_final()
                result["eval_wall_s"] = time.time() - t_eval
        except BaseException as e:
            self.tracker.end("KILLED" if isinstance(e, (KeyboardInterrupt, SystemExit)) else "FAILED")
            if isinstance(e, KeyboardInterrupt) and stop.signum is not None:
                ckpt = self.last_checkpoint
                raise self._stopped(
                    stop,
                    f"training finished ({self.env_steps} env steps; checkpoint {ckpt}), its final evaluation "
                    f"was stopped by {stop.name}; evaluate it with: multion train resume={ckpt} (no more training)",
                ) from None
            raise
        finally:
            stop.restore()
        self.tracker.end("FINISHED" if status == "FINISHED" else "KILLED")
        if stop.signum is not None and status == "KILLED":
            ckpt = self.last_checkpoint
            raise self._stopped(
                stop,
                f"training stopped by {stop.name} after update {self.update} ({self.env_steps} "
                f"env steps); checkpoint {ckpt}; continue with: multion train resume={ckpt}",
            )
        return result

    def _stopped(self, stop: StopSignals, message: str) -> TrainingStopped:
        """The ``TrainingStopped`` of a stop by a signal, with this run's step and last checkpoint."""
        return TrainingStopped(
            message, stop.signum, update=self.update, env_steps=self.env_steps, checkpoint=self.last_checkpoint
        )

    def episode_stats(self) -> Dict[str, float]:
        """``train/reward`` and ``train/<metric>`` over the last episodes (of all ranks)."""
        keys = ["reward", *self.env.metrics]
        local = self.windows.means(self.env.metrics)
        stats, episodes = self.dist.reduce_weighted(local, len(self.windows.episodes), keys)
        if not stats:
            return {}
        return {**{f"train/{k}": v for k, v in stats.items()}, "train/episodes": episodes}

    def evaluate_final(self) -> Dict[str, Any]:
        """The run's final evaluation (``evaluate.evaluate_trainer``), logged and written to eval.json."""
        return evaluate_trainer(self)

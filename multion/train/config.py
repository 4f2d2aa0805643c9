"""A training run's typed config: ``TrainConfig`` (every key a run reads besides the world's, which
``multion.sim.envs.config.EnvConfig`` types), with ``PPOConfig`` (``ppo.*``) and ``LossConfig``
(``loss.*``) inside; each validated when it is built (the key, the bad value and what is valid).
``TrainConfig.from_config`` is the one place a composed config (a Hydra DictConfig, a dict, a
checkpoint's saved config) becomes the trainer's; its defaults and ``TRAIN_RULES`` are the
``multion train`` command's (``multion.cli.schema`` composes and checks them before anything is built).

Reference values (Marza et al. 2022's ``ppo_multinav.yaml``) are the defaults; where a default
differs from the reference, ``configs/recipe/paper.yaml`` sets the reference's value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Dict, List, Optional

from multion.agents import AGENTS
from multion.agents.gru import GRU_IMPLS
from multion.core.build import to_dataclass
from multion.core.precision import PRECISIONS
from multion.core.registry import PluginConfig, config_to_dict
from multion.core.rules import check_rules, one_of, prefixed
from multion.losses import AUX_LOSSES, RL_LOSSES
from multion.sim.envs.config import ENV_WORLD_KEYS
from multion.train.distributed import DISTRIBUTED_RULES, DistributedConfig
from multion.train.gradients import GRAD_MODES
from multion.train.tracking.tracker import TRACKERS

#: The value rules of ``ppo.*`` (checked by ``PPOConfig`` itself and, in ``TRAIN_RULES``, by the
#: command line before anything is built).
PPO_RULES = [
    ("num_steps", ">=1"),
    ("epochs", ">=1"),
    ("num_minibatches", ">=1"),
    ("lr", ">0"),
    ("eps", ">0"),
    ("gamma", "(0,1]"),
    ("gae_lambda", "[0,1]"),
    ("max_grad_norm", ">0"),
    ("linear_decay", "bool"),
    ("decay_steps", "null|>=1"),
    ("normalize_advantage", "bool"),
    ("bootstrap_truncated", "bool"),
    ("diagnostics_every", ">=0"),
]

#: The value rules of ``loss.*``.
LOSS_RULES = [
    ("rl.clip", ">0"),
    ("rl.value_coef", "float>=0"),
    ("rl.entropy_coef", "float>=0"),
    ("aux.*.weight", "float>=0"),
    ("aux_until_step", "null|>=0"),
    ("aux_grad_mode", one_of("aux_grad_mode", GRAD_MODES)),
    ("aux_max_grad_norm", "null|>0"),
    ("aux_clip_every", ">=1"),
]


@dataclass
class PPOConfig:
    """PPO optimisation (reference values of the paper)."""

    num_steps: int = 128
    """Rollout length per env between updates."""
    epochs: int = 2
    """Passes over each rollout."""
    num_minibatches: int = 4
    """Minibatches per epoch; each holds whole env sequences (num_envs must be divisible)."""
    lr: float = 2.5e-4
    """Adam learning rate (decays linearly to 0 over decay_steps when linear_decay)."""
    eps: float = 1e-5
    """Adam epsilon."""
    gamma: float = 0.99
    """Discount."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    max_grad_norm: float = 0.2
    """Gradient clipping (global norm)."""
    linear_decay: bool = True
    """Decay lr and the PPO clip linearly to 0 over decay_steps env steps (then hold them at 0)."""
    decay_steps: Optional[int] = None
    """Env steps over which lr and clip decay to 0 (an integer > 0); None: the run's planned steps."""
    normalize_advantage: bool = True
    """Normalise advantages to mean 0, std 1 over the rollout (all ranks'); the reference's multinav: False."""
    bootstrap_truncated: bool = False
    """At a time-limit cut add gamma * V(final observation) to the step's reward (False: no bootstrap, as the
    reference)."""
    diagnostics_every: int = 10
    """Per-loss gradient norms (diag/grad_norm/ppo, aux, aux/<name>), measured on the first minibatch
    of every N-th update (0: never). Cost: one extra backward pass per weighted aux loss on that
    minibatch. Every other diag/ key is free."""

    def __post_init__(self) -> None:
        check_rules(PPO_RULES, vars(self), prefix="ppo.")


@dataclass
class LossConfig:
    """The training objective: an RL loss plus a set of auxiliary losses, each with its weight."""

    rl: PluginConfig = field(default_factory=lambda: RL_LOSSES.make_config("ppo"))
    """RL loss (``loss/rl=ppo``): its registered config."""
    aux: Dict[str, PluginConfig] = field(default_factory=dict)
    """Auxiliary losses by key (``loss/aux=[direction,distance,observed]``; ``loss/aux=[]`` for none):
    their registered configs."""
    aux_until_step: Optional[int] = None
    """Auxiliary weights drop to 0 from this env step on (PPO alone afterwards); None: always on."""
    aux_grad_mode: str = "joint"
    """joint: clip PPO + aux gradient together to ppo.max_grad_norm (the reference); separate: each its own clip."""
    aux_max_grad_norm: Optional[float] = None
    """aux_grad_mode=separate: clip of the summed (weighted) aux gradient; None: ppo.max_grad_norm."""
    aux_clip_every: int = 1
    """aux_grad_mode=separate: measure PPO's and the aux gradient's norms apart (two backward passes)
    on every N-th minibatch of an update, the first included, and reuse those clip factors on the
    minibatches between (one backward pass; the scaled sum clipped to the two clips' sum). 1: every
    minibatch (exact); 8: one measure per update of 2 x 4 minibatches (one backward pass on the others)."""

    def __post_init__(self) -> None:
        check_rules(LOSS_RULES, vars(self), prefix="loss.")
        self.type_plugins()

    def type_plugins(self) -> None:
        """Mappings (from the command line or a caller) become their plugins' typed configs, keys
        checked; typed ones stay as they are."""
        self.rl = RL_LOSSES.typed(self.rl if self.rl is not None else {}, default="ppo", where="loss.rl")
        self.aux = AUX_LOSSES.typed_set(self.aux or {}, where="loss.aux")


#: The value rules of the training keys (the env's: ``multion.cli.schema``), checked by the command
#: line before anything is built and by ``TrainConfig.from_config``.
TRAIN_RULES = [
    ("num_envs", ">=1"),
    ("total_steps", ">=1"),
    ("checkpoint_every", ">=1"),
    ("keep_checkpoints", "null|>=1"),
    ("threads", ">=0"),
    ("seed", "seed"),
    ("stats_window", ">=1"),
    ("eval_episodes", ">=0"),
    ("eval_envs", ">=1"),
    ("train_split", "split"),
    ("eval_split", "split"),
    ("device", "device"),
    ("precision", one_of("precision", PRECISIONS)),
    ("gru_impl", one_of("gru_impl", GRU_IMPLS)),
    *prefixed(PPO_RULES, "ppo"),
    *prefixed(LOSS_RULES, "loss"),
    *prefixed(DISTRIBUTED_RULES, "distributed"),
    ("tracking.experiment", "name"),
]

#: The world's keys of a composed train config: typed by ``EnvConfig``, not here.
ENV_KEYS = (*ENV_WORLD_KEYS, "dataset")


def _no_map() -> PluginConfig:
    return AGENTS.make_config("no_map")


def _no_tracking() -> PluginConfig:
    return TRACKERS.make_config("none")


@dataclass
class TrainConfig:
    """``multion train``: PPO (+ auxiliary losses) on the train split, then an evaluation.

    The world (``scene``, ``simulator``, ``renderer``, ``sensors``, ``metrics``, ``navigation``,
    ``task``, ``oracle``, ``dataset``) is the env's config (``EnvConfig``); every other key is here."""

    agent: PluginConfig = field(default_factory=_no_map)
    """Agent to train (``agent=no_map``, ``proj_neural_map``, ``oracle_map``, ``oracle_ego_map``): its
    registered config."""
    loss: LossConfig = field(default_factory=LossConfig)
    """RL loss, auxiliary losses and their schedule."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO optimisation."""
    tracking: PluginConfig = field(default_factory=_no_tracking)
    """Experiment tracking: mlflow (local ./mlruns by default, tracking.uri=...) or none: its
    registered config."""
    num_envs: int = 4
    """Environments stepped together by each rank (one batched render per step)."""
    total_steps: int = 20_000
    """Environment steps to train for (all envs together)."""
    seed: int = 0
    """Seed of everything (torch, numpy, the episode order)."""
    device: str = "cpu"
    """Torch device: cpu, cuda, cuda:1 or auto (CUDA when there is one)."""
    threads: int = 0
    """torch CPU threads (0: torch's default; under torchrun, the machine's cores / ranks on it)."""
    precision: str = "auto"
    """Precision of the conv encoders (f_o, f_m) in the rollout, the update and the final evaluation:
    auto (bf16 where the CPU has AMX or AVX512-BF16, or the GPU supports bf16; else fp32), fp32 or
    bf16. The GRU, the heads, the losses and the optimizer stay fp32."""
    gru_impl: str = "auto"
    """How the PPO update runs the GRU over a rollout: unrolled (one autograd node, a hand-written
    backward), packed (torch.nn.GRU over packed episode segments) or auto (packed on CUDA, else unrolled)."""
    distributed: DistributedConfig = field(default_factory=DistributedConfig)
    """Data-parallel training, active when launched by torchrun or srun with more than one rank."""
    train_split: str = "train"
    """Split the agent trains on."""
    checkpoint_dir: Optional[str] = None
    """Where checkpoints (and the final evaluation JSON) go; None: ``checkpoints/<date>_<time>``,
    or ``<sweep dir>/<job>/checkpoints`` for a job of a sweep."""
    sweep_name: Optional[str] = None
    """Name of a sweep (``-m``): the parent mlflow run's ``sweep`` tag (default: the ablation's name)."""
    checkpoint_every: int = 10
    """Write a checkpoint every N updates (and at the end)."""
    keep_checkpoints: Optional[int] = 3
    """Keep only the newest N periodic checkpoints ``ckpt_*.pt`` (the last, written at the end, is the
    newest; ``latest.pt`` and a chain's ``final.pt`` are always kept); None: keep all."""
    resume: Optional[str] = None
    """Continue exactly from this checkpoint (step count, optimizer, lr schedule, RNG, envs)."""
    stages: List[Any] = field(default_factory=list)
    """A curriculum run as one job (``multion.train.chain``): a list of override mappings, each with its
    own ``total_steps`` (and a ``name``); stage i > 0 starts from stage i - 1's final weights."""
    stage: Optional[int] = None
    """Set by a chain: the index of the stage this config is (in its checkpoints)."""
    stage_base: Dict[str, Any] = field(default_factory=dict)
    """Set by a chain: the job's value of every key a stage overrides (to rebuild the stages on resume)."""
    record_dir: Optional[str] = None
    """Write the finished job's record (config, commit, per-episode evaluation, training curve) to
    ``<record_dir>/<job>.json`` (``multion.experiments.records``); a job whose record exists is skipped."""
    record_weights: bool = False
    """Also write the final weights (fp16, weights only) beside the record: ``<job>.weights.pt``."""
    init_from: Optional[str] = None
    """Start from the weights of this checkpoint, weights file, ``pretrained:<name>`` or
    ``record:<folder>`` (this job's record there; weights only: the optimizer, the step count and the
    schedules start fresh; the auxiliary heads are kept when the set of auxiliary losses is the same)."""
    eval_episodes: int = 20
    """Episodes of eval_split evaluated at the end (0: none)."""
    eval_split: str = "val"
    """Split of the final evaluation."""
    eval_envs: int = 4
    """Envs of the final evaluation."""
    eval_deterministic: bool = True
    """The final evaluation acts by argmax (the paper's protocol); False samples from the policy."""
    compare_random: bool = True
    """Also evaluate the random agent on the same episodes and print both rows."""
    run_name: Optional[str] = None
    """mlflow run name."""
    stats_window: int = 50
    """Episodes averaged in the train/* statistics."""
    progress: bool = True
    """Show progress bars."""

    @classmethod
    def from_config(cls, config: Any) -> "TrainConfig":
        """The typed config of a composed ``train`` config (the world's keys left to ``EnvConfig``):
        an unknown key or a value out of its range is refused, naming it and what would be valid."""
        if isinstance(config, TrainConfig):
            return config
        c = config_to_dict(config)
        check_rules(TRAIN_RULES, c)
        mine = {f.name for f in fields(cls)}
        unknown = sorted(set(c) - mine - set(ENV_KEYS))
        if unknown:
            valid = sorted(mine | set(ENV_KEYS))
            raise ValueError(f"unknown key(s) {unknown} in the train config; valid keys: {valid}")
        kw = {k: v for k, v in c.items() if k in mine}
        kw["ppo"] = to_dataclass(PPOConfig, c.get("ppo") or {}, "ppo")
        kw["loss"] = to_dataclass(LossConfig, c.get("loss") or {}, "loss")
        kw["distributed"] = to_dataclass(DistributedConfig, c.get("distributed") or {}, "distributed")
        kw["agent"] = AGENTS.typed(c.get("agent") or {}, default="no_map", where="agent")
        kw["tracking"] = TRACKERS.typed(c.get("tracking") or {}, default="none", where="tracking")
        return cls(**kw)


def planned_env_steps(total_steps: int, steps_per_update: int) -> int:
    """Where a run stops: whole updates >= ``total_steps`` (at least one)."""
    return max(1, math.ceil(int(total_steps) / steps_per_update)) * steps_per_update

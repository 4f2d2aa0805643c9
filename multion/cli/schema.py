"""Typed schemas of the command configs, stored in Hydra's ConfigStore.

``configs/<command>.yaml`` starts its defaults list with ``<command>_schema`` so that every
top-level key is checked: a key that does not exist fails composition with Hydra's message.
Plugin configs (scene, renderer, sensors, ...) are stored by their registries.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from multion.agents.gru import GRU_IMPLS
from multion.core.precision import PRECISIONS
from multion.sim.dataset import DatasetConfig
from multion.sim.navigation import NavigationConfig
from multion.sim.oracle import OracleMapConfig
from multion.sim.task import TaskConfig
from multion.train.config import LossConfig, PPOConfig
from multion.train.distributed import DistributedConfig


@dataclass
class RenderCommandConfig:
    """``multion render``: a picture (RGB, depth, top-down map) of one scene."""

    scene: Any = MISSING
    """Scene source (``scene=procedural`` or ``scene=mesh scene.path=house.glb``)."""
    renderer: Any = MISSING
    """Renderer plugin and camera (resolution, HFOV)."""
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    """Navigable grid and motion."""
    split: str = "val"
    """Split whose scene is drawn (procedural scenes): train, val or test."""
    index: int = 0
    """Index of the scene within the split."""
    seed: int = 0
    """Seed placing the agent and the goal objects."""
    num_objects: int = 3
    """Goal objects placed at random navigable points (0..8)."""
    out: str = "render.png"
    """PNG to write."""


@dataclass
class EpisodesCommandConfig:
    """``multion episodes``: generate k-ON episodes on a split's scenes and write a json.gz file."""

    scene: Any = MISSING
    """Scene source (procedural apartments by default)."""
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    """Navigable grid (episode points must be navigable and mutually reachable)."""
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    """What to generate: ``dataset.split``, ``num_episodes``, ``num_goals``, distances, ``seed``."""
    out: str = "episodes.json.gz"
    """MultiON json.gz file to write (read it back with ``dataset.path=<file>``)."""
    progress: bool = True
    """Show a progress bar."""


@dataclass
class EnvSchema:
    """Everything a Multi-ON env is built from (shared by eval, train, ...)."""

    scene: Any = MISSING
    """Scene source (procedural apartments by default)."""
    simulator: Any = MISSING
    """Simulator plugin (``simulator=batched``: meshes, a navigation grid, a batched renderer)."""
    renderer: Any = MISSING
    """Renderer plugin and camera."""
    sensors: Dict[str, Any] = field(default_factory=dict)
    """Sensor set: ``sensors=[rgb,depth,target_class,previous_action]``."""
    metrics: Dict[str, Any] = field(default_factory=dict)
    """Metric set: ``metrics=[success,progress,spl,ppl]``."""
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    """Navigable grid and motion."""
    task: TaskConfig = field(default_factory=TaskConfig)
    """Multi-ON rules and reward."""
    oracle: OracleMapConfig = field(default_factory=OracleMapConfig)
    """Oracle top-down maps, seen mask and auxiliary labels."""
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    """Episodes: generated on procedural scenes, or read from a json.gz file."""
    num_envs: int = 4
    """Environments stepped together (one batched render per step)."""


@dataclass
class EvalCommandConfig(EnvSchema):
    """``multion eval``: run an agent over N episodes of a split and print the metric table."""

    agent: Any = MISSING
    """Agent to evaluate (``agent=follower``, ``agent=random``)."""
    seed: int = 0
    """Seed of the agent (random actions) and of the episode order."""
    out: str = "eval.json"
    """Per-episode metrics and the summary are written here."""
    progress: bool = True
    """Show progress bars."""
    checkpoint: Optional[str] = None
    """Evaluate a trained checkpoint (its agent and env config) instead of ``agent``."""
    deterministic: bool = True
    """Learned agents act by argmax (the paper's evaluation); False samples."""
    device: str = "cpu"
    """Torch device for a learned agent: cpu, cuda, auto."""
    precision: str = "auto"
    """Conv encoders' precision: auto (bf16 where the CPU has AMX / AVX512-BF16 or the GPU has bf16, else
    fp32), fp32 or bf16."""


@dataclass
class TrainCommandConfig(EnvSchema):
    """``multion train``: PPO (+ auxiliary losses) on the train split, evaluation on val."""

    agent: Any = MISSING
    """Learned agent (no_map, proj_neural_map, oracle_map, oracle_ego_map)."""
    loss: LossConfig = field(default_factory=LossConfig)
    """RL loss, auxiliary losses and their schedule."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO optimisation."""
    tracking: Any = MISSING
    """Experiment tracking: mlflow (local ./mlruns by default, tracking.uri=...) or none."""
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
    keep_checkpoints: Optional[int] = None
    """Keep only the newest N periodic checkpoints ``ckpt_*.pt`` (``latest.pt`` always); None: keep all."""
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
    """Start from the weights of this checkpoint, weights file or ``pretrained:<name>`` (weights only:
    the optimizer, the step count and the schedules start fresh; the auxiliary heads are kept when
    the set of auxiliary losses is the same)."""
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


@dataclass
class TableCommandConfig:
    """``multion table <sweep>``: the paper-style table of a sweep, read from mlflow."""

    sweep: str = MISSING
    """Sweep name (the ``sweep`` tag: ``aux_losses``, ``agents``, or a ``sweep_name=``), or a folder of
    job records (``docs/results/<grid>``, written with ``record_dir=``), read without mlflow."""
    sweep_id: Optional[str] = None
    """A particular run of the sweep (its ``sweep_id`` tag); None: the newest."""
    tracking: Any = MISSING
    """Where the runs are (``tracking.uri``, ``tracking.experiment``)."""
    format: str = "markdown"
    """Printed format: markdown, latex or csv."""
    out_dir: Optional[str] = None
    """Also write table.md, table.tex and table.csv here."""
    paper: Any = False
    """Add the paper's published numbers as a column: true for a sweep named agents / aux_losses
    (or *_paper), or the table to take them from (agents: Table 2, aux_losses: Table 1)."""
    contrast: Optional[str] = None
    """A factor whose effect to show (e.g. loss/aux): per combination of the other factors, the
    difference of each level's mean from the baseline's, with a 95 % Welch t-interval over seeds."""
    contrast_baseline: Optional[str] = None
    """The level of ``contrast`` to compare against; None: ``[]`` if it is a level, else the first."""
    log_artifact: bool = True
    """Log the files (table.md / .tex / .csv, contrast.md) as artifacts of the sweep's parent run."""


@dataclass
class PlotCommandConfig:
    """``multion plot <sweep>``: learning curves of a sweep (one line per factor combination,
    mean +/- std over seeds) as a PNG, also logged to the sweep's parent run."""

    sweep: str = MISSING
    """Sweep name (the ``sweep`` tag), or a folder of job records (``docs/results/<grid>``)."""
    sweep_id: Optional[str] = None
    """A particular run of the sweep; None: the newest."""
    tracking: Any = MISSING
    """Where the runs are (``tracking.uri``, ``tracking.experiment``)."""
    metric: str = "train/success"
    """Metric against env steps (train/success, train/reward, train/spl, aux/direction/accuracy, ...)."""
    window: int = 5
    """Moving average over this many logged points."""
    out: str = "learning_curves.png"
    """PNG to write."""
    log_artifact: bool = True
    """Log the PNG to the sweep's parent run."""


@dataclass
class VideoCommandConfig:
    """``multion video checkpoint=<ckpt> episode=<i>``: a video of one evaluation episode."""

    checkpoint: str = MISSING
    """The trained checkpoint (its agent, sensors, camera, task and scenes)."""
    episode: int = 0
    """Index of the episode in the split (episodes like the checkpoint's training ones)."""
    split: str = "val"
    """Split of the episode."""
    deterministic: bool = True
    """Argmax actions (the evaluation protocol); False samples."""
    seed: int = 0
    """Seed (sampled actions)."""
    max_steps: Optional[int] = None
    """Stop the video after this many steps (None: the episode's end)."""
    out: str = "episode.gif"
    """The video: .gif, or .mp4 with imageio-ffmpeg installed."""
    fps: int = 8
    """Frames per second."""
    strip: Optional[str] = "episode_strip.png"
    """PNG of chosen steps (None: none)."""
    strip_steps: Optional[List[int]] = None
    """Steps in the strip (None: 5 evenly spaced over the episode)."""
    device: str = "cpu"
    """Torch device."""
    precision: str = "auto"
    """Conv encoders' precision: auto (bf16 where the CPU has AMX / AVX512-BF16 or the GPU has bf16, else
    fp32), fp32 or bf16."""


@dataclass
class ProbeCommandConfig:
    """``multion probe checkpoints=[a.pt,b.pt]``: linear probes on the GRU state."""

    checkpoints: List[str] = MISSING
    """Checkpoints to compare (e.g. one trained with the auxiliary losses, one without)."""
    split: str = "val"
    """Split of the rollout episodes."""
    num_episodes: int = 50
    """Episodes rolled out per checkpoint (split by episode into probe-train / held-out)."""
    num_envs: int = 8
    """Envs stepped together."""
    train_fraction: float = 0.7
    """Fraction of the episodes the probes are fitted on."""
    seed: int = 0
    """Seed of the rollout and of the episode split."""
    out: str = "probes.png"
    """Confusion matrices (one row per checkpoint)."""
    json_out: Optional[str] = "probes.json"
    """Accuracies and confusion matrices as JSON (None: none)."""
    device: str = "cpu"
    """Torch device."""
    precision: str = "auto"
    """Conv encoders' precision: auto (bf16 where the CPU has AMX / AVX512-BF16 or the GPU has bf16, else
    fp32), fp32 or bf16."""
    progress: bool = True
    """Show progress bars."""


ConfigStore.instance().store(name="render_schema", node=RenderCommandConfig)
ConfigStore.instance().store(name="probe_schema", node=ProbeCommandConfig)
ConfigStore.instance().store(name="video_schema", node=VideoCommandConfig)
ConfigStore.instance().store(name="plot_schema", node=PlotCommandConfig)
ConfigStore.instance().store(name="table_schema", node=TableCommandConfig)
ConfigStore.instance().store(name="episodes_schema", node=EpisodesCommandConfig)
ConfigStore.instance().store(name="train_schema", node=TrainCommandConfig)
ConfigStore.instance().store(name="eval_schema", node=EvalCommandConfig)


# -- validation of a composed command config (before the command builds anything) --------------
class ConfigError(ValueError):
    """A composed config value that the command cannot run with (named key, value and what is valid)."""


SPLITS = ("train", "val", "test")


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


#: (check, what is valid) by rule name.
_RULES = {
    ">=0": (lambda v: _int(v) and v >= 0, "an integer >= 0"),
    ">=1": (lambda v: _int(v) and v >= 1, "an integer >= 1"),
    "null|>=1": (lambda v: v is None or (_int(v) and v >= 1), "null or an integer >= 1"),
    "null|>=0": (lambda v: v is None or (_int(v) and v >= 0), "null or an integer >= 0"),
    "seed": (lambda v: _int(v) and 0 <= v < 2**32, "an integer in [0, 2**32)"),
    ">0": (lambda v: _num(v) and v > 0 and v == v and v != float("inf"), "a number > 0"),
    "float>=0": (lambda v: _num(v) and v >= 0 and v == v and v != float("inf"), "a finite number >= 0"),
    "(0,1]": (lambda v: _num(v) and 0 < v <= 1, "a number in (0, 1]"),
    "[0,1]": (lambda v: _num(v) and 0 <= v <= 1, "a number in [0, 1]"),
    "(0,1)": (lambda v: _num(v) and 0 < v < 1, "a number in (0, 1)"),
    "split": (lambda v: v in SPLITS, f"one of {', '.join(SPLITS)}"),
    "device": (
        lambda v: isinstance(v, str) and (v in ("auto", "cpu", "cuda", "mps") or v.startswith("cuda:")),
        "auto, cpu, cuda or cuda:<index>",
    ),
    "format": (lambda v: v in ("markdown", "latex", "csv"), "markdown, latex or csv"),
    "precision": (lambda v: v in PRECISIONS, ", ".join(PRECISIONS)),
    "gru_impl": (lambda v: v in GRU_IMPLS, ", ".join(GRU_IMPLS)),
}

_ENV_RULES = [
    ("num_envs", ">=1"),
    ("dataset.num_episodes", ">=1"),
    ("dataset.num_goals", ">=1"),
    ("dataset.seed", "seed"),
    ("dataset.split", "split"),
    ("task.max_steps", ">=1"),
]
_TRAIN_RULES = _ENV_RULES[:4] + [
    ("task.max_steps", ">=1"),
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
    ("precision", "precision"),
    ("gru_impl", "gru_impl"),
    ("ppo.num_steps", ">=1"),
    ("ppo.epochs", ">=1"),
    ("ppo.num_minibatches", ">=1"),
    ("ppo.lr", ">0"),
    ("ppo.eps", ">0"),
    ("ppo.gamma", "(0,1]"),
    ("ppo.gae_lambda", "[0,1]"),
    ("ppo.max_grad_norm", ">0"),
    ("loss.rl.clip", ">0"),
    ("loss.rl.value_coef", "float>=0"),
    ("loss.rl.entropy_coef", "float>=0"),
    ("loss.aux.*.weight", "float>=0"),
    ("loss.aux_until_step", "null|>=0"),
]
#: The value rules of each command, by dotted key (``*``: every child).
COMMAND_RULES = {
    "train": _TRAIN_RULES,
    "eval": _ENV_RULES + [("seed", "seed"), ("device", "device"), ("precision", "precision")],
    "episodes": [
        ("dataset.num_episodes", ">=1"),
        ("dataset.num_goals", ">=1"),
        ("dataset.seed", "seed"),
        ("dataset.split", "split"),
    ],
    "render": [("split", "split"), ("index", ">=0"), ("seed", "seed")],
    "video": [
        ("split", "split"),
        ("episode", ">=0"),
        ("seed", "seed"),
        ("fps", ">=1"),
        ("max_steps", "null|>=1"),
        ("device", "device"),
        ("precision", "precision"),
    ],
    "probe": [
        ("split", "split"),
        ("num_episodes", ">=1"),
        ("num_envs", ">=1"),
        ("seed", "seed"),
        ("train_fraction", "(0,1)"),
        ("device", "device"),
        ("precision", "precision"),
    ],
    "table": [("format", "format")],
    "plot": [("window", ">=1")],
}


def _lookup(cfg: Any, path: str) -> List[tuple]:
    """``[(dotted key, value)]`` of ``path`` in ``cfg`` (``*`` expands to every child; absent: [])."""
    out = [("", cfg)]
    for part in path.split("."):
        nxt = []
        for key, node in out:
            if not hasattr(node, "keys"):
                continue
            children = list(node.keys()) if part == "*" else [part]
            for c in children:
                if c in node:
                    nxt.append((f"{key}.{c}" if key else str(c), node[c]))
        out = nxt
    return out


def _added_keys(cfg: Any, overrides: List[str]) -> None:
    """``+a.b=1`` / ``++a.b=1`` on a node with a fixed set of keys (a schema or a plugin's config):
    Hydra adds the key; here it is refused like a misspelled one."""
    import difflib

    for o in overrides:
        if not o.startswith("+") or "=" not in o:
            continue
        key = o.split("=", 1)[0].lstrip("+")
        if not key or key.startswith("hydra.") or key == "hydra" or "/" in key or _is_config_group(key):
            continue  # +group=option adds a config (configs/<group>/option.yaml), not a key
        parent_path, _, leaf = key.rpartition(".")
        parent = _lookup(cfg, parent_path)[0][1] if parent_path else cfg
        if parent is None or not hasattr(parent, "keys"):
            continue
        fixed = parent_path == "" or "name" in parent or _is_structured(parent)
        if not fixed:
            continue  # a set of plugins (sensors, metrics, loss.aux): adding one is allowed
        keys = sorted(str(k) for k in parent.keys() if k != leaf)
        close = difflib.get_close_matches(leaf, keys, n=1)
        hint = f"; did you mean '{parent_path + '.' if parent_path else ''}{close[0]}'?" if close else ""
        where = parent_path or "the config"
        raise ConfigError(
            f"{o}: {where} has no key {leaf!r} ('+' adds keys only to open groups){hint}; "
            f"keys of {where}: {', '.join(keys)}"
        )


def _is_config_group(name: str) -> bool:
    """``name`` is a config group of the initialised Hydra (a folder of ``configs/``)."""
    try:
        from hydra.core.global_hydra import GlobalHydra

        gh = GlobalHydra.instance()
        return gh.is_initialized() and name in gh.config_loader().list_groups("")
    except Exception:  # noqa: BLE001 - not under Hydra
        return False


def _is_structured(node: Any) -> bool:
    from omegaconf import OmegaConf

    try:
        return OmegaConf.get_type(node) not in (dict, None)
    except Exception:  # noqa: BLE001 - not an OmegaConf node
        return False


def _targets(node: Any, path: str = "") -> List[str]:
    """Dotted keys of every ``_target_`` in ``node`` (multion names plugins by ``name``)."""
    found = []
    if hasattr(node, "keys"):
        for k in node.keys():
            sub = f"{path}.{k}" if path else str(k)
            if k in ("_target_", "_partial_", "_args_"):
                found.append(sub)
            else:
                try:
                    found += _targets(node[k], sub)
                except Exception:  # noqa: BLE001 - an unresolvable interpolation: the command names it
                    continue
    elif isinstance(node, (list, tuple)) or type(node).__name__ == "ListConfig":
        for i, v in enumerate(node):
            found += _targets(v, f"{path}[{i}]")
    return found


def validate(command: str, cfg: Any, overrides: Optional[List[str]] = None) -> None:
    """Refuse a composed ``command`` config that cannot run (``ConfigError``): a key added with
    ``+`` to a fixed node, a ``_target_`` anywhere (nothing here instantiates one), a value out
    of its range (``COMMAND_RULES``: step counts, seeds, PPO ranges, auxiliary weights, splits)."""
    _added_keys(cfg, list(overrides or []))
    targets = _targets(cfg)
    if targets:
        raise ConfigError(
            f"{targets[0]}: multion configs name plugins with 'name', never '_target_' "
            "(nothing here instantiates it); remove it"
        )
    _check_rules(command, cfg)
    if command == "train" and cfg.get("stages"):
        _validate_stages(cfg)


def _check_rules(command: str, cfg: Any, prefix: str = "") -> None:
    for path, rule in COMMAND_RULES.get(command, []):
        check, valid = _RULES[rule]
        for key, value in _lookup(cfg, path):
            if not check(value):
                raise ConfigError(f"{prefix}{key}={value!r} is invalid; valid: {valid}")


def _validate_stages(cfg: Any) -> None:
    """Each stage of a chain (``stages``) composed on the job's config and checked like the command
    line: its keys exist, its types fit, its values are in range."""
    from omegaconf import OmegaConf

    from multion.train.chain import _overrides

    for i, stage in enumerate(cfg.stages):
        plain = OmegaConf.to_container(stage, resolve=True) if OmegaConf.is_config(stage) else stage
        try:
            over = _overrides(plain, i)
        except ValueError as e:
            raise ConfigError(str(e)) from None
        try:
            merged = OmegaConf.merge(cfg, {**over, "stages": []})
        except Exception as e:  # noqa: BLE001 - omegaconf's key / type errors: named with the stage
            first = str(e).strip().splitlines()[0]
            raise ConfigError(f"stages[{i}]: {first}") from None
        _check_rules("train", merged, prefix=f"stages[{i}].")

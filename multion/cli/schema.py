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

from multion.train.distributed import DistributedConfig
from multion.train.trainer import LossConfig, PPOConfig
from multion.sim.dataset import DatasetConfig
from multion.sim.navigation import NavigationConfig
from multion.sim.oracle import OracleMapConfig
from multion.sim.task import TaskConfig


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
    resume: Optional[str] = None
    """Continue exactly from this checkpoint (step count, optimizer, lr schedule, RNG, envs)."""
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
    """Sweep name (the ``sweep`` tag: ``aux_losses``, ``agents``, or a ``sweep_name=``)."""
    sweep_id: Optional[str] = None
    """A particular run of the sweep (its ``sweep_id`` tag); None: the newest."""
    tracking: Any = MISSING
    """Where the runs are (``tracking.uri``, ``tracking.experiment``)."""
    format: str = "markdown"
    """Printed format: markdown, latex or csv."""
    out_dir: Optional[str] = None
    """Also write table.md, table.tex and table.csv here."""
    paper: bool = False
    """Add the paper's published numbers (for the paper-scale ablations) as a column."""
    log_artifact: bool = True
    """Log the three files as artifacts of the sweep's parent run."""


@dataclass
class PlotCommandConfig:
    """``multion plot <sweep>``: learning curves of a sweep (one line per factor combination,
    mean +/- std over seeds) as a PNG, also logged to the sweep's parent run."""

    sweep: str = MISSING
    """Sweep name (the ``sweep`` tag)."""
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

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

from multion.core.precision import PRECISIONS
from multion.core.rules import check_rules, lookup, one_of
from multion.sim.episodes.dataset import DatasetConfig
from multion.sim.navigation import NavigationConfig
from multion.sim.task.multi_on import TaskConfig
from multion.sim.task.oracle import OracleMapConfig
from multion.train.config import TRAIN_RULES, LossConfig, TrainConfig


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
    """Seed of the agent (random actions), of a learned agent's sampled actions (``deterministic=false``)
    and of the episode order."""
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
    lesion: Optional[str] = None
    """With ``checkpoint``: act under a lesion (``multion.train.lesions``): intact, map_off,
    map_memoryless, memory_window:K; None: intact."""
    threads: int = 0
    """torch and numba threads of this process (0: their defaults, every core); 1 beside other jobs."""


@dataclass
class ReportCommandConfig(EvalCommandConfig):
    """``multion report eval=<file>``: an evaluation as one offline HTML page; with ``checkpoint`` it
    replays the evaluation (or plays one, with the eval keys) for the paths and the frames."""

    eval: Optional[str] = None
    """An evaluation: a ``multion eval out=`` file or a job record (``record_dir=``); None: play
    ``checkpoint`` with the eval keys (``dataset.*``, ``num_envs``, ``seed``, ...)."""
    evals: List[str] = field(default_factory=list)
    """Two evaluations of the same episodes, side by side (A, B), instead of ``eval``."""
    checkpoints: List[Optional[str]] = field(default_factory=list)
    """With ``evals``: the checkpoint (or weights file) that played each, to replay it (null: none)."""
    out: str = "report.html"
    """The page to write."""
    eval_out: Optional[str] = None
    """With ``checkpoint`` (or ``agent=``) and no ``eval``: also write the evaluation played (as
    ``multion eval out=``)."""
    frames: bool = True
    """Keep frames (RGB, depth, target, action per step) of the chosen episodes of a replay."""
    frames_per_outcome: int = 3
    """Episodes whose frames are kept per way of ending (success, time limit, each wrong FOUND)."""
    frames_in_all: Optional[int] = None
    """Episodes whose frames are kept in all (besides ``episodes``), spread evenly over the ways of
    ending, instead of ``frames_per_outcome`` of each; None: ``frames_per_outcome``."""
    replay: bool = True
    """Replay a non-learned agent's eval file (its agent and env are in it) for paths and frames;
    false: the tables only. A learned agent's file is replayed when its ``checkpoint`` is given."""
    episodes: List[str] = field(default_factory=list)
    """Episode ids (or ``scene|episode``) whose frames are kept as well."""
    frame_height: int = 96
    """Height in pixels of a kept frame (RGB and depth side by side)."""
    jpeg_quality: int = 70
    """JPEG quality of the frames (1..95)."""
    title: Optional[str] = None
    """The page's title; None: the agent (A vs B)."""


@dataclass
class CompareCommandConfig:
    """``multion compare 'evals=[a.json,b.json]'``: paired comparisons of evaluations on the same episodes."""

    evals: List[str] = field(default_factory=list)
    """Two or more evaluations (``multion eval out=`` files, job records, lesion records); each after
    the first is compared with the first."""
    metrics: List[str] = field(default_factory=lambda: ["success", "progress", "spl", "ppl"])
    """Per-episode metrics to compare (the legs follow them)."""
    out: Optional[str] = None
    """Also write the tables (markdown) here."""


@dataclass
class LesionCommandConfig:
    """``multion lesion records=<folder> 'lesions=[intact,map_off]'``: a lesion study of a grid's weights."""

    records: str = MISSING
    """A folder of job records with weights (a grid written with ``record_weights=true``)."""
    lesions: List[str] = field(default_factory=lambda: ["intact", "map_off", "map_memoryless"])
    """Lesions to evaluate each record's weights under (where they apply to its agent): intact,
    map_off, map_memoryless, memory_window:K."""
    out_dir: Optional[str] = None
    """Where the lesion records (``<job>--<lesion>.json``) and ``table.md`` go (default
    ``<records>_lesions``); one there with the same settings and weights is read back, not played."""
    split: Optional[str] = None
    """Split of the episodes; None: each record's own evaluation split."""
    num_episodes: Optional[int] = None
    """Episodes per evaluation; None: as many as the record's own evaluation."""
    num_envs: int = 8
    """Envs stepped together."""
    seed: int = 0
    """Seed of the evaluation (the env reset)."""
    deterministic: bool = True
    """Argmax actions (the paper's evaluation)."""
    precision: str = "fp32"
    """Conv encoders' precision, one for the whole study: fp32, bf16 or auto (resolved per machine)."""
    device: str = "cpu"
    """Torch device."""
    threads: int = 0
    """torch and numba threads (0: their defaults); 1 for one process a core."""
    shard: str = "0/1"
    """``i/n``: play every n-th evaluation of the study from the i-th (n processes side by side)."""
    table_only: bool = False
    """Write ``table.md`` from the lesion records in ``out_dir`` and play nothing."""
    progress: bool = True
    """Show progress bars."""


@dataclass
class LossSchema(LossConfig):
    """``loss.*`` as the command line composes it: the RL and auxiliary losses as plain nodes (a
    config group's option may be any plugin's dataclass), typed by ``TrainConfig.from_config``."""

    rl: Any = None
    aux: Dict[str, Any] = field(default_factory=dict)

    def type_plugins(self) -> None:
        pass


@dataclass
class TrainCommandConfig(EnvSchema, TrainConfig):
    """``multion train``: the world's keys (``EnvSchema``) and the training run's (``TrainConfig``,
    owned by ``multion.train.config``: its defaults and rules are stated there). The plugin fields
    are plain nodes here, which the config groups fill; ``TrainConfig.from_config`` types them."""

    agent: Any = field(default_factory=lambda: {"name": "no_map"})
    tracking: Any = field(default_factory=lambda: {"name": "none"})
    loss: LossSchema = field(default_factory=LossSchema)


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
    contrast: Any = None
    """A factor whose effect to show (e.g. loss/aux), or a list of them (``[loss/aux,agent]``, one
    contrast table each, all in contrast.md): per combination of the other factors, the difference
    of each level's mean from the baseline's, with a 95 % Welch t-interval over seeds."""
    contrast_baseline: Any = None
    """The level of ``contrast`` to compare against (a list: one per factor, null for the default);
    None: ``[]`` if it is a level, else the first in sorted order."""
    log_artifact: bool = True
    """Log the files (table.md / .tex / .csv, contrast.md) as artifacts of the sweep's parent run."""
    where: Any = None
    """Only the runs whose factors take these levels: a mapping of factor to a level or a list of
    levels (``'where={seed:[1,2],agent:no_map}'``; a loss set in quotes,
    ``'where={loss/aux:"[direction,distance,observed]"}'``); None: every run."""
    legs: bool = False
    """Add a column per leg, P(goal 1) then P(goal j | goal j - 1) (in %, mean +/- std over seeds: the
    legs of each job's final evaluation, where a multi-goal agent gains or loses), to the table and
    to its contrasts."""
    ends: bool = False
    """Add a column per way an unfinished episode ends, as a share of the episodes (in %, summed
    over the legs, mean +/- std over seeds): FOUND at a goal already found (a lapse of memory),
    FOUND at a later goal's object (out of order), FOUND at no goal, and the step limit; with
    Success they sum to 100. To the table and to its contrasts."""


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
    levels: List[float] = field(default_factory=list)
    """Also print, per curve, the env steps at which its mean first reaches each of these levels
    (``levels=[0.2,0.4]``) and its mean over the last tenth of the run and the tenth before, the
    figures a page reads off the plot; []: the plot only."""
    where: Any = None
    """Only the runs whose factors take these levels: a mapping of factor to a level or a list of
    levels (``'where={seed:[1,2],agent:no_map}'``; a loss set in quotes,
    ``'where={loss/aux:"[direction,distance,observed]"}'``); None: every run."""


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
    lesion: Optional[str] = None
    """Act under a lesion (``multion.train.lesions``): intact, map_off, map_memoryless,
    memory_window:K; None: intact."""
    threads: int = 0
    """torch and numba threads of this process (0: their defaults, every core); 1 beside other jobs."""


@dataclass
class ProbeCommandConfig:
    """``multion probe checkpoints=[a.pt,b.pt]``: linear probes on the GRU state."""

    checkpoints: List[str] = field(default_factory=list)
    """Checkpoints to compare (e.g. one trained with the auxiliary losses, one without)."""
    records: Optional[str] = None
    """Instead of ``checkpoints``: a folder of job records (a grid's, written with weights); each
    record's weights are probed into ``out_dir`` and the grid's probe table is written there."""
    out_dir: Optional[str] = None
    """With ``records``: where the probe files (``<job>.json``, ``<job>.png``) and ``table.md`` go
    (default ``<records>_probe``); a record probed there already with the same settings is skipped."""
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
    threads: int = 0
    """torch and numba threads of this process (0: their defaults, every core); 1 beside other jobs."""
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
ConfigStore.instance().store(name="compare_schema", node=CompareCommandConfig)
ConfigStore.instance().store(name="report_schema", node=ReportCommandConfig)
ConfigStore.instance().store(name="lesion_schema", node=LesionCommandConfig)


# -- validation of a composed command config (before the command builds anything) --------------
class ConfigError(ValueError):
    """A composed config value that the command cannot run with (named key, value and what is valid)."""


_ENV_RULES = [
    ("num_envs", ">=1"),
    ("dataset.num_episodes", ">=1"),
    ("dataset.num_goals", ">=1"),
    ("dataset.seed", "seed"),
    ("dataset.split", "split"),
    ("task.max_steps", ">=1"),
]
_PRECISION = one_of("precision", PRECISIONS)
#: train: the env's keys it shares with eval (not dataset.split: a run picks its splits with
#: train_split / eval_split), and the training keys' own (``multion.train.config``).
_TRAIN_RULES = [r for r in _ENV_RULES if r[0] not in ("num_envs", "dataset.split")] + TRAIN_RULES
#: The value rules of each command, by dotted key (``*``: every child).
COMMAND_RULES = {
    "train": _TRAIN_RULES,
    "eval": _ENV_RULES + [("seed", "seed"), ("device", "device"), ("precision", _PRECISION), ("threads", ">=0")],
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
        ("precision", _PRECISION),
        ("threads", ">=0"),
    ],
    "probe": [
        ("split", "split"),
        ("num_episodes", ">=1"),
        ("num_envs", ">=1"),
        ("seed", "seed"),
        ("train_fraction", "(0,1)"),
        ("device", "device"),
        ("precision", _PRECISION),
        ("threads", ">=0"),
    ],
    "report": _ENV_RULES
    + [
        ("seed", "seed"),
        ("device", "device"),
        ("precision", _PRECISION),
        ("threads", ">=0"),
        ("frames_per_outcome", ">=0"),
        ("frames_in_all", "null|>=0"),
        ("frame_height", ">=1"),
        ("jpeg_quality", ">=1"),
    ],
    "table": [("format", "format")],
    "plot": [("window", ">=1")],
    "lesion": [
        ("num_episodes", "null|>=1"),
        ("num_envs", ">=1"),
        ("seed", "seed"),
        ("threads", ">=0"),
        ("device", "device"),
        ("precision", _PRECISION),
    ],
}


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
        parent = lookup(cfg, parent_path)[0][1] if parent_path else cfg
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


#: The files (and folders) each command writes: checked before any work, so that nothing is lost
#: at the end to a path that cannot be written.
OUTPUT_KEYS = {
    "render": [("out", "file")],
    "episodes": [("out", "file")],
    "eval": [("out", "file")],
    "plot": [("out", "file")],
    "video": [("out", "file"), ("strip", "file")],
    "probe": [("out", "file"), ("json_out", "file")],
    "table": [("out_dir", "folder")],
    "compare": [("out", "file")],
    "report": [("out", "file"), ("eval_out", "file")],
    "lesion": [("out_dir", "folder")],
}


def check_outputs(command: str, cfg: Any) -> None:
    """Every output path of ``command`` can be written: its folder is created when missing, and a
    path that is a folder where a file is meant, or a folder that cannot be written, is refused
    (``ConfigError`` naming the key and the path)."""
    import os
    import tempfile

    for key, kind in OUTPUT_KEYS.get(command, []):
        value = cfg.get(key) if hasattr(cfg, "get") else None
        if not value:
            continue
        path = os.path.abspath(os.path.expanduser(str(value)))
        if kind == "file" and os.path.isdir(path):
            raise ConfigError(f"{key}={value}: {path} is a folder; give a file path")
        folder = path if kind == "folder" else os.path.dirname(path)
        try:
            os.makedirs(folder, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=folder, prefix=".multion-write-check-"):
                pass
        except OSError as e:
            raise ConfigError(
                f"{key}={value}: cannot write in {folder} ({e.strerror or e}); give a path in a writable folder"
            ) from None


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
    check_outputs(command, cfg)


def _check_rules(command: str, cfg: Any, prefix: str = "") -> None:
    check_rules(COMMAND_RULES.get(command, []), cfg, prefix=prefix, error=ConfigError)


def _validate_stages(cfg: Any) -> None:
    """Each stage of a chain (``stages``) composed on the job's config and checked like the command
    line: its keys exist, its types fit, its values are in range."""
    from omegaconf import OmegaConf

    from multion.train.chain import stage_overrides

    for i, stage in enumerate(cfg.stages):
        plain = OmegaConf.to_container(stage, resolve=True) if OmegaConf.is_config(stage) else stage
        try:
            over = stage_overrides(plain, i)
        except ValueError as e:
            raise ConfigError(str(e)) from None
        try:
            merged = OmegaConf.merge(cfg, {**over, "stages": []})
        except Exception as e:  # noqa: BLE001 - omegaconf's key / type errors: named with the stage
            first = str(e).strip().splitlines()[0]
            raise ConfigError(f"stages[{i}]: {first}") from None
        _check_rules("train", merged, prefix=f"stages[{i}].")

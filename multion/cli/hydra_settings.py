"""What a user may set under ``hydra.*`` (``multion.cli.overrides.check`` enforces it): the keys
with their valid values (``HYDRA_SETTINGS``), the options of Hydra's config groups
(``HYDRA_CHOICES``), the keys Hydra assigns itself, and the summary the refusals quote.  Everything
else under ``hydra.*`` is refused (see ``multion.cli.overrides`` for why: Hydra acts on its own
node before a command runs)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable, Dict, Optional, Tuple

#: The one Hydra callback a user config may name: multion's sweep bookkeeping (``configs/train.yaml``).
SWEEP_CALLBACK = "multion.experiments.sweep.SweepCallback"


def _scalar(v: Any) -> bool:
    return v is None or isinstance(v, (str, int, float, bool))


def _flag(v: Any) -> bool:
    return v is None or isinstance(v, bool)


def _folder_name(v: Any) -> bool:
    """``null`` or one folder name: Hydra writes config.yaml, hydra.yaml and overrides.yaml there, so
    not ``.`` (the run folder itself), ``..`` or a path (``/home/me``) that would overwrite others."""
    return v is None or (isinstance(v, str) and v not in ("", ".", "..") and "/" not in v and os.sep not in v)


def _logger_names(v: Any) -> bool:
    return isinstance(v, (bool, str)) or (isinstance(v, list) and all(isinstance(x, str) for x in v))


def _lines(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


def _run_mode(v: Any) -> bool:
    return v is None or str(v).rsplit(".", 1)[-1] in ("RUN", "MULTIRUN")


@dataclass(frozen=True)
class Setting:
    """A key under ``hydra.`` that a user may set: its path below ``hydra`` (``*``: any one key), what
    a valid value is, and whether a config file may set it (``False``: only an override typed on the
    command line, for options that are shell lines or raw scheduler options)."""

    path: Tuple[str, ...]
    valid: str
    ok: Callable[[Any], bool]
    in_files: bool = True

    @property
    def name(self) -> str:
        return "hydra." + ".".join("<key>" if p == "*" else p for p in self.path)

    def matches(self, path: Tuple[str, ...]) -> bool:
        return len(path) == len(self.path) and all(p in ("*", k) for p, k in zip(self.path, path))


#: Options of the joblib launcher (``hydra/launcher=joblib``) a user may set: how many jobs run at once
#: and how joblib schedules them (docs/experiments.md); not its memmap folder options.
JOBLIB_OPTIONS = ("n_jobs", "backend", "prefer", "require", "verbose", "timeout", "pre_dispatch", "batch_size")
#: Options of the submitit launchers (``hydra/launcher=slurm|local``) a user may set: the resources and
#: limits of each job (docs/scaling_out.md, configs/hydra/launcher/slurm.yaml).
SUBMITIT_OPTIONS = (
    "partition",
    "account",
    "qos",
    "constraint",
    "comment",
    "exclude",
    "gres",
    "nodes",
    "tasks_per_node",
    "gpus_per_node",
    "gpus_per_task",
    "cpus_per_task",
    "cpus_per_gpu",
    "mem_gb",
    "mem_per_gpu",
    "mem_per_cpu",
    "timeout_min",
    "array_parallelism",
    "max_num_timeout",
    "signal_delay_s",
    "name",
)

#: Everything a user may set under ``hydra.``: where runs and sweeps write (``run.dir``,
#: ``sweep.dir``, ``sweep.subdir``; the commands' own defaults set them), the grid of a named sweep
#: (``sweeper.params.<key>``, configs/ablation/; each entry is an override of every job, so one that
#: names ``hydra.*`` is checked as an override), ``job.chdir``, ``verbose``, ``output_subdir``
#: (null or one folder name) and ``mode``, the launcher options above, and multion's own sweep
#: callback.  The SLURM launcher's ``setup`` (shell lines run before ``srun``) and
#: ``additional_parameters`` (any sbatch option, ``output`` files included) are documented overrides
#: (docs/scaling_out.md) and are taken from the command line only, never from a config file.
HYDRA_SETTINGS: Tuple[Setting, ...] = (
    Setting(("run", "dir"), "a folder", _scalar),
    Setting(("sweep", "dir"), "a folder", _scalar),
    Setting(("sweep", "subdir"), "a folder name", _scalar),
    Setting(("sweeper", "params", "*"), "one value or a sweep", _scalar),
    Setting(("job", "chdir"), "true or false", _flag),
    Setting(("verbose",), "true, false or logger names", _logger_names),
    Setting(("output_subdir",), "null or one folder name (not . or a path)", _folder_name),
    Setting(("mode",), "RUN or MULTIRUN", _run_mode),
    *(Setting(("launcher", k), "a number or a name", _scalar) for k in JOBLIB_OPTIONS + SUBMITIT_OPTIONS),
    Setting(("launcher", "setup"), "a list of shell lines", _lines, in_files=False),
    Setting(("launcher", "additional_parameters", "*"), "an sbatch option's value", _scalar, in_files=False),
    Setting(("callbacks", "*", "_target_"), SWEEP_CALLBACK, lambda v: v == SWEEP_CALLBACK),
)

#: The options a user may choose for Hydra's config groups: the launchers the project documents
#: (``basic``, ``joblib``, multion's ``local`` and ``slurm``), the basic sweeper, and Hydra's
#: packaged logging configs (``hydra/job_logging=disabled`` ...; their handler definitions are not
#: settable).  Hydra's other groups keep their defaults (``None``: no option chosen).
HYDRA_CHOICES: Dict[str, Tuple[Optional[str], ...]] = {
    "hydra/launcher": ("basic", "joblib", "local", "slurm"),
    "hydra/sweeper": ("basic",),
    "hydra/job_logging": ("default", "disabled", "none", "stdout"),
    "hydra/hydra_logging": ("default", "disabled", "none"),
    "hydra/env": ("default",),
    "hydra/help": ("default",),
    "hydra/hydra_help": ("default",),
    "hydra/output": ("default",),
    "hydra/callbacks": (None,),
}

#: Keys of the composed ``hydra`` node that Hydra itself assigns (over anything a file says) from the
#: command line and the search path; not user settings.  (``hydra.overrides`` is compared apart: Hydra
#: appends the command line's overrides to what a file put there.)
ASSIGNED_BY_HYDRA = (
    ("runtime", "version"),
    ("runtime", "version_base"),
    ("runtime", "cwd"),
    ("runtime", "config_sources"),
    ("runtime", "choices"),
    ("job", "config_name"),
    ("job", "override_dirname"),
)


def allowed_summary() -> str:
    """What may be set under ``hydra.*``, as the refusals say it."""
    options = [s.path[1] for s in HYDRA_SETTINGS if s.path[0] == "launcher" and len(s.path) == 2 and s.in_files]
    keys = [s.name for s in HYDRA_SETTINGS if s.in_files and not (s.path[0] == "launcher" and len(s.path) == 2)]
    keys = [f"{k}={SWEEP_CALLBACK}" if k.startswith("hydra.callbacks") else k for k in keys]
    typed = [s.name for s in HYDRA_SETTINGS if not s.in_files]
    choices = [f"{g}={'|'.join(str(c) for c in opts)}" for g, opts in HYDRA_CHOICES.items() if len(opts) > 1]
    return (
        f"{', '.join(keys)}, hydra.launcher.<{'|'.join(options)}>, on the command line only {' and '.join(typed)}; "
        f"choices {', '.join(choices)} (docs/training.md)"
    )

"""``multion <command> [hydra overrides...]``: one console script, one Hydra app per command.

Each command has ``configs/<command>.yaml`` (installed as ``multion.configs``) and a function
in a module of ``multion.cli`` (``COMMANDS`` names it: ``commands`` for the small ones, a module of
its own beside its helpers for the larger ones).  Everything after the command name is passed to Hydra, so
overrides, ``--cfg job``, ``--help`` and multirun ``-m`` work as in any Hydra app.
"""

from __future__ import annotations

import difflib
import os
import re
import sys
from typing import Callable, Dict, List, Optional, Tuple

CONFIG_PATH = "pkg://multion.configs"

#: command -> (module, function, one-line help)
COMMANDS: Dict[str, tuple] = {
    "render": ("multion.cli.commands", "render", "write a PNG of a scene (RGB, depth, top-down map)"),
    "episodes": (
        "multion.cli.commands",
        "episodes",
        "generate k-ON episodes on a split and write a MultiON json.gz file",
    ),
    "train": ("multion.cli.train_command", "train", "train an agent with PPO (+ auxiliary losses), tracked in mlflow"),
    "table": (
        "multion.cli.analysis_commands",
        "table",
        "the paper-style table of a sweep from mlflow: multion table <sweep>",
    ),
    "sweep_status": (
        "multion.cli.sweep_commands",
        "sweep_status",
        "which jobs of a sweep finished / run / stopped (step) / wait, and its ETA: multion sweep_status <sweep>",
    ),
    "sweep_drain": (
        "multion.cli.sweep_commands",
        "sweep_drain",
        "let a sweep's jobs in training finish and start no new one: multion sweep_drain <sweep>",
    ),
    "plot": (
        "multion.cli.analysis_commands",
        "plot",
        "learning curves of a sweep (mean +/- std over seeds) as a PNG: multion plot <sweep>",
    ),
    "video": ("multion.cli.commands", "video", "a GIF / MP4 of one episode: RGB, depth, maps, predicted target"),
    "probe": (
        "multion.cli.analysis_commands",
        "probe",
        "linear probes (observed / direction / distance) on checkpoints' GRU state",
    ),
    "eval": (
        "multion.cli.eval_command",
        "evaluate",
        "run an agent over N episodes and print Success / Progress / SPL / PPL",
    ),
    "compare": (
        "multion.cli.analysis_commands",
        "compare",
        "paired comparison of evaluations on the same episodes: differences, 95 % CIs, McNemar p",
    ),
    "report": (
        "multion.cli.report_command",
        "report",
        "an evaluation as one offline HTML page: summary, episode table, paths, frames: multion report eval=<file>",
    ),
    "lesion": (
        "multion.cli.analysis_commands",
        "lesion",
        "a lesion study of a grid's weights (map off, memoryless map, memory windows): multion lesion records=<folder>",
    ),
    "pretrained": (
        "multion.cli.pretrained_command",
        "pretrained",
        "the models shipped with multion (use checkpoint=pretrained:<name>)",
    ),
}


#: The floors above the world register their own plugins: trackers and the commands' schemas.
CLI_PLUGIN_MODULES = ("multion.train.tracking", "multion.cli.schema")


def load_plugins() -> None:
    """Every plugin a command may name: the world's (``core.plugins.load_all``, including
    ``MULTION_PLUGINS``), the trackers and the commands' config schemas."""
    from multion.core.plugins import load_all

    load_all(extra=CLI_PLUGIN_MODULES)


def usage() -> str:
    lines = ["usage: multion <command> [key=value ...]", "", "commands:"]
    for name, (_, _, text) in COMMANDS.items():
        lines.append(f"  {name:<10} {text}")
    lines += [
        "",
        "Show a command's composed config: multion <command> --cfg job",
        "An error prints one line; --debug (or HYDRA_FULL_ERROR=1) shows its traceback.",
    ]
    return "\n".join(lines)


def _env_set(name: str) -> bool:
    return os.environ.get(name, "") not in ("", "0", "false", "False")


def _one_line(text: str, limit: int = 1500) -> str:
    """A message as one line: its lines joined by ``; `` (a trailing period dropped first)."""
    parts = [ln.strip() for ln in str(text).strip().splitlines() if ln.strip()]
    line = "; ".join(p[:-1] if p.endswith(".") and i < len(parts) - 1 else p for i, p in enumerate(parts))
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _chain(e: BaseException) -> List[BaseException]:
    out, seen = [], set()
    cur: Optional[BaseException] = e
    while cur is not None and id(cur) not in seen:
        seen.add(id(cur))
        out.append(cur)
        cur = cur.__cause__ or cur.__context__
    return out


def _override_of(key: str, args: List[str]) -> str:
    """The command line's override of ``key`` (``ppo.lrr=1e-4``), else ``key``."""
    for a in args:
        if "=" in a and a.split("=", 1)[0].lstrip("+~") == key:
            return a
    return key


def describe_error(cmd: str, e: BaseException, args: List[str]) -> Tuple[str, int]:
    """``(one-line message, exit code)`` for an error of ``multion cmd args``: the config key, the
    bad value and what is valid where the error says them."""
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException, ValidationError

    chain = _chain(e)
    for err in chain:
        if isinstance(err, (ConfigAttributeError, ConfigKeyError)) and getattr(err, "full_key", None):
            full, leaf = str(err.full_key), str(getattr(err, "key", "") or err.full_key.rsplit(".", 1)[-1])
            parent = getattr(err, "parent_node", None)
            group = full.rpartition(".")[0]
            keys: List[str] = []
            try:
                keys = sorted(str(k) for k in parent.keys()) if parent is not None else []
            except Exception:  # noqa: BLE001
                keys = []
            close = difflib.get_close_matches(leaf, keys, n=1)
            hint = f"; did you mean '{group + '.' if group else ''}{close[0]}'?" if close else ""
            where = group or cmd
            listing = f" Keys of {where}: {', '.join(keys)}" if keys else ""
            return f"{_override_of(full, args)}: no config key {leaf!r} in {where}{hint}{listing}", 2
        if isinstance(err, ValidationError) and getattr(err, "full_key", None):
            msg = _one_line(str(getattr(err, "msg", "") or err).split("\n    full_key")[0])
            return f"{_override_of(str(err.full_key), args)}: {msg}", 2
    from hydra.errors import HydraException

    from multion.cli.schema import ConfigError

    first = chain[0]
    if isinstance(first, ConfigError):
        return _one_line(str(first)), 2
    if isinstance(first, (HydraException, OmegaConfBaseException)):
        text = str(first)
        cause = first.__cause__
        if isinstance(cause, OmegaConfBaseException):
            text += "\n" + str(getattr(cause, "msg", "") or cause).split("\n    full_key")[0]
        text = re.sub(r" expecting \{[^}]*\}", "", text)  # the override grammar's token list
        return _one_line(text.replace("\nTo append to your config use", "; to add a key use")), 2
    from multion.core.registry import RegistryError

    if isinstance(first, MemoryError):
        sizes = [a for a in args if "=" in a and re.fullmatch(r"[+-]?\d+(\.\d+)?", a.split("=", 1)[1].strip())]
        sizes.sort(key=lambda a: -abs(float(a.split("=", 1)[1])))
        named = f"; the largest sizes on the command line: {', '.join(sizes[:3])}" if sizes else ""
        return (
            f"out of memory: {_one_line(str(first)) or 'an allocation failed'}. A config value asks for more than "
            f"this machine holds{named}; make it smaller"
        ), 1

    if isinstance(
        first, (ValueError, FileNotFoundError, PermissionError, RegistryError, RuntimeError, OSError, KeyError)
    ) and type(first).__module__.split(".")[0] in ("builtins", "multion"):
        return _one_line(str(first) if not isinstance(first, KeyError) else f"missing key {first}"), 1
    return (
        f"{type(first).__name__}: {_one_line(str(first))} (internal error; "
        f"'multion {cmd} --debug ...' shows the traceback)"
    ), 1


def _failed_sweep_job(error: BaseException) -> bool:
    """A job of a sweep refused by ``validate`` (one value of the grid is invalid): record it as
    failed with its message, as a job failing in training is, so that the sweep's end names the
    reason. False outside a sweep."""
    from multion.experiments.sweep import job_context
    from multion.experiments.sweep_state import record_job

    ctx = job_context()
    if ctx is None:
        return False
    record_job(ctx, "FAILED", error=error)
    print(f"job {ctx['job']} failed: {_one_line(str(error))}")
    return True


def main(argv: Optional[List[str]] = None) -> None:
    """The console script.  Every error prints one line ``multion <command>: <message>`` on stderr
    and exits non-zero; ``--debug`` (or ``HYDRA_FULL_ERROR=1``) shows the traceback instead."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or _env_set("HYDRA_FULL_ERROR")
    argv = [a for a in argv if a != "--debug"]
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return
    cmd = argv[0]
    if cmd not in COMMANDS:
        close = difflib.get_close_matches(cmd, COMMANDS, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        print(
            f"multion: unknown command {cmd!r}.{hint} Commands: {', '.join(COMMANDS)} (multion --help)", file=sys.stderr
        )
        raise SystemExit(2)
    args = argv[1:]
    note = lambda: ""  # noqa: E731 - with --debug the libraries log to the terminal
    if not debug:
        from multion.cli.library_log import library_note, route_library_logs

        route_library_logs(cmd)
        note = library_note
    try:
        _run(cmd, args)
    except SystemExit as e:
        if e.code is None or isinstance(e.code, int):
            raise
        if debug:
            raise
        print(f"multion {cmd}: {_one_line(str(e.code))}{note()}", file=sys.stderr)
        raise SystemExit(getattr(e, "exit_code", 1)) from None
    except KeyboardInterrupt as e:
        if debug:
            raise
        how = str(e.args[0]) if e.args else "Ctrl-C"  # StopSignals names the signal ("stopped by SIGTERM")
        print(f"multion {cmd}: interrupted ({how})", file=sys.stderr)
        raise SystemExit(130) from None
    except Exception as e:  # noqa: BLE001 - every error becomes one line
        if debug:
            raise
        message, code = describe_error(cmd, e, args)
        print(f"multion {cmd}: {message}{note()}", file=sys.stderr)
        raise SystemExit(code) from None


def _run(cmd: str, args: List[str]) -> None:
    import functools
    import importlib

    import hydra

    try:
        load_plugins()
    except ImportError as e:
        raise ValueError(f"{e} (MULTION_PLUGINS={os.environ.get('MULTION_PLUGINS', '')!r})") from None
    if (
        cmd in ("table", "plot", "sweep_status", "sweep_drain")
        and args
        and "=" not in args[0]
        and not args[0].startswith("-")
    ):
        args[0] = f"sweep={args[0]}"  # multion table aux_losses
    if cmd == "train":  # sweep_resume=<sweep>: the sweep's own directory (multion.experiments.sweep_state)
        from multion.experiments.sweep_state import resume_args

        args = resume_args(args)
    from multion.cli.overrides import check
    from multion.cli.schema import ConfigError

    module, func, _ = COMMANDS[cmd]
    fn: Callable = getattr(importlib.import_module(module), func)
    try:
        check(cmd, args, task_function=fn, config_path=CONFIG_PATH)  # also what Hydra would run or touch
    except ValueError as e:
        raise ConfigError(str(e)) from None
    errors: List[BaseException] = []

    @functools.wraps(fn)
    def task(cfg):
        # The error is kept and raised once Hydra is done (Hydra would print its own report).
        from multion.cli.commands import command_overrides
        from multion.cli.schema import validate

        try:
            try:
                validate(cmd, cfg, command_overrides())
            except ConfigError as e:
                if cmd == "train" and _failed_sweep_job(e):  # the grid goes on; the sweep's end names it
                    return None
                raise
            if "threads" in cfg:  # every command's pools from its one key (0: their defaults)
                from multion.core.threads import apply_threads

                apply_threads(int(cfg.threads))
            return fn(cfg)
        except (Exception, KeyboardInterrupt, SystemExit) as e:  # noqa: BLE001
            if isinstance(e, SystemExit) and (e.code is None or e.code == 0):
                raise
            errors.append(e)
            return None

    sys.argv = [f"multion {cmd}"] + args
    app = hydra.main(config_path=CONFIG_PATH, config_name=cmd, version_base=None)(task)
    # Hydra prints its own report of an error (a trimmed traceback) unless HYDRA_FULL_ERROR is
    # set; with it set, the error reaches ``main``, which prints it as one line.
    old = os.environ.get("HYDRA_FULL_ERROR")
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        app()
    finally:
        if old is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = old
    if errors:
        raise errors[0]


if __name__ == "__main__":  # pragma: no cover
    main()

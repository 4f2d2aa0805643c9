"""``multion <command> [hydra overrides...]``: one console script, one Hydra app per command.

Each command has ``configs/<command>.yaml`` (installed as ``multion.configs``) and a function
in ``multion.cli.commands``.  Everything after the command name is passed to Hydra, so
overrides, ``--cfg job``, ``--help`` and multirun ``-m`` work as in any Hydra app.
"""

from __future__ import annotations

import difflib
import os
import sys
from typing import Callable, Dict, List, Optional

CONFIG_PATH = "pkg://multion.configs"

#: command -> (module, function, one-line help)
COMMANDS: Dict[str, tuple] = {
    "render": ("multion.cli.commands", "render", "write a PNG of a scene (RGB, depth, top-down map)"),
    "episodes": ("multion.cli.commands", "episodes", "generate k-ON episodes on a split and write a MultiON json.gz file"),
    "train": ("multion.cli.commands", "train", "train an agent with PPO (+ auxiliary losses), tracked in mlflow"),
    "table": ("multion.cli.commands", "table", "the paper-style table of a sweep from mlflow: multion table <sweep>"),
    "plot": ("multion.cli.commands", "plot", "learning curves of a sweep (mean +/- std over seeds) as a PNG: multion plot <sweep>"),
    "video": ("multion.cli.commands", "video", "a GIF / MP4 of one episode: RGB, depth, maps, predicted target"),
    "probe": ("multion.cli.commands", "probe", "linear probes (observed / direction / distance) on checkpoints' GRU state"),
    "eval": ("multion.cli.commands", "evaluate", "run an agent over N episodes and print Success / Progress / SPL / PPL"),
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
    lines += ["", "Show a command's composed config: multion <command> --cfg job"]
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return
    cmd = argv[0]
    if cmd not in COMMANDS:
        close = difflib.get_close_matches(cmd, COMMANDS, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        print(f"multion: unknown command {cmd!r}.{hint}\n\n{usage()}", file=sys.stderr)
        raise SystemExit(2)

    import importlib

    import hydra

    try:
        load_plugins()
    except ImportError as e:
        print(f"multion: {e} (MULTION_PLUGINS={os.environ.get('MULTION_PLUGINS', '')!r})", file=sys.stderr)
        raise SystemExit(2)
    if cmd in ("table", "plot") and len(argv) > 1 and "=" not in argv[1] and not argv[1].startswith("-"):
        argv[1] = f"sweep={argv[1]}"  # multion table aux_losses
    from multion.cli.overrides import check

    try:
        check(cmd, argv[1:])
    except ValueError as e:
        print(f"multion {cmd}: {e}", file=sys.stderr)
        raise SystemExit(2)
    module, func, _ = COMMANDS[cmd]
    fn: Callable = getattr(importlib.import_module(module), func)
    sys.argv = [f"multion {cmd}"] + argv[1:]
    app = hydra.main(config_path=CONFIG_PATH, config_name=cmd, version_base=None)(fn)
    app()


if __name__ == "__main__":  # pragma: no cover
    main()

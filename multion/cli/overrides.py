"""Check the command line's config-group choices before Hydra composes anything.

Hydra answers an unknown option of a config group with "Could not load 'loss/aux/directoin'"
and no list of what exists; for a sweep it says so only when it reaches that job.  ``check``
reads every group override of the command line — plain (``agent=no_map``), list
(``loss/aux=[direction,distance]``) and sweeps (``loss/aux=[],[observed]``,
``agent=no_map,oracle_map``) — and raises one ``ValueError`` naming the bad value, the group, its
valid options and the closest match, before any job starts.
"""

from __future__ import annotations

import contextlib
import difflib
import os
from typing import Any, List, Optional, Sequence


def _values(override) -> List[str]:
    """The option names an override selects (all values of a sweep, all items of a list)."""
    from hydra.core.override_parser.types import ChoiceSweep, Glob, RangeSweep

    def flat(v) -> List[str]:
        if isinstance(v, (list, tuple)):
            return [str(x) for item in v for x in flat(item)]
        if v is None:
            return []
        return [str(v)]

    v = override.value()
    if isinstance(v, ChoiceSweep):
        return [x for item in v.list for x in flat(item)]
    if isinstance(v, (RangeSweep, Glob)):
        return []  # not used for groups here; Hydra reports misuse itself
    return flat(v)


def _selections(override) -> List[List[str]]:
    """The option lists an override selects, one per value of a sweep (``loss/aux=[a,b],[a]``)."""
    from hydra.core.override_parser.types import ChoiceSweep

    v = override.value()
    items = v.list if isinstance(v, ChoiceSweep) else [v]
    return [[str(x) for x in item] for item in items if isinstance(item, (list, tuple))]


def config_dir_of(args: Sequence[str]) -> Optional[str]:
    """The ``--config-dir`` / ``-cd`` folder of a command line (``None``: none)."""
    for i, a in enumerate(args):
        if a in ("--config-dir", "-cd") and i + 1 < len(args):
            return args[i + 1]
        if a.startswith("--config-dir="):
            return a.split("=", 1)[1]
    return None


def _override_args(args: Sequence[str]) -> List[str]:
    """The ``key=value`` overrides of a command line (not the options or their values)."""
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
            continue
        if a in (
            "--config-dir",
            "-cd",
            "--config-path",
            "-cp",
            "--config-name",
            "-cn",
            "--package",
            "-p",
            "--info",
            "-i",
            "--cfg",
            "-c",
            "--experimental-rerun",
        ):
            skip = a not in ("--info", "-i")  # --info takes an optional value; never an override
            continue
        if "=" in a and not a.startswith("-"):
            out.append(a)
    return out


@contextlib.contextmanager
def _loader(config_module: str, config_dir: Optional[str]):
    """Hydra's config loader for the command's search path (the package's configs, and the
    ``--config-dir`` folder ahead of them, as Hydra's app builds it)."""
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_config_search_path
    from hydra.core.config_search_path import SearchPathQuery
    from hydra.core.global_hydra import GlobalHydra

    csp = create_config_search_path(f"pkg://{config_module}")
    if config_dir is not None:
        folder = os.path.abspath(os.path.expanduser(config_dir))
        if not os.path.isdir(folder):
            raise ValueError(f"--config-dir {config_dir}: no such folder ({folder})")
        csp.prepend(provider="command-line", path=f"file://{folder}", anchor=SearchPathQuery(provider="schema"))
    Hydra.create_main_hydra2(task_name="multion", config_search_path=csp)
    try:
        yield GlobalHydra.instance().config_loader()
    finally:
        GlobalHydra.instance().clear()


#: What Hydra itself instantiates from ``hydra.*``: allowed targets (prefixes), per node.
ALLOWED_HYDRA_TARGETS = {
    "callbacks": ("multion.experiments.sweep.SweepCallback",),
    "launcher": ("hydra._internal.core_plugins.", "hydra_plugins."),
    "sweeper": ("hydra._internal.core_plugins.", "hydra_plugins."),
}
_SENSITIVE = (
    "hydra.callbacks",
    "hydra.launcher",
    "hydra.sweeper",
    "hydra.searchpath",
    "hydra.job_logging",
    "hydra.hydra_logging",
    "hydra/launcher",
    "hydra/sweeper",
    "hydra/job_logging",
    "hydra/hydra_logging",
    "hydra/callbacks",
)


def check_hydra_node(hydra_cfg: Any, source: str = "the config") -> None:
    """Refuse what a user config could make Hydra run before the command starts: a callback that
    is not multion's, a launcher / sweeper that is not an installed Hydra plugin, a logging
    config that builds objects (``()`` factories, handler classes outside ``logging``)."""
    from omegaconf import OmegaConf

    node = OmegaConf.to_container(hydra_cfg, resolve=False) if OmegaConf.is_config(hydra_cfg) else dict(hydra_cfg)
    callbacks = node.get("callbacks") or {}
    odd = [
        f"hydra.callbacks.{k} (_target_={(v or {}).get('_target_')!r})"
        for k, v in callbacks.items()
        if not isinstance(v, dict) or v.get("_target_") not in ALLOWED_HYDRA_TARGETS["callbacks"]
    ]
    if odd:
        raise ValueError(
            f"{source} adds Hydra callback(s) {', '.join(odd)}; Hydra would run them before the "
            f"command starts, so they are refused (allowed: "
            f"{', '.join(ALLOWED_HYDRA_TARGETS['callbacks'])})"
        )
    for key in ("launcher", "sweeper"):
        target = (node.get(key) or {}).get("_target_")
        if target is not None and not str(target).startswith(ALLOWED_HYDRA_TARGETS[key]):
            raise ValueError(
                f"hydra.{key}._target_={target!r} (from {source}) is not an installed Hydra "
                f"{key} plugin; refused (valid: classes under {', '.join(ALLOWED_HYDRA_TARGETS[key])})"
            )

    def walk(v: Any, path: str) -> None:
        if isinstance(v, dict):
            for k, sub in v.items():
                if k == "()" or (k == "class" and not str(sub).startswith("logging.")):
                    raise ValueError(
                        f"{path}.{k}={sub!r} (from {source}): a logging config that builds objects "
                        "is refused (handler classes must be logging.*)"
                    )
                walk(sub, f"{path}.{k}")
        elif isinstance(v, list):
            for i, sub in enumerate(v):
                walk(sub, f"{path}[{i}]")

    for key in ("job_logging", "hydra_logging"):
        walk(node.get(key), f"hydra.{key}")


def check(config_name: str, args: Sequence[str], config_module: str = "multion.configs") -> None:
    """Raise ``ValueError`` for a group option of ``args`` that ``config_name``'s groups lack
    (the groups of ``--config-dir`` included), and for a user config (``--config-dir``) or
    override that makes Hydra instantiate something (``check_hydra_node``)."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.object_type import ObjectType
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.types import RunMode

    config_dir = config_dir_of(args)
    candidates = _override_args(args)
    if not candidates and config_dir is None:
        return
    try:
        overrides = OverridesParser.create().parse_overrides(candidates)
    except Exception:  # noqa: BLE001 - Hydra reports a malformed override itself
        return
    if GlobalHydra.instance().is_initialized():
        return  # inside a running Hydra app: nothing to add
    with _loader(config_module, config_dir) as loader:
        for o in overrides:
            key = o.get_key_element().lstrip("+~")
            if key.startswith("hydra") or o.is_delete():
                continue
            if not loader.get_group_options(key, results_filter=ObjectType.GROUP) and not loader.get_group_options(key):
                continue  # not a config group: a value key (Hydra / the schema check those)
            options = loader.get_group_options(key)
            if not options:
                continue
            for chosen in _selections(o):  # a set of plugins names each one once
                twice = sorted({v for v in chosen if chosen.count(v) > 1})
                if twice:
                    raise ValueError(
                        f"{key}={o.input_line.split('=', 1)[1]} names {', '.join(twice)} twice; a set of "
                        f"{key.split('/')[-1]} names each option once"
                    )
            for value in _values(o):
                if value in options or value == "null":
                    continue
                close = difflib.get_close_matches(value, options, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise ValueError(
                    f"{key}={value!r} is not an option of the config group '{key}' (in {o.input_line!r}); "
                    f"valid: {', '.join(sorted(options))}{hint}"
                )
        sensitive = [a for a in candidates if a.lstrip("+~").startswith(_SENSITIVE) or "_target_" in a]
        if config_dir is None and not sensitive:
            return
        multirun = any(a in ("-m", "--multirun") for a in args)
        try:
            cfg = loader.load_configuration(
                config_name, candidates, run_mode=RunMode.MULTIRUN if multirun else RunMode.RUN
            )
        except Exception:  # noqa: BLE001 - Hydra reports a composition error itself
            return
        source = f"--config-dir {config_dir}" if config_dir else "the command line"
        check_hydra_node(cfg.hydra, source)

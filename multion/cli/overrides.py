"""Check a command line before Hydra composes anything or runs it (``check``).

Config-group choices.  Hydra answers an unknown option of a config group with "Could not load
'loss/aux/directoin'" and no list of what exists; for a sweep it says so only when it reaches that
job.  ``check`` reads every group override of the command line — plain (``agent=no_map``), list
(``loss/aux=[direction,distance]``) and sweeps (``loss/aux=[],[observed]``,
``agent=no_map,oracle_map``) — and raises one ``ValueError`` naming the bad value, the group, its
valid options and the closest match, before any job starts.

What a user may set under ``hydra.*``.  Hydra acts on its own node before the command starts: it
instantiates ``hydra.callbacks`` and the launcher and sweeper ``_target_``s, exports
``hydra.job.env_set`` to the jobs' processes, builds the ``hydra.job_logging`` handlers (a
``FileHandler`` opens its file, ``mode: w`` empties it) and unpickles ``--experimental-rerun``.  So
an override on the command line, a config file of the user's (a preset or other group option under
``--config-dir`` / ``--config-path``, the ``--config-name`` file there) and a
``hydra.sweeper.params`` entry (an override of each job) may set there only what the project's
configs and docs use: ``HYDRA_SETTINGS`` (keys, with their valid values) and ``HYDRA_CHOICES``
(options of Hydra's config groups).  Everything else under ``hydra.*`` is refused, with one
``ValueError`` naming the key, where it came from (the override or the file) and what is allowed.

Where the user's search path holds configs of its own (``--config-dir``, ``--config-path``), the
command's config is composed as Hydra will compose it (the files, with the command line's group
choices, packaged options included) and its ``hydra`` node is compared with the packaged default of
the command, composed with the same ``hydra/*`` choices: every leaf added or changed must be a
``HYDRA_SETTINGS`` key with a valid value.  In a multirun each value of a group sweep (command line
or ``hydra.sweeper.params``) whose job composes a file of the user's is composed and compared the
same way, as that job will be.  Without such a folder every file is the package's own (held to the
same list by tests/cli/test_hydra_allow_list.py) and only the overrides need checking.
"""

from __future__ import annotations

import contextlib
import difflib
import io
import os
from dataclasses import dataclass
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple

from multion.cli.hydra_settings import (
    ASSIGNED_BY_HYDRA,
    HYDRA_CHOICES,
    HYDRA_SETTINGS,
    Setting,
    allowed_summary,
)

#: The commands' configs (``configs/``, installed as ``multion.configs``).
PACKAGED_CONFIGS = "pkg://multion.configs"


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


# ----------------------------------------------------------------------------- the allow-list


# ----------------------------------------------------------------------------- refusals


@dataclass(frozen=True)
class Source:
    """Where a setting came from, for the message (``where()`` is computed on a refusal only)."""

    where: Callable[[], str]
    in_file: bool


def _typed(line: str) -> Source:
    return Source(lambda: f"the override {line!r}", in_file=False)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _setting_of(path: Tuple[str, ...]) -> Optional[Setting]:
    return next((s for s in HYDRA_SETTINGS if s.matches(path)), None)


def _check_setting(path: Tuple[str, ...], value: Any, source: Source) -> None:
    """Refuse ``hydra.<path>=value`` unless ``HYDRA_SETTINGS`` allows it from ``source``; an entry of
    ``hydra.sweeper.params`` is also checked as the override of each job that it is."""
    key = ".".join(("hydra",) + path)
    setting = _setting_of(path)
    if setting is None:
        raise ValueError(
            f"{key}={_short(value)} (from {source.where()}) may not be set by a user config or override; "
            f"allowed under hydra.*: {allowed_summary()}"
        )
    if not setting.ok(value):
        raise ValueError(f"{key}={_short(value)} (from {source.where()}) is invalid; valid: {setting.valid}")
    if source.in_file and not setting.in_files:
        raise ValueError(
            f"{key} (from {source.where()}) is taken from the command line only ({setting.valid}: a config "
            f"file may not set it); give it as an override, '{key}=...'"
        )
    if path[:2] == ("sweeper", "params"):
        _check_job_override(path[2], value, source)


def _check_choice(group: str, choice: Any, source: Source) -> None:
    allowed = HYDRA_CHOICES.get(group)
    if allowed is None or choice not in allowed:
        valid = "|".join(str(c) for c in allowed) if allowed else "none (Hydra's default)"
        raise ValueError(f"{group}={choice} (from {source.where()}) is not an option a user may choose; valid: {valid}")


def _under_hydra(key: str) -> bool:
    return key == "hydra" or key.startswith(("hydra.", "hydra/"))


def _sweep_items(override) -> List[Any]:
    """The values an override gives, one per value of a sweep."""
    from hydra.core.override_parser.types import ChoiceSweep, RangeSweep

    v = override.value()
    if isinstance(v, ChoiceSweep):
        return list(v.list)
    if isinstance(v, RangeSweep):
        return list(v.range())
    return [v]  # a value, or a glob (which no hydra.* key or option takes)


def _leaves(node: Any, path: Tuple[str, ...] = ()) -> Iterator[Tuple[Tuple[str, ...], Any]]:
    """``(path, value)`` of every leaf of a plain container (a list is one leaf; ``{}`` has none)."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, path + (str(k),))
    else:
        yield path, node


def _check_override(override, source: Optional[Source] = None) -> None:
    """Refuse an override (parsed) that sets under ``hydra.*`` what a user may not set, places a config
    group there (``agent@hydra.job=...``) or chooses an option ``HYDRA_CHOICES`` lacks."""
    source = source or _typed(override.input_line)
    key = override.key_or_group
    if override.is_delete():
        return  # taking a setting away runs nothing
    if override.package and _under_hydra(override.package):
        raise ValueError(
            f"{override.input_line!r}: a config group may not be placed under hydra.* (@{override.package})"
        )
    if key.startswith("hydra/"):
        for choice in _sweep_items(override):
            _check_choice(key, choice, source)
    elif _under_hydra(key):
        path = tuple(key.split("."))[1:]
        for value in _sweep_items(override):
            for sub, leaf in _leaves(value):
                _check_setting(path + sub, leaf, source)


def _check_job_override(name: str, value: Any, source: Source) -> None:
    """A ``hydra.sweeper.params`` entry is the override ``name=value`` of each job."""
    if not _under_hydra(name.lstrip("+~")):
        return
    try:
        (override,) = _parse([f"{name}={value}"])
    except Exception:  # noqa: BLE001 - Hydra reports a malformed sweep itself
        return
    _check_override(override, Source(lambda: f"hydra.sweeper.params of {source.where()}", source.in_file))


# ----------------------------------------------------------------------------- composition


def _hydra_args(args: Sequence[str]):
    """The command line as Hydra's own parser reads it (``None``: Hydra will refuse it itself).  Read
    intermixed: an override after an option (``--config-dir d preset=x``), which Hydra's parser calls
    unrecognized, is checked all the same."""
    from hydra._internal.utils import get_args_parser

    try:
        with contextlib.redirect_stderr(io.StringIO()):
            parsed, unknown = get_args_parser().parse_known_intermixed_args(list(args))
    except SystemExit:
        return None
    return None if unknown else parsed


def _search_path(config_path: str, config_dir: Optional[str], task_function: Callable):
    """The command's config search path as Hydra's app builds it: the primary configs
    (``--config-path``, relative to the task's package, else ``config_path``), then ``--config-dir``
    ahead of the structured configs."""
    from hydra._internal.utils import (
        create_automatic_config_search_path,
        detect_calling_file_or_module_from_task_function,
        validate_config_path,
    )
    from hydra.core.config_search_path import SearchPathQuery

    validate_config_path(config_path)
    calling_file, calling_module = detect_calling_file_or_module_from_task_function(task_function)
    csp = create_automatic_config_search_path(calling_file, calling_module, config_path)
    if config_dir is not None:
        folder = os.path.abspath(os.path.expanduser(config_dir))
        if not os.path.isdir(folder):
            raise ValueError(f"--config-dir {config_dir}: no such folder ({folder})")
        csp.prepend(provider="command-line", path=f"file://{folder}", anchor=SearchPathQuery(provider="schema"))
    return csp


def _sources(loader) -> set:
    return {(s.provider, s.path) for s in loader.get_sources()}


def _file_name(source, config_path: str) -> str:
    folder = source.path if source.scheme() == "file" else f"{source.scheme()}://{source.path}"
    return f"{folder}/{config_path}.yaml"


def _has(node: Any, path: Tuple[str, ...]) -> bool:
    for k in path:
        if not isinstance(node, dict) or k not in node:
            return False
        node = node[k]
    return True


class _Compositions:
    """The command's configs composed as Hydra will compose them (the user's search path) next to the
    packaged default of the command (the package's configs only), for the checks of ``hydra.*``."""

    def __init__(self, command: str, name: str, user, packaged):
        self.command, self.name, self.user, self.packaged = command, name, user, packaged
        self.user_sources = _sources(user) - _sources(packaged)
        self._default: Dict[Tuple[str, ...], dict] = {}

    def packaged_hydra(self, choices: Tuple[str, ...] = ()) -> dict:
        """The packaged default's ``hydra`` node with ``hydra/*`` choices (``group=option``) applied."""
        from hydra.types import RunMode

        if choices not in self._default:
            cfg = self.packaged.load_configuration(self.command, list(choices), run_mode=RunMode.RUN)
            self._default[choices] = _plain_hydra(cfg)
        return self._default[choices]

    def _files(self, lines: List[str], run_mode) -> Iterator[Tuple[Any, Any]]:
        """``(defaults entry, the config source it is read from)`` of each config file composed, in
        merge order (the first source of the search path that has it, as Hydra's repository reads)."""
        for d in self.user.compute_defaults_list(self.name, lines, run_mode).defaults:
            source = next((s for s in self.user.get_sources() if s.is_config(d.config_path)), None)
            if source is not None and d.config_path != "hydra/config":
                yield d, source

    def _mine(self, source) -> bool:
        return (source.provider, source.path) in self.user_sources

    def has_users_files(self, lines: List[str], run_mode) -> bool:
        return any(self._mine(source) for _, source in self._files(lines, run_mode))

    def users_files(self, lines: List[str], run_mode, group: str = "") -> str:
        """The config files of the composition that come from the user's folders (not ``group``'s)."""
        mine = [
            _file_name(source, d.config_path)
            for d, source in self._files(lines, run_mode)
            if self._mine(source) and not d.config_path.startswith(f"{group}/")
        ]
        return f"the config files {', '.join(mine)}" if mine else f"the config {self.name!r}"

    def file_of(self, lines: List[str], run_mode, path: Tuple[str, ...]) -> str:
        """The config file that sets ``hydra.<path>`` (the last of the defaults list that has it)."""
        from omegaconf import OmegaConf

        full, found = ("hydra",) + path, []
        for d, source in self._files(lines, run_mode):
            package = tuple(d.package.split(".")) if d.package else ()
            content = OmegaConf.to_container(source.load_config(d.config_path).config, resolve=False)
            if full[: len(package)] == package and _has(content, full[len(package) :]):
                found.append(_file_name(source, d.config_path))
        return found[-1] if found else self.users_files(lines, run_mode)

    def check(self, lines: List[str], run_mode) -> dict:
        """Compose with the group choices ``lines``; refuse a ``hydra/*`` choice or a ``hydra.*`` leaf,
        added or changed against the packaged default, that a config file may not set.  Returns the
        composed ``hydra`` node."""
        node = _plain_hydra(self.user.load_configuration(self.name, lines, run_mode=run_mode))
        in_file = lambda path: Source(lambda: self.file_of(lines, run_mode, path), in_file=True)
        if node.get("overrides") != _recorded(lines):
            raise ValueError(
                f"hydra.overrides (from {in_file(('overrides',)).where()}) may not be set by a user config: "
                "Hydra fills it from the command line, and each job of a sweep applies it"
            )
        packaged = dict(_leaves(_without_assigned(self.packaged_hydra(self._checked_choices(node, lines, run_mode)))))
        for path, value in _leaves(_without_assigned(node)):
            if path not in packaged or packaged[path] != value:
                _check_setting(path, value, in_file(path))
        return node

    def _checked_choices(self, node: dict, lines: List[str], run_mode) -> Tuple[str, ...]:
        """Refuse a ``hydra/*`` choice of the composed ``node`` that ``HYDRA_CHOICES`` lacks; returns those
        that differ from the packaged default's, as overrides (``hydra/launcher=joblib``)."""
        typed = {o.key_or_group: o.input_line for o in _parse(lines)}
        default = self.packaged_hydra()["runtime"]["choices"]
        picked = []
        for group, choice in sorted(node["runtime"]["choices"].items()):
            if not group.startswith("hydra/"):
                continue
            files = Source(lambda g=group: self.users_files(lines, run_mode, g), in_file=True)
            _check_choice(group, choice, _typed(typed[group]) if group in typed else files)
            if default.get(group) != choice:
                picked.append(f"{group}={'null' if choice is None else choice}")
        return tuple(picked)


def _parse(lines: Sequence[str]) -> list:
    from hydra.core.override_parser.overrides_parser import OverridesParser

    return OverridesParser.create().parse_overrides(list(lines))


def _plain_hydra(cfg) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg.hydra, resolve=False)


def _recorded(lines: List[str]) -> dict:
    """``hydra.overrides`` as Hydra records the command line ``lines``."""
    parsed = _parse(lines)
    return {
        "hydra": [o.input_line for o in parsed if o.is_hydra_override()],
        "task": [o.input_line for o in parsed if not o.is_hydra_override()],
    }


def _without_assigned(node: dict) -> dict:
    """``node`` less what Hydra assigns itself (``ASSIGNED_BY_HYDRA``, ``hydra.overrides``)."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in node.items() if k != "overrides"}
    for parent, key in ASSIGNED_BY_HYDRA:
        if isinstance(out.get(parent), dict):
            out[parent].pop(key, None)
    return out


def _is_group(loader, override) -> bool:
    key = override.key_or_group
    return key.startswith("hydra/") or bool(loader.get_group_options(key))


def _options(loader, override) -> Iterator[str]:
    """Each option (``name`` or ``[a,b]``) that a group override selects, one per value of a sweep."""
    from hydra.core.override_parser.types import Glob

    value = override.value()
    items = value.filter(loader.get_group_options(override.key_or_group)) if isinstance(value, Glob) else None
    for item in items if items is not None else _sweep_items(override):
        if isinstance(item, (list, tuple)):
            yield "[" + ",".join(str(x) for x in item) + "]"
        elif item is not None:
            yield str(item)


def _sweep_params(overrides, node: dict) -> Dict[str, Any]:
    """``hydra.sweeper.params`` as the sweeper will read it: the files' (``node``), then the command
    line's ``hydra.sweeper.params.<key>=...`` overrides."""
    params = dict((node.get("sweeper") or {}).get("params") or {})
    for o in overrides:
        if o.is_hydra_override() and not o.is_delete() and not o.is_sweep_override():
            top = tuple(o.key_or_group.split("."))[1:]
            for path, value in _leaves(o.value(), top):
                if path[:2] == ("sweeper", "params") and len(path) == 3:
                    params[path[2]] = value
    return params


def _job_sweeps(loader, overrides, node: dict) -> list:
    """The group overrides that the jobs of a multirun compose and the main config does not: the
    command line's group sweeps and the groups of ``hydra.sweeper.params``."""
    try:
        from_params = _parse([f"{k}={v}" for k, v in _sweep_params(overrides, node).items()])
    except Exception:  # noqa: BLE001 - Hydra reports a malformed sweep itself
        from_params = []
    swept = [o for o in overrides if o.is_sweep_override()]
    return [o for o in swept + from_params if _is_group(loader, o)]


def _check_files(command: str, parsed, overrides, user, config_path: str) -> None:
    """The ``hydra.*`` check of what the user's config files set (``--config-dir``, ``--config-path``),
    as Hydra will compose them, and, in a multirun, as each job will."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra._internal.utils import create_config_search_path
    from hydra.types import RunMode

    if parsed.config_dir is None and parsed.config_path is None:
        return  # the package's own files only: the overrides are all a user gave
    packaged = ConfigLoaderImpl(create_config_search_path(config_path))
    comps = _Compositions(command, parsed.config_name or command, user, packaged)
    if not comps.user_sources:
        return
    run_mode = RunMode.MULTIRUN if parsed.multirun else RunMode.RUN
    lines = [o.input_line for o in overrides if _is_group(user, o) and not o.is_sweep_override()]
    node = comps.check(lines, run_mode)
    if run_mode != RunMode.MULTIRUN:
        return
    seen = set()
    for o in _job_sweeps(user, overrides, node):
        others = [ln for ln in lines if _parse([ln])[0].key_or_group != o.key_or_group]
        for option in _options(user, o):
            job = others + [f"{o.get_key_element()}={option}"]  # +group=option where the sweep adds the group
            if job[-1] not in seen and comps.has_users_files(job, RunMode.RUN):
                comps.check(job, RunMode.RUN)  # a job that composes a file of the user's
            seen.add(job[-1])


# ----------------------------------------------------------------------------- the command line


def _check_group_options(loader, overrides) -> None:
    """Refuse a config-group option that the command's groups lack (and a plugin named twice)."""
    from hydra.core.object_type import ObjectType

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


def _check_deletions(loader, overrides, command: str) -> None:
    """Refuse ``~<group>`` and ``~<top-level key>``: the command needs them (without the agent group
    a train run would fall back to a default agent, without ``dataset`` an eval fails only after
    its episodes ran).  Deleting one entry of a mapping (``~loss.aux.direction``) stays allowed."""
    for o in overrides:
        if not o.is_delete():
            continue
        key = o.get_key_element().lstrip("~")
        if key.startswith("hydra") or _under_hydra(key):
            continue
        options = sorted(loader.get_group_options(key) or [])
        if options:
            raise ValueError(
                f"~{key} deletes the config group '{key}', which multion {command} needs; choose one of its "
                f"options instead ({key}=<option>; valid: {', '.join(options)})"
            )
        if "." not in key and "/" not in key:
            raise ValueError(
                f"~{key} deletes '{key}', which multion {command} needs; set its values instead "
                f"({key}=<value>, or {key}.<field>=<value> for a section)"
            )


def check(
    config_name: str,
    args: Sequence[str],
    task_function: Optional[Callable] = None,
    config_path: str = PACKAGED_CONFIGS,
) -> None:
    """Raise ``ValueError`` for what ``multion <config_name> args`` must not run with: a group option
    that the command's groups lack (``--config-dir`` / ``--config-path`` groups included), and a
    ``hydra.*`` setting, ``hydra/*`` choice or ``--experimental-rerun`` that the allow-list refuses
    (from an override or from the config files the command line chose).  ``config_path`` is the
    app's primary configs (``--config-path`` replaces it, as in Hydra); ``task_function`` is the
    command's function, from whose package Hydra reads a relative ``--config-path`` (default: this
    module's, ``multion.cli``, where the commands live)."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    parsed = _hydra_args(args)
    if parsed is None:
        return  # Hydra's parser refuses the command line itself
    if parsed.experimental_rerun is not None:
        raise ValueError(
            f"--experimental-rerun {parsed.experimental_rerun}: refused, Hydra would unpickle that file (code in "
            "it would run); run the command again with its overrides instead"
        )
    if not parsed.overrides and not (parsed.config_dir or parsed.config_path or parsed.config_name):
        return
    try:
        overrides = _parse(parsed.overrides)
    except Exception:  # noqa: BLE001 - Hydra reports a malformed override itself
        return
    for o in overrides:
        _check_override(o)
    search_path = _search_path(parsed.config_path or config_path, parsed.config_dir, task_function or check)
    user = ConfigLoaderImpl(search_path)
    _check_group_options(user, overrides)
    _check_deletions(user, overrides, config_name)
    _check_files(config_name, parsed, overrides, user, config_path)

"""Check the command line's config-group choices before Hydra composes anything.

Hydra answers an unknown option of a config group with "Could not load 'loss/aux/directoin'"
and no list of what exists; for a sweep it says so only when it reaches that job.  ``check``
reads every group override of the command line — plain (``agent=no_map``), list
(``loss/aux=[direction,distance]``) and sweeps (``loss/aux=[],[observed]``,
``agent=no_map,oracle_map``) — and raises one ``ValueError`` naming the bad value, the group, its
valid options and the closest match, before any job starts.
"""

from __future__ import annotations

import difflib
from typing import List, Sequence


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


def check(config_name: str, args: Sequence[str], config_module: str = "multion.configs") -> None:
    """Raise ``ValueError`` for a group option of ``args`` that ``config_name``'s groups lack."""
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.object_type import ObjectType
    from hydra.core.override_parser.overrides_parser import OverridesParser

    candidates = [a for a in args if "=" in a and not a.startswith("-")]
    if not candidates:
        return
    try:
        overrides = OverridesParser.create().parse_overrides(candidates)
    except Exception:  # noqa: BLE001 - Hydra reports a malformed override itself
        return
    was_initialized = GlobalHydra.instance().is_initialized()
    if was_initialized:
        return  # inside a running Hydra app: nothing to add
    with initialize_config_module(config_module, version_base=None):
        loader = GlobalHydra.instance().config_loader()
        for o in overrides:
            key = o.get_key_element().lstrip("+~")
            if key.startswith("hydra") or o.is_delete():
                continue
            if not loader.get_group_options(key, results_filter=ObjectType.GROUP) and not loader.get_group_options(key):
                continue  # not a config group: a value key (Hydra / the schema check those)
            options = loader.get_group_options(key)
            if not options:
                continue
            for value in _values(o):
                if value in options or value == "null":
                    continue
                close = difflib.get_close_matches(value, options, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise ValueError(
                    f"{key}={value!r} is not an option of the config group '{key}' (in {o.input_line!r}); "
                    f"valid: {', '.join(sorted(options))}{hint}"
                )

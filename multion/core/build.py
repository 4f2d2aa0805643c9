"""Config -> objects, by registry name (docs/architecture.md, rule 5)."""

from __future__ import annotations

import dataclasses
from typing import Any, Iterable, Type, TypeVar

from multion.core.registry import Registry, config_to_dict

T = TypeVar("T")


def build_plugin(registry: Registry, cfg: Any, *args: Any, **kwargs: Any) -> Any:
    """Instantiate the plugin named by ``cfg.name`` with its typed config (checked keys)."""
    d = config_to_dict(cfg)
    if "name" not in d:
        raise ValueError(f"{registry.kind} config has no 'name' key; known names: {', '.join(registry.names())}")
    name = d["name"]
    return registry.get(name)(registry.make_config(name, d), *args, **kwargs)


def to_dataclass(cls: Type[T], cfg: Any, where: str = "") -> T:
    """The config dataclass ``cls`` of ``cfg``: ``cfg`` itself when it is one, its defaults for
    ``None``, else one built from the mapping / DictConfig with its keys checked (an unknown key is
    refused, naming ``where`` and the valid keys). The one coercion of a plain config: the
    component that calls it receives the result and never coerces again."""
    if isinstance(cfg, cls):
        return cfg
    d = config_to_dict(cfg)
    fields = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(d) - fields)
    if unknown:
        raise ValueError(f"unknown key(s) {unknown} in {where or cls.__name__}; valid keys: {sorted(fields)}")
    return cls(**d)


def check_required_sensors(kind: str, name: str, required: Iterable[str], available: Iterable[str]) -> None:
    """Fail before any step when a plugin (agent, auxiliary loss) needs a sensor that is not
    configured, naming the plugin, the missing sensors and a sensor list that would do."""
    have = list(available)
    missing = [s for s in required if s not in have]
    if missing:
        raise ValueError(
            f"{kind} {name!r} needs sensor(s) {missing}, which are not configured. "
            f"Add them, e.g. sensors=[{','.join(have + missing)}]"
        )

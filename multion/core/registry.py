"""One generic plugin registry (docs/architecture.md, rule 1).

Every kind of plugin (scene sources, renderers, sensors, agents, losses, metrics, ...) has one
``Registry`` instance that lives beside its base class.  A plugin registers itself with a
decorator under a snake_case name; the same decorator stores the plugin's typed config dataclass
in Hydra's ConfigStore under that name, so that a config can pick the plugin by name
(``renderer=open3d``) and Hydra validates its fields against the schema.

Unlike habitat-lab's registry, a duplicate name fails loudly and an unknown name raises an error
that lists the known names and suggests the closest one, so callers never re-check for ``None``.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
from typing import Any, Callable, Dict, Generic, Iterator, List, Optional, Protocol, Tuple, Type, TypeVar

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

T = TypeVar("T")

_SNAKE = re.compile(r"^[a-z][a-z0-9]*(_[a-z0-9]+)*$")


class PluginConfig(Protocol):
    """A registered plugin's typed config: its dataclass, whose ``name`` field says which plugin
    it picks (``Registry.typed`` gives one from a mapping)."""

    name: str


class RegistryError(LookupError):
    """Raised for an unknown or duplicate plugin name."""


class Registry(Generic[T]):
    """A name -> class table for one kind of plugin.

    Args:
        kind: human-readable kind, used in error messages (``"agent"``).
        group: Hydra config group the plugin configs are stored under (``"agent"``); ``None``
            stores nothing in the ConfigStore.
        base: optional base class every registered class must subclass.
        multi: the group is a set (sensors, metrics, aux losses): several options are selected
            at once (``sensors=[rgb,depth]``) and each lands under its own key
            (``cfg.sensors.rgb``, ``cfg.sensors.depth``).
        contract: what a registered class must hold beyond ``base``: ``f(cls)`` returns what it
            lacks (one line) or ``None``; a class that lacks something is refused at registration.
        required: method names of ``base`` a registered class must override (``base``'s versions
            raise ``NotImplementedError``); an ``abc`` base's abstract methods are required too.
    """

    def __init__(
        self,
        kind: str,
        group: Optional[str] = None,
        base: Optional[type] = None,
        multi: bool = False,
        contract: Optional[Callable[[type], Optional[str]]] = None,
        required: Tuple[str, ...] = (),
    ):
        self.kind = kind
        self.group = group
        self.base = base
        self.multi = multi
        self.contract = contract
        self.required = tuple(required)
        self._classes: Dict[str, Type[T]] = {}
        self._configs: Dict[str, Optional[type]] = {}

    # -- registration -------------------------------------------------------------------------
    def register(self, name: str, config: Optional[type] = None) -> Callable[[Type[T]], Type[T]]:
        """Class decorator: register ``cls`` under ``name`` with its config dataclass."""
        if not _SNAKE.match(name):
            raise RegistryError(f"{self.kind} name {name!r} is not snake_case (lower-case words joined by '_')")
        if config is not None:
            if not dataclasses.is_dataclass(config):
                raise RegistryError(f"config of {self.kind} {name!r} must be a dataclass, got {config!r}")
            name_field = {f.name: f for f in dataclasses.fields(config)}.get("name")
            if name_field is None or name_field.default != name:
                raise RegistryError(
                    f"config {config.__qualname__} of {self.kind} {name!r} needs a field "
                    f"`name: str = {name!r}` so that a composed config says which plugin it picks"
                )

        def decorator(cls: Type[T]) -> Type[T]:
            if name in self._classes:
                old = self._classes[name]
                raise RegistryError(
                    f"duplicate {self.kind} name {name!r}: already registered by "
                    f"{old.__module__}.{old.__qualname__}, now by {cls.__module__}.{cls.__qualname__}"
                )
            if self.base is not None and not issubclass(cls, self.base):
                raise RegistryError(f"{self.kind} {name!r}: {cls.__name__} must subclass {self.base.__name__}")
            problem = self.contract(cls) if self.contract is not None else None
            missing = [m for m in self.required if self.base is not None and getattr(cls, m) is getattr(self.base, m)]
            missing += sorted(getattr(cls, "__abstractmethods__", ()))  # an abc base's abstract methods
            if problem is None and missing:
                methods = ", ".join(f"{m}()" for m in missing)
                problem = f"it does not implement {methods} ({self.base.__name__}'s contract)"
            if problem:
                raise RegistryError(f"{self.kind} {name!r}: {cls.__module__}.{cls.__qualname__} is refused: {problem}")
            self._classes[name] = cls
            self._configs[name] = config
            cls.registry_name = name  # type: ignore[attr-defined]
            if config is not None and self.group is not None:
                package = f"{self.group.replace('/', '.')}.{name}" if self.multi else None
                ConfigStore.instance().store(group=self.group, name=name, node=config, package=package)
            return cls

        return decorator

    # -- lookup -------------------------------------------------------------------------------
    def names(self) -> List[str]:
        """Registered names, sorted."""
        return sorted(self._classes)

    def __contains__(self, name: object) -> bool:
        return name in self._classes

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self._classes)

    def _check(self, name: str) -> None:
        if name in self._classes:
            return
        known = self.names()
        close = difflib.get_close_matches(str(name), known, n=1, cutoff=0.5)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise RegistryError(
            f"unknown {self.kind} {name!r}{hint} Known {self.kind} names: {', '.join(known) or '(none)'}"
        )

    def get(self, name: str) -> Type[T]:
        """The class registered under ``name``; an unknown name raises ``RegistryError``."""
        self._check(name)
        return self._classes[name]

    def config_class(self, name: str) -> Optional[type]:
        """The config dataclass registered with ``name`` (``None`` when it takes no config)."""
        self._check(name)
        return self._configs[name]

    def make_config(self, name: str, overrides: Optional[dict] = None) -> Any:
        """An instance of ``name``'s config dataclass, with ``overrides`` applied and checked."""
        cfg_cls = self.config_class(name)
        overrides = dict(overrides or {})
        if cfg_cls is None:
            overrides.pop("name", None)
            if overrides:
                raise RegistryError(f"{self.kind} {name!r} takes no config, got keys {sorted(overrides)}")
            return None
        fields = {f.name for f in dataclasses.fields(cfg_cls)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            hints = []
            for key in unknown:
                close = difflib.get_close_matches(key, sorted(fields), n=1)
                hints.append(f"{key!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
            raise RegistryError(
                f"unknown config key(s) for {self.kind} {name!r}: {', '.join(hints)}. "
                f"Valid keys: {', '.join(sorted(fields))}"
            )
        return cfg_cls(**overrides)

    def typed(self, cfg: Any, default: Optional[str] = None, where: str = "") -> Any:
        """The typed config of the plugin ``cfg`` names: ``cfg`` itself when it already is an
        instance of that plugin's config dataclass, else one built from the mapping (a dict, an
        OmegaConf node or another dataclass) with its keys checked. The one place a plugin's
        config is coerced: components receive the result and never coerce again."""
        name = getattr(cfg, "name", None) if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type) else None
        if name is not None and name in self and isinstance(cfg, self.config_class(name) or ()):
            return cfg
        d = config_to_dict(cfg)
        name = d.get("name", default)
        if name is None:
            raise RegistryError(
                f"{where or self.kind} config has no 'name' key; known names: {', '.join(self.names())}"
            )
        d.setdefault("name", name)
        cfg_cls = self.config_class(name)
        if cfg_cls is not None and "name" not in {f.name for f in dataclasses.fields(cfg_cls)}:
            d.pop("name")
        return self.make_config(name, d)

    def typed_set(self, cfgs: Any, where: str = "") -> Dict[str, Any]:
        """``{key: typed config}`` of a set of plugins given as a mapping key -> config (the
        key is the name when the config has none), in order."""
        return {
            key: self.typed(cfg, default=key, where=f"{where}.{key}" if where else key)
            for key, cfg in config_to_dict(cfgs).items()
        }

    def build(self, name: str, *args: Any, **kwargs: Any) -> T:
        """Instantiate the plugin ``name`` with the given arguments."""
        return self.get(name)(*args, **kwargs)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {self.names()})"


def config_to_dict(cfg: Any) -> dict:
    """A plain dict from a dataclass, an OmegaConf node or a mapping (``None`` -> ``{}``)."""
    if cfg is None:
        return {}
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return dataclasses.asdict(cfg)
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    return dict(cfg)

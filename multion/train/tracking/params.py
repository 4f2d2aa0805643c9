"""A config as an mlflow run holds it: plain YAML-safe values (the ``config.yaml`` artifact,
``log_dict``) and flat params (``flatten_config``: ``{"ppo.clip": 0.2}``).

A config arrives as a mapping, a dataclass instance or an OmegaConf node; numpy / torch scalars
become Python numbers and anything else that YAML cannot hold becomes its ``str``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Dict, Mapping

from omegaconf import OmegaConf


def _is_scalar(value: Any) -> bool:
    return value is None or isinstance(value, (str, bool, int, float))


def plain_value(obj: Any) -> Any:
    """``obj`` as plain YAML-safe types (dicts, lists, scalars; anything else as ``str``)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = dataclasses.asdict(obj)
    elif type(obj).__module__.startswith("omegaconf"):
        obj = OmegaConf.to_container(obj, resolve=True) if isinstance(obj, Mapping) else list(obj)
    if isinstance(obj, Mapping):
        return {str(k): plain_value(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain_value(v) for v in obj]
    if _is_scalar(obj):
        return obj
    if hasattr(obj, "item") and callable(obj.item):  # numpy / torch scalars
        try:
            return obj.item()
        except (TypeError, ValueError):
            pass
    return str(obj)


def plain_config(cfg: Any) -> dict:
    """A plain nested dict from a mapping, dataclass or OmegaConf node."""
    plain = plain_value(cfg if cfg is not None else {})
    if not isinstance(plain, dict):
        raise TypeError(f"plain_config: a mapping, dataclass or OmegaConf node, got {type(cfg).__name__}")
    return plain


def flatten_config(nested: Any, prefix: str = "", sep: str = ".") -> Dict[str, Any]:
    """``{"a": {"b": {"c": 1}}}`` -> ``{"a.b.c": 1}``.

    Scalars keep their type; a list (or tuple) of scalars becomes one string joined with ``","``
    (``[1, 2]`` -> ``"1,2"``, ``[]`` -> ``""``); a list holding mappings or lists is flattened by
    index (``a.0.b``).  An empty mapping is kept as ``"{}"`` so that the key still shows.
    Accepts a mapping, a dataclass instance or an OmegaConf node.
    """
    data = plain_config(nested)
    out: Dict[str, Any] = {}

    def walk(value: Any, key: str) -> None:
        if isinstance(value, Mapping):
            if not value and key:
                out[key] = "{}"
            for k, v in value.items():
                walk(v, f"{key}{sep}{k}" if key else str(k))
        elif isinstance(value, (list, tuple)):
            if all(_is_scalar(v) for v in value):
                out[key] = ",".join(str(v) for v in value)
            else:
                for i, v in enumerate(value):
                    walk(v, f"{key}{sep}{i}")
        else:
            out[key] = value

    walk(data, prefix)
    return out

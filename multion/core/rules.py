"""Value rules of config keys, stated once by the module that owns the keys and checked wherever a
config enters (the command line before anything is built, a ``Trainer`` built from a dict).

A rule list is ``[(dotted key, rule name), ...]``; ``*`` in a key stands for every child
(``loss.aux.*.weight``).  ``check_rules`` raises the caller's error type with the key, the bad value
and what would be valid.
"""

from __future__ import annotations

import numbers
from typing import Any, Callable, Dict, List, Sequence, Tuple, Type

import numpy as np

SPLITS = ("train", "val", "test")


def _int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _num(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _bool(v: Any) -> bool:
    return isinstance(v, bool) or type(v).__name__ == "bool_"  # numpy's bool too


def _finite(v: Any) -> bool:
    return v == v and v not in (float("inf"), float("-inf"))


def require_finite(cfg: Any, keys: Sequence[str], section: str) -> None:
    """Raise ``ValueError`` naming ``<section>.<key>`` for the first of ``keys`` whose value in
    ``cfg`` (attributes) is not a finite number (NaN, inf, text, a bool)."""
    for key in keys:
        v = getattr(cfg, key)
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
            raise ValueError(f"{section}.{key}={v!r} is invalid; valid: a finite number")


#: (check, what is valid) by rule name.
RULES: Dict[str, Tuple[Callable[[Any], bool], str]] = {
    ">=0": (lambda v: _int(v) and v >= 0, "an integer >= 0"),
    ">=1": (lambda v: _int(v) and v >= 1, "an integer >= 1"),
    "null|>=1": (lambda v: v is None or (_int(v) and v >= 1), "null or an integer >= 1"),
    "null|>=0": (lambda v: v is None or (_int(v) and v >= 0), "null or an integer >= 0"),
    "seed": (lambda v: _int(v) and 0 <= v < 2**32, "an integer in [0, 2**32)"),
    ">0": (lambda v: _num(v) and v > 0 and _finite(v), "a number > 0"),
    "null|>0": (lambda v: v is None or (_num(v) and v > 0 and _finite(v)), "null or a number > 0"),
    "bool": (_bool, "true or false"),
    "float>=0": (lambda v: _num(v) and v >= 0 and _finite(v), "a finite number >= 0"),
    "(0,1]": (lambda v: _num(v) and 0 < v <= 1, "a number in (0, 1]"),
    "[0,1]": (lambda v: _num(v) and 0 <= v <= 1, "a number in [0, 1]"),
    "(0,1)": (lambda v: _num(v) and 0 < v < 1, "a number in (0, 1)"),
    "split": (lambda v: v in SPLITS, f"one of {', '.join(SPLITS)}"),
    "device": (
        lambda v: isinstance(v, str) and (v in ("auto", "cpu", "cuda", "mps") or v.startswith("cuda:")),
        "auto, cpu, cuda or cuda:<index>",
    ),
    "format": (lambda v: v in ("markdown", "latex", "csv"), "markdown, latex or csv"),
    "name": (lambda v: isinstance(v, str) and v.strip() != "", "a non-empty name"),
}


def one_of(name: str, options: Sequence[str]) -> str:
    """Register (once) and return the rule ``name``: the value is one of ``options``."""
    if name not in RULES:
        opts = tuple(options)
        RULES[name] = (lambda v: v in opts, ", ".join(opts))
    return name


def lookup(cfg: Any, path: str) -> List[tuple]:
    """``[(dotted key, value)]`` of ``path`` in ``cfg`` (``*`` expands to every child; absent: [])."""
    out = [("", cfg)]
    for part in path.split("."):
        nxt = []
        for key, node in out:
            if not hasattr(node, "keys"):
                continue
            children = list(node.keys()) if part == "*" else [part]
            for c in children:
                if c in node:
                    nxt.append((f"{key}.{c}" if key else str(c), node[c]))
        out = nxt
    return out


def prefixed(rules: Sequence[Tuple[str, str]], section: str) -> List[Tuple[str, str]]:
    """The rules of a config section (a dataclass's own keys) as keys of the config holding it."""
    return [(f"{section}.{key}", rule) for key, rule in rules]


def check_rules(rules: Sequence[Tuple[str, str]], cfg: Any, prefix: str = "", error: Type[Exception] = ValueError):
    """Raise ``error`` for the first value of ``cfg`` that breaks its rule (keys that are absent are
    not checked: their defaults are valid). A config dataclass checks itself in ``__post_init__``
    with ``check_rules(ITS_RULES, vars(self), prefix="<section>.")``."""
    for path, rule in rules:
        check, valid = RULES[rule]
        for key, value in lookup(cfg, path):
            if not check(value):
                raise error(f"{prefix}{key}={value!r} is invalid; valid: {valid}")

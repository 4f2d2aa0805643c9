"""Pretrained models shipped with the package: weights files (``multion.train.weights_file``, fp16,
a few MB each) and ``index.json``, which says for each model its preset, agent, auxiliary
losses, env steps, measured val / test figures and the committed record they come from.

``checkpoint=pretrained:<name>`` (eval, video, probe) and ``init_from=pretrained:<name>`` (train)
take a model by name; ``multion pretrained`` lists them.  Data only: this package imports nothing
of multion.
"""

from __future__ import annotations

import difflib
import json
import os
from typing import Any, Dict

HERE = os.path.dirname(os.path.abspath(__file__))
INDEX = os.path.join(HERE, "index.json")


def models() -> Dict[str, Dict[str, Any]]:
    """``{name: entry}`` of every shipped model (``index.json``), in the index's order."""
    with open(INDEX, encoding="utf-8") as f:
        return json.load(f)


def pretrained_path(name: str) -> str:
    """The weights file of model ``name``; a ``ValueError`` listing the models for an unknown one."""
    known = models()
    if name not in known:
        close = difflib.get_close_matches(name, list(known), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(
            f"pretrained:{name} is not a shipped model{hint}; models: {', '.join(known) or 'none'} "
            "(multion pretrained lists them)"
        )
    path = os.path.join(HERE, known[name]["file"])
    if not os.path.isfile(path):
        raise FileNotFoundError(
            f"pretrained:{name}: its file {path} is missing from this installation "
            "(reinstall multion: pip install -e .)"
        )
    return path

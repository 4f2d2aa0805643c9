"""Runs a person can tell apart in ``mlflow ui``: run names, searchable tags, and the code version.

Run names (a run given ``run_name=`` keeps its own):

- A single run: ``<agent>-<aux set>-s<seed>``, e.g. ``no_map-direction+distance+observed-s0`` or
  ``oracle_map-noaux-s2`` (``run_name_of``).  Without a name mlflow would draw a random one, and
  since the trainer seeds Python's ``random`` first, every run of one seed would get the same.
- A job of a sweep: its factors, the same parts first (``noaux-s1`` in ``ablation=aux_losses``,
  ``no_map-direction+distance+observed-s1`` in ``ablation=agents``; an ``arm``, an agent with its
  own recipe swept as ``+arm=``, stands where the agent does), then any other swept key as
  ``key=value`` (``job_run_name``); its parent run names the sweep.

Tags: ``run_tags`` of the config, and the code version every run is tagged with (``git_commit``,
``multion_version``), which job records also carry.
"""

from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional

import multion
from multion.train.tracking.params import plain_config


def aux_set_name(aux: Any) -> str:
    """An auxiliary-loss set in a run name: the sorted names joined by ``+``, ``noaux`` for none
    (``loss.aux`` as a mapping or a list, or a ``loss/aux=`` override value such as ``[a,b]``)."""
    if isinstance(aux, Mapping):
        names = [(v.get("name") if isinstance(v, Mapping) else None) or str(k) for k, v in aux.items()]
    elif isinstance(aux, (list, tuple)):
        names = [(v.get("name") if isinstance(v, Mapping) else v) for v in aux]
    else:
        names = str(aux or "").strip().strip("[]").split(",")
    names = sorted({str(n).strip().strip("'\"") for n in names} - {"", "None", "null"})
    return "+".join(names) or "noaux"


def run_name_of(cfg: Any) -> Optional[str]:
    """The run name of a ``train`` config (a composed mapping or a ``TrainConfig``):
    ``<agent>-<aux set>-s<seed>``; ``None`` without an agent."""
    if cfg is None:
        return None
    c = cfg if isinstance(cfg, Mapping) else dataclasses.asdict(cfg)
    agent = c.get("agent")
    agent = agent.get("name") if isinstance(agent, Mapping) else agent
    if agent is None:
        return None
    loss = c.get("loss") if isinstance(c.get("loss"), Mapping) else {}
    return f"{agent}-{aux_set_name(loss.get('aux'))}-s{c.get('seed', 0)}"


def job_run_name(factors: Mapping[str, str]) -> Optional[str]:
    """The run name of a sweep job from its swept overrides ``{key: value}`` (``agent``, or the
    ``arm`` that stands for an agent and its recipe, then ``loss/aux``, ``seed`` as in
    ``run_name_of``, in that order, then ``key=value`` for the others); ``None`` when nothing is
    swept (the job is then named as a single run)."""
    items = {k.lstrip("+~"): str(v) for k, v in factors.items()}
    parts: List[str] = []
    for agent_key in ("agent", "arm"):
        if agent_key in items:
            parts.append(items.pop(agent_key))
    if "loss/aux" in items:
        parts.append(aux_set_name(items.pop("loss/aux")))
    if "seed" in items:
        parts.append(f"s{items.pop('seed')}")
    parts.extend(f"{k}={v}" for k, v in items.items())
    return "-".join(parts) or None


def run_tags(cfg: Any) -> Dict[str, str]:
    """Searchable tags of a composed ``train`` / ``eval`` config (only the keys it has).

    ``agent`` (agent name), ``seed``, ``rl_loss``, ``aux_losses`` (sorted names joined by ``","``,
    ``"none"`` for none), ``scene``, ``renderer``, ``num_goals`` (the k of k-ON), ``device``.
    ``git_commit`` and ``multion_version`` are added by ``Tracker.start`` itself.
    """
    c = plain_config(cfg) if cfg is not None else {}

    def name_of(node: Any) -> Optional[str]:
        if isinstance(node, Mapping):
            return None if node.get("name") is None else str(node["name"])
        return None if node is None else str(node)

    tags: Dict[str, Optional[str]] = {
        "agent": name_of(c.get("agent")),
        "seed": None if c.get("seed") is None else str(c["seed"]),
        "scene": name_of(c.get("scene")),
        "renderer": name_of(c.get("renderer")),
        "device": None if c.get("device") is None else str(c["device"]),
    }
    loss = c.get("loss")
    if isinstance(loss, Mapping):
        tags["rl_loss"] = name_of(loss.get("rl"))
        aux = loss.get("aux")
        if isinstance(aux, Mapping):
            names = sorted(name_of(v) or str(k) for k, v in aux.items())
        elif isinstance(aux, (list, tuple)):
            names = sorted(name_of(v) or "" for v in aux)
        else:
            names = []
        tags["aux_losses"] = ",".join(n for n in names if n) or "none"
    dataset = c.get("dataset")
    if isinstance(dataset, Mapping) and dataset.get("num_goals") is not None:
        tags["num_goals"] = str(dataset["num_goals"])
    return {k: v for k, v in tags.items() if v is not None}


_GIT_COMMIT: Optional[str] = None


def git_commit() -> str:
    """HEAD sha of the git repository holding the ``multion`` sources, else ``"unknown"``.

    Falls back to the current directory's repository when the package is not in one
    (an installed wheel).  Cached per process.
    """
    global _GIT_COMMIT
    if _GIT_COMMIT is not None:
        return _GIT_COMMIT
    sha = "unknown"
    for where in (Path(__file__).resolve().parent, Path.cwd()):
        try:
            res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            continue
        if res.returncode == 0 and res.stdout.strip():
            sha = res.stdout.strip()
            break
    _GIT_COMMIT = sha
    return sha


def multion_version() -> str:
    """``multion.__version__`` (``"unknown"`` if it cannot be read)."""
    try:
        return str(multion.__version__)
    except Exception:  # pragma: no cover - the package always has a version
        return "unknown"

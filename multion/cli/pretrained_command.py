"""``multion pretrained``: the models shipped with the package (``multion.pretrained``), each with
its preset, agent, auxiliary losses, env steps and measured figures.

    multion pretrained
    multion video checkpoint=pretrained:<name> out=episode.gif
    multion eval checkpoint=pretrained:<name> dataset.split=test dataset.num_episodes=200

The config lives in Hydra's ConfigStore (no yaml): ``format`` (markdown or json).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig


@dataclass
class PretrainedCommandConfig:
    """``multion pretrained``: list the shipped models."""

    format: str = "markdown"
    """markdown (a table) or json (the whole index)."""


ConfigStore.instance().store(name="pretrained_schema", node=PretrainedCommandConfig)
ConfigStore.instance().store(
    name="pretrained",
    node={
        "defaults": ["pretrained_schema", "_self_"],
        "hydra": {"output_subdir": None, "run": {"dir": "."}},
    },
)


def _pct(figures: dict, key: str) -> str:
    v = (figures or {}).get(key)
    return "-" if v is None else f"{100 * float(v):.1f}"


def format_models(models: dict) -> str:
    """The shipped models as a Markdown table (val and test Success / SPL in percent)."""
    head = (
        "| name | preset | agent | aux losses | env steps | val Success | val SPL | test Success | test SPL "
        "| episodes |"
    )
    lines = [head, "|" + "---|" * 10]
    for name, m in models.items():
        val, test = m.get("val") or {}, m.get("test") or {}
        lines.append(
            f"| pretrained:{name} | {m.get('preset', '-')} | {m.get('agent', '-')} | "
            f"{','.join(m.get('aux_losses') or []) or 'none'} | {m.get('env_steps', '-')} | "
            f"{_pct(val, 'success')} | {_pct(val, 'spl')} | {_pct(test, 'success')} | {_pct(test, 'spl')} | "
            f"{val.get('episodes', '-')} / {test.get('episodes', '-')} |"
        )
    return "\n".join(lines)


def pretrained(cfg: DictConfig) -> None:
    """Print the shipped models."""
    from multion.pretrained import models

    if cfg.format not in ("markdown", "json"):
        raise ValueError(f"format={cfg.format!r} is invalid; valid: markdown or json")
    found = models()
    if cfg.format == "json":
        print(json.dumps(found, indent=1))
        return
    if not found:
        print("no pretrained models in this installation")
        return
    print(format_models(found))
    print(
        "\nuse one with checkpoint=pretrained:<name> (eval, video, probe) or init_from=pretrained:<name> (train); "
        "each entry's record (docs/results) holds its config, commit and per-episode results"
    )

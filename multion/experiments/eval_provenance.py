"""What an eval file says was played, checked against what its episodes show, and completed for
files written before ``multion eval`` recorded it.

``multion eval checkpoint=...`` writes the env that was played (the checkpoint's, with the split
and dataset keys of the command) in its file's ``config`` and ``dataset`` blocks, with the weights'
sha256 and the machine. Files written before it did hold ``eval.yaml``'s defaults there (a 3-ON
dataset for a 1-ON model, 4-7 rooms for the small houses), which their own episodes contradict.

* ``disagreements(record)``: where the blocks disagree with the episodes (goals found against
  ``dataset.num_goals``, lengths against ``task.max_steps``, episode ids against the split).
* ``complete(record, checkpoint)``: the record with the env rebuilt from the checkpoint it names
  (``checkpoint_env_config``, the rule ``multion eval`` plays by), the weights' sha256, the
  machine ``unknown`` where it was not recorded, and ``provenance_note`` naming the source.

``python -m multion.experiments.eval_provenance --check FILE...`` prints the disagreements (exit 1
if any); ``--complete [CHECKPOINT=]FILE ...`` rewrites each file's blocks from that checkpoint (by default
the one its command names).
"""

from __future__ import annotations

import argparse
import datetime
import json
import re
from typing import Any, Dict, List, Optional, Sequence

from multion.core.files import sha256_of

COMPLETION_NOTE = (
    "config and dataset rebuilt on {date} from the checkpoint {checkpoint} (its training env with "
    "this file's split and num_episodes: the rule multion eval plays by); the file was written "
    "before multion eval recorded them, with eval.yaml's defaults in their place"
)


#: The machine block of a file that did not record where it was played (the shape ``machine_info`` writes).
UNKNOWN_MACHINE = {"cpu": "unknown", "provenance": "not recorded when the file was written"}


def disagreements(record: Dict[str, Any]) -> List[str]:
    """What the ``config`` / ``dataset`` blocks of an eval file say that its episodes contradict."""
    out: List[str] = []
    rows = record.get("episodes") or []
    dataset = record.get("dataset") or (record.get("config") or {}).get("dataset") or {}
    task = (record.get("config") or {}).get("task") or {}
    k = dataset.get("num_goals")
    if k is None:
        out.append("the file names no dataset.num_goals")
    else:
        found = [len((r.get("found_log") or {}).get("found_steps") or []) for r in rows]
        most = max(found, default=0)
        if most > int(k):
            out.append(f"an episode found {most} goals, dataset.num_goals says {k}")
        wins = [n for r, n in zip(rows, found) if r.get("success") == 1.0]
        if wins and set(wins) != {int(k)}:
            out.append(f"successful episodes found {sorted(set(wins))} goals, dataset.num_goals says {k}")
    limit = task.get("max_steps")
    if limit is None:
        out.append("the file names no task.max_steps")
    else:
        longest = max((float(r.get("episode_length", 0)) for r in rows), default=0.0)
        ended = [r for r in rows if (r.get("found_log") or {}).get("end") == "time_limit"]
        if longest > float(limit):
            out.append(f"an episode lasted {longest:g} steps, task.max_steps says {limit}")
        elif ended and max(float(r["episode_length"]) for r in ended) < float(limit):
            out.append(f"episodes that hit the time limit ended before task.max_steps={limit}")
    split = dataset.get("split")
    ids = {str(r.get("episode_id", "")).split("_")[0] for r in rows}
    if split is not None and ids and ids != {split}:
        out.append(f"episode ids of split(s) {sorted(ids)}, dataset.split says {split!r}")
    return out


def checkpoint_named(record: Dict[str, Any]) -> Optional[str]:
    """The ``checkpoint=`` of the file's command (``pretrained:NAME`` or a path), if it names one."""
    match = re.search(r"checkpoint=(\S+)", str(record.get("command", "")))
    return match.group(1) if match else None


def complete(record: Dict[str, Any], checkpoint: str, date: str) -> Dict[str, Any]:
    """``record`` with its env rebuilt from ``checkpoint`` (module docstring); its episodes and
    summary are left as they are."""
    # lazy: train.checkpoint and weights_file import torch, for --complete only
    from multion.train.checkpoint import checkpoint_env_config, load_checkpoint_file
    from multion.train.weights_file import resolve_weights_path

    ckpt = load_checkpoint_file(checkpoint)
    old = record.get("config") or {}
    asked = dict(old.get("dataset") or record.get("dataset") or {})
    dataset = {key: asked[key] for key in ("split", "num_episodes") if key in asked}
    env = checkpoint_env_config(ckpt, dataset)
    out = dict(record)
    command_keys = {k: old[k] for k in ("checkpoint", "seed", "deterministic", "num_envs", "precision") if k in old}
    out["config"] = {**command_keys, **env, "agent": ckpt["config"]["agent"]}
    out["dataset"] = env["dataset"]
    out["checkpoint_sha256"] = sha256_of(resolve_weights_path(checkpoint))
    out.setdefault("machine", UNKNOWN_MACHINE)
    out["provenance_note"] = COMPLETION_NOTE.format(date=date, checkpoint=checkpoint)
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", nargs="*", default=[], metavar="FILE")
    p.add_argument("--complete", nargs="*", default=[], metavar="[CHECKPOINT=]FILE")
    p.add_argument("--date", default=None, help="the date written in provenance_note (default: today)")
    args = p.parse_args(argv)

    date = args.date or datetime.date.today().isoformat()
    for spec in args.complete:
        checkpoint, sep, path = spec.rpartition("=")
        with open(path) as f:
            text = f.read()
        checkpoint = checkpoint if sep else checkpoint_named(json.loads(text))
        if not checkpoint:
            raise SystemExit(
                f"{path}: its command names no checkpoint=; give it as CHECKPOINT=FILE "
                f"(e.g. pretrained:learn_1on={path})"
            )
        compact = "\n " not in text  # keep the file's layout
        with open(path, "w") as f:
            json.dump(
                complete(json.loads(text), checkpoint, date),
                f,
                **({"separators": (",", ":")} if compact else {"indent": 1}),
            )
            f.write("\n")
        print(f"{path}: env rebuilt from {checkpoint}")
    bad = 0
    for path in args.check:
        with open(path) as f:
            found = disagreements(json.load(f))
        bad += bool(found)
        print(f"{path}: " + ("; ".join(found) if found else "the config agrees with the episodes"))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())

"""MultiON episode files (json.gz): writing and reading them, with errors naming the file, the
episode and the key. The format is described in ``multion.sim.episodes.episode``.

A file multion writes also records what its episodes were made with, under the top-level key
``multion`` (other readers ignore it)::

    "multion": {"scene": {"name": "mesh", "path": "house.ply", "up_axis": "z", "scale": 1.0, ...},
                "navigation": {"cell_size": 0.05, "agent_radius": 0.1, ...}}

``load_episode_file`` returns it with the episodes; ``multion.sim.episodes.dataset`` plays the file with
those options and names any option of the run that contradicts them.
"""

from __future__ import annotations

import copy
import dataclasses
import gzip
import json
import os
import zlib
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from multion.core.files import parse_json
from multion.sim.episodes.episode import CATEGORY_TO_ID, Episode, EpisodeFileError
from multion.sim.floors import base_scene_id
from multion.sim.scene import GoalObject, goal_class_id


# -- files ------------------------------------------------------------------------------------
def _episode_to_json(ep: Episode) -> Dict[str, Any]:
    info = copy.deepcopy(ep.info)
    if ep.reference_lengths:
        info["reference_lengths"] = [float(v) for v in ep.reference_lengths]
        info.setdefault("geodesic_distance", float(sum(ep.reference_lengths)))
    return {
        "episode_id": ep.episode_id,
        "scene_id": base_scene_id(ep.scene_id),
        "start_position": [float(v) for v in ep.start_position],
        "start_rotation": [float(v) for v in ep.start_rotation],
        "info": info,
        "start_room": None,
        "shortest_paths": [[]],
        "goals": [
            {
                "object_category": g.name,
                "position": [float(v) for v in g.position],
                "radius": None,
                "room_id": None,
                "room_name": None,
            }
            for g in ep.goals
        ],
    }


@dataclass
class EpisodeFile:
    """An episode file's episodes and what multion recorded about how they were made."""

    path: str
    episodes: List[Episode]
    scene: Optional[Dict[str, Any]] = None
    """The scene source config the episodes were generated with (None: not recorded)."""
    navigation: Optional[Dict[str, Any]] = None
    """The navigation config (cell size, agent radius, ...) they were generated with."""


def _plain(cfg: Any, key: str) -> Optional[Dict[str, Any]]:
    """A typed config (or a mapping of plain values) as the JSON object the file records."""
    if cfg is None:
        return None
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        cfg = dataclasses.asdict(cfg)
    try:
        return json.loads(json.dumps(dict(cfg)))  # JSON types only
    except (TypeError, ValueError) as e:
        raise TypeError(
            f"save_episodes: {key}= must be a config dataclass or a mapping of plain values ({e})"
        ) from None


def save_episodes(path: str, episodes: Sequence[Episode], scene: Any = None, navigation: Any = None) -> None:
    """Write ``episodes`` to ``path`` in the MultiON challenge format (gzip if it ends in ``.gz``).

    ``scene`` / ``navigation``: the configs the episodes were made with, recorded in the file's
    ``multion`` key so that the file is played with them (and a run that contradicts them is
    named).  Scene ids are written without their floor suffix (``house.glb#floor1`` ->
    ``house.glb``): a start's height says its floor.
    """
    path = os.fspath(path)
    ids = [ep.episode_id for ep in episodes]
    dup = sorted({i for i in ids if ids.count(i) > 1}) if len(set(ids)) != len(ids) else []
    if dup:
        raise ValueError(f"cannot save to {path}: duplicate episode ids {dup[:5]}")
    data = {
        "category_to_task_category_id": dict(CATEGORY_TO_ID),
        "category_to_mp3d_category_id": dict(CATEGORY_TO_ID),
        "episodes": [_episode_to_json(ep) for ep in episodes],
    }
    record = {
        k: v
        for k, v in (("scene", _plain(scene, "scene")), ("navigation", _plain(navigation, "navigation")))
        if v is not None
    }
    if record:
        data["multion"] = record
    text = json.dumps(data)
    parent = os.path.dirname(os.path.abspath(path))
    os.makedirs(parent, exist_ok=True)
    if path.endswith(".gz"):
        with gzip.open(path, "wt", encoding="utf-8") as f:
            f.write(text)
    else:
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)


#: Most JSON text (bytes, after decompression) an episode file may hold: the challenge's largest
#: per-scene file is a few MB.
MAX_EPISODE_JSON_BYTES = 512 * 2**20


def _read_json(path: str) -> Any:
    if not os.path.isfile(path):
        raise FileNotFoundError(f"episode file {path} does not exist (absolute path: {os.path.abspath(path)})")
    with open(path, "rb") as f:
        gz = f.read(2) == b"\x1f\x8b"
        f.seek(0)
        if not gz and path.endswith(".gz"):
            raise EpisodeFileError(
                f"episode file {path} is not a valid gzip file: it does not start with the gzip magic "
                f"bytes (starts with {f.read(8)!r})"
            )
        try:  # at most one byte past the bound: a small file that expands to GBs stops here
            raw = (gzip.GzipFile(fileobj=f) if gz else f).read(MAX_EPISODE_JSON_BYTES + 1)
        except (OSError, EOFError, zlib.error) as e:
            what = "is not a valid gzip file" if gz else "cannot be read"
            raise EpisodeFileError(f"episode file {path} {what}: {type(e).__name__}: {e}") from None
    if len(raw) > MAX_EPISODE_JSON_BYTES:
        raise EpisodeFileError(
            f"episode file {path} holds more than {MAX_EPISODE_JSON_BYTES // 2**20} MiB of JSON"
            f"{' once decompressed' if gz else ''}, the most one file may hold; split it into per-scene "
            "files (content/<scene>.json.gz, as the challenge's datasets are)"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise EpisodeFileError(f"episode file {path} is not valid JSON: {e}") from None
    try:
        return parse_json(text, path, "episode file")
    except ValueError as e:
        raise EpisodeFileError(str(e)) from None


def _vector(path: str, eid: str, key: str, value: Any, n: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise EpisodeFileError(
            f"episode file {path}, episode {eid!r}: {key} must be a list of {n} finite numbers, got {value!r}"
        )
    return arr


def _need(path: str, where: str, obj: Any, keys: Sequence[str]) -> None:
    if not isinstance(obj, dict):
        raise EpisodeFileError(f"episode file {path}, {where}: expected a JSON object, got {type(obj).__name__}")
    missing = [k for k in keys if k not in obj]
    if missing:
        raise EpisodeFileError(f"episode file {path}, {where}: missing key(s) {missing}; present: {sorted(obj)}")


def _episode_from_json(path: str, index: int, e: Any) -> Episode:
    _need(path, f"episode #{index}", e, ["episode_id", "scene_id", "start_position", "start_rotation", "goals"])
    eid = str(e["episode_id"])
    where = f"episode {eid!r}"
    pos = _vector(path, eid, "start_position", e["start_position"], 3)
    rot = _vector(path, eid, "start_rotation", e["start_rotation"], 4)
    if np.linalg.norm(rot) < 1e-12:
        raise EpisodeFileError(
            f"episode file {path}, {where}: start_rotation {e['start_rotation']!r} is a zero quaternion"
        )
    goals_json = e["goals"]
    if not isinstance(goals_json, list) or not goals_json:
        raise EpisodeFileError(f"episode file {path}, {where}: goals must be a non-empty list, got {goals_json!r}")
    goals: List[GoalObject] = []
    seen: Dict[int, int] = {}
    for j, g in enumerate(goals_json):
        _need(path, f"{where}, goal {j}", g, ["object_category", "position"])
        cat = g["object_category"]
        try:
            cid = goal_class_id(str(cat))
        except ValueError as err:
            raise EpisodeFileError(f"episode file {path}, {where}, goal {j}: {err}") from None
        if cid in seen:
            raise EpisodeFileError(
                f"episode file {path}, {where}: duplicate goal class {cat!r} (goals {seen[cid]} and {j}); "
                f"the goals of an episode must have distinct classes"
            )
        seen[cid] = j
        goals.append(GoalObject(cid, _vector(path, eid, f"goals[{j}].position", g["position"], 3)))
    info = e.get("info") or {}
    if not isinstance(info, dict):
        raise EpisodeFileError(f"episode file {path}, {where}: info must be a JSON object, got {info!r}")
    info = dict(info)
    lengths = info.pop("reference_lengths", None) or []
    if (
        not isinstance(lengths, list)
        or len(lengths) not in (0, len(goals))
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in lengths)
    ):
        raise EpisodeFileError(
            f"episode file {path}, {where}: info.reference_lengths must be a list of {len(goals)} "
            f"numbers (one per goal), got {lengths!r}"
        )
    try:
        return Episode(eid, str(e["scene_id"]), pos, rot, goals, lengths, info)
    except ValueError as err:
        raise EpisodeFileError(f"episode file {path}: {err}") from None


def load_episodes(path: str) -> List[Episode]:
    """Read a MultiON challenge episode file (``.json.gz`` or plain ``.json``); see
    ``load_episode_file`` for the errors and for what multion recorded in it."""
    return load_episode_file(path).episodes


def load_episode_file(path: str) -> EpisodeFile:
    """Read a MultiON challenge episode file (``.json.gz`` or plain ``.json``) with its
    ``multion`` record (the scene and navigation configs it was made with), when it has one.

    Raises:
        FileNotFoundError: no such file.
        EpisodeFileError (a ``ValueError``): bad gzip / JSON, a missing key, a bad value, an
            unknown object category, duplicate goal classes in an episode, duplicate episode
            ids, or a category table that disagrees with multion's class ids; each message
            names the file, the episode and the offending value.
    """
    path = os.fspath(path)
    data = _read_json(path)
    _need(path, "top level", data, ["episodes"])
    for table in ("category_to_task_category_id", "category_to_mp3d_category_id"):
        mapping = data.get(table)
        if mapping is None:
            continue
        if not isinstance(mapping, dict):
            raise EpisodeFileError(f"episode file {path}: {table} must be a JSON object, got {mapping!r}")
        if table == "category_to_task_category_id":
            # The task's class ids are what the agent sees as its target: they must be ours.
            for name, value in mapping.items():
                try:
                    ours = goal_class_id(str(name))
                except ValueError as err:
                    raise EpisodeFileError(f"episode file {path}, {table}: {err}") from None
                if value != ours:
                    raise EpisodeFileError(
                        f"episode file {path}, {table}: {name!r} has id {value!r} but multion's id "
                        f"for it is {ours}; multion's table: {CATEGORY_TO_ID}"
                    )
    episodes_json = data["episodes"]
    if not isinstance(episodes_json, list):
        raise EpisodeFileError(f"episode file {path}: 'episodes' must be a list, got {type(episodes_json).__name__}")
    episodes = [_episode_from_json(path, i, e) for i, e in enumerate(episodes_json)]
    seen = set()
    for ep in episodes:
        if ep.episode_id in seen:
            raise EpisodeFileError(f"episode file {path}: duplicate episode id {ep.episode_id!r}")
        seen.add(ep.episode_id)
    record = data.get("multion") or {}
    if not isinstance(record, dict):
        raise EpisodeFileError(f"episode file {path}: 'multion' must be a JSON object, got {record!r}")
    for key in ("scene", "navigation"):
        value = record.get(key)
        if value is not None and not isinstance(value, dict):
            raise EpisodeFileError(f"episode file {path}: multion.{key} must be a JSON object, got {value!r}")
    return EpisodeFile(path, episodes, record.get("scene"), record.get("navigation"))

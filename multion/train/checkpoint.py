"""Checkpoints: reading them safely, the env and policy they fix, and the lock of a run's folder.

* ``load_checkpoint_file`` unpickles with ``weights_only=True`` and an allow-list of the numpy
  types a checkpoint holds (RNG states included), then checks the format tag and the required
  keys; anything else is refused with the path and the type it held, and nothing in it runs.
  It reads weights files too (``multion.train.weights_file``: weights and config only, marked
  ``weights_only``), which can be evaluated and fine-tuned from but not resumed.
* ``checkpoint_env_config`` / ``load_policy`` rebuild a checkpoint's env and its learned agent
  (``multion eval``, ``video``, ``probe``); ``load_aux_heads`` its auxiliary losses' heads
  (``video``, ``report``).
* ``acquire_checkpoint_lock``: one run per checkpoint folder (a lock file with the pid and host;
  a dead pid's lock is taken over).
"""

from __future__ import annotations

import os
import pickle
import re
import socket
import uuid
import zipfile
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import torch

from multion.agents.build import build_agent
from multion.agents.policy import apply_precision
from multion.losses import AUX_LOSSES
from multion.sim.envs.config import ENV_WORLD_KEYS
from multion.train.integrity import check_finite, check_seal
from multion.train.weights_file import WEIGHTS_FORMAT, WEIGHTS_KEYS, from_weights_file, resolve_weights_path

CHECKPOINT_FORMAT = "multion-checkpoint-v1"


def to_torch(obs: Dict[str, np.ndarray], device: torch.device) -> Dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in obs.items()}


#: What a checkpoint fixes about the env it is evaluated in: what the agent perceives and the rules.
CHECKPOINT_ENV_KEYS = ENV_WORLD_KEYS


def checkpoint_env_config(
    ckpt: Dict[str, Any], dataset: Optional[Dict[str, Any]] = None, extra_sensors: Sequence[str] = ()
) -> Dict[str, Any]:
    """The env config of a checkpoint's training run, for evaluating it: its scene, camera,
    sensors (plus ``extra_sensors``), navigation, task, oracle and metrics, and episodes like its
    training ones (k, distances) with the ``dataset`` keys (split, num_episodes, ...) replaced."""
    train_cfg = ckpt["config"]
    env_cfg = {k: train_cfg[k] for k in CHECKPOINT_ENV_KEYS if k in train_cfg}
    env_cfg["sensors"] = dict(env_cfg.get("sensors") or {})
    for key in extra_sensors:
        env_cfg["sensors"].setdefault(key, {"name": key})
    env_cfg["dataset"] = dict(train_cfg["dataset"], **(dataset or {}))
    return env_cfg


def _tensor_shape(t: Any) -> str:
    return "x".join(str(s) for s in t.shape) if torch.is_tensor(t) else type(t).__name__


def state_dict_mismatch(have: Dict[str, Any], want: Dict[str, Any]) -> Optional[str]:
    """The first difference between two state dicts, in words; ``None`` when they fit."""
    missing = [k for k in want if k not in have]
    extra = [k for k in have if k not in want]
    if missing or extra:
        return f"tensors {', '.join(missing[:3]) or '-'} missing there, {', '.join(extra[:3]) or '-'} not in this run"
    for k, v in want.items():
        if torch.is_tensor(v) and torch.is_tensor(have[k]) and have[k].shape != v.shape:
            return f"{k} is {_tensor_shape(have[k])} there, {_tensor_shape(v)} here"
    return None


def load_policy(ckpt: Dict[str, Any], env, device: torch.device, precision: str = "auto"):
    """The checkpoint's learned agent for ``env`` (its observation spaces and camera, built from
    ``checkpoint_env_config``), weights loaded, in eval mode, its conv encoders in ``precision``
    (``auto|fp32|bf16``, ``multion.core.precision``)."""
    policy = build_agent(ckpt["config"]["agent"], env.single_observation_space, env.camera).to(device)
    bad = state_dict_mismatch(ckpt["model"], policy.state_dict())
    if bad:
        src = ckpt.get("loaded_from", "the checkpoint")
        raise ValueError(
            f"checkpoint {src}: its {ckpt['agent_name']} weights do not fit the agent its own config builds "
            f"({bad}); the file was edited or written by another version of the agent"
        )
    policy.load_state_dict(ckpt["model"])
    apply_precision(policy, precision, device, f"agent {ckpt['agent_name']!r}")
    return policy.eval()


def load_aux_heads(ckpt: Dict[str, Any], feature_size: int, device: torch.device) -> torch.nn.ModuleDict:
    """The checkpoint's auxiliary losses (its ``loss.aux`` config, its ``aux`` weights), by their
    key, in eval mode on ``device``; empty for a run trained without them."""
    heads = torch.nn.ModuleDict()
    for key, aux_cfg in ((ckpt["config"].get("loss") or {}).get("aux") or {}).items():
        name = aux_cfg.get("name", key)
        heads[key] = AUX_LOSSES.get(name)(AUX_LOSSES.make_config(name, aux_cfg), feature_size)
    heads.load_state_dict(ckpt["aux"])
    return heads.to(device).eval()


#: Keys every multion checkpoint holds (``Trainer.state_dict``), with the type each must have.
CHECKPOINT_KEYS = {
    "config": dict,
    "agent_name": str,
    "model": dict,
    "aux": dict,
    "optimizer": dict,
    "update": int,
    "env_steps": int,
    "rng": dict,
    "env": dict,
    "storage": dict,
    "windows": dict,
}


def checkpoint_safe_globals() -> List[Any]:
    """The only non-torch types a checkpoint may hold: numpy arrays, their dtypes and scalars (the
    numpy RNG state, the envs' state, the reward window).  Python's ``random`` state is a tuple of
    ints and the rest are tensors, dicts, lists and plain values, which ``weights_only`` loads."""
    try:
        # lazy: a name that depends on numpy's version (numpy._core from numpy 2, numpy.core before)
        from numpy._core import multiarray
    except ImportError:  # pragma: no cover - numpy < 2
        from numpy.core import multiarray  # type: ignore[no-redef]
    types: List[Any] = [np.ndarray, np.dtype, multiarray._reconstruct, multiarray.scalar]
    for name in (
        "bool",
        "int8",
        "int16",
        "int32",
        "int64",
        "uint8",
        "uint16",
        "uint32",
        "uint64",
        "float16",
        "float32",
        "float64",
        "complex64",
        "complex128",
    ):
        types.append(type(np.dtype(name)))
    return types


def _refused_globals(path: str) -> List[str]:
    """The types (``module.name``) a checkpoint file names beyond ``checkpoint_safe_globals``,
    read without unpickling anything."""
    allowed = {f"{t.__module__}.{t.__qualname__}" for t in checkpoint_safe_globals()}
    allowed |= {"numpy.core.multiarray._reconstruct", "numpy.core.multiarray.scalar"}
    try:
        held = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:  # noqa: BLE001 - an unreadable file: the caller names the error
        return []
    return sorted(set(held) - allowed)


def prune_checkpoints(folder: str, keep: Optional[int]) -> None:
    """``keep_checkpoints=N``: remove all but the newest N periodic ``ckpt_*.pt`` files of ``folder``
    (``latest.pt`` and named checkpoints stay; None keeps all)."""
    if not keep:
        return
    found = sorted((int(m.group(1)), f) for f in os.listdir(folder) if (m := re.fullmatch(r"ckpt_(\d+)\.pt", f)))
    for _, f in found[: max(0, len(found) - int(keep))]:
        try:
            os.remove(os.path.join(folder, f))
        except OSError:
            pass


def check_resumable(ckpt: Dict[str, Any], path: str) -> None:
    """Refuse to resume from a weights file (fp16 weights and config only), naming ``init_from=``."""
    if ckpt.get("weights_only"):
        raise ValueError(
            f"checkpoint {path} is a weights file (no optimizer, step count or envs): it cannot be "
            f"resumed; start from it with init_from={path}"
        )


#: Most bytes a checkpoint's pickle (``data.pkl``: everything but the tensors' data) may hold.  A
#: multion checkpoint's is under 100 KB (config, RNG and env states); millions of small objects
#: would take GBs of memory to unpickle.
MAX_CHECKPOINT_PICKLE_BYTES = 16 * 2**20


def _check_expansion(path: str) -> None:
    """Refuse, before unpickling, a checkpoint whose pickle exceeds ``MAX_CHECKPOINT_PICKLE_BYTES``
    or whose members (tensors included) expand to more than the memory available."""
    # lazy: looked up per call: tests patch multion.core.memory.available_memory
    from multion.core.memory import available_memory, format_bytes

    if not zipfile.is_zipfile(path):
        return  # torch names what it cannot read
    with zipfile.ZipFile(path) as z:
        members = z.infolist()
    pickle_bytes = sum(m.file_size for m in members if m.filename.endswith(".pkl"))
    if pickle_bytes > MAX_CHECKPOINT_PICKLE_BYTES:
        raise ValueError(
            f"checkpoint {path} is refused: its pickle holds {format_bytes(pickle_bytes)}, more than the "
            f"{format_bytes(MAX_CHECKPOINT_PICKLE_BYTES)} a multion checkpoint's may (its config and states take "
            "under 100 KB); nothing in it was loaded"
        )
    total, have = sum(m.file_size for m in members), available_memory("cpu")
    if have is not None and total > have:
        raise ValueError(
            f"checkpoint {path} expands to {format_bytes(total)}, more than the {format_bytes(have)} of memory "
            "available; nothing in it was loaded"
        )


def count_problems(ckpt: Dict[str, Any]) -> List[str]:
    """What does not add up among a checkpoint's counts: its update and env steps against the env
    steps per update (``steps_per_update`` since ``step_base``), those against its config's
    ``ppo.num_steps`` x ``num_envs`` x ranks, its agent against its config's, and its ranks'
    states against ``world_size``.
    Checkpoints written before ``step_base`` existed are checked for what they hold."""
    out: List[str] = []
    update, steps = ckpt["update"], ckpt["env_steps"]
    if update < 0 or steps < 0:
        out.append(f"negative counts (update {update}, env_steps {steps})")
    world = ckpt.get("world_size", 1)
    others = ckpt.get("other_ranks", [])
    if isinstance(world, int) and isinstance(others, list) and len(others) != world - 1:
        out.append(f"world_size {world} but the states of {len(others) + 1} rank(s)")
    cfg, envs = ckpt["config"], ckpt.get("num_envs")
    named = (cfg.get("agent") or {}).get("name")
    if named is not None and named != ckpt["agent_name"]:
        out.append(f"agent_name {ckpt['agent_name']!r} but its config's agent.name={named!r}")
    if isinstance(envs, int) and isinstance(cfg.get("num_envs"), int) and cfg["num_envs"] != envs:
        out.append(f"num_envs {envs} but its config's num_envs={cfg['num_envs']}")
    per, base = ckpt.get("steps_per_update"), ckpt.get("step_base")
    if per is None or base is None:
        return out
    num_steps = (cfg.get("ppo") or {}).get("num_steps")
    if isinstance(num_steps, int) and isinstance(envs, int) and isinstance(world, int):
        want = num_steps * envs * world
        if per != want:
            out.append(
                f"steps_per_update {per} but its config's ppo.num_steps={num_steps} x num_envs={envs} x "
                f"{world} rank(s) = {want}"
            )
    if not (isinstance(base, list) and len(base) == 2 and all(isinstance(b, int) for b in base)):
        out.append(f"step_base {base!r} is not [update, env steps]")
    elif not 0 <= base[0] <= update or steps != base[1] + (update - base[0]) * per:
        out.append(
            f"env_steps {steps} but update {update} gives {base[1] + (update - base[0]) * per} "
            f"({per} env steps per update since update {base[0]} at {base[1]} env steps)"
        )
    return out


def check_counts(ckpt: Dict[str, Any], path: str) -> None:
    """Refuse a checkpoint whose counts disagree with each other (``count_problems``)."""
    problems = count_problems(ckpt)
    if problems:
        raise ValueError(
            f"checkpoint {path} is inconsistent: {'; '.join(problems)}. It was edited or damaged; "
            "resume from another checkpoint of the run"
        )


def load_checkpoint_file(path: str) -> Dict[str, Any]:
    """Read a multion checkpoint or weights file (``path``, or ``pretrained:<name>``), with a clear
    error for a missing, corrupt, foreign or unsafe file.

    Loaded with ``weights_only=True``: nothing in the file runs.  Besides tensors and plain
    values only the types of ``checkpoint_safe_globals`` are accepted; a file that names any
    other type (a pickle that would build an object or call a function) is refused, naming it.
    The format tag, the checksums of its tensors (``multion.train.integrity``: bytes changed in place
    are refused, naming the tensor) and the keys of ``CHECKPOINT_KEYS`` are checked before anything
    is used, its counts must agree with each other (``count_problems``) and the weights must be
    finite.
    """
    path = resolve_weights_path(path)  # pretrained:<name>: the package's file
    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint {os.path.abspath(path)} does not exist")
    _check_expansion(path)
    try:
        with torch.serialization.safe_globals(checkpoint_safe_globals()):
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        refused = _refused_globals(path) or re.findall(r"GLOBAL ([\w.]+)", str(e))
        if refused or "weights only" in str(e).lower():
            detail = re.search(r"WeightsUnpickler error: \s*(.+)", str(e))
            what = (
                ", ".join(refused)
                if refused
                else f"a pickle the safe loader cannot read ({detail.group(1).strip() if detail else 'unsupported'})"
            )
            raise ValueError(
                f"checkpoint {path} is refused: it holds {what}, which a multion checkpoint never "
                "holds (only tensors, numpy arrays and plain values); nothing in it was run"
            ) from None
        raise ValueError(f"checkpoint {path} is corrupt or not a torch file (UnpicklingError: {e})") from None
    except Exception as e:  # noqa: BLE001 - torch raises many kinds for a broken file
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise ValueError(f"checkpoint {path} is corrupt or not a torch file ({type(e).__name__}: {first})") from None

    fmt = ckpt.get("format") if isinstance(ckpt, dict) else None
    if fmt not in (CHECKPOINT_FORMAT, WEIGHTS_FORMAT):
        raise ValueError(
            f"{path} is not a multion checkpoint (expected format {CHECKPOINT_FORMAT!r}, "
            f"or {WEIGHTS_FORMAT!r} for a weights file)"
        )
    check_seal(ckpt, path)  # bytes changed in place: refused before anything is used
    keys = CHECKPOINT_KEYS if fmt == CHECKPOINT_FORMAT else WEIGHTS_KEYS
    missing = sorted(k for k in keys if k not in ckpt)
    wrong = sorted(k for k, t in keys.items() if k in ckpt and not isinstance(ckpt[k], t))
    if missing or wrong:
        raise ValueError(
            f"checkpoint {path} is incomplete or damaged: "
            + "; ".join(
                ([f"missing key(s) {', '.join(missing)}"] if missing else [])
                + ([f"wrong type of {', '.join(wrong)}"] if wrong else [])
            )
        )
    if not isinstance(ckpt["config"].get("agent"), dict):
        raise ValueError(f"checkpoint {path} is damaged: its config has no agent")
    if fmt == CHECKPOINT_FORMAT:
        check_counts(ckpt, path)
    check_finite(ckpt, path)
    ckpt["loaded_from"] = path  # for errors further on that name the file
    return ckpt if fmt == CHECKPOINT_FORMAT else from_weights_file(ckpt)


# -- one run per checkpoint folder ------------------------------------------------------------------
LOCK_FILE = ".multion.lock"
"""In a run's checkpoint folder while the run lives: ``<pid> <host>``."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def checkpoint_lock_holder(folder: str) -> Optional[tuple]:
    """``(pid, host)`` of a live run that holds ``folder``'s lock; ``None``: free, or the lock of a
    process that died (stale: the next run takes it over), or this process's own."""
    try:
        with open(os.path.join(folder, LOCK_FILE), encoding="utf-8") as f:
            words = f.read().split()
        pid, host = int(words[0]), (words[1] if len(words) > 1 else "")
    except (OSError, ValueError, IndexError):
        return None
    here = socket.gethostname()
    if host and host != here:
        return pid, host  # another machine's process: cannot tell whether it lives
    if pid == os.getpid() or not _pid_alive(pid):
        return None
    return pid, host or here


def check_checkpoint_dir(folder: str) -> None:
    """Refuse a checkpoint folder held by a live run, or one that cannot be written."""
    holder = checkpoint_lock_holder(folder)
    if holder is not None:
        raise RuntimeError(
            f"checkpoint_dir={folder} is in use by another run (pid {holder[0]} on {holder[1]}; lock "
            f"{os.path.join(folder, LOCK_FILE)}): two runs in one folder overwrite each other's checkpoints. "
            "Give another checkpoint_dir, or stop that run (the lock of a run that died is taken over)"
        )
    probe = os.path.abspath(folder)
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise ValueError(f"checkpoint_dir={folder}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"checkpoint_dir={folder} is not writable (no write permission on {probe})")


def acquire_checkpoint_lock(folder: str) -> str:
    """Lock ``folder`` for this process (``check_checkpoint_dir`` first); the lock file's path."""
    check_checkpoint_dir(folder)
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, LOCK_FILE)
    text = f"{os.getpid()} {socket.gethostname()}\n"
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        return path
    except FileExistsError:
        pass
    check_checkpoint_dir(folder)  # still held by a live run: refused; else stale, taken over
    tmp = f"{path}.{os.getpid()}.{uuid.uuid4().hex[:8]}"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)
    with open(path, encoding="utf-8") as f:
        if f.read() != text:  # another run took it over at the same moment
            check_checkpoint_dir(folder)
    return path


def release_checkpoint_lock(path: Optional[str]) -> None:
    """Remove this process's lock file (one that another process took over stays)."""
    if not path:
        return
    try:
        with open(path, encoding="utf-8") as f:
            mine = f.read().split()[:1] == [str(os.getpid())]
        if mine:
            os.remove(path)
    except (OSError, IndexError):
        pass


# -- stops (SIGTERM, Ctrl-C) of a one-process run ---------------------------------------------------

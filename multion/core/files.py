"""Writing files whole or not at all, and saying so in one line when the disk is full."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import uuid
from contextlib import contextmanager
from typing import Any, Iterator

from multion.core.memory import format_bytes


class DiskFullError(OSError):
    """A file could not be written for want of space; nothing half-written was left behind."""

    def __str__(self) -> str:
        return str(self.strerror)  # the message alone, without "[Errno 28]"


def is_disk_full(e: BaseException) -> bool:
    """Whether ``e`` is a write that failed for want of space: ``ENOSPC`` / ``EDQUOT``, torch's
    zip writer reporting a failed write (it raises a ``RuntimeError`` without the errno), or sqlite's
    "database or disk is full" (an mlflow store; any exception class that carries sqlite's text)."""
    if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(e)
    if "database or disk is full" in text:
        return True
    return isinstance(e, RuntimeError) and ("file write failed" in text or "No space left" in text)


def free_space(path: str) -> str:
    """Free space of the file system holding ``path`` (its nearest existing folder), as text."""
    folder = os.path.dirname(os.path.abspath(path))
    while folder and not os.path.isdir(folder):
        folder = os.path.dirname(folder)
    try:
        return f"{format_bytes(shutil.disk_usage(folder).free)} free"
    except OSError:
        return "free space unknown"


@contextmanager
def atomic_path(path: str, what: str = "file") -> Iterator[str]:
    """Yield a unique temporary path beside ``path`` to write; on success it replaces ``path``
    (atomically), on any failure it is removed, and a full disk becomes a ``DiskFullError`` that
    names ``what``, ``path`` and the free space (the previous ``path``, if any, is untouched)."""
    tmp = f"{path}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"  # no two writers share a temporary file
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as e:
        if os.path.exists(tmp):
            os.remove(tmp)
        if is_disk_full(e):
            raise DiskFullError(
                errno.ENOSPC,
                f"could not write the {what} {path}: no space left on its disk ({free_space(path)}); "
                "nothing half-written was left",
            ) from None
        raise


def parse_json(text: str, path: str, what: str = "JSON file") -> Any:
    """``json.loads(text)``, any failure a ``ValueError`` naming ``path``: bad syntax, an integer
    longer than Python converts (4300 digits), or nesting deeper than the parser's recursion."""
    try:
        return json.loads(text)
    except RecursionError:
        raise ValueError(
            f"{what} {path} is refused: it nests lists or objects deeper than a JSON reader follows; "
            "no multion file nests more than a few levels"
        ) from None
    except ValueError as e:  # JSONDecodeError, an over-long integer
        raise ValueError(f"{what} {path} is not valid JSON: {e}") from None


def load_json(path: str, what: str = "JSON file") -> Any:
    """The JSON value in ``path``; a file that cannot be read or parsed raises ``ValueError``
    naming it (``what``: its name for people)."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except UnicodeDecodeError as e:
        raise ValueError(f"{what} {path} is not UTF-8 text: {e}") from None
    except OSError as e:
        raise ValueError(f"{what} {path} cannot be read: {e.strerror or e}") from None
    return parse_json(text, path, what)


def read_format_json(path: str, fmt: str, what: str) -> dict:
    """The JSON object in ``path`` whose ``format`` is ``fmt`` (a file format of multion's, such as
    a job record's); a file that cannot be read, or that is not one (``what``: its name for people,
    "multion job record"), raises ``ValueError`` naming the file and what is wrong."""
    data = load_json(path, what)
    if not isinstance(data, dict) or data.get("format") != fmt:
        raise ValueError(f"{path} is not a {what} (expected format {fmt!r})")
    return data


def sha256_of(path: str) -> str:
    """The sha256 of a file's bytes, hex (the identity of a weights file or a checkpoint)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()

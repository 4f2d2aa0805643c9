"""Where and how each committed record ran, as a markdown table: the provenance appendix of
``docs/results.md``, rendered from the records themselves so that it cannot drift from them.

One row per record of a folder (job records, lesion records, probe records: each carries its
``commit``, ``machine`` and ``wall_s``): the job, the commit, the CPU model, the CPU flags that
change what the networks compute (``multion.core.machine.NUMERIC_CPU_FLAGS``), the precision the
networks computed in, the threads, the wall time and, for a resumed job, the env step it resumed
from.  A fact the record does not hold is written ``unknown``; nothing is guessed.

Where a job record has ``parts`` (each stretch of its run, written by the job itself since the
records keep them), the CPU, flags, precision, threads and wall time are its parts'; an older
record falls back to its ``machine`` block and its config's ``threads`` (the machine block of a
record rebuilt afterwards describes the process that rebuilt it, so its ``torch_threads`` is not
the job's).

A page carries the appendix between two markers; the first names the folders, relative to the
repository root::

    <!-- provenance:begin docs/results/table2_2on docs/results/table2_3on -->
    ...generated...
    <!-- provenance:end -->

``python -m multion.experiments.provenance --write docs/results.md`` renders it again in place;
``python -m multion.experiments.provenance <folders...>`` prints the tables.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from typing import Any, Dict, List, Optional, Sequence, Tuple

from multion.core.files import load_json

UNKNOWN = "unknown"
NOT_RESUMED = "—"
BEGIN = "<!-- provenance:begin"
END = "<!-- provenance:end -->"
COLUMNS = ("job", "commit", "CPU", "CPU flags", "precision", "threads", "wall", "resumed from step", "starts from")
LEGEND = (
    "`unknown`: the record does not hold that fact. CPU flags: those of "
    "`multion.core.machine.NUMERIC_CPU_FLAGS` the CPU has (`none`: it has none of them). Threads: "
    "the job's own (its parts', else its config's `threads`; an evaluation's: its process's). Wall: "
    "each part of a resumed job where the record lists its parts; `(last part)`: a resumed job whose "
    "record holds only the time of the process that finished it. Resumed from step: `—` where the "
    "job was not resumed. Starts from: the weights a chain's later stage started from (`init_from`), "
    "named by their record, whose own row (in that grid's table) says where the earlier stage ran; "
    "`—`: from scratch."
)


def _formats() -> Tuple[str, ...]:
    # lazy: these modules import torch; the provenance check stays light
    from multion.experiments.lesion_study import LESION_FORMAT
    from multion.experiments.probe import PROBE_FORMAT
    from multion.experiments.records import RECORD_FORMAT

    return RECORD_FORMAT, LESION_FORMAT, PROBE_FORMAT


def read_folder(folder: str) -> List[Tuple[str, Dict[str, Any]]]:
    """``(file path, record)`` of every record in ``folder`` (job, lesion or probe records; other
    JSON there, such as a table's, is left out), sorted by file name.  A folder without one is a
    ``ValueError`` naming it."""
    if not os.path.isdir(folder):
        raise ValueError(f"{folder}: no such folder of records")
    formats = _formats()
    out = []
    for name in sorted(os.listdir(folder)):
        if name.endswith(".json"):
            path = os.path.join(folder, name)
            data = load_json(path, "JSON file")
            if isinstance(data, dict) and data.get("format") in formats:
                out.append((path, data))
    if not out:
        raise ValueError(f"{folder}: the folder holds no record (job, lesion or probe)")
    return out


def _join(values: Sequence[Any]) -> str:
    """The distinct values in order of first appearance, joined with `` + ``."""
    seen: List[str] = []
    for v in values:
        if str(v) not in seen:
            seen.append(str(v))
    return " + ".join(seen)


def _flags(flags: Any) -> str:
    if flags is None:
        return UNKNOWN
    return ", ".join(str(f) for f in flags) or "none"


def _minutes(seconds: Any) -> str:
    return f"{float(seconds) / 60:.0f}"


def _resumed_from(rec: Dict[str, Any], parts: List[Dict[str, Any]]) -> str:
    """The env steps a job resumed from: each part's first step that is not a stage's start."""
    config = rec.get("config") or {}
    if parts:
        starts, step = set(), 0
        for stage in rec.get("stages") or []:  # a chain's stages: a part starting there is no resume
            step += int(stage.get("env_steps") or 0)
            starts.add(step)
        steps = [int(p["from_step"]) for p in parts[1:] if isinstance(p.get("from_step"), int)]
        resumed = [s for s in steps if s not in starts]
        if resumed:
            return ", ".join(str(s) for s in resumed)
        return NOT_RESUMED if len(steps) == len(parts) - 1 else UNKNOWN
    return UNKNOWN if config.get("resume") else NOT_RESUMED


def provenance_row(rec: Dict[str, Any]) -> Dict[str, str]:
    """A record's provenance as ``{column: text}`` (``COLUMNS``), ``unknown`` where it says nothing."""
    machine = rec.get("machine") or {}
    settings = rec.get("settings") or {}  # a lesion's or a probe's evaluation settings
    config = rec.get("config") or {}
    parts = [p for p in rec.get("parts") or [] if isinstance(p, dict)]
    is_job = "config" in rec
    job = str(rec.get("job") or UNKNOWN)
    if rec.get("lesion"):
        job = f"{job} / {rec['lesion']}"

    def from_parts(key: str) -> Optional[str]:
        vals = [p[key] for p in parts if p.get(key) is not None]
        return _join(vals) if parts and len(vals) == len(parts) else None

    flag_parts = [p.get("cpu_flags") for p in parts]
    if parts and all(f is not None for f in flag_parts):
        flags = _join([_flags(f) for f in flag_parts])
    else:
        flags = _flags(machine.get("cpu_flags"))
    threads = from_parts("threads")
    if threads is None:
        job_threads = config.get("threads") if is_job else machine.get("torch_threads")
        threads = str(job_threads) if isinstance(job_threads, int) and job_threads > 0 else UNKNOWN
    walls = [p.get("wall_s") for p in parts]
    if parts and all(isinstance(w, (int, float)) for w in walls):
        wall = " + ".join(_minutes(w) for w in walls) + " min"
    elif isinstance(rec.get("wall_s"), (int, float)):
        wall = f"{_minutes(rec['wall_s'])} min" + (" (last part)" if config.get("resume") else "")
    else:
        wall = UNKNOWN
    return {
        "job": job,
        "commit": str(rec.get("commit") or UNKNOWN)[:7],
        "CPU": from_parts("cpu") or str(machine.get("cpu") or UNKNOWN),
        "CPU flags": flags,
        "precision": from_parts("precision") or str(machine.get("precision") or settings.get("precision") or UNKNOWN),
        "threads": threads,
        "wall": wall,
        "resumed from step": _resumed_from(rec, parts) if is_job else NOT_RESUMED,
        "starts from": _starts_from(config.get("init_from")) if is_job else NOT_RESUMED,
    }


def _starts_from(init_from: Any) -> str:
    """``init_from`` as ``<grid>/<job>`` for a record's weights file, the value itself otherwise."""
    if not init_from:
        return NOT_RESUMED
    text = str(init_from).replace("\\", "/")
    if text.endswith(".weights.pt"):
        parts = text[: -len(".weights.pt")].split("/")
        return "/".join(parts[-2:])
    return text


def render_folder(folder: str, name: Optional[str] = None, link_from: Optional[str] = None) -> str:
    """The markdown table of ``folder``'s records under a heading naming the folder (as ``name``
    when given); with ``link_from`` (the folder of the page that shows it), each job links to its
    record."""
    rows = []
    for path, rec in read_folder(folder):
        row = provenance_row(rec)
        if link_from is not None:
            row["job"] = f"[{row['job']}]({os.path.relpath(path, link_from).replace(os.sep, '/')})"
        rows.append(row)
    name = (name or folder).rstrip("/").replace(os.sep, "/")
    lines = [f"### `{name}`", "", "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(r[c] for c in COLUMNS) + " |" for r in rows]
    return "\n".join(lines)


def render_appendix(folders: Sequence[str], root: str = ".", page_dir: Optional[str] = None) -> str:
    """The appendix: the legend, then one table per folder (``folders`` relative to ``root``;
    links relative to ``page_dir``, a folder relative to ``root``, when given)."""
    link_from = os.path.join(root, page_dir) if page_dir is not None else None
    blocks = [LEGEND]
    blocks += [render_folder(os.path.join(root, folder), folder, link_from) for folder in folders]
    return "\n\n".join(blocks)


_BLOCK = re.compile(re.escape(BEGIN) + r"([^>]*?)-->\n(.*?)" + re.escape(END), re.S)


def page_block(text: str) -> Tuple[List[str], str]:
    """``(folders, generated text)`` of the provenance block of a page's ``text``; a page without
    exactly one block is a ``ValueError``."""
    found = _BLOCK.findall(text)
    if len(found) != 1:
        raise ValueError(f"expected one '{BEGIN} <folders> -->' ... '{END}' block, found {len(found)}")
    folders, body = found[0]
    return folders.split(), body.rstrip("\n")


def render_page(page: str, root: str = ".") -> Tuple[str, str]:
    """``(the page's text, its text with the provenance block rendered again)``; ``page`` relative
    to ``root``."""
    with open(os.path.join(root, page), encoding="utf-8") as f:
        text = f.read()
    folders, _ = page_block(text)
    body = render_appendix(folders, root, os.path.dirname(page))
    new = _BLOCK.sub(lambda m: f"{BEGIN} {' '.join(folders)} -->\n{body}\n{END}", text, count=1)
    return text, new


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m multion.experiments.provenance",
        description="Render the provenance of folders of records as markdown tables.",
    )
    parser.add_argument("folders", nargs="*", help="folders of records (job, lesion or probe records)")
    parser.add_argument("--write", metavar="PAGE", help="render the page's provenance block again, in place")
    parser.add_argument("--check", metavar="PAGE", help="exit 1 when the page's provenance block is stale")
    args = parser.parse_args(argv)
    try:
        if args.write or args.check:
            page = args.write or args.check
            old, new = render_page(page)
            if args.check:
                print(f"{page}: the provenance block is {'up to date' if old == new else 'stale'}")
                return 0 if old == new else 1
            if old != new:
                with open(page, "w", encoding="utf-8") as f:
                    f.write(new)
            print(f"{page}: provenance block {'rewritten' if old != new else 'already up to date'}")
            return 0
        if not args.folders:
            parser.error("name folders of records, or --write / --check a page")
        print(render_appendix(args.folders))
        return 0
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""``python -m multion.train.tracking replay FILE [FILE ...] [--uri URI] [--artifact-root DIR]``:
upload pending files (``multion.train.tracking.pending.replay_pending``)."""

from __future__ import annotations

import argparse
import sys
from typing import Optional, Sequence

from multion.train.tracking.pending import replay_pending


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m multion.train.tracking",
        description="Upload pending files: the logging calls a run kept while its mlflow server was unreachable.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    rp = sub.add_parser("replay", help="send a pending file's calls to its run")
    rp.add_argument("files", nargs="+", help="mlflow_pending_<run id>.jsonl files")
    rp.add_argument("--uri", default=None, help="tracking URI to send them to (default: the one in the file)")
    rp.add_argument(
        "--artifact-root",
        default=None,
        help="a folder artifacts may be uploaded from besides the file's own (the run's checkpoint folder)",
    )
    args = parser.parse_args(argv)
    for name in args.files:
        try:
            res = replay_pending(name, uri=args.uri, artifact_root=args.artifact_root)
        except (OSError, ValueError, RuntimeError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        print(
            f"uploaded {res['calls']} calls ({res['metrics']} metric values) of run {res['run_id']} to "
            f"{res['uri']}; the file is now {name}.uploaded"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

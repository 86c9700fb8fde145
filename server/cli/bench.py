"""``navtiles bench NAME``: run a benchmark script of bench/."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def cmd_bench(args: argparse.Namespace) -> int:
    script = REPO / "bench" / f"{args.name}.py"
    if not script.is_file():
        names = sorted(p.stem for p in (REPO / "bench").glob("*.py") if not p.stem.startswith("_"))
        print(f"no benchmark {args.name!r}; choose one of: {', '.join(names) or '(none found)'}", file=sys.stderr)
        return 2
    cmd = [sys.executable, str(script)] + (["--json"] if args.json else []) + args.rest
    return subprocess.call(cmd, cwd=REPO)


def add_parsers(sub) -> None:
    be = sub.add_parser("bench", help="run a benchmark of bench/ and print its JSON")
    be.add_argument("name")
    be.add_argument("--json", action="store_true")
    be.add_argument("rest", nargs=argparse.REMAINDER)
    be.set_defaults(func=cmd_bench)

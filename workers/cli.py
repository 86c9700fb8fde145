"""Running a ``navtiles`` command line: the one place that turns a :class:`NavtilesError` into its
message and exit status 2, for the commands of server/cli/ and of workers/ alike."""

from __future__ import annotations

import argparse
import sys

from schemas.errors import NavtilesError


def run(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse ``argv`` (None: ``sys.argv[1:]``) and call the chosen subcommand's ``func``; returns its exit
    code, or 2 after printing ``navtiles: CODE: MESSAGE`` on stderr when it raises a NavtilesError."""
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except NavtilesError as exc:
        print(f"navtiles: {exc.code}: {exc.message}", file=sys.stderr)
        return 2

"""The ``navtiles`` command: serve, worker, build, update, demo-city, export, keys, bench."""

from __future__ import annotations

import argparse

from server.cli import bench, build, export, inspect, keys, report, serve, update
from server.version import VERSION
from workers.cli import run


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="navtiles", description=__doc__)
    p.add_argument("--version", action="version", version=f"navtiles {VERSION}")
    sub = p.add_subparsers(dest="command", required=True)
    serve.add_parsers(sub)
    build.add_parsers(sub)
    export.add_parsers(sub)
    keys.add_parsers(sub)
    from workers.acoustic.cli import add_parser as add_acoustic_parser

    add_acoustic_parser(sub)
    inspect.add_parsers(sub)
    report.add_parsers(sub)
    bench.add_parsers(sub)
    update.add_parsers(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    return run(parser(), argv)


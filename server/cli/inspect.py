"""``navtiles inspect``: a built map's layers in the viser inspector of :mod:`server.cli.inspector`
(imported when the command runs: viser is slow to import)."""

from __future__ import annotations

import argparse
from pathlib import Path

from server.cli.base import settings_from


def cmd_inspect(args: argparse.Namespace) -> int:
    from server.cli.inspector import resolve_map_dir, serve

    map_dir = resolve_map_dir(args.map, settings_from(args).maps_dir)
    return serve(map_dir, args.host, args.port, announce=lambda line: print(line, flush=True))


def add_parsers(sub) -> None:
    i = sub.add_parser("inspect", help="show a built map's cloud, meshes, cells, PVS and LOD in a viser scene")
    i.add_argument("map", metavar="MAP_OR_BUILD_DIR", help="a `navtiles build --out` directory, or a map id")
    i.add_argument("--data-dir", type=Path, help="where map ids are looked up (maps live in DATA_DIR/maps/ID)")
    i.add_argument("--host", default="127.0.0.1")
    i.add_argument("--port", type=int, default=8080, help="0: any free port")
    i.set_defaults(func=cmd_inspect)

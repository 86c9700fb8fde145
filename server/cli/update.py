"""``navtiles update MAP_DIR SCAN_FILE``: a re-survey of part of a built map becomes its next version
(workers/mapupdate/build.py), without a server."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from server.cli.base import Bar


def cmd_update(args: argparse.Namespace) -> int:
    from workers.ingest import Limits, given_crs
    from workers.io import read_point_cloud
    from workers.mapupdate.build import BuildParams, update_map, versions
    from workers.mapupdate.scan import scan_to_local

    given_crs(args.crs, args.units)  # a bad CRS fails before the file is read
    map_dir = Path(args.map_dir)
    base = args.base or versions(map_dir)[-1]
    version = versions(map_dir)[-1] + 1
    bar = Bar("read", enabled=not args.json)
    cloud = read_point_cloud(Path(args.scan), max_points=Limits().max_points, progress=bar.fraction("read"))
    xyz, rgb = scan_to_local(cloud, map_dir, args.units, args.crs)
    report = update_map(map_dir, base, version, xyz, rgb, BuildParams(processes=args.processes), bar)
    bar.close()
    print(json.dumps(report) if args.json else json.dumps(report, indent=1))
    return 0


def add_parsers(sub) -> None:
    u = sub.add_parser("update", help="build the next version of a built map from a re-survey of part of it")
    u.add_argument("map_dir")
    u.add_argument("scan")
    u.add_argument("--units", choices=["m", "ft", "us-ft"])
    u.add_argument("--crs", help="the scan's projected CRS, for files that carry none (a georeferenced map "
                                 "reprojects a scan in another CRS into its own)")
    u.add_argument("--base", type=int, help="the version to update (default: the latest)")
    u.add_argument("--processes", type=int, default=2, help="worker processes of the PVS and content stages")
    u.add_argument("--json", action="store_true", help="print the change report as one line of JSON")
    u.set_defaults(func=cmd_update)

"""``navtiles build`` (a map's artefacts from a point cloud file, without a server) and ``navtiles
demo-city`` (the procedural training village)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from schemas.cells import LOD_LEVELS
from server.cli.base import Bar


def cmd_build(args: argparse.Namespace) -> int:
    from workers.ingest import Limits, given_crs, prepare_cloud
    from workers.io import detect_format, read_point_cloud
    from workers.pipeline import BuildParams, build_map, build_nav_stage, save_cloud
    from workers.tiled.ingest import ingest_las

    given_crs(args.crs, args.units)  # a bad CRS fails before the file is read
    out = Path(args.out)
    t0 = time.perf_counter()
    bar = Bar("read", enabled=not args.json)
    if detect_format(Path(args.input).name) in ("las", "laz"):  # chunk by chunk: the same cloud, bit for bit
        local, _meta = ingest_las(Path(args.input), out, args.units, crs=args.crs, progress=bar.fraction("read"))
    else:
        cloud = read_point_cloud(Path(args.input), max_points=Limits().max_points, progress=bar.fraction("read"))
        local = prepare_cloud(cloud, args.units, crs=args.crs)
        save_cloud(local, out)
    t_read = time.perf_counter() - t0
    params = BuildParams(sigma_m=args.sigma, processes=args.processes, tiled=True if args.tiled else None)
    result = build_map(out, bar, params)
    nav = None if args.no_cells else build_nav_stage(out, bar, params)
    bar.close()
    elapsed = time.perf_counter() - t0
    report: dict[str, Any] = {
        "input": str(args.input), "out": str(out), "points": result.points, "dropped_points": local.dropped,
        "units": local.units, "origin": list(local.origin),
        "crs": None if local.georef is None else local.georef.crs,
        "origin_wgs84": None if local.georef is None else list(local.georef.origin_wgs84()),
        "planes": result.planes,
        "points_on_planes": result.points_on_planes, "tiles": result.tiles,
        "tileset_bytes": result.tileset_bytes, "timings_s": result.timings, "faces": result.faces,
        "storage": result.storage, "cells": None if nav is None else nav["cells"], "nav": nav,
        "read_s": round(t_read, 3), "total_s": round(elapsed, 3),
        "points_per_s": round(result.points / elapsed),
        "tileset": str(out / "tiles" / "tileset.json"),
    }
    if args.json:
        print(json.dumps(report))
        return 0
    storage = report.pop("storage")
    for k, v in report.items():
        print(f"{k:>16}: {v}")
    if args.report:
        print(storage_table(storage))
    return 0


def storage_table(storage: dict) -> str:
    """The storage report as a table: the cloud against each LOD's meshes (the dissertation's Table 5.1)."""
    rows = [("", "points/vertices", "faces", "bytes", "gzip bytes", "reduction", "max Hausdorff m"),
            ("cloud", storage["cloud"]["points"], "", storage["cloud"]["bytes"], "", "", "")]
    for lod in LOD_LEVELS:
        x = storage["lods"][lod]
        rows.append((lod, x["vertices"], x["faces"], x["bytes"], x["gzip_bytes"], f"{x['reduction']}x",
                     x["max_hausdorff_m"]))
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(str(v).rjust(w) for v, w in zip(r, widths, strict=True)) for r in rows)


def cmd_demo_city(args: argparse.Namespace) -> int:
    from workers.democity import CityParams, write_demo_city

    bar = Bar("demo city", enabled=not args.json)
    summary = write_demo_city(Path(args.out), CityParams(seed=args.seed, points=args.points), progress=bar.fraction("demo city"))
    bar.close()
    print(json.dumps(summary, default=str) if args.json else "\n".join(f"{k:>10}: {v}" for k, v in summary.items()))
    return 0


def add_parsers(sub) -> None:
    b = sub.add_parser("build", help="build a map's artefacts from a point cloud file, without a server")
    b.add_argument("input")
    b.add_argument("--out", required=True)
    b.add_argument("--units", choices=["m", "ft", "us-ft"])
    b.add_argument("--crs", help="the coordinates' projected CRS (EPSG:28992, EPSG:7415, WKT), for files that "
                                 "carry none; it wins over the file's")
    b.add_argument("--sigma", type=float, default=0.05, help="sensor noise along normals, m (planes take 4 sigma)")
    b.add_argument("--report", action="store_true", help="print the storage report (default output)")
    b.add_argument("--no-cells", action="store_true", help="skip the navigation cells, PVS and LOD stages")
    b.add_argument("--processes", type=int, default=2, help="worker processes of the PVS stage and the tiled build")
    b.add_argument("--tiled", action="store_true", help="build tile by tile with memory bounded by the tile size "
                   "(default: above 20 M points, or when NAVTILES_TILED=1)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_build)

    d = sub.add_parser("demo-city", help="write the procedural training village and its ground truth")
    d.add_argument("--out", required=True)
    d.add_argument("--seed", type=int, default=7)
    d.add_argument("--points", type=int, default=1_000_000)
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_demo_city)

"""``navtiles export``: a built map's whole mesh at one LOD as GLB or OBJ, or its tileset as one zip
(what ``GET /api/maps/{id}/mesh.glb``, ``mesh.obj`` and ``tileset.zip`` answer), written to a file."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from schemas.cells import LOD_LEVELS
from server.cli.base import Bar, settings_from


def cmd_export(args: argparse.Namespace) -> int:
    from server.mapstore import resolve_map_dir
    from workers.export import write_export
    from workers.geo import load_georef

    map_dir = resolve_map_dir(args.map, settings_from(args).maps_dir, cells=False)
    frame = args.frame or "local"
    t0 = time.perf_counter()
    bar = Bar("export", enabled=not args.json)
    try:
        size = write_export(map_dir, args.format, Path(args.out), lod=args.lod, frame=frame, progress=bar)
    finally:
        bar.close()
    georef = load_georef(map_dir)
    report = {"map": str(map_dir), "format": args.format, "lod": args.lod if args.format != "zip" else None,
              "frame": frame if args.format == "glb" else "local", "out": str(args.out), "bytes": size,
              "crs": None if georef is None else georef.crs, "seconds": round(time.perf_counter() - t0, 3)}
    if args.json:
        print(json.dumps(report))
    else:
        for k, v in report.items():
            print(f"{k:>8}: {v}")
    return 0


def add_parsers(sub) -> None:
    e = sub.add_parser("export", help="write a built map's mesh (GLB, OBJ) or its tileset (zip) to a file")
    e.add_argument("map", metavar="MAP_DIR_OR_ID", help="a `navtiles build --out` directory, or a map id")
    e.add_argument("--format", required=True, choices=["glb", "obj", "zip"],
                   help="glb: one glTF binary of the mesh; obj: Wavefront OBJ; zip: the 3D Tiles tileset")
    e.add_argument("--lod", default="fine", choices=list(LOD_LEVELS), help="level of detail of the mesh")
    e.add_argument("--frame", choices=["local", "ecef"],
                   help="GLB only: local (default; the placement of a georeferenced map in asset.extras) or "
                        "ecef (a root node's matrix places the mesh in ECEF)")
    e.add_argument("--out", required=True, help="the file to write (replaced when whole)")
    e.add_argument("--data-dir", type=Path, help="where map ids are looked up (maps live in DATA_DIR/maps/ID)")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=cmd_export)

"""Map updates (workers/mapupdate/build.py): a re-survey of 1 %, 10 % and 100 % of the demo city's area
built into a new version, against the full build's time in the same process, and the bytes a client
downloads to move from version v to w (the changed cells' content) against refetching every cell.

Each share is a square at the map's centre (the whole map for 100 %) cut from a fresh survey of the
same village (``generate_edited_city(edits=())``, its own random stream), so the update finds the
same features, re-samples points and rebuilds the residual pieces there; with ``--edits`` the survey
also holds the village's edits (remove, add, move a wall, gable roof) wherever they fall in the share.

    python bench/map_update.py [--json] [--points 150000] [--edits]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._common import map_dir_or_scratch  # noqa: E402
from tiles.cells import load_cell_content  # noqa: E402
from tiles.layout import MapLayout, version_dir  # noqa: E402
from workers.democity import CityParams, generate_city  # noqa: E402
from workers.democity.edits import EDITS, generate_edited_city  # noqa: E402
from workers.ingest import prepare_cloud  # noqa: E402
from workers.io.formats import PointCloud  # noqa: E402
from workers.mapupdate.build import BuildParams, update_map  # noqa: E402
from workers.navmap import NavParams  # noqa: E402
from workers.pipeline import BuildParams as PipelineParams  # noqa: E402
from workers.pipeline import build_map, build_nav_stage, load_cloud, save_cloud  # noqa: E402

#: the navigation parameters of the tests' built maps (tests/conftest.py FAST_NAV_PARAMS, no coherence pass)
NAV = {"cells": {"voxel_m": 1.0, "clearance_m": 1.0, "max_aerial_cell_m": [12.0, 12.0, 12.0]},
       "pvs": {"uniform_rays": 512, "initial_rays": 1, "adaptive_rays": 2, "adaptive_rounds": 1,
               "coherence_passes": 0, "sample_edge_m": 8.0}}
SHARES = (0.01, 0.10, 1.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--points", type=int, default=150_000)
    ap.add_argument("--edits", action="store_true", help="the re-survey holds the village's edits")
    ap.add_argument("--map-dir", type=Path)
    args = ap.parse_args()
    params = CityParams(seed=5, points=args.points, size_m=(120.0, 90.0))
    out: dict = {"city": {"points": args.points, "size_m": list(params.size_m)}, "updates": []}
    with map_dir_or_scratch(args.map_dir, "map") as root:
        city = generate_city(params)
        local = prepare_cloud(PointCloud(xyz=np.asarray(city.xyz, np.float64), rgb=city.rgb, units="m",
                                         source_format="npy"), "m")
        t0 = time.perf_counter()
        save_cloud(local, root)
        pp = PipelineParams(sigma_m=0.03, nav_params=NavParams.from_json(NAV), processes=2)
        build_map(root, params=pp)
        build_nav_stage(root, params=pp)
        full_s = time.perf_counter() - t0
        out["full_build_s"] = round(full_s, 2)
        _xyz, _rgb, meta = load_cloud(root)
        survey = generate_edited_city(params, edits=EDITS if args.edits else (), survey=2)
        sxyz = np.asarray(survey.city.xyz, np.float64) - np.asarray(meta.origin)
        lo, hi = sxyz[:, :2].min(axis=0), sxyz[:, :2].max(axis=0)
        mid, size = (lo + hi) / 2, hi - lo
        base_index = load_cell_content(MapLayout(root).content)
        for k, share in enumerate(SHARES):
            half = size * math.sqrt(share) / 2 if share < 1 else size
            inside = (np.abs(sxyz[:, :2] - mid) <= half).all(axis=1)
            t0 = time.perf_counter()
            rep = update_map(root, 1, 2 + k, sxyz[inside].astype(np.float32), np.asarray(survey.city.rgb)[inside],
                             BuildParams(processes=2))
            took = time.perf_counter() - t0
            index = load_cell_content(MapLayout(version_dir(root, 2 + k)).content)
            delta = sum(index.cells[c].gzip_bytes for c in rep["cells_changed"])
            everything = sum(e.gzip_bytes for e in index.cells)
            out["updates"].append({
                "share": share, "scan_points": int(inside.sum()), "update_s": round(took, 2),
                "of_full_build": round(took / full_s, 3), "totals": rep["totals"], "cells": rep["cells"],
                "client_bytes": delta, "refetch_bytes": everything,
                "client_share": round(delta / max(everything, 1), 3),
                "base_cell_bytes": sum(e.gzip_bytes for e in base_index.cells),
                "timings_s": rep["timings_s"],
            })
    one = out["updates"][0]
    out["goal_1pct_under_10pct"] = bool(one["of_full_build"] < 0.10)
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

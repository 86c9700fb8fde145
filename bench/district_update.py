"""A map update on the square kilometre: one wall moved by 1 m, re-surveyed over about 1 % of the
district, built into version 2, against the time of the district's full build.

The base is the district ``bench/district_stream.py`` builds with the same ``--size``, ``--range`` and
``--piece`` (found in its cache directory, built by running it when missing: by default a 400 m ×
250 m district, which ``make bench`` builds in minutes, with a 35 m visibility range and 25 m pieces;
without a range every cell of a district sees far, so nearly every cell sees any change). Its files are hard-linked into a work directory (beside it, kept: a later run reuses
it), where the content stage (every cell GLB, delta and upgrade) runs once on 2 local processes and is
timed, so the full build's time is the district's map stages + navigation (from the base's
``bench_build.json``) + content. A base cached before builds stored the decomposition's voxel marks
(``nav/marks.npz``) gets them from decomposing its own triangles and cloud again, checked to give its
cells (``marks_backfill``: the time it took, not counted in the update).

The edit: the flat-roofed front-row building nearest the district's centre has its street facade moved
1 m outwards (as ``workers/democity/edits.py``'s ``move_wall``). The re-survey is a fresh sample of the
edited district (its own random stream) cut to a square of about 1 % of the site's area around that
building, widened until it cuts no building (``bench.map_update._box_whole``). The bench checks the
diff against the truth as ``bench/map_update.py`` does (every map feature's change; one new feature per
new truth plane), and reports the update's time against the full build's, the cells it updated, sampled
or left alone, the content it encoded and what a client downloads to move from version 1 to 2 against
refetching every cell.

    python bench/district_update.py [--size 1000 1000] [--range 35] [--piece 25] [--share 0.01] [--json]

Goal (``update.goal_under_10pct``): the 1 % update builds in under 10 % of the full build's time.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.district_stream import district_setup  # noqa: E402
from bench.map_update import _bbox, _box_whole, _check, map_truth  # noqa: E402
from tiles.cells import load_cell_content  # noqa: E402
from tiles.layout import (  # noqa: E402
    NAV_MARKS,  # noqa: E402
    MapLayout,
    version_dir,
)
from workers.celltiles import build_cell_tiles, has_cell_tiles, load_content_meshes  # noqa: E402
from workers.democity.city import sample_layout  # noqa: E402
from workers.democity.district import make_district_layout  # noqa: E402
from workers.democity.edits import WALL_MOVE_M, EditedCity, plane_changes  # noqa: E402
from workers.democity.layout import Rect, site_planes  # noqa: E402
from workers.democity.model import FRAME_ORIGIN  # noqa: E402
from workers.executor import LocalExecutor  # noqa: E402
from workers.mapupdate.build import BuildParams, build_version  # noqa: E402
from workers.mapupdate.diff import DiffParams, diff_scan  # noqa: E402
from workers.navcells import decompose_grid  # noqa: E402
from workers.navmap import NavParams, load_nav  # noqa: E402
from workers.pipeline import load_cloud, load_planes, triangles_of  # noqa: E402

#: in the work directory: the content stage's seconds, so a later run reuses the built content
CONTENT_FILE = "bench_content.json"
#: a re-survey reaches this far (m) around a building it holds
CLEAR_M = 4.0


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _work_copy(src: Path, root: Path) -> None:
    """Hard-link the built district ``src`` into ``root`` (a new directory); the tileset, which the
    content stage rewrites, is copied."""
    root.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run(["cp", "-al", str(src), str(root)], check=True)
    tileset = MapLayout(root).tileset
    if tileset.is_file():
        data = tileset.read_bytes()
        tileset.unlink()
        tileset.write_bytes(data)


def _backfill_marks(root: Path, params: NavParams) -> dict | None:
    """A base built before the decomposition's voxel marks were stored gets them (``nav/marks.npz``) from
    decomposing its own triangles and cloud again, as its build would have written them; the cells must
    come out as the base's. Returns the time it took (not part of the update), or None when they are there."""
    path = MapLayout(root).nav / NAV_MARKS
    if path.is_file():
        return None
    t0 = time.perf_counter()
    tri, _ids = triangles_of(load_content_meshes(root)["fine"], np.int64)
    xyz, _rgb, _meta = load_cloud(root)
    dec = decompose_grid(tri, np.asarray(xyz), params.cells)
    decompose_s = time.perf_counter() - t0
    cells = load_nav(root).cells
    if len(cells) != len(dec.cells) or any(a.kind != b.kind or a.neighbors != b.neighbors or not np.array_equal(a.min, b.min)
                                           or not np.array_equal(a.max, b.max) for a, b in zip(cells, dec.cells, strict=True)):
        raise SystemExit("the base's cells are not its decomposition's: rebuild the district (delete its cache)")
    t1 = time.perf_counter()
    assert dec.marks is not None
    data = dec.marks.to_bytes()
    save_s = time.perf_counter() - t1
    path.unlink(missing_ok=True)  # a hard link of the cache's file is never written through
    path.write_bytes(data)
    return {"decompose_s": round(decompose_s, 1), "marks_save_s": round(save_s, 2), "marks_bytes": len(data)}


def _edit(layout, centre: np.ndarray) -> tuple[object, dict]:
    """``layout`` with the street facade of the flat-roofed front-row building nearest ``centre``
    moved ``WALL_MOVE_M`` outwards; (edited layout, what was done)."""
    out = copy.deepcopy(layout)
    cands = [b for b in out.buildings if b.row == "front" and b.roof == "flat"]
    b = min(cands, key=lambda b: float(np.hypot(b.rect.cx - centre[0], b.rect.cy - centre[1])))
    x0, y0, x1, y1 = b.rect.bbox()
    if b.side == 0:
        y1 += WALL_MOVE_M
    else:
        y0 -= WALL_MOVE_M
    b.rect = Rect.span(x0, y0, x1, y1)
    return out, {"move_wall": {"building": b.id, "moved_m": WALL_MOVE_M}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=float, nargs=2, default=(400.0, 250.0), metavar=("X_M", "Y_M"))
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--range", type=float, default=35.0, dest="range_m",
                    help="as bench/district_stream.py's (an update is local only where a cell's view is)")
    ap.add_argument("--piece", type=float, default=25.0, dest="piece_m", help="as bench/district_stream.py's")
    ap.add_argument("--cache-dir", type=Path, default=Path(tempfile.gettempdir()) / "navtiles-bench")
    ap.add_argument("--share", type=float, default=0.01, help="the re-survey's share of the site's area")
    ap.add_argument("--pvs-update", choices=("rays", "cells"), default=BuildParams.pvs_update,
                    help="how kept cells' PVS follow the change (BuildParams.pvs_update)")
    ap.add_argument("--resample-share", type=float, default=BuildParams.resample_share,
                    help="BuildParams.resample_share")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    size = (float(args.size[0]), float(args.size[1]))
    dp, _nav, src = district_setup(size, None, args.seed, args.range_m, args.piece_m, args.cache_dir)
    if not (src / "nav" / "cells.json").is_file() or not (src / "bench_build.json").is_file():
        cmd = [sys.executable, str(Path(__file__).with_name("district_stream.py")), "--size", *map(str, size),
               "--seed", str(args.seed), "--range", str(args.range_m), "--piece", str(args.piece_m),
               "--cache-dir", str(args.cache_dir), "--sweep", "--json"]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    built = json.loads((src / "bench_build.json").read_text())
    work = src.parent / f"{src.name}-update"
    root = work / "map"
    out: dict = {"bench": "district_update", "district": {"size_m": list(size), "points": dp.points, "seed": dp.seed},
                 "map_from": str(src), "work": str(root), "load_start": _load()}
    if not root.is_dir():
        _work_copy(src, root)
    shutil.rmtree(root / "versions", ignore_errors=True)
    nav_json = json.loads((root / "nav" / "cells.json").read_text())
    nav_params = NavParams.from_json(nav_json.get("params"))
    out["marks_backfill"] = _backfill_marks(root, nav_params)
    done = work / CONTENT_FILE
    if has_cell_tiles(root) and done.is_file():
        content_s = float(json.loads(done.read_text())["content_s"])
    else:
        nav = load_nav(root)
        t0 = time.perf_counter()
        with LocalExecutor(2) as ex:
            totals = build_cell_tiles(root, nav, load_content_meshes(root), executor=ex,
                                      quantize=nav_params.content.quantize)
        content_s = time.perf_counter() - t0
        done.write_text(json.dumps({"content_s": content_s, "totals": totals, "load": _load()}))
        del nav
    full_s = float(built["map_s"]) + float(built["nav_s"]) + content_s
    out["full_build_s"] = {"map": built["map_s"], "nav": built["nav_s"], "content": round(content_s, 1),
                           "total": round(full_s, 1)}
    # the district's truth: the base survey's labels give each map feature its truth plane
    meta_xyz, _rgb, meta = load_cloud(root)
    origin = np.asarray(meta.origin)
    layout = make_district_layout(dp)
    base_city = sample_layout(dp, np.random.default_rng(int(dp.seed)), copy.deepcopy(layout))  # type: ignore[arg-type]
    to_truth = map_truth(root, meta_xyz, base_city, origin, workers=2)
    del base_city, meta_xyz
    # the edit and its re-survey
    edited, done_edits = _edit(layout, np.array(size) / 2)
    wd = float(dp.wall_density)
    changes = plane_changes(site_planes(copy.deepcopy(layout), wd), site_planes(copy.deepcopy(edited), wd),
                            {b.id: b.id for b in layout.buildings})
    city = sample_layout(dp, np.random.default_rng([int(dp.seed), 3]), edited)  # type: ignore[arg-type]
    shift = np.asarray(FRAME_ORIGIN[:2], np.float64) - origin[:2]  # site (layout) coordinates -> the map's frame
    feet = {b.id: np.array(b.rect.bbox(), np.float64) + np.tile(shift, 2) for b in edited.buildings}
    target = feet[done_edits["move_wall"]["building"]]
    half = 0.5 * np.sqrt(args.share * size[0] * size[1])
    centre = 0.5 * (target[:2] + target[2:])
    site = np.concatenate([shift, np.array(size) + shift])
    others = [f for i, f in feet.items() if i != done_edits["move_wall"]["building"]]
    box = _box_whole(np.concatenate([centre - half + CLEAR_M, centre + half - CLEAR_M]), others, CLEAR_M, site)
    sxyz = np.asarray(city.xyz, np.float64) - origin
    inside = ((sxyz[:, :2] >= box[:2]) & (sxyz[:, :2] <= box[2:])).all(axis=1)
    scan = sxyz[inside].astype(np.float32)
    area = float((box[2] - box[0]) * (box[3] - box[1]))
    out["edit"] = {**done_edits, "box": np.round(box, 2).tolist(), "area_share": round(area / (size[0] * size[1]), 4),
                   "scan_points": int(inside.sum()), "building_box": np.round(_bbox(target.reshape(2, 2)), 2).tolist()}
    out["load_before_update"] = _load()
    t0 = time.perf_counter()
    diff = diff_scan(root, scan, np.asarray(city.rgb)[inside], DiffParams())
    diff_s = time.perf_counter() - t0
    params = BuildParams(processes=2, pvs_update=args.pvs_update, resample_share=args.resample_share)
    out["build_params"] = {"pvs_update": params.pvs_update, "resample_share": params.resample_share}
    rep = build_version(root, 1, 2, diff, params, timings={"diff": diff_s})
    took = time.perf_counter() - t0
    out["load_after_update"] = _load()
    sub = EditedCity(type(city)(city.xyz[inside], city.rgb[inside], city.labels[inside], city.truth), changes,
                     done_edits, [], [])
    out["check"] = _check(diff, to_truth, sub, scan.astype(np.float64), load_planes(root).planes)
    base_index = load_cell_content(MapLayout(root).content)
    index = load_cell_content(MapLayout(version_dir(root, 2)).content)
    delta = sum(index.cells[c].gzip_bytes for c in rep["cells_changed"])
    everything = sum(e.gzip_bytes for e in index.cells)
    out["update"] = {
        "update_s": round(took, 1), "of_full_build": round(took / full_s, 4),
        "goal_under_10pct": bool(took / full_s < 0.10),
        "cells": rep["cells"], "content": rep["content"], "timings_s": rep["timings_s"],
        "cells_changed": len(rep["cells_changed"]),
        "client_bytes": delta, "refetch_bytes": everything, "client_share": round(delta / max(everything, 1), 4),
        "base_gzip_bytes": int(base_index.totals["gzip_bytes"]),
    }
    print(json.dumps(out) if args.json else json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

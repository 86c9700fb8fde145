"""Streaming where it pays: Table 5.2 on a district, against the whole map and the path's union.

1. A district (``workers.democity.district``: a street grid of village blocks, ``--size`` metres,
   ``--points`` points) is generated and built by ``--builder`` with the navigation parameters
   :data:`DISTRICT_NAV`: by default ``bench.district_stream:pipeline_build_no_content``
   (``workers.pipeline.build_map``, then the cells, PVS and LOD stages of ``build_nav``; the content
   stage's files are priced by encoding only the GLBs the paths need, with the content stage's
   encoder); ``bench.district_stream:pipeline_build`` runs ``build_nav_stage`` with the content
   stage; any ``module:function`` taking ``(map_dir, BuildParams)`` and returning its timings plugs
   in another build (a tiled or distributed one). The built map
   is kept under ``--cache-dir`` (one directory per generator and navigation parameters), so a re-run
   skips the build and reports the timings recorded when it was built. ``--map-dir`` names a map to
   use (built there when it has no cell tiles).
2. Paths of ``--lengths`` metres (500, 1,000 and 2,000): ``street``, along the main streets' centre
   lines 3 m above the ground (through the ground band; jogging at block borders where two blocks'
   streets are offset; where a parked vehicle blocks the band the path goes through the cell above
   it; a path longer than a row climbs over the roofs to the next row's street and comes back along
   it), and ``roof``, straight over the front rows' roofs at the lowest altitude at which the
   whole path lies in aerial cells (longer than a row: out over one row, back over the next).
3. ``workers.stream_report.stream_report`` prices every path at 20 m/s (gzip bytes as served): the
   whole map up front (fine), full PVS per cell, deltas at fine, coarse and automatic LOD, upgrade
   deltas, the client cache, the cache with a 2 s lookahead, the same on the known path (each item
   once, at its finest level on the path) and the path's union up front (the lower bound at
   automatic LOD). ``--range`` sets the PVS visibility range and ``--piece`` cuts the planes into
   pieces (``ContentParams.piece_m``); ``--map-from`` reuses the map stages of a district built before
   and runs only the navigation step.

Goals (``goals``): along the 1 km paths the best per-cell streaming strategy at automatic LOD sends
at least 10x fewer bytes than the whole map and at most 1.3x the path's union. ``--sweep`` prices the
cached and planned clients with longer lookaheads, and the planned client buffering (``--refill``:
downloading only when it holds less than that many seconds ahead); ``sweep_both`` lists those that
meet both goals.

    python bench/district_stream.py [--size 1100 250] [--points N] [--range R] [--piece P]
                                    [--map-from DIR] [--map-dir DIR] [--json]
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import math
import os
import resource
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from workers.celltiles import content_dir, has_cell_tiles, load_cell_content  # noqa: E402
from workers.democity.district import DistrictParams, make_district_layout  # noqa: E402
from workers.democity.model import FRAME_ORIGIN  # noqa: E402
from workers.navmap import NavParams, has_nav, load_cells_json  # noqa: E402
from workers.stream import split_path  # noqa: E402
from workers.stream_report import stream_report  # noqa: E402

#: navigation parameters for a district on 2 cores: 2 m voxels and clearance, 32 m ground cells, one
#: aerial band (64 m x 64 m cells as tall as the band, to 30 m above the ground), and a PVS of 512
#: uniform rays per cell with short adaptive rounds and no per-triangle targeted rays (those cost
#: rays for every triangle of the map in every cell).
DISTRICT_NAV: dict[str, dict] = {"cells": {"voxel_m": 2.0, "clearance_m": 2.0, "ground_height_m": 4.0, "ceiling_m": 30.0,
                          "max_ground_cell_m": [32.0, 32.0, 4.0], "max_aerial_cell_m": [64.0, 64.0, 28.0],
                          "sky_cell_m": [64.0, 64.0, 16.0]},
                "pvs": {"uniform_rays": 512, "initial_rays": 0, "adaptive_rays": 2, "adaptive_rounds": 3,
                        "sample_edge_m": 16.0}}
POINTS_PER_M2 = 10.0
STREET_HEIGHT_M = 3.0  # the middle of the ground band (2 m clearance to 4 m)
#: the strategies that stream per cell at automatic LOD
STREAMING = ("delta_auto", "upgrade_auto", "cached_auto", "lookahead_auto", "planned_auto")
GOAL_WHOLE_OVER_STREAM, GOAL_STREAM_OVER_UNION = 10.0, 1.3


def pipeline_build(map_dir: Path, params) -> dict:
    """Today's in-memory build: planes, meshes and tiles, then cells, PVS, LOD and content; timings in s."""
    from workers.pipeline import build_map, build_nav_stage

    t0 = time.perf_counter()
    result = build_map(map_dir, params=params)
    t1 = time.perf_counter()
    nav = build_nav_stage(map_dir, params=params)
    t2 = time.perf_counter()
    return {"map_s": round(t1 - t0, 1), "nav_s": round(t2 - t1, 1), "map_stages_s": result.timings,
            "nav_stages_s": nav["timings_s"], "planes": result.planes, "faces": result.faces,
            "cells": nav["cells"], "kinds": nav["kinds"], "triangles": nav["triangles"], "rays": nav["rays"],
            "mean_pvs_faces": nav["mean_pvs_faces"], "content": nav["content"]}


def _nav_no_content(map_dir: Path, params, result, map_s: float, **extra) -> dict:
    """``build_nav`` and ``save_nav`` on a map whose map stages ran (``result``: their BuildResult, in
    ``map_s`` seconds), on ``default_executor`` (the Dask cluster of ``NAVTILES_DASK_SCHEDULER`` when set);
    the timings and figures :func:`build_district` records."""
    from workers.celltiles import content_store, nav_triangles
    from workers.executor import default_executor
    from workers.navmap import build_nav, save_nav
    from workers.pipeline import load_cloud, load_meshes

    t1 = time.perf_counter()
    xyz, _rgb, _meta = load_cloud(map_dir)
    piece_m = params.nav_params.content.piece_m
    sources: dict | None = {} if piece_m > 0 else None
    store = content_store(load_meshes(map_dir), piece_m, sources)
    tri, feature, item, face = nav_triangles(store, sources)
    with default_executor(params.processes) as ex:
        executor = type(ex).__name__
        nav = build_nav(tri, feature, np.asarray(xyz), params.nav_params, ex, item=item, face=face)
    save_nav(nav, map_dir, pieces=store if piece_m > 0 else None)
    t2 = time.perf_counter()
    return {**extra, "executor": executor, "map_s": round(map_s, 1), "nav_s": round(t2 - t1, 1),
            "map_stages_s": result.timings,
            "nav_stages_s": {"cells": nav.stats["cells_s"], "pvs": nav.stats["pvs_s"], "lod": nav.stats["lod_s"]},
            "planes": result.planes, "faces": result.faces, "cells": len(nav.cells),
            "kinds": {k: sum(c.kind == k for c in nav.cells) for k in ("ground", "aerial")},
            "triangles": int(len(tri)), "rays": nav.stats["rays"],
            "mean_pvs_faces": round(float(np.diff(nav.pvs_offsets).mean()), 1), "content": None}


def pipeline_build_no_content(map_dir: Path, params) -> dict:
    """:func:`pipeline_build` without the content stage (its files are priced by encoding the GLBs the
    paths need, byte for byte the same): ``build_map``, then ``build_nav`` and ``save_nav``."""
    from workers.pipeline import build_map

    t0 = time.perf_counter()
    result = build_map(map_dir, params=params)
    return _nav_no_content(map_dir, params, result, time.perf_counter() - t0)


def tiled_build_no_content(map_dir: Path, params) -> dict:
    """:func:`pipeline_build_no_content` through the tiled build (``workers.tiled.build_map_tiled``: the
    cloud read in chunks, planes, meshes and tiles per XY tile); its stages run on the Dask cluster of
    ``NAVTILES_DASK_SCHEDULER`` when it is set (``--dask``), as do the PVS and LOD."""
    from workers.tiled.build import build_map_tiled

    t0 = time.perf_counter()
    result = build_map_tiled(map_dir, lambda _stage, _f: None, params)
    return _nav_no_content(map_dir, params, result, time.perf_counter() - t0, builder="tiled")


def nav_only(map_from: Path) -> Callable:
    """A builder that takes the map stages (cloud, planes, meshes, tiles) of the district already built in
    ``map_from`` (hard links) and runs only the navigation step, with this run's parameters; its timings
    keep ``map_from``'s map stages."""
    from workers.pipeline import BuildResult

    def build(map_dir: Path, params) -> dict:
        from tiles.layout import CLOUD_DIR, MESHES_DIR, PLANES_DIR, TILES_DIR

        for name in (CLOUD_DIR, PLANES_DIR, MESHES_DIR, TILES_DIR):
            if (map_from / name).is_dir():
                shutil.copytree(map_from / name, map_dir / name, copy_function=os.link, dirs_exist_ok=True)
        before = json.loads((map_from / "bench_build.json").read_text())
        result = BuildResult(tiles=0, tileset_bytes=0, points=0, planes=before["planes"], points_on_planes=0,
                             faces=before["faces"], storage={}, timings=before["map_stages_s"])
        return _nav_no_content(map_dir, params, result, before["map_s"], map_from=str(map_from))

    return build


def _builder(spec: str) -> Callable:
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def build_district(map_dir: Path, district: DistrictParams, builder: Callable, nav: dict | None = None) -> dict:
    """Generate the district, prepare its cloud into ``map_dir`` and build it; returns the timings."""
    from workers.democity.district import generate_district
    from workers.ingest import prepare_cloud
    from workers.io import read_point_cloud
    from workers.io.writers import write_point_cloud
    from workers.pipeline import BuildParams, save_cloud

    t0 = time.perf_counter()
    city = generate_district(district)
    sigma = city.truth["sigma_m"]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "district.npy"
        write_point_cloud(path, city.xyz, city.rgb)
        del city
        save_cloud(prepare_cloud(read_point_cloud(path), None), map_dir)
    t1 = time.perf_counter()
    out = {"generate_s": round(t1 - t0, 1)}
    out.update(builder(map_dir, BuildParams(sigma_m=sigma, nav_params=NavParams.from_json(nav or DISTRICT_NAV))))
    (map_dir / "bench_build.json").write_text(json.dumps(out, indent=1))
    return out


# --------------------------------------------------------------------------- paths


def _rows(layout) -> dict[int, list[tuple[float, float, float]]]:
    """Per block row j, its blocks' main streets as (x0, x1, centre y), west to east (site frame)."""
    rows: dict[int, list[tuple[float, float, float]]] = {}
    for s in layout.streets:
        if s.kind != "main":
            continue
        _i, j, _ = s.id.split("-", 2)
        x0, _y0, x1, _y1 = s.rect.bbox()
        rows.setdefault(int(j), []).append((x0, x1, s.rect.cy))
    return {j: sorted(v) for j, v in sorted(rows.items())}


def _along(row: list[tuple[float, float, float]], xa: float, xb: float) -> list[tuple[float, float]]:
    """The street centre line of one row from x = xa to xb (either direction), jogging at block borders."""
    lo, hi = min(xa, xb), max(xa, xb)
    pts: list[tuple[float, float]] = []
    for x0, x1, cy in row:
        a, b = max(x0, lo), min(x1, hi)
        if b > a:
            pts += [(a, cy), (b, cy)]
    return pts if xa <= xb else pts[::-1]


def _length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _dedupe(p: np.ndarray) -> np.ndarray:
    keep = np.r_[True, np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9]
    return p[keep]


def _lowest_aerial_z(lo: np.ndarray, hi: np.ndarray, kinds: list[str], xy: np.ndarray, step_m: float = 0.5) -> float:
    """The lowest altitude (every ``step_m``) at which the polyline ``xy`` lies in aerial cells all the way
    (else the one with the least of it outside)."""
    a = np.flatnonzero(np.asarray(kinds) == "aerial")
    best = (math.inf, 0.0)
    for z in np.arange(lo[a, 2].min() + step_m / 2, hi[a, 2].max(), step_m):
        path = np.column_stack([xy, np.full(len(xy), z)])
        try:
            frac = split_path(lo[a], hi[a], path).outside_m / _length(path)
        except Exception:  # noqa: BLE001 - no aerial cell at this altitude
            continue
        if frac < best[0] - 1e-9:
            best = (frac, float(z))
        if frac <= 1e-6:
            break
    return best[1]


def _hug_cells(p: np.ndarray, lo: np.ndarray, hi: np.ndarray, step_m: float = 1.0) -> np.ndarray:
    """The polyline ``p`` sampled every ``step_m``, each point kept at its height where a cell holds it,
    else lifted 1 m into the lowest cell above it in its column (at most its middle; over a parked vehicle the
    street's ground band is not free: the path goes through the cell above it)."""
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    pts = [p[0]]
    for a, b, n in zip(p[:-1], p[1:], seg, strict=True):
        k = max(1, int(math.ceil(n / step_m)))
        pts += [a + (b - a) * (i / k) for i in range(1, k + 1)]
    q = np.array(pts)
    for i, x in enumerate(q):
        col = (lo[:, 0] <= x[0]) & (x[0] < hi[:, 0]) & (lo[:, 1] <= x[1]) & (x[1] < hi[:, 1])
        if (col & (lo[:, 2] <= x[2]) & (x[2] < hi[:, 2])).any():
            continue
        above = np.flatnonzero(col & (hi[:, 2] > x[2]))
        if len(above):
            c = above[np.argmin(lo[above, 2])]
            q[i, 2] = lo[c, 2] + min(1.0, (hi[c, 2] - lo[c, 2]) / 2)
    turn = np.r_[True, np.any(np.abs(np.diff(np.diff(q, axis=0), axis=0)) > 1e-9, axis=1), True]
    return q[turn]


def district_paths(map_dir: Path, district: DistrictParams, lengths: list[float]) -> tuple[dict, dict]:
    """({name: (N, 3) map-local polyline}, {name: label}) of the street and roof paths of each length."""
    meta = json.loads((map_dir / "cloud" / "meta.json").read_text())
    shift = np.asarray(FRAME_ORIGIN[:2]) - np.asarray(meta["origin"][:2])
    ground_z = FRAME_ORIGIN[2] - meta["origin"][2]
    cells = load_cells_json(map_dir)["cells"]
    lo = np.array([c["min"] for c in cells], np.float64)
    hi = np.array([c["max"] for c in cells], np.float64)
    kinds = [c["kind"] for c in cells]
    layout = make_district_layout(district)
    rows = _rows(layout)
    js = sorted(rows)
    j0 = js[(len(js) - 1) // 2]
    j1 = js[min(js.index(j0) + 1, len(js) - 1)]
    size_x = layout.size[0]
    margin = 2.0
    row_len = size_x - 2 * margin
    widths = {j: float(np.mean([s.width for s in layout.streets if s.kind == "main" and s.id.split("-")[1] == str(j)]))
              for j in js}
    cy = {j: float(np.mean([r[2] for r in rows[j]])) for j in js}
    paths, labels = {}, {}
    for length in lengths:
        tag = f"{length / 1000:g}km" if length >= 1000 else f"{length:g}m"
        # roof: over the south front row of row j0 (and back over the north front row of j1)
        y_out = cy[j0] - widths[j0] / 2 - 7.0
        y_back = cy[j1] + widths[j1] / 2 + 7.0 if j1 != j0 else cy[j0] + widths[j0] / 2 + 7.0
        if length <= row_len:
            xa = size_x / 2 - length / 2
            xy = np.array([[xa, y_out], [xa + length, y_out]])
        else:
            leg = (length - abs(y_back - y_out)) / 2
            xa = size_x / 2 - leg / 2
            xy = np.array([[xa, y_out], [xa + leg, y_out], [xa + leg, y_back], [xa, y_back]])
        xy = xy + shift
        z = _lowest_aerial_z(lo, hi, kinds, xy)
        paths[f"roof_{tag}"] = np.column_stack([xy, np.full(len(xy), z)])
        labels[f"roof_{tag}"] = f"over the roofs at {z - ground_z:.1f} m above the ground"
        # street: along the main street of row j0 (climbing over the roofs to j1's and back when longer)
        zg = ground_z + STREET_HEIGHT_M
        if length <= row_len:
            xa = size_x / 2 - length / 2
            pts = [(x, y, zg) for x, y in _along(rows[j0], xa, xa + length)]
        else:
            climb = z - zg
            leg = (length - 2 * climb - abs(cy[j1] - cy[j0])) / 2
            xa = size_x / 2 - leg / 2
            out = _along(rows[j0], xa, xa + leg)
            back = _along(rows[j1], xa + leg, xa)
            pts = ([(x, y, zg) for x, y in out] + [(out[-1][0], out[-1][1], z), (back[0][0], back[0][1], z)]
                   + [(x, y, zg) for x, y in back])
        p = _dedupe(np.array(pts, np.float64))
        p[:, :2] += shift
        paths[f"street_{tag}"] = _hug_cells(p, lo, hi)
        labels[f"street_{tag}"] = (f"along the main street{'s' if length > row_len else ''}, {STREET_HEIGHT_M:g} m "
                                   "above the ground (over parked vehicles through the cell above them)")
    return paths, labels


# --------------------------------------------------------------------------- summary


def _ratio(a: float, b: float) -> float | None:
    return round(a / b, 2) if b else None


def summary(doc: dict, lengths: list[float]) -> dict:
    """Per path: totals and mean bandwidths of every strategy, whole map and union against each per-cell
    streaming strategy at automatic LOD; and the goals along the 1 km paths."""
    rows = {(r["path"], r["strategy"]): r for r in doc["rows"]}
    out: dict = {"paths": {}, "goals": {}}
    for path, info in doc["paths"].items():
        r = {s: rows[(path, s)] for s in doc["strategies"]}
        whole, union = r["whole_map"]["total_bytes"], r["path_union"]["total_bytes"]
        best = min(STREAMING, key=lambda s: r[s]["total_bytes"])
        out["paths"][path] = {
            "label": info["label"], "length_m": info["length_m"], "cells": info["cells"],
            "outside_m": info["outside_m"],
            "total_bytes": {s: x["total_bytes"] for s, x in r.items()},
            "mean_kBps": {s: round(x["mean_bandwidth_bps"] / 1e3, 2) for s, x in r.items()},
            "whole_over_stream": {s: _ratio(whole, r[s]["total_bytes"]) for s in STREAMING},
            "stream_over_union": {s: _ratio(r[s]["total_bytes"], union) for s in STREAMING},
            "best_streaming": best, "whole_over_union": _ratio(whole, union),
        }
    for path, x in out["paths"].items():
        if not path.endswith("_1km"):
            continue
        best = x["best_streaming"]
        out["goals"][path] = {
            "strategy": best,
            "whole_over_stream": x["whole_over_stream"][best],
            "stream_over_union": x["stream_over_union"][best],
            "whole_10x": (x["whole_over_stream"][best] or 0) >= GOAL_WHOLE_OVER_STREAM,
            "union_1_3x": (x["stream_over_union"][best] or math.inf) <= GOAL_STREAM_OVER_UNION,
            "both_by_one_strategy": [s for s in STREAMING
                                     if (x["whole_over_stream"][s] or 0) >= GOAL_WHOLE_OVER_STREAM
                                     and (x["stream_over_union"][s] or math.inf) <= GOAL_STREAM_OVER_UNION],
        }
    return out


def lookahead_sweep(map_dir: Path, paths: dict, speed: float, horizons: list[float], sizes_from: str,
                    doc: dict, refill: float | None = None) -> dict:
    """Per path, the cached client's bytes with each lookahead horizon (s), over the path's union, and the
    same for the client on a known route (``deltas="planned"``); with ``refill``, also that client
    buffering (``refill_s``: it downloads only when it holds less than ``refill`` s ahead) for every
    horizon above it, with its number of downloads."""
    from tiles.cells import SetEncoder
    from workers.celltiles import content_sets, load_cell_sets, load_content_meshes
    from workers.stream import EncodedSizes, plan_stream

    cells = load_cells_json(map_dir)
    meshes = load_content_meshes(map_dir)
    if sizes_from == "index":
        index = load_cell_content(content_dir(map_dir))
        encoder = SetEncoder(meshes, center=np.asarray(index.center), quantize=index.quantized)
    else:
        encoder = SetEncoder(meshes, quantize=NavParams.from_json(cells.get("params")).content.quantize)
    sizes = EncodedSizes(encoder, content_sets(load_cell_sets(map_dir), encoder),
                         [c["neighbors"] for c in cells["cells"]])
    lo = np.array([c["min"] for c in cells["cells"]], np.float64)
    hi = np.array([c["max"] for c in cells["cells"]], np.float64)
    union = {r["path"]: r["total_bytes"] for r in doc["rows"] if r["strategy"] == "path_union"}
    out: dict = {}
    for name, path in paths.items():
        split = split_path(lo, hi, path)
        row = {}
        for h in horizons:
            total = plan_stream(split, sizes, speed, deltas="cached", lookahead_s=h)["total_bytes"]
            planned_plan = plan_stream(split, sizes, speed, deltas="planned", lookahead_s=h)
            planned = planned_plan["total_bytes"]
            row[f"{h:g}"] = {"bytes": total, "over_union": _ratio(total, union[name]),
                             "planned_bytes": planned, "planned_over_union": _ratio(planned, union[name]),
                             "planned_downloads": 1 + len(planned_plan["transitions"])}
            if refill is not None and h > refill:
                b = plan_stream(split, sizes, speed, deltas="planned", lookahead_s=h, refill_s=refill)
                row[f"{h:g}"].update({
                    "buffered_bytes": b["total_bytes"], "buffered_over_union": _ratio(b["total_bytes"], union[name]),
                    "buffered_downloads": 1 + sum(t["kind"] != "held" for t in b["transitions"])})
        out[name] = row
    return out


def _sweep_goals(result: dict) -> None:
    """Add to each 1 km path's goals the sweep's clients (planned, planned buffering, each with its
    horizon) that meet both goals (``sweep_both``), and the one of fewest bytes among them."""
    whole = {p: x["total_bytes"]["whole_map"] for p, x in result["paths"].items()}
    for path, goal in result["goals"].items():
        both = []
        for h, row in result["lookahead_sweep"].get(path, {}).items():
            for client in ("planned", "buffered"):
                if f"{client}_bytes" not in row:
                    continue
                sent = row[f"{client}_bytes"]
                if whole[path] / sent >= GOAL_WHOLE_OVER_STREAM and row[f"{client}_over_union"] <= GOAL_STREAM_OVER_UNION:
                    both.append({"client": client, "lookahead_s": float(h), "bytes": sent,
                                 "whole_over_stream": _ratio(whole[path], sent),
                                 "stream_over_union": row[f"{client}_over_union"]})
        goal["sweep_both"] = sorted(both, key=lambda x: x["bytes"])


def markdown(doc: dict, lengths: list[float]) -> str:
    """The table of the docs: per path, kB of each strategy and the ratios."""
    names = ["whole_map", "full_pvs", "delta_fine", "delta_auto", "upgrade_auto", "cached_auto", "lookahead_auto",
             "planned_auto", "path_union"]
    rows = {(r["path"], r["strategy"]): r for r in doc["rows"]}
    head = "| path | length m | cells | " + " | ".join(names) + " | whole / best | best / union | best kB/s |"
    lines = [head, "|" + "---|" * (len(names) + 6)]
    for path, info in doc["paths"].items():
        r = {s: rows[(path, s)] for s in doc["strategies"]}
        best = min(STREAMING, key=lambda s: r[s]["total_bytes"])
        whole, union = r["whole_map"]["total_bytes"], r["path_union"]["total_bytes"]
        lines.append(f"| {path} | {info['length_m']:.0f} | {info['cells']} | "
                     + " | ".join(f"{r[s]['total_bytes'] / 1e3:,.1f}" for s in names)
                     + f" | {whole / r[best]['total_bytes']:.1f}x | {r[best]['total_bytes'] / union:.2f}x"
                     f" | {r[best]['mean_bandwidth_bps'] / 1e3:.1f} |")
    return "\n".join(lines) + "\n"


@contextmanager
def _cluster(workers: int, map_dir: Path) -> Iterator[None]:
    """With ``workers`` > 0: a real scheduler and that many worker processes (``bench.dask_build.Cluster``)
    named by ``NAVTILES_DASK_SCHEDULER`` while the block runs."""
    if workers <= 0:
        yield
        return
    from bench.dask_build import Cluster
    from workers.executor import DASK_ENV

    with tempfile.TemporaryDirectory(dir=map_dir.parent) as tmp:
        cluster = Cluster(Path(tmp))
        try:
            for _ in range(workers):
                cluster.add_worker()
            os.environ[DASK_ENV] = cluster.address
            yield
        finally:
            os.environ.pop(DASK_ENV, None)
            cluster.stop()


def district_setup(size: tuple[float, float], points: int | None, seed: int, range_m: float, piece_m: float,
                   cache_dir: Path) -> tuple[DistrictParams, dict, Path]:
    """The district of these options, its navigation parameters and its cached map directory (the
    parameters' hash names it, so the same options find the same build)."""
    district = DistrictParams(seed=seed, points=points or int(round(POINTS_PER_M2 * size[0] * size[1])), size_m=size)
    nav: dict[str, dict] = dict(DISTRICT_NAV)
    if range_m > 0:
        nav["pvs"] = {**DISTRICT_NAV["pvs"], "range_m": range_m}
    if piece_m > 0:
        nav["content"] = {"piece_m": piece_m}
    key = hashlib.sha256(json.dumps([repr(district), nav], sort_keys=True).encode()).hexdigest()[:12]
    return district, nav, cache_dir / f"district-{size[0]:g}x{size[1]:g}-{key}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=float, nargs=2, default=(1100.0, 250.0), metavar=("X_M", "Y_M"))
    ap.add_argument("--points", type=int, help=f"points of the cloud (default {POINTS_PER_M2:g} per m²)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--lengths", type=float, nargs="+", default=[500.0, 1000.0, 2000.0])
    ap.add_argument("--speed", type=float, default=20.0)
    ap.add_argument("--lookahead", type=float, default=2.0)
    ap.add_argument("--sweep", type=float, nargs="*", default=[5.0, 10.0, 20.0],
                    help="also price the cached client with these lookahead horizons (s)")
    ap.add_argument("--refill", type=float, default=2.0,
                    help="in the sweep, also price the planned client buffering: refilled when it holds less "
                         "than this many seconds ahead (refill_s), for every horizon above it")
    ap.add_argument("--builder", default="bench.district_stream:pipeline_build_no_content",
                    help="module:function(map_dir, BuildParams) -> timings that builds the map "
                         "(bench.district_stream:pipeline_build also runs the content stage)")
    ap.add_argument("--range", type=float, default=0.0, dest="range_m",
                    help="PVS visibility range in metres (PvsParams.range_m; 0: no limit)")
    ap.add_argument("--piece", type=float, default=0.0, dest="piece_m",
                    help="cut planes into pieces at this grid size in metres (ContentParams.piece_m; 0: whole)")
    ap.add_argument("--map-from", type=Path,
                    help="take the map stages of this built district (same --size, --points, --seed) and run only "
                         "the navigation step")
    ap.add_argument("--dask", type=int, default=0, metavar="N",
                    help="build on a real Dask cluster: a scheduler and N worker processes started here")
    ap.add_argument("--cache-dir", type=Path, default=Path(tempfile.gettempdir()) / "navtiles-bench")
    ap.add_argument("--map-dir", type=Path, help="the district's map directory (reused when built)")
    ap.add_argument("--markdown", action="store_true", help="also print the table as Markdown (stderr)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    size = (float(args.size[0]), float(args.size[1]))
    district, nav, cached = district_setup(size, args.points, args.seed, args.range_m, args.piece_m, args.cache_dir)
    points = district.points
    map_dir = args.map_dir or cached
    result: dict = {"bench": "district_stream", "speed_mps": args.speed, "lookahead_s": args.lookahead,
                    "district": {"size_m": list(size), "area_km2": size[0] * size[1] / 1e6, "points": points,
                                 "blocks": list(district.blocks()), "seed": args.seed},
                    "nav_params": nav, "map_dir": str(map_dir)}
    recorded = map_dir / "bench_build.json"
    if has_cell_tiles(map_dir) or (has_nav(map_dir) and recorded.is_file()):
        result["build"] = {"reused": True, **(json.loads(recorded.read_text()) if recorded.is_file() else {})}
    else:
        map_dir.mkdir(parents=True, exist_ok=True)
        with _cluster(args.dask, map_dir):
            if args.map_from is not None:
                from workers.pipeline import BuildParams

                builder = nav_only(args.map_from)
                out = builder(map_dir, BuildParams(nav_params=NavParams.from_json(nav)))
                (map_dir / "bench_build.json").write_text(json.dumps(out, indent=1))
            else:
                out = build_district(map_dir, district, _builder(args.builder), nav)
            result["build"] = {"reused": False, "dask_workers": args.dask, **out}
    paths, labels = district_paths(map_dir, district, args.lengths)
    t0 = time.perf_counter()
    sizes_from = "index" if has_cell_tiles(map_dir) else "encoded"
    doc = stream_report(map_dir, args.speed, lookahead_s=args.lookahead, paths=paths, labels=labels,
                        sizes_from=sizes_from)
    result["report_s"] = round(time.perf_counter() - t0, 1)
    result["cells"] = doc["cells"]
    result["sizes_from"] = sizes_from
    result["content"] = load_cell_content(content_dir(map_dir)).totals if sizes_from == "index" else None
    result.update(summary(doc, args.lengths))
    if args.sweep:
        result["lookahead_sweep"] = lookahead_sweep(map_dir, paths, args.speed, args.sweep, sizes_from, doc,
                                                    args.refill)
        _sweep_goals(result)
    result["paths_points"] = {k: np.round(v, 3).tolist() for k, v in paths.items()}
    result["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    if args.markdown:
        print(markdown(doc, args.lengths), file=sys.stderr)
    print(json.dumps(result) if args.json else json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

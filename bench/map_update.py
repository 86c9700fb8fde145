"""Map updates (workers/mapupdate/): real edits over about 1 %, 10 % and 100 % of the demo village,
each built into a new version from version 1, against the full build's time in the same process.

- 1 %: one wall moved by 1 m (``move_wall``), re-surveyed over that building and up to 4 m around
  it, stopping 0.5 m short of its neighbours;
- 10 %: the edits of workers/democity/edits.py in the first block's south row (``remove``,
  ``move_wall``), re-surveyed over the box around them, 4 m wider and widened to hold whole every
  building it cuts;
- 100 %: the whole site re-surveyed with all four edits and the survey offset (0.5 m, 1°).

Each re-survey is a fresh sample of the edited village (its own random stream). For each share the
bench checks the diff against the truth (every map feature's change, and one new feature per new
truth plane: ``diff_matches_truth``), and reports the update's time against the full build's, the
cells sampled whole (``pvs_recomputed``: new boxes) and updated by rays (``pvs_updated``), and the
bounds an update cannot go below:

- ``visibility_bound``: cells whose base PVS holds a triangle of a changed feature;
  ``triangle_bound``: cells whose base PVS holds a changed triangle (no identical twin);
- ``content_bound``: the gzip bytes the update had to encode (files whose set holds a changed
  feature, or that no base file encodes) over the base content's; times the full build's content
  seconds it bounds the update's time from below (``content_bound_of_full_build``), since a file
  holding a changed feature carries its whole mesh.

For the 1 % share it also builds the same update with ``pvs_update="cells"`` (every cell that saw the
change sampled afresh: ``with_pvs_update_cells``), and compares the updated PVS with a full rebuild's
of the same meshes: the share of the rebuild's (cell, triangle) pairs the update holds, against the
same share for a second rebuild with another seed (the sampling's own noise). ``client_bytes`` is
what a client downloads to move v → w (the gzip GLBs of the changed cells) against refetching every
cell.

    python bench/map_update.py [--json] [--points 500000] [--seed 11] [--map-dir DIR]

With ``--map-dir`` the base map is built there and kept; a later run with the same city reuses it
(and the full build's times it measured) and rebuilds the versions.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._common import map_dir_or_scratch  # noqa: E402
from tiles.cells import load_cell_content  # noqa: E402
from tiles.layout import VERSIONS_DIR, MapLayout, version_dir  # noqa: E402
from workers.celltiles import content_store, nav_triangles  # noqa: E402
from workers.democity import CityParams, generate_city  # noqa: E402
from workers.democity.edits import EDITS, generate_edited_city, survey_offset  # noqa: E402
from workers.executor import default_executor  # noqa: E402
from workers.ingest import prepare_cloud  # noqa: E402
from workers.io.formats import PointCloud  # noqa: E402
from workers.mapupdate.build import BuildParams, _twins, build_version  # noqa: E402
from workers.mapupdate.diff import DiffParams, diff_scan  # noqa: E402
from workers.navmap import NavParams, load_nav  # noqa: E402
from workers.pipeline import BuildParams as PipelineParams  # noqa: E402
from workers.pipeline import (  # noqa: E402
    build_map,
    build_nav_stage,
    load_cloud,
    load_meshes,
    load_planes,
    save_cloud,
)
from workers.pvs import compute_pvs_result  # noqa: E402

#: the navigation parameters of bench/dask_build.py (2 m voxels, 24 m cells), without the coherence
#: pass, so that a cell's PVS depends on its box, the triangles and its random stream alone
NAV = {"cells": {"voxel_m": 2.0, "clearance_m": 2.0, "max_aerial_cell_m": [24.0, 24.0, 24.0],
                 "max_ground_cell_m": [24.0, 24.0, 3.0]},
       "pvs": {"uniform_rays": 128, "initial_rays": 1, "adaptive_rays": 2, "adaptive_rounds": 1,
               "coherence_passes": 0, "sample_edge_m": 8.0}}
CLEAR_M = 4.0
#: in a --map-dir: the full build's seconds (total, navigation), so a later run reuses the built map
FULL_FILE = "bench_full_build.json"


def _bbox(points: np.ndarray, grow: float = 0.0) -> np.ndarray:
    p = np.asarray(points, np.float64).reshape(-1, 2)
    return np.concatenate([p.min(axis=0) - grow, p.max(axis=0) + grow])


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])


def _box_between(box: np.ndarray, others: list[np.ndarray], clear: float, site: np.ndarray) -> np.ndarray:
    """``box`` widened by up to ``clear`` on each side, but stopping 0.5 m short of every other
    building in front of that side: the re-survey then cuts no other building's planes."""
    out = box.copy()
    for side, (axis, sign) in enumerate(((0, -1), (1, -1), (0, 1), (1, 1))):
        reach = clear
        for o in others:
            span = (1 - axis)  # the other axis must overlap
            if o[span] < box[span + 2] and box[span] < o[span + 2]:
                gap = (box[axis] - o[axis + 2]) if sign < 0 else (o[axis] - box[axis + 2])
                if gap >= 0:
                    reach = min(reach, gap - 0.5)
        out[side] = box[side] + sign * max(reach, 0.0)
    return np.concatenate([np.maximum(out[:2], site[:2]), np.minimum(out[2:], site[2:])])


def _box_whole(box: np.ndarray, others: list[np.ndarray], clear: float, site: np.ndarray) -> np.ndarray:
    """``box`` widened by ``clear``, then by every other building it cuts (with ``clear`` around it)
    until it cuts none: every building is wholly inside or outside the re-survey."""
    out = box + np.array([-clear, -clear, clear, clear])
    for _ in range(len(others) + 1):
        cut = [o for o in others if _overlap(out + np.array([-0.5, -0.5, 0.5, 0.5]), o)
               and not ((o[:2] >= out[:2]).all() and (o[2:] <= out[2:]).all())]
        if not cut:
            break
        for o in cut:
            out = np.concatenate([np.minimum(out[:2], o[:2] - clear), np.maximum(out[2:], o[2:] + clear)])
    return np.concatenate([np.maximum(out[:2], site[:2]), np.minimum(out[2:], site[2:])])


def map_truth(root: Path, xyz: np.ndarray, city, origin: np.ndarray, workers: int = 1) -> dict[int, int]:
    """Map feature id -> truth plane of ``city`` (a survey of the same site, in the frame ``origin``
    shifts to the map's): the majority truth label of the nearest survey points of the feature's
    points ``xyz`` (the map's cloud), -1 for a feature none of whose points is labelled."""
    planes = load_planes(root)
    labels = np.load(MapLayout(root).planes / "labels.npy")
    _, nn = cKDTree(np.asarray(city.xyz, np.float64) - origin).query(np.asarray(xyz, np.float64), workers=workers)
    point_truth = city.labels[nn]
    out = {}
    for p in planes.planes:
        lab = point_truth[labels == p.id]
        lab = lab[lab >= 0]
        out[int(p.id)] = int(np.bincount(lab).argmax()) if len(lab) else -1
    return out


def _expected(to_truth: dict[int, int], changes: dict) -> dict[int, str]:
    inv = {c: "removed" for c in changes["removed"]}
    inv.update({c["base"]: "reshaped" for c in changes["reshaped"]})
    inv.update({c["base"]: "moved" for c in changes["moved"]})
    return {fid: inv.get(tid, "kept") for fid, tid in to_truth.items()}


def _unreached(diff, planes) -> set[int]:
    """The base features (``planes``) whose outline's XY box does not meet the diff's region: a scan
    cannot say they changed, so the truth for them is *kept* (a fragment of a changed truth plane far
    from the re-survey, such as a patch of the ground)."""
    import shapely

    region = shapely.Polygon(np.asarray(diff.region_xy, np.float64))
    out = set()
    for p in planes:
        b = np.asarray(p.boundary, np.float64)[:, :2]
        if not region.intersects(shapely.box(*b.min(axis=0), *b.max(axis=0))):
            out.add(int(p.id))
    return out


def _check(diff, to_truth: dict[int, int], edited, scan_local: np.ndarray, planes=()) -> dict:
    """What the diff found, and whether it is the truth: every base feature's change, and each new
    feature one new truth plane (of the scan's labels, by the nearest scan point), all of them. The
    base's ``planes`` given, those the scan's region does not reach are expected kept (:func:`_unreached`)."""
    want = _expected(to_truth, edited.changes)
    for fid in _unreached(diff, planes):
        if fid in want:
            want[fid] = "kept"
    got = {int(c.id): c.change for c in diff.changes}
    wrong = sorted(f for f, w in want.items() if got.get(f, "kept") != w)
    new = [int(c.id) for c in diff.changes if c.change == "new"]
    tree = cKDTree(diff.registration.apply(scan_local))
    new_truth = []
    for fid in new:
        plane = next(p for p in diff.planes.planes if p.id == fid)
        _, nn = tree.query(diff.xyz[plane.point_indices].astype(np.float64))
        lab = edited.city.labels[nn]
        new_truth.append(int(np.bincount(lab[lab >= 0]).argmax()) if (lab >= 0).any() else -1)
    found = {k: sorted(f for f, c in got.items() if c == k) for k in ("moved", "reshaped", "removed", "new")}
    moved = [round(float(c.moved_m), 3) for c in diff.changes if c.change == "moved"]
    return {"found": found, "moved_m": moved,
            "truth": {k: sum(1 for w in want.values() if w == k) for k in ("moved", "reshaped", "removed")}
            | {"new": len(edited.changes["new"])},
            "wrong_features": wrong, "new_truth_planes": sorted(new_truth),
            "diff_matches_truth": not wrong and sorted(new_truth) == sorted(edited.changes["new"])}


def _bound(root: Path, changed: set[int]) -> int:
    """Cells of the base whose PVS holds a triangle of a changed (moved, reshaped, removed) feature."""
    nav = load_nav(root)
    hit = np.isin(nav.feature, np.array(sorted(changed), np.int32))
    return int(sum(bool(hit[nav.pvs(c.id)].any()) for c in nav.cells))


def _triangle_bound(root: Path, version: Path) -> int:
    """Cells of the base whose PVS holds a base triangle the new version has no identical twin of
    (same feature, same vertices): the floor of an update that keeps unchanged triangles."""
    nav = load_nav(root)
    tri, feature = _nav_triangles(version, NavParams.from_json(nav.params).content.piece_m)
    changed = _twins(nav.tri, nav.feature, tri, feature) < 0
    return int(sum(bool(changed[nav.pvs(c.id)].any()) for c in nav.cells))


def _nav_triangles(version: Path, piece_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The navigation triangles of a version's meshes and their feature ids (cut into pieces as the
    navigation stages cut them)."""
    sources: dict | None = {} if piece_m > 0 else None
    tri, feature, _item, _face = nav_triangles(content_store(load_meshes(version), piece_m, sources), sources)
    return tri, feature


def _pvs_quality(root: Path, version: Path, nav_json: dict) -> dict:
    """The updated PVS against a full rebuild's of the same meshes (cells of the same box): the share
    of the rebuild's (cell, triangle) pairs the update holds (recall) and the update's pairs over the
    rebuild's (the overestimate of an update that keeps what a new triangle may hide). The rebuild samples
    with other random streams, so it differs from any other rebuild by the sampling's own noise."""
    nav = load_nav(version)
    params = NavParams.from_json(nav_json)
    tri, _feature = _nav_triangles(version, params.content.piece_m)
    t0 = time.perf_counter()
    with default_executor(2) as ex:
        full = compute_pvs_result(nav.cells, tri, params.pvs, ex)
        other = compute_pvs_result(nav.cells, tri, replace(params.pvs, seed=params.pvs.seed + 1), ex)

    def compare(mine: list[np.ndarray]) -> tuple[float, float]:
        held = want = both = 0
        for a_ids, b_ids in zip(mine, full.pvs, strict=True):
            a, b = set(a_ids.tolist()), set(b_ids.tolist())
            held, want, both = held + len(a), want + len(b), both + len(a & b)
        return round(both / max(want, 1), 4), round(held / max(want, 1), 4)

    upd = compare([nav.pvs(c.id) for c in nav.cells])
    noise = compare(other.pvs)
    return {"pvs_recall_vs_rebuild": upd[0], "pvs_pairs_over_rebuild": upd[1],
            "rebuild_recall_vs_rebuild": noise[0], "rebuild_pairs_over_rebuild": noise[1],
            "rebuild_pvs_s": round((time.perf_counter() - t0) / 2, 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--points", type=int, default=500_000)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--map-dir", type=Path)
    ap.add_argument("--range", type=float, default=0.0, dest="range_m",
                    help="PVS visibility range in metres (PvsParams.range_m; 0: no limit)")
    ap.add_argument("--piece", type=float, default=0.0, dest="piece_m",
                    help="cut planes into pieces at this grid size in metres (ContentParams.piece_m; 0: whole)")
    args = ap.parse_args()
    nav: dict = {**NAV, "pvs": {**NAV["pvs"], **({"range_m": args.range_m} if args.range_m > 0 else {})},
                 **({"content": {"piece_m": args.piece_m}} if args.piece_m > 0 else {})}
    params = CityParams(seed=args.seed, points=args.points, size_m=(170.0, 120.0))
    out: dict = {"city": {"seed": args.seed, "points": args.points, "size_m": list(params.size_m)}, "nav": nav,
                 "updates": []}
    with map_dir_or_scratch(args.map_dir, "map") as root:
        city = generate_city(params)
        done = root / FULL_FILE
        before = json.loads(done.read_text()) if done.is_file() else {}
        if before.get("city") == out["city"] and before.get("nav", NAV) == nav and len(before.get("s", [])) == 4:
            full_s, nav_s, pvs_s, content_s = json.loads(done.read_text())["s"]  # a --map-dir this bench built before
            shutil.rmtree(root / VERSIONS_DIR, ignore_errors=True)
        else:
            local = prepare_cloud(PointCloud(xyz=np.asarray(city.xyz, np.float64), rgb=city.rgb, units="m",
                                             source_format="npy"), "m")
            t0 = time.perf_counter()
            save_cloud(local, root)
            pp = PipelineParams(sigma_m=0.03, nav_params=NavParams.from_json(nav), processes=2)
            build_map(root, params=pp)
            t1 = time.perf_counter()
            nav_rep = build_nav_stage(root, params=pp)
            full_s = time.perf_counter() - t0
            nav_s = time.perf_counter() - t1
            pvs_s = float(nav_rep["timings_s"]["pvs"]) + float(nav_rep["timings_s"]["lod"])
            content_s = float(nav_rep["timings_s"]["content"])
            done.write_text(json.dumps({"city": out["city"], "nav": nav, "s": [full_s, nav_s, pvs_s, content_s]}))
        out["full_build_s"], out["full_nav_s"], out["full_pvs_lod_s"] = round(full_s, 2), round(nav_s, 2), round(pvs_s, 2)
        out["full_content_s"] = round(content_s, 2)
        xyz, _rgb, meta = load_cloud(root)
        origin = np.asarray(meta.origin)
        to_truth = map_truth(root, xyz, city, origin)
        out["city"]["map_features"] = len(to_truth)
        out["city"]["cells"] = len(load_nav(root).cells)
        lxy = np.asarray(city.xyz, np.float64)[:, :2] - origin[:2]
        site = np.concatenate([lxy.min(axis=0), lxy.max(axis=0)])
        site_area = float((site[2] - site[0]) * (site[3] - site[1]))
        truth = city.truth
        first = generate_edited_city(params, edits=EDITS, survey=2)  # only for where the edits are
        feet = {b["id"]: np.asarray(b["footprint"], np.float64)[:, :2] - origin[:2] for b in truth["buildings"]}
        mw = _bbox(feet[first.edits["move_wall"]["building"]], 1.0)  # its wall moves by 1 m
        gone = _bbox(feet[first.edits["remove"]["building"]])
        others = [_bbox(f) for i, f in feet.items() if i != first.edits["move_wall"]["building"]]
        one = _box_between(mw, others, CLEAR_M, site)
        others = [o for o in others if not np.array_equal(o, gone)]
        ten = _box_whole(np.concatenate([np.minimum(mw[:2], gone[:2]), np.maximum(mw[2:], gone[2:])]), others,
                         CLEAR_M, site)
        ten_edits = ["remove", "move_wall"]
        del first
        runs = [("1%", ("move_wall",), one, False), ("10%", tuple(ten_edits), ten, False), ("100%", EDITS, None, True)]
        base_index = load_cell_content(MapLayout(root).content)
        base_gzip = int(base_index.totals["gzip_bytes"])
        for k, (name, edits, box, offset) in enumerate(runs):
            ed = generate_edited_city(params, edits=edits, survey=3 + k)
            sxyz = np.asarray(ed.city.xyz, np.float64) - origin
            inside = np.ones(len(sxyz), bool) if box is None else (
                (sxyz[:, :2] >= box[:2]) & (sxyz[:, :2] <= box[2:])).all(axis=1)
            scan = sxyz[inside].astype(np.float32)
            moved_scan = survey_offset(scan)[0] if offset else scan
            t0 = time.perf_counter()
            diff = diff_scan(root, moved_scan, np.asarray(ed.city.rgb)[inside], DiffParams())
            diff_s = time.perf_counter() - t0
            rep = build_version(root, 1, 2 + k, diff, BuildParams(processes=2), timings={"diff": diff_s})
            took = time.perf_counter() - t0
            cells_rule = None
            if k == 0:  # the same update with every cell that saw the change sampled afresh
                t1 = time.perf_counter()
                alt = build_version(root, 1, 90, diff, BuildParams(processes=2, pvs_update="cells"))
                cells_rule = {"update_s": round(time.perf_counter() - t1 + diff_s, 2),
                              "pvs_recomputed": alt["cells"]["pvs_recomputed"], "timings_s": alt["timings_s"]}
                shutil.rmtree(version_dir(root, 90))
            sub = type(ed)(type(ed.city)(ed.city.xyz[inside], ed.city.rgb[inside], ed.city.labels[inside], ed.city.truth),
                           ed.changes, ed.edits, ed.base_planes, ed.edited_planes)
            check = _check(diff, to_truth, sub, moved_scan.astype(np.float64), load_planes(root).planes)
            changed = {int(c.id) for c in diff.changes if c.change in ("moved", "reshaped", "removed")}
            bound = _bound(root, changed)
            tri_bound = _triangle_bound(root, version_dir(root, 2 + k))
            n_base = out["city"]["cells"]
            index = load_cell_content(MapLayout(version_dir(root, 2 + k)).content)
            delta = sum(index.cells[c].gzip_bytes for c in rep["cells_changed"])
            everything = sum(e.gzip_bytes for e in index.cells)
            area = site_area if box is None else float((box[2] - box[0]) * (box[3] - box[1]))
            out["updates"].append({
                "share": name, "edits": list(edits), "area_share": round(area / site_area, 4),
                "survey_offset": offset, "scan_points": int(inside.sum()), **check,
                "update_s": round(took, 2), "of_full_build": round(took / full_s, 3),
                "pvs_recomputed": rep["cells"]["pvs_recomputed"], "cells": rep["cells"]["total"],
                "visibility_bound_cells": bound, "visibility_bound": round(bound / n_base, 3),
                "bound_of_full_build": round(bound / n_base * pvs_s / full_s, 3),
                "triangle_bound_cells": tri_bound, "triangle_bound": round(tri_bound / n_base, 3),
                "triangle_bound_of_full_build": round(tri_bound / n_base * pvs_s / full_s, 3),
                "pvs_updated": rep["cells"]["pvs_updated"],
                **({"with_pvs_update_cells": cells_rule} if cells_rule else {}),
                "files_encoded": rep["content"]["files_encoded"], "files": rep["content"]["files"],
                "gzip_bytes_encoded": rep["content"]["gzip_bytes_encoded"],
                "content_bound": round(rep["content"]["gzip_bytes_encoded"] / base_gzip, 3),
                "content_bound_of_full_build": round(rep["content"]["gzip_bytes_encoded"] / base_gzip * content_s / full_s, 3),
                **(_pvs_quality(root, version_dir(root, 2 + k), nav) if k == 0 else {}),
                "local_remesh_kept": rep["meshes"]["local"],
                "client_bytes": delta, "refetch_bytes": everything, "client_share": round(delta / max(everything, 1), 3),
                "base_cell_bytes": sum(e.gzip_bytes for e in base_index.cells),
                "timings_s": rep["timings_s"],
            })
            print(json.dumps(out["updates"][-1]), file=sys.stderr, flush=True)
    first_share = out["updates"][0]
    out["goal_1pct_under_10pct"] = bool(first_share["of_full_build"] < 0.10)
    out["bound_allows_goal"] = bool(first_share["content_bound_of_full_build"] < 0.10)
    out["diff_matches_truth"] = all(u["diff_matches_truth"] for u in out["updates"])
    print(json.dumps(out) if args.json else json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

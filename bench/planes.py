"""Plane extraction: time, peak memory and quality on the demo city, plus the real airborne tiles.

Every case runs in a fresh subprocess, so its peak RSS (resource.getrusage) is its own. Cases:
the seeded demo city (3 cm noise, 2 % outliers) at each size, scored by workers.evaluate against its
ground truth; the AHN3 tiles and Autzen from ../shared (planes found, share of points on a plane);
and Open3D's ``detect_planar_patches`` (normals included) on the same city, when ``import open3d``
works (otherwise reported as skipped).

    python bench/planes.py [--sizes 300000,1000000,4400000] [--scaling 500000,...,10000000] [--seed 7]
                           [--no-real] [--no-open3d] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

REAL = ("ahn3_cropped_1.laz", "ahn3_cropped_2.laz", "autzen_trim.las")
SIGMA_M = 0.03
OUTLIERS = 0.02


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def _city(points: int, seed: int):
    import numpy as np

    from workers.democity import CityParams, generate_city

    t0 = time.perf_counter()
    city = generate_city(CityParams(seed=seed, points=points, sigma_m=SIGMA_M, outlier_fraction=OUTLIERS))
    origin = np.asarray(city.truth["frame_origin"])
    xyz = (city.xyz - origin).astype(np.float32)  # what ingest hands over: map-local float32
    return city.truth, xyz, origin, time.perf_counter() - t0


def case_city(points: int, seed: int) -> dict:
    from workers.evaluate import match_planes
    from workers.planes import PlaneParams, extract_planes

    truth, xyz, origin, t_gen = _city(points, seed)
    rss_before = _peak_rss_mb()
    params = PlaneParams(sigma_m=SIGMA_M)
    t0, c0 = time.perf_counter(), time.process_time()
    ps = extract_planes(xyz, params)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    m = match_planes(ps.planes, truth, origin)
    return {
        "points": points, "seed": seed, "generate_s": round(t_gen, 3),
        "planes_s": round(wall, 3), "cpu_s": round(cpu, 3), "points_per_s": round(points / wall),
        "peak_rss_mb": round(_peak_rss_mb(), 1), "rss_before_planes_mb": round(rss_before, 1),
        "voxel_m": round(ps.voxel_m, 3), "planes": len(ps.planes),
        "planes_4m2": sum(p.area >= 4.0 for p in ps.planes),
        "truth_planes": m["truth_planes"], "recall": round(m["recall"], 4), "precision": round(m["precision"], 4),
        "area_recall": round(m["area_recall"], 4), "per_kind_recall": {k: round(v, 4) for k, v in m["per_kind"].items()},
        "missed": m["missed"], "false": m["false"],
        "stages_s": {k: round(v, 3) for k, v in ps.timings.items()},
    }


def case_scale(points: int, seed: int) -> dict:
    """Time and memory of extraction alone; beyond the demo city's 5 M points, cities are laid side by side."""
    import math

    import numpy as np

    from workers.democity import MAX_POINTS, CityParams, generate_city
    from workers.planes import PlaneParams, extract_planes

    k = math.ceil(points / MAX_POINTS)
    parts = []
    for i in range(k):
        n = points // k + (1 if i < points % k else 0)
        city = generate_city(CityParams(seed=seed + i, points=n, sigma_m=SIGMA_M, outlier_fraction=OUTLIERS))
        xyz = city.xyz - np.asarray(city.truth["frame_origin"])
        xyz[:, 0] += 200.0 * i
        parts.append(xyz.astype(np.float32))
        del city
    xyz = np.concatenate(parts)
    del parts
    rss_before = _peak_rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    ps = extract_planes(xyz, PlaneParams(sigma_m=SIGMA_M))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"points": points, "cities": k, "planes_s": round(wall, 3), "cpu_s": round(cpu, 3),
            "points_per_s": round(points / wall), "planes": len(ps.planes),
            "peak_rss_mb": round(_peak_rss_mb(), 1), "rss_before_planes_mb": round(rss_before, 1)}


def case_real(name: str) -> dict:
    import numpy as np

    from workers.ingest import prepare_cloud
    from workers.io import read_point_cloud
    from workers.planes import PlaneParams, extract_planes

    path = ROOT.parent / "shared" / "data" / "realworld" / name
    if not path.exists():
        return {"file": name, "skipped": f"{path} is not here"}
    t0 = time.perf_counter()
    cloud = prepare_cloud(read_point_cloud(path))
    t_read = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    ps = extract_planes(cloud.xyz, PlaneParams())
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    nz = np.array([abs(p.normal[2]) for p in ps.planes]) if ps.planes else np.zeros(0)
    return {
        "file": name, "points": len(cloud), "units": cloud.units, "read_s": round(t_read, 3),
        "planes_s": round(wall, 3), "cpu_s": round(cpu, 3), "peak_rss_mb": round(_peak_rss_mb(), 1),
        "voxel_m": round(ps.voxel_m, 3), "planes": len(ps.planes),
        "planes_4m2": sum(p.area >= 4.0 for p in ps.planes),
        "horizontal": int(np.sum(nz > 0.97)), "vertical": int(np.sum(nz < 0.26)),
        "sloped": int(np.sum((nz >= 0.26) & (nz <= 0.97))),
        "on_a_plane": round(float(np.mean(ps.labels >= 0)), 4),
        "plane_area_m2": round(sum(p.area for p in ps.planes), 1),
        "max_rms_m": round(max((p.rms for p in ps.planes), default=0.0), 4),
    }


def case_open3d(points: int, seed: int) -> dict:
    try:
        import open3d as o3d
    except Exception as exc:  # not installed, or its system libraries are missing
        return {"points": points, "skipped": f"open3d not importable: {exc}"}
    import numpy as np

    from workers.evaluate import match_planes
    from workers.planes import Plane

    truth, xyz, origin, _ = _city(points, seed)
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(xyz.astype(np.float64))
    t0 = time.perf_counter()
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=30))
    t_normals = time.perf_counter() - t0
    boxes = pcd.detect_planar_patches(
        normal_variance_threshold_deg=60, coplanarity_deg=75, outlier_ratio=0.75,
        min_plane_edge_length=0, min_num_points=0, search_param=o3d.geometry.KDTreeSearchParamKNN(knn=30))
    wall = time.perf_counter() - t0
    planes = []
    for k, box in enumerate(boxes):
        r, ext, centre = np.asarray(box.R), np.asarray(box.extent), np.asarray(box.center)
        axis = int(np.argmin(ext))
        a, b = [i for i in range(3) if i != axis]
        n = r[:, axis]
        da, db = r[:, a] * ext[a] / 2, r[:, b] * ext[b] / 2
        ring = np.array([centre - da - db, centre + da - db, centre + da + db, centre - da + db])
        planes.append(Plane(id=k, normal=n, offset=-float(n @ centre), inliers=0, area=float(ext[a] * ext[b]),
                            boundary=ring, holes=[], rms=0.0, point_indices=np.zeros(0, dtype=np.int64)))
    m = match_planes(planes, truth, origin)
    return {
        "points": points, "seconds": round(wall, 3), "normals_s": round(t_normals, 3),
        "peak_rss_mb": round(_peak_rss_mb(), 1), "planes": len(planes),
        "recall": round(m["recall"], 4), "precision": round(m["precision"], 4) if m["precision"] is not None else None,
        "open3d": getattr(o3d, "__version__", "?"),
    }


def _run_case(args: list[str]) -> dict:
    out = subprocess.run([sys.executable, __file__, "--case", *args], capture_output=True, text=True, check=False)
    if out.returncode != 0:
        return {"case": args, "error": out.stderr.strip().splitlines()[-1:] or ["failed"]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="300000,1000000,4400000")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--scaling", default="500000,1000000,2000000,4400000,10000000",
                    help="sizes of the time/memory curve ('' to skip)")
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--no-open3d", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--case", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        kind, *rest = args.case
        if kind == "city":
            result = case_city(int(rest[0]), int(rest[1]))
        elif kind == "real":
            result = case_real(rest[0])
        elif kind == "scale":
            result = case_scale(int(rest[0]), int(rest[1]))
        else:
            result = case_open3d(int(rest[0]), int(rest[1]))
        print(json.dumps(result))
        return 0
    sizes = [int(s) for s in args.sizes.split(",") if s]
    city = [_run_case(["city", str(n), str(args.seed)]) for n in sizes]
    scaling = [_run_case(["scale", str(int(n)), str(args.seed)]) for n in args.scaling.split(",") if n]
    real = [] if args.no_real else [_run_case(["real", name]) for name in REAL]
    o3d = [] if args.no_open3d else [_run_case(["open3d", str(n), str(args.seed)]) for n in sizes]
    for ours, theirs in zip(city, o3d, strict=False):
        if "seconds" in theirs and "planes_s" in ours:
            theirs["speedup_ours"] = round(theirs["seconds"] / ours["planes_s"], 2)
    ok = [c for c in city if "recall" in c]
    out = {
        "bench": "planes", "cpus": os.cpu_count(), "sigma_m": SIGMA_M, "outlier_fraction": OUTLIERS,
        "city": city, "scaling": scaling, "real": real, "open3d_detect_planar_patches": o3d,
        "targets": {
            "recall_ge_0.95": all(c["recall"] >= 0.95 for c in ok) and bool(ok),
            "precision_ge_0.95": all(c["precision"] >= 0.95 for c in ok) and bool(ok),
            "largest_under_30_s": bool(ok) and max(ok, key=lambda c: c["points"])["planes_s"] < 30.0,
            "peak_rss_under_4_gb": bool(ok) and all(c["peak_rss_mb"] < 4096 for c in ok),
            "real_tiles_ran": all("planes" in r or "skipped" in r for r in real),
        },
    }
    if args.json:
        print(json.dumps(out))
        return 0
    for c in city:
        if "recall" in c:
            print(f"city {c['points']:>9,d} pts: {c['planes_s']:6.2f} s ({c['cpu_s']:.2f} s cpu), "
                  f"{c['peak_rss_mb']:7.1f} MB, recall {c['recall']:.3f}, precision {c['precision']:.3f}, "
                  f"{c['planes']} planes")
        else:
            print("city", c)
    for c in scaling:
        print("scaling", c)
    for r in real:
        print(f"{r.get('file')}: " + (f"{r['planes']} planes in {r['planes_s']:.2f} s, {r['on_a_plane']:.0%} of "
                                       f"{r['points']:,d} points on a plane" if "planes" in r else str(r)))
    for o in o3d:
        print("open3d", o)
    print(json.dumps(out["targets"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

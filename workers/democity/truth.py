"""The ground truth of a generated village: planes, buildings, streets, the canyon and clutter in the
local and absolute frames (JSON-serialisable)."""

from __future__ import annotations

import math

import numpy as np

from workers.democity.layout import CROWN_MAX_FACTOR, Layout, SitePlane, ground_ring
from workers.democity.model import CRS, FRAME_ORIGIN, LABEL_CLUTTER, LABEL_OUTLIER, TRUTH_SCHEMA, CityParams


def _to_abs(ring: np.ndarray) -> list[list[float]]:
    return (ring + np.asarray(FRAME_ORIGIN)).tolist()


def truth_geometry(layout: Layout, planes: list[SitePlane], c: float, s: float) -> tuple[list[dict], np.ndarray, np.ndarray]:
    """Planes in the local frame (dicts without counts) and the local bounds of the scene."""
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out, extents = [], []
    for p in planes:
        poly = p.polygon @ rot.T
        holes = [h @ rot.T for h in p.holes]
        n = rot @ p.normal
        d = -float(np.mean(poly @ n))
        extents.append(poly)
        out.append({"poly": poly, "holes": holes, "normal": n, "offset_local": d})
    for v in layout.vehicles:
        ring = np.column_stack([v.rect.corners(), np.full(4, v.z0)])
        extents += [ring @ rot.T, (ring + [0.0, 0.0, v.height]) @ rot.T]
    for t in layout.trees:
        reach = np.array(t.radii) * CROWN_MAX_FACTOR
        top = np.asarray(t.crown_centre) + reach
        bottom = np.array([t.crown_centre[0] - reach[0], t.crown_centre[1] - reach[1], t.z0])
        box = np.array([[x, y, z] for x in (bottom[0], top[0]) for y in (bottom[1], top[1]) for z in (bottom[2], top[2])])
        extents.append(box @ rot.T)
    allv = np.concatenate(extents)
    return out, allv.min(axis=0), allv.max(axis=0)


def truth_document(
    params: CityParams, layout: Layout, planes: list[SitePlane], geometry: list[dict], counts: np.ndarray,
    lo: np.ndarray, hi: np.ndarray, c: float, s: float, n_out: int, xyz: np.ndarray,
) -> dict:
    origin = np.asarray(FRAME_ORIGIN)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def local_xy(x: float, y: float) -> np.ndarray:
        return np.array([c * x - s * y, s * x + c * y])

    plane_rows = []
    for p, g, k in zip(planes, geometry, counts[: len(planes)], strict=True):
        n = g["normal"]
        plane_rows.append({
            "id": p.id, "kind": p.kind, "building": p.building,
            "normal": n.tolist(), "offset": g["offset_local"] - float(n @ origin),
            "polygon": _to_abs(g["poly"]), "holes": [_to_abs(h) for h in g["holes"]],
            "offset_local": g["offset_local"], "polygon_local": g["poly"].tolist(),
            "holes_local": [h.tolist() for h in g["holes"]],
            "area": p.area, "points": int(k),
        })
    buildings = []
    for b in layout.buildings:
        foot = np.array([local_xy(x, y) for x, y in b.rect.corners()]) + origin[:2]
        buildings.append({
            "id": b.id, "row": b.row, "side": b.side, "storeys": b.storeys, "roof": b.roof,
            "ridge_direction": None if b.ridge_axis is None else (rot @ (
                [1.0, 0.0, 0.0] if b.ridge_axis == "x" else [0.0, 1.0, 0.0]))[:2].tolist(),
            "pitch_deg": math.degrees(b.pitch) if b.roof == "gable" else None,
            "footprint": foot.tolist(), "base_z": b.base_z + origin[2], "eave_z": b.eave_z + origin[2],
            "ridge_z": None if b.ridge_z is None else b.ridge_z + origin[2], "planes": b.plane_ids,
        })
    streets = []
    for st in layout.streets:
        ring = ground_ring(st.rect, layout) @ rot.T
        axis = rot @ ([1.0, 0.0, 0.0] if st.axis == "x" else [0.0, 1.0, 0.0])
        streets.append({"id": st.id, "kind": st.kind, "width_m": st.width, "direction": axis[:2].tolist(),
                        "polygon": _to_abs(ring)})
    main = layout.streets[0]
    sides = [[b.id for b in layout.buildings if b.row == "front" and b.side == side] for side in (0, 1)]
    facing = ([0.0, 1.0, 0.0], [0.0, -1.0, 0.0])  # the street-facing wall normals of the south/north row
    facades = [[pid for bid in ids for pid in layout.buildings[bid].plane_ids
                if planes[pid].kind == "wall" and float(planes[pid].normal @ facing[side]) > 0.999]
               for side, ids in enumerate(sides)]
    clutter, k_clutter = [], counts[len(planes) :]
    for i, (v, k) in enumerate(zip(layout.vehicles, k_clutter[: len(layout.vehicles)], strict=True)):
        centre = np.array([*local_xy(v.rect.cx, v.rect.cy), v.z0 + v.height / 2]) + origin
        clutter.append({"id": i, "kind": "vehicle", "type": v.type, "centre": centre.tolist(),
                        "size": [2 * v.rect.hx, 2 * v.rect.hy, v.height], "yaw_rad": v.rect.yaw + math.atan2(s, c),
                        "points": int(k)})
    for j, (t, k) in enumerate(zip(layout.trees, k_clutter[len(layout.vehicles) :], strict=True)):
        top = t.crown_centre[2] + t.radii[2] * CROWN_MAX_FACTOR
        centre = np.array([*local_xy(t.x, t.y), (t.z0 + top) / 2]) + origin
        crown = np.array([*local_xy(t.crown_centre[0], t.crown_centre[1]), t.crown_centre[2]]) + origin
        reach = 2 * CROWN_MAX_FACTOR * max(t.radii[0], t.radii[1])
        clutter.append({"id": len(layout.vehicles) + j, "kind": "tree", "centre": centre.tolist(),
                        "size": [reach, reach, top - t.z0], "crown_centre": crown.tolist(),
                        "crown_radii": list(t.radii), "trunk_radius": t.trunk_r, "trunk_height": t.trunk_h,
                        "points": int(k)})
    n_planes_pts = int(counts[: len(planes)].sum())
    lx, ly = layout.size
    return {
        "schema": TRUTH_SCHEMA,
        "seed": int(params.seed), "points": int(params.points), "sigma_m": float(params.sigma_m),
        "outlier_fraction": float(params.outlier_fraction), "wall_density": float(params.wall_density),
        "rotation_deg": float(params.rotation_deg), "size_m": [lx, ly], "area_m2": lx * ly,
        "crs": CRS, "units": "m", "frame_origin": list(FRAME_ORIGIN),
        "ground_slope": (rot[:2, :2] @ np.array(layout.slope)).tolist(),
        "bounds": {"min": (lo + origin).tolist(), "max": (hi + origin).tolist()},
        "bounds_local": {"min": lo.tolist(), "max": hi.tolist()},
        "cloud_bounds": {"min": xyz.min(axis=0).tolist(), "max": xyz.max(axis=0).tolist()},
        "counts": {"planes": n_planes_pts, "clutter": int(counts[len(planes) :].sum()), "outliers": int(n_out)},
        "labels": {"clutter": LABEL_CLUTTER, "outlier": LABEL_OUTLIER},
        "planes": plane_rows, "buildings": buildings, "streets": streets,
        "canyon": {"street": main.id, "width_m": main.width, "sides": sides, "facade_planes": facades},
        "clutter": clutter,
    }

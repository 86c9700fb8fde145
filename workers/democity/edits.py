"""The demo village re-surveyed after edits, with the truth of what changed, and a survey offset.

:func:`generate_edited_city` builds the layout of ``params`` exactly as :func:`generate_city` does,
applies some of :data:`EDITS` to it and samples it again (a fresh survey: same layout and plane
equations for everything untouched, other point samples):

- ``remove``: the first rear-row building of the first block is taken away (the ground fills its plot);
- ``add``: a 2-storey flat-roofed building is put on the first empty plot found (a yard clear of
  buildings, streets, vehicles and tree crowns by :data:`PLOT_CLEARANCE_M`);
- ``move_wall``: the street-facing wall of the first flat-roofed front-row building of the first block
  moves outward by :data:`WALL_MOVE_M` (into the main street): its footprint, flat roof and side walls grow;
- ``gable_roof``: the flat roof of the first flat-roofed front-row building of the last block becomes
  a gable (ridge along the longer side, :data:`GABLE_PITCH_DEG`, same eaves): two new roof facets, and
  the two gable-end walls gain their apex.

The truth (:class:`EditedCity.changes`) is computed from the planes themselves, not from the edit list:
every plane of the base village is keyed by (building, its index among the building's planes), the
ground by (None, 0); a plane present on both sides with the same equation and outline is ``kept``,
with the same equation and another outline ``reshaped`` (the ground is, when a footprint in it
appears, disappears or grows), with a parallel normal and another offset ``moved`` (by the offset
difference), anything else ``removed`` (base ids) and ``new`` (edited ids). Base ids are the labels
of :func:`generate_city`'s cloud, edited ids the labels of the edited cloud.

:func:`survey_offset` turns and shifts a cloud rigidly about its XY centre, as a survey misregistered
by a GNSS/INS offset would be.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from workers.democity.city import sample_layout
from workers.democity.layout import Building, Layout, Rect, SitePlane, make_layout, site_planes
from workers.democity.model import CityParams, DemoCity, check_params

EDITS = ("remove", "add", "move_wall", "gable_roof")
WALL_MOVE_M = 1.0
GABLE_PITCH_DEG = 30.0
PLOT_M = (9.0, 9.0)
PLOT_CLEARANCE_M = 2.0
_ADDED_COLOURS = ((205, 196, 178), (80, 80, 86))
#: plane comparison: equal normals (cosine), equal offsets and outline vertices (m)
_SAME_COS = 1.0 - 1e-9
_SAME_M = 1e-6


@dataclass(frozen=True)
class EditedCity:
    """city: the edited village (labels are edited plane ids); changes: the truth of what changed
    (see the module docstring); edits: what was done, per edit, with the buildings involved;
    base_planes / edited_planes: the site planes of both layouts (site frame)."""

    city: DemoCity
    changes: dict
    edits: dict
    base_planes: list[SitePlane]
    edited_planes: list[SitePlane]


def _block_of(layout: Layout, x: float) -> int:
    return sum(1 for s in layout.streets[1:] if s.rect.cx < x)


def _find_plot(layout: Layout, taken: list[Rect]) -> Rect | None:
    """The first (x, then y, on a 1 m grid) PLOT_M rectangle clear of everything by PLOT_CLEARANCE_M."""
    lx, ly = layout.size
    hx, hy = PLOT_M[0] / 2, PLOT_M[1] / 2
    c = PLOT_CLEARANCE_M
    margin = 4.0 + c
    for x in np.arange(margin + hx, lx - margin - hx + 1e-9, 1.0):
        for y in np.arange(margin + hy, ly - margin - hy + 1e-9, 1.0):
            r = Rect(float(x), float(y), hx, hy)
            if any(_rect_gap(r, o) < c for o in taken):
                continue
            if any(_rect_gap(r, s.rect) < c for s in layout.streets):
                continue
            if any(_rect_gap(r, v.rect) < c for v in layout.vehicles):
                continue
            if any(r.distance(t.x, t.y) < t.radii[0] * 1.25 + c for t in layout.trees):
                continue
            return r
    return None


def _rect_gap(a: Rect, b: Rect) -> float:
    """Distance between two rectangles' bounding boxes (0 when they overlap)."""
    ax0, ay0, ax1, ay1 = a.bbox()
    bx0, by0, bx1, by1 = b.bbox()
    return math.hypot(max(bx0 - ax1, ax0 - bx1, 0.0), max(by0 - ay1, ay0 - by1, 0.0))


def edit_layout(layout: Layout, edits: Iterable[str] = EDITS) -> tuple[Layout, dict, dict[int, int]]:
    """(edited copy of ``layout``, what was done, base building id -> edited building id).

    Buildings are renumbered by their index; an added building comes last."""
    edits = tuple(edits)
    unknown = set(edits) - set(EDITS)
    if unknown:
        raise ValueError(f"unknown edits {sorted(unknown)}; known: {EDITS}")
    out = copy.deepcopy(layout)
    last = _block_of(layout, float("inf"))
    flat_front = [b for b in out.buildings if b.row == "front" and b.roof == "flat"]
    done: dict = {}
    if "move_wall" in edits:
        b = next(b for b in flat_front if _block_of(out, b.rect.cx) == 0)
        x0, y0, x1, y1 = b.rect.bbox()
        if b.side == 0:  # south row: the facade is its north wall, outward is +y
            y1 += WALL_MOVE_M
            direction = [0.0, 1.0]
        else:
            y0 -= WALL_MOVE_M
            direction = [0.0, -1.0]
        b.rect = Rect.span(x0, y0, x1, y1)  # base_z stays: the walls reach down to the ground anyway
        done["move_wall"] = {"building": b.id, "direction_site": direction, "moved_m": WALL_MOVE_M}
    if "gable_roof" in edits:
        b = next(b for b in reversed(flat_front) if _block_of(out, b.rect.cx) == last
                 and b.id != done.get("move_wall", {}).get("building"))
        b.roof, b.ridge_axis = "gable", ("x" if b.rect.hx >= b.rect.hy else "y")
        b.pitch = math.radians(GABLE_PITCH_DEG)
        done["gable_roof"] = {"building": b.id, "ridge_axis": b.ridge_axis}
    if "remove" in edits:
        b = next(b for b in out.buildings if b.row == "rear" and _block_of(out, b.rect.cx) == 0)
        out.buildings = [o for o in out.buildings if o is not b]
        done["remove"] = {"building": b.id}
    if "add" in edits:
        plot = _find_plot(out, [o.rect for o in out.buildings] + [o.rect for o in layout.buildings])  # not on a removed one's plot
        if plot is None:
            raise ValueError("no empty plot for an added building in this layout")
        nb = Building(id=-1, rect=plot, storeys=2, roof="flat", ridge_axis=None, pitch=0.0, row="rear",
                      side=int(plot.cy > out.streets[0].rect.cy), wall_colour=_ADDED_COLOURS[0],
                      roof_colour=_ADDED_COLOURS[1])
        nb.base_z = float(max(out.ground_z(c[0], c[1]) for c in plot.corners()))
        out.buildings.append(nb)
        done["add"] = {"rect": [plot.cx, plot.cy, 2 * plot.hx, 2 * plot.hy]}
    ids: dict[int, int] = {}
    for k, b in enumerate(out.buildings):
        if b.id >= 0:
            ids[b.id] = k
        b.id = k
    if "add" in done:
        done["add"]["building"] = len(out.buildings) - 1
    return out, done, ids


def _same_plane(a: SitePlane, b: SitePlane) -> tuple[bool, float | None]:
    """(equal outline and holes, offset difference when the normals are parallel else None)."""
    if float(a.normal @ b.normal) < _SAME_COS:
        return False, None
    da = -float(np.mean(a.polygon @ a.normal))
    db = -float(np.mean(b.polygon @ b.normal))
    same = (a.polygon.shape == b.polygon.shape and np.allclose(a.polygon, b.polygon, atol=_SAME_M)
            and len(a.holes) == len(b.holes)
            and all(h.shape == g.shape and np.allclose(h, g, atol=_SAME_M) for h, g in zip(a.holes, b.holes, strict=True)))
    return same, abs(da - db)


def plane_changes(base: list[SitePlane], edited: list[SitePlane], building_ids: dict[int, int]) -> dict:
    """The truth of what changed between two plane lists of layouts related by ``building_ids``."""

    def keyed(planes: list[SitePlane], bmap: dict[int, int] | None) -> dict[tuple, SitePlane]:
        out: dict[tuple, SitePlane] = {}
        slot: dict[int | None, int] = {}
        for p in planes:
            b = p.building if bmap is None or p.building is None else bmap.get(p.building, ("gone", p.building))
            k = slot.get(p.building, 0)
            slot[p.building] = k + 1
            out[(b, k)] = p
        return out

    kb = keyed(base, building_ids)  # base keys in edited building ids
    ke = keyed(edited, None)
    kept, reshaped, moved, removed, new = [], [], [], [], []
    for key, p in kb.items():
        q = ke.get(key)
        if q is None:
            removed.append(p.id)
            continue
        same, dd = _same_plane(p, q)
        if dd is None:
            removed.append(p.id)
            new.append(q.id)
        elif dd > _SAME_M:
            moved.append({"base": p.id, "edited": q.id, "moved_m": dd})
        elif same:
            kept.append({"base": p.id, "edited": q.id})
        else:
            reshaped.append({"base": p.id, "edited": q.id})
    new += [q.id for key, q in ke.items() if key not in kb]
    return {"kept": kept, "reshaped": reshaped, "moved": moved, "removed": sorted(removed), "new": sorted(new),
            "base_planes": len(base), "edited_planes": len(edited)}


def generate_edited_city(params: CityParams = CityParams(), edits: Iterable[str] = EDITS, survey: int = 1,
                         progress: Callable[[float], None] | None = None) -> EditedCity:
    """The village of ``params`` with ``edits`` applied, surveyed afresh (survey ``survey`` draws its
    points from its own random stream, so even with no edits the samples differ from the base's).
    Deterministic for (params, edits, survey)."""
    check_params(params)
    rng = np.random.default_rng(int(params.seed))
    size = (float(params.size_m[0]), float(params.size_m[1]))
    base = make_layout(rng, size)
    edited, done, ids = edit_layout(base, edits)
    wd = float(params.wall_density)
    base_planes, edited_planes = site_planes(copy.deepcopy(base), wd), site_planes(copy.deepcopy(edited), wd)
    changes = plane_changes(base_planes, edited_planes, ids)
    city = sample_layout(params, np.random.default_rng([int(params.seed), int(survey)]), edited, progress)
    truth = dict(city.truth, edits=done, changes=changes)
    return EditedCity(DemoCity(city.xyz, city.rgb, city.labels, truth), changes, done, base_planes, edited_planes)


def survey_offset(xyz: np.ndarray, shift: tuple[float, float, float] = (0.4, 0.3, 0.0), yaw_deg: float = 1.0,
                  centre: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(points turned by ``yaw_deg`` about the vertical through ``centre`` (default: the XY centre of
    their bounding box) and shifted by ``shift`` (m; default 0.5 m horizontally), the (4, 4) matrix
    applied: ``p' = R (p - c) + c + shift``). Same dtype as ``xyz``."""
    pts = np.asarray(xyz, dtype=np.float64)
    if centre is None:
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
    c = np.asarray(centre, dtype=np.float64)
    t = math.radians(yaw_deg)
    rot = np.array([[math.cos(t), -math.sin(t), 0.0], [math.sin(t), math.cos(t), 0.0], [0.0, 0.0, 1.0]])
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = c + np.asarray(shift, dtype=np.float64) - rot @ c
    out = pts @ rot.T + m[:3, 3]
    return out.astype(np.asarray(xyz).dtype, copy=False), m

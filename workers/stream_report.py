"""The streaming report of a built map: Figure 5.9 (bytes and bandwidth over time) and Table 5.2.

For the two reference paths of :func:`workers.stream.auto_paths` (``roof``: straight across the
map just above the roofs; ``ground``: along the main street through the lowest cells)
flown at ``speed_mps``, six strategies are priced, all in gzip bytes as served:

- ``whole_map``: every feature at fine in one GLB, fetched before take-off;
- ``full_pvs``: on entering each cell its whole cell GLB (its PVS at the cell's own LOD);
- ``full_pvs_fine``: the same with every feature at fine;
- ``delta_fine`` / ``delta_coarse``: the first cell's set, then per transition the delta, with every
  feature forced to fine / coarse;
- ``delta_auto``: the first cell GLB, then the delta GLBs the server serves (per-cell L(φ,d) LOD);
- ``upgrade_auto``: the first cell GLB, then the upgrade GLBs the server serves (a client keeps the
  finer level it holds, so only what ``from``'s set does not cover is sent);
- ``cached_fine`` / ``cached_auto``: the client keeps everything it received during the flight and,
  on entering a cell, downloads only the items it does not cover yet (the missing route), with every
  feature at fine / at the cells' own levels;
- ``lookahead_auto``: the same client, each download also covering the cells the path enters within
  ``lookahead_s`` (2 s) after it, each feature at the finest level any of them wants (the missing
  route's ``ahead``);
- ``planned_auto``: the same client with the same lookahead on the path it knows, each item asked for
  at the finest level the rest of the path wants (the missing route's ``route``): every item once;
- ``path_union``: one GLB of the union of the visited cells' sets, each feature at the finest level
  any of them wants, fetched before take-off: what every strategy above at automatic LOD must
  deliver at least (``workers.stream.path_union``; the stream plan's ``strategies.path_union``).

:func:`stream_report` computes the numbers; :func:`write_stream_report` writes
``figure_5_9_<path>.png``, ``table_5_2.json``, ``table_5_2.md``, ``paths.json`` and ``plans.json`` into a folder.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tiles.cells import SetEncoder
from tiles.layout import MapLayout
from workers.celltiles import (
    content_dir,
    content_sets,
    force_level,
    load_cell_content,
    load_cell_sets,
    load_content_meshes,
)
from workers.navmap import LEVELS, NavParams, load_cells_json
from workers.stream import EncodedSizes, IndexSizes, Sizes, auto_paths, path_union, plan_stream, split_path

STRATEGIES: dict[str, str] = {
    "whole_map": "whole map up front (fine)",
    "full_pvs": "full PVS per cell",
    "full_pvs_fine": "full PVS per cell, fine LOD",
    "delta_fine": "delta, fine LOD",
    "delta_coarse": "delta, coarse LOD",
    "delta_auto": "delta, automatic LOD",
    "upgrade_auto": "upgrade deltas (finer kept), automatic LOD",
    "cached_fine": "client cache, fine LOD",
    "cached_auto": "client cache, automatic LOD",
    "lookahead_auto": "client cache with lookahead, automatic LOD",
    "planned_auto": "client cache with lookahead on a known route (each item once, at its finest level), automatic LOD",
    "path_union": "the path's union up front (lower bound), automatic LOD",
}
LOOKAHEAD_S = 2.0
PATH_LABELS = {"roof": "roof-top path (aerial cells just above the roofs)",
               "ground": "ground path (the lowest cells along the main street)"}


def _timeline(plan: dict) -> tuple[np.ndarray, np.ndarray]:
    """(times (K,), bytes (K,)) of a plan's downloads: the initial one at t = 0, then each transition."""
    t = np.array([0.0] + [x["t_s"] for x in plan["transitions"]])
    b = np.array([plan["initial_bytes"]] + [x["bytes"] for x in plan["transitions"]], dtype=np.float64)
    return t, b


def _peak_bandwidth(plan: dict, window_s: float = 1.0) -> float:
    """Most bytes downloaded in flight (transitions only) within any ``window_s``, per second."""
    t = np.array([x["t_s"] for x in plan["transitions"]])
    b = np.array([x["bytes"] for x in plan["transitions"]], dtype=np.float64)
    if not len(t):
        return 0.0
    cum = np.concatenate([[0.0], np.cumsum(b)])
    end = np.searchsorted(t, t + window_s, side="left")
    return float((cum[end] - cum[np.arange(len(t))]).max() / window_s)


def _up_front(split, size: int, duration: float, lod: str) -> dict:
    """The plan of sending ``size`` bytes before take-off and nothing in flight."""
    return {"cells": [v.cell for v in split.visits], "initial_bytes": int(size), "transitions": [],
            "total_bytes": int(size), "duration_s": duration, "mean_bandwidth_bps": round(size / duration, 3),
            "lod": lod}


def stream_report(map_dir: Path, speed_mps: float = 20.0, progress: Callable[[float], None] | None = None,
                  lookahead_s: float = LOOKAHEAD_S, paths: dict[str, np.ndarray] | None = None,
                  labels: dict[str, str] | None = None, sizes_from: str = "index") -> dict:
    """Table 5.2 as data, with every plan (``plans[path][strategy]``) and the paths used: the two
    reference paths of :func:`workers.stream.auto_paths`, or ``paths`` ({name: (N, 3) polyline},
    described by ``labels``).

    sizes_from: ``index``, the automatic-LOD files' sizes from the content index (the files served);
    ``encoded``, the same GLBs encoded on demand with the content stage's encoder (its centre and
    quantization, the map's navigation parameters), for a map whose content stage has not run: only
    the files the paths need are encoded, byte for byte what the content stage writes (tested).
    """
    from workers.pipeline import load_meshes

    def report(f: float) -> None:
        if progress is not None:
            progress(min(1.0, max(0.0, f)))

    map_dir = Path(map_dir)
    cells = load_cells_json(map_dir)["cells"]
    lo = np.array([c["min"] for c in cells], np.float64)
    hi = np.array([c["max"] for c in cells], np.float64)
    kinds = [c["kind"] for c in cells]
    neighbors = [c["neighbors"] for c in cells]
    meshes = load_content_meshes(map_dir)
    whole_meshes = load_meshes(map_dir) if MapLayout(map_dir).nav_pieces.is_file() else None
    if sizes_from == "index":
        index = load_cell_content(content_dir(map_dir))
        encoder = SetEncoder(meshes, center=np.asarray(index.center), quantize=index.quantized)
    elif sizes_from == "encoded":
        quantize = NavParams.from_json(load_cells_json(map_dir).get("params")).content.quantize
        encoder = SetEncoder(meshes, quantize=quantize)  # the content stage's encoder
    else:
        raise ValueError("sizes_from is index or encoded")
    sets = load_cell_sets(map_dir)
    fine = LEVELS.index("fine")
    auto_encoded = EncodedSizes(encoder, content_sets(sets, encoder), neighbors, whole_meshes=whole_meshes)
    whole = auto_encoded.whole(fine)
    sizes: dict[str, Sizes] = {"auto": IndexSizes(index) if sizes_from == "index" else auto_encoded,
                               "auto_encoded": auto_encoded,
                               "fine": EncodedSizes(encoder, force_level(sets, "fine"), neighbors),
                               "coarse": EncodedSizes(encoder, force_level(sets, "coarse"), neighbors)}
    if paths is None:
        paths, labels = auto_paths(lo, hi, kinds), PATH_LABELS
    labels = labels or {}
    rows, plans = [], {}
    for k, (name, path) in enumerate(paths.items()):
        split = split_path(lo, hi, path)
        duration = round(split.length_m / speed_mps, 6)
        union = auto_encoded.items(path_union(split, auto_encoded.sets))
        p = {
            "whole_map": _up_front(split, whole, duration, "fine"),
            "full_pvs": plan_stream(split, sizes["auto"], speed_mps, full_cells=True),
            "full_pvs_fine": plan_stream(split, sizes["fine"], speed_mps, lod="fine", full_cells=True),
            "delta_fine": plan_stream(split, sizes["fine"], speed_mps, lod="fine"),
            "delta_coarse": plan_stream(split, sizes["coarse"], speed_mps, lod="coarse"),
            "delta_auto": plan_stream(split, sizes["auto"], speed_mps),
            "upgrade_auto": plan_stream(split, sizes["auto"], speed_mps, deltas="upgrade"),
            "cached_fine": plan_stream(split, sizes["fine"], speed_mps, lod="fine", deltas="cached"),
            "cached_auto": plan_stream(split, sizes["auto_encoded"], speed_mps, deltas="cached"),
            "lookahead_auto": plan_stream(split, sizes["auto_encoded"], speed_mps, deltas="cached",
                                          lookahead_s=lookahead_s),
            "planned_auto": plan_stream(split, sizes["auto_encoded"], speed_mps, deltas="planned",
                                        lookahead_s=lookahead_s),
            "path_union": _up_front(split, union, duration, "auto"),
        }
        plans[name] = p
        for strategy, plan in p.items():
            rows.append({
                "path": name, "strategy": strategy, "label": STRATEGIES[strategy],
                "cells": len(plan["cells"]), "transitions": len(plan["transitions"]),
                "initial_bytes": plan["initial_bytes"], "total_bytes": plan["total_bytes"],
                "in_flight_bytes": plan["total_bytes"] - plan["initial_bytes"],
                "duration_s": plan["duration_s"], "mean_bandwidth_bps": plan["mean_bandwidth_bps"],
                "peak_bandwidth_1s_bps": round(_peak_bandwidth(plan), 1),
            })
        report((k + 1) / len(paths))
    return {
        "speed_mps": speed_mps, "lookahead_s": lookahead_s, "encoding": "gzip", "cells": len(cells),
        "strategies": list(STRATEGIES),
        "paths": {name: {"label": labels.get(name, name), "points": np.round(path, 4).tolist(),
                         "length_m": round(float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()), 3),
                         "outside_m": plans[name]["delta_auto"]["outside_m"],
                         "cells": len(plans[name]["delta_auto"]["cells"])}
                  for name, path in paths.items()},
        "rows": rows, "plans": plans,
    }


def markdown_table(doc: dict) -> str:
    """Table 5.2 as Markdown: one row per path and strategy."""
    lines = [f"Streaming along the reference paths at {doc['speed_mps']:g} m/s (bytes as sent with gzip; "
             f"lookahead {doc['lookahead_s']:g} s).", "",
             "| path | strategy | cells | initial kB | in flight kB | total kB | mean kB/s | peak kB/s (1 s) |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in doc["rows"]:
        lines.append(f"| {r['path']} | {r['label']} | {r['cells']} | {r['initial_bytes'] / 1e3:.1f} | "
                     f"{r['in_flight_bytes'] / 1e3:.1f} | {r['total_bytes'] / 1e3:.1f} | "
                     f"{r['mean_bandwidth_bps'] / 1e3:.1f} | {r['peak_bandwidth_1s_bps'] / 1e3:.1f} |")
    lines.append("")
    for name, p in doc["paths"].items():
        lines.append(f"- {name}: {p['label']}, {p['length_m']:.1f} m through {p['cells']} cells"
                     f" ({p['outside_m']:.1f} m in no cell).")
    return "\n".join(lines) + "\n"


def _figure(doc: dict, name: str, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plans = doc["plans"][name]
    duration = max(p["duration_s"] for p in plans.values())
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True, constrained_layout=True)
    bins = np.arange(0.0, np.ceil(duration) + 1.0, 1.0)
    for strategy, plan in plans.items():
        t, b = _timeline(plan)
        tt = np.concatenate([t, [duration]])
        cum = np.concatenate([np.cumsum(b), [b.sum()]])
        ax1.step(tt, cum / 1e3, where="post", label=STRATEGIES[strategy])
        per_s, _ = np.histogram(t, bins=bins, weights=b)
        ax2.stairs(per_s / 1e3, bins, label=STRATEGIES[strategy])
    ax1.set_yscale("log")
    ax1.set_ylabel("cumulative kB received")
    ax1.set_title(f"{doc['paths'][name]['label']}, {doc['speed_mps']:g} m/s")
    ax1.legend(fontsize=8)
    ax1.grid(True, which="both", alpha=0.3)
    ax2.set_yscale("symlog", linthresh=1.0)
    ax2.set_ylim(bottom=0.0)
    ax2.set_ylabel("bandwidth, kB/s (1 s bins)")
    ax2.set_xlabel("time along the path, s")
    ax2.grid(True, which="both", alpha=0.3)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def write_stream_report(map_dir: Path, out_dir: Path, speed_mps: float = 20.0,
                        progress: Callable[[float], None] | None = None, lookahead_s: float = LOOKAHEAD_S) -> dict:
    """Compute :func:`stream_report` and write its figures and tables into ``out_dir``; returns a summary."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = stream_report(map_dir, speed_mps, progress=None if progress is None else (lambda f: progress(0.8 * f)),
                        lookahead_s=lookahead_s)
    table = {k: v for k, v in doc.items() if k != "plans"}
    (out_dir / "table_5_2.json").write_text(json.dumps(table, indent=1))
    (out_dir / "table_5_2.md").write_text(markdown_table(doc))
    (out_dir / "paths.json").write_text(json.dumps(doc["paths"], indent=1))
    (out_dir / "plans.json").write_text(json.dumps(doc["plans"]))
    figures = []
    for name in doc["plans"]:
        path = out_dir / f"figure_5_9_{name}.png"
        _figure(doc, name, path)
        figures.append(str(path))
    if progress is not None:
        progress(1.0)
    return {"out": str(out_dir), "figures": figures, "tables": [str(out_dir / "table_5_2.json"),
                                                                 str(out_dir / "table_5_2.md")],
            "rows": doc["rows"]}

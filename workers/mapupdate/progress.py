"""Overall progress of a map update (:func:`workers.mapupdate.build.update_map`) from its stages.

The stages in the order they run and the share of an update's time each takes (the PVS of the
cells that can see the change dominates, as in a full navigation build; the diff is registration,
the scan's planes and matching)."""

from __future__ import annotations

from collections.abc import Callable

UPDATE_STAGES = ("diff", "cloud", "meshes", "tiles", "cells", "pvs", "content")
STAGE_WEIGHTS = {"diff": 0.12, "cloud": 0.02, "meshes": 0.06, "tiles": 0.04, "cells": 0.02, "pvs": 0.56,
                 "content": 0.18}


def update_progress() -> Callable[[str, float], float]:
    """``overall(stage, fraction)``: the update's progress in [0, 1], monotone over the calls (a stage
    not named above keeps the progress where it is)."""
    last = [0.0]

    def overall(stage: str, fraction: float) -> float:
        if stage in STAGE_WEIGHTS:
            done = sum(STAGE_WEIGHTS[s] for s in UPDATE_STAGES[:UPDATE_STAGES.index(stage)])
            last[0] = max(last[0], min(1.0, done + STAGE_WEIGHTS[stage] * min(max(fraction, 0.0), 1.0)))
        return last[0]

    return overall

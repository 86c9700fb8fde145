"""A procedural urban training village sampled like a LiDAR survey, with exact ground truth.

The village follows the pattern of a combined-arms collective training facility (a MOUT site): a
main street canyon between two rows of 2–4 storey buildings facing each other across 12–16 m,
cross streets cutting the rows into blocks, a rear row of halls behind back lanes, flat and gable
roofs, a slightly sloped ground plane, trees and vehicles. Every wall, roof facet and the ground is
a planar polygon recorded in the truth; trees and vehicles are recorded as clutter objects.

Frames. The layout is built in a *site* frame (x along the main street, y across it, z up, metres,
origin at the south-west corner of the site on the ground plane), turned by ``rotation_deg`` about
z into the *local* frame and shifted by :data:`FRAME_ORIGIN` (UTM zone 18N, EPSG:32618, near Fort
Indiantown Gap, Pennsylvania) into the *absolute* frame of the cloud: ``absolute = local + origin``.

Code: the layout and its planes in workers/democity/layout.py, the survey's points in
workers/democity/sampling.py, the ground truth in workers/democity/truth.py, generation and writing
in workers/democity/city.py, the constants and parameters in workers/democity/model.py.
"""

from workers.democity.city import generate_city, truth_path_for, write_demo_city
from workers.democity.model import (
    CRS,
    FRAME_ORIGIN,
    LABEL_CLUTTER,
    LABEL_OUTLIER,
    MAX_OUTLIER_FRACTION,
    MAX_POINTS,
    MAX_SIGMA_M,
    MIN_POINTS,
    PLANE_KINDS,
    SIZE_LIMITS_M,
    STOREY_M,
    TRUTH_SCHEMA,
    CityParams,
    DemoCity,
)

__all__ = [
    "CRS", "FRAME_ORIGIN", "LABEL_CLUTTER", "LABEL_OUTLIER", "MAX_OUTLIER_FRACTION", "MAX_POINTS", "MAX_SIGMA_M",
    "MIN_POINTS", "PLANE_KINDS", "SIZE_LIMITS_M", "STOREY_M", "TRUTH_SCHEMA", "CityParams", "DemoCity",
    "generate_city", "truth_path_for", "write_demo_city",
]

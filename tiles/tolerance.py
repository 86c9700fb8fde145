"""The geometric tolerances of navtiles, one name for each meaning (as ``trimesh.constants.tol``).

Every geometric comparison in workers/ and tiles/ that needs an epsilon takes it from ``tol``:
two tests that mean the same thing (a triangle is degenerate, a point lies in a box, a count is
rounded up) use the same field, so they cannot drift apart. Fields with equal values are kept apart
when their meanings or units differ (a length in metres against a ratio against lattice units).

Changing a value changes outputs (tile boxes, cell lattices, path splits): the values are part of
the format's reproducibility, so a change is a format change.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Tolerance", "tol"]


@dataclass(frozen=True)
class Tolerance:
    """Named epsilons. Units are given per field; "relative" ones multiply the scale of the
    quantities compared (a coordinate's magnitude, a longest edge, a reference value)."""

    zero: float = 1e-12
    """Floating-point zero (dimensionless, relative): a quantity this small against its own scale is
    round-off, e.g. a triangle's doubled area below ``zero`` × its longest edge², a determinant, the
    sine between collinear edges, or the padding a box needs for float64 coordinate round-off
    (``zero`` × the largest coordinate). Also the floor of a norm that a vector is divided by, and the
    margin by which one fraction must beat another to count as better."""

    tiny: float = 1e-300
    """Divisor floor (dimensionless): the smallest value a denominator is raised to, only so that 0/0
    gives 0 rather than NaN; never a geometric threshold."""

    length: float = 1e-9
    """Zero length (metres): a vector, segment or extent shorter than this has no length, and points
    closer than this to a box, edge or circle count as touching it."""

    rel: float = 1e-9
    """Relative geometric tolerance (dimensionless): values that agree to this fraction of their size
    are equal, e.g. a unit factor against its reference, a containment test's relative part, unit box
    axes whose determinant is below it (linearly dependent), a side widened so its far edge is inside."""

    snap: float = 1e-9
    """Rounding slack (in the units of the quotient: cells, pixels, steps, turns): before a float
    quotient is rounded up (down) to an integer count, it is moved down (up) by this much, so an exact
    multiple spoilt by round-off does not gain one."""

    voxel: float = 1e-7
    """Voxel-lattice slack (lattice units, i.e. voxels): closed ranges are widened by this before they
    are turned into voxel indices, so a box or triangle that ends exactly on a voxel face reaches it."""

    angle: float = 1e-9
    """Zero angle (radians): a turn this much beyond an allowed one is round-off and still allowed."""

    contain: float = 1e-6
    """Containment slack (metres): a point this far outside a box, interval or disk still lies in it
    (the absolute part of a containment test)."""

    box_pad: float = 1e-3
    """Box padding (metres): every bounding volume grows by this beyond what it must hold, so no
    half-axis is zero, float32 decoding of the content stays inside, and parents strictly hold children."""

    planar_cos: float = 1.0 - 1e-9
    """Parallel normals (cosine, dimensionless): unit face normals whose dot product with a mean normal
    is at least this are parallel to it, and a mesh all of whose normals are is planar."""

    merge: float = 1e-4
    """Merge distance (metres): vertices are welded on a grid of this pitch, so points closer than it
    (after rounding) are one point."""

    volume: float = 1e-9
    """Zero volume (cubic metres): a closed hull with less volume than this is flat."""


tol = Tolerance()
"""The one instance every module uses."""

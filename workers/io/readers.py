"""``read_point_cloud``: one entry point over the per-format readers."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from schemas.errors import InputError
from workers.io.formats import PointCloud, detect_format, normalise_format
from workers.io.las import read_las
from workers.io.npy import read_npy
from workers.io.pcd import read_pcd
from workers.io.ply import read_ply
from workers.io.text import read_text


def read_point_cloud(
    path: Path,
    *,
    fmt: str | None = None,
    max_points: int | None = None,
    progress: Callable[[float], None] | None = None,
    name: str | None = None,
) -> PointCloud:
    """Read a point cloud; the format comes from ``fmt`` or else the file extension.

    max_points: the header's point count (or, for text, the lines read so far) beyond this raises
    TooLargeError ``too_many_points`` before the body is read.
    progress: called with the fraction read, non-decreasing, ending at 1.0.
    name: the file's name as the user knows it, for error messages (default: the path's name).
    Raises InputError with code ``empty_file``, ``truncated_file``, ``malformed_file`` or
    ``unsupported_format``.
    """
    path = Path(path)
    kind = normalise_format(fmt) if fmt is not None else detect_format(path.name)
    if not path.is_file():
        raise InputError(f"'{path}' is not a readable file.", code="file_not_found",
                         details={"path": str(path)})
    if kind in ("las", "laz"):
        cloud = read_las(path, max_points=max_points, progress=progress, name=name)
    elif kind == "ply":
        cloud = read_ply(path, max_points=max_points, progress=progress, name=name)
    elif kind == "pcd":
        cloud = read_pcd(path, max_points=max_points, progress=progress, name=name)
    elif kind == "npy":
        cloud = read_npy(path, max_points=max_points, progress=progress, name=name)
    else:
        cloud = read_text(path, fmt=kind, max_points=max_points, progress=progress, name=name)
    return cloud

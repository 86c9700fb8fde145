"""Small synthetic point-cloud files, good and bad, for tests of the readers, ingest and upload API.

Public API (stable; import it as ``from tests.data_gen import ...``):

- ``sample_cloud(n, seed=0, rgb=True, origin=..., size=...) -> (xyz, rgb)``: a seeded cloud of
  ``n`` points (two planes and a box of scatter) as (n, 3) float64 and (n, 3) uint8 (or None).
- ``write_sample(directory, fmt="las", n=1000, seed=0, rgb=True, units="m", name=None) -> Path``:
  a valid file of any writer format (``workers.io.WRITER_FORMATS``).
- ``BAD_INPUTS``: kind -> (expected HTTP status, expected error code), one entry per bad input.
- ``BAD_INPUT_FORM``: kind -> extra multipart form fields the upload needs (e.g. ``{"units": ...}``).
- ``TOO_MANY_POINTS_LIMIT``: the point limit the ``too_many_points*`` kinds exceed by one by default.
- ``make_bad_file(kind, directory, *, limit=TOO_MANY_POINTS_LIMIT) -> Path``: writes the file of
  ``kind``. For the ``too_many_points*`` kinds, configure ``max_points = limit`` in the code under test.
- ``minimal_png() -> bytes``: a valid 1 x 1 PNG image.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from workers.io.writers import write_las, write_pcd, write_ply, write_point_cloud, write_text

TOO_MANY_POINTS_LIMIT = 1000
UNKNOWN_UNITS = "furlong"

BAD_INPUTS: dict[str, tuple[int, str]] = {
    "empty_file": (400, "empty_file"),
    "zero_points_las": (400, "empty_file"),
    "header_only_csv": (400, "empty_file"),
    "truncated_las": (400, "truncated_file"),
    "truncated_las_header": (400, "truncated_file"),
    "truncated_laz": (400, "truncated_file"),
    "truncated_ply": (400, "truncated_file"),
    "truncated_pcd": (400, "truncated_file"),
    "truncated_pcd_compressed": (400, "truncated_file"),
    "png_as_las": (400, "malformed_file"),
    "las_as_ply": (400, "malformed_file"),
    "garbage_pcd": (400, "malformed_file"),
    "text_as_npy": (400, "malformed_file"),
    "png_file": (400, "unsupported_format"),
    "nan_coordinates": (400, "non_finite_coordinates"),
    "inf_coordinates": (400, "non_finite_coordinates"),
    "single_point": (400, "too_few_points"),
    "identical_points": (400, "degenerate_cloud"),
    "huge_coordinates": (400, "coordinates_out_of_range"),
    "huge_extent": (400, "coordinates_out_of_range"),
    "too_many_points": (413, "too_many_points"),
    "too_many_points_xyz": (413, "too_many_points"),
    "unknown_units": (400, "unknown_units"),
}

BAD_INPUT_FORM: dict[str, dict[str, str]] = {
    "unknown_units": {"units": UNKNOWN_UNITS},
}


def sample_cloud(
    n: int,
    *,
    seed: int = 0,
    rgb: bool = True,
    origin: tuple[float, float, float] = (1000.0, 2000.0, 10.0),
    size: tuple[float, float, float] = (40.0, 30.0, 12.0),
) -> tuple[np.ndarray, np.ndarray | None]:
    """A seeded cloud: half on a ground plane, a quarter on a wall, a quarter scattered in the box.

    Returns xyz (n, 3) float64 rounded to millimetres (so LAS stores it exactly) and rgb (n, 3) uint8
    or None.
    """
    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    xyz = np.zeros((n, 3), dtype=np.float64)
    ground = n // 2
    wall = n // 4
    xyz[:ground, 0] = rng.uniform(0, sx, ground)
    xyz[:ground, 1] = rng.uniform(0, sy, ground)
    xyz[ground : ground + wall, 0] = rng.uniform(0, sx, wall)
    xyz[ground : ground + wall, 1] = sy / 2
    xyz[ground : ground + wall, 2] = rng.uniform(0, sz, wall)
    rest = n - ground - wall
    xyz[ground + wall :] = rng.uniform(0, 1, (rest, 3)) * np.array(size)
    xyz = np.round(xyz + np.array(origin), 3)
    colours = rng.integers(0, 256, (n, 3)).astype(np.uint8) if rgb else None
    return xyz, colours


_EXTENSIONS = {"ply-ascii": "ply", "ply-be": "ply", "pcd-ascii": "pcd", "pcd-compressed": "pcd"}


def write_sample(
    directory: Path,
    fmt: str = "las",
    n: int = 1000,
    *,
    seed: int = 0,
    rgb: bool = True,
    units: str = "m",
    name: str | None = None,
) -> Path:
    """Write a valid :func:`sample_cloud` file of writer format ``fmt`` into ``directory``; returns its path."""
    xyz, colours = sample_cloud(n, seed=seed, rgb=rgb)
    ext = _EXTENSIONS.get(fmt, fmt)
    path = Path(directory) / (name or f"sample_{fmt}.{ext}")
    write_point_cloud(path, xyz, colours, fmt=fmt, units=units)
    return path


def minimal_png() -> bytes:
    """A valid 1 x 1 white RGB PNG image."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\x00\xff\xff\xff")
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _cut(path: Path, keep: float) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path


def _empty_file(d: Path, limit: int) -> Path:
    path = d / "empty.las"
    path.write_bytes(b"")
    return path


def _zero_points_las(d: Path, limit: int) -> Path:
    path = d / "zero_points.las"
    write_las(path, np.zeros((0, 3)))
    return path


def _header_only_csv(d: Path, limit: int) -> Path:
    path = d / "header_only.csv"
    path.write_text("x,y,z,red,green,blue\n")
    return path


def _truncated_las(d: Path, limit: int) -> Path:
    return _cut(write_sample(d, "las", 500, name="truncated.las"), 0.7)


def _truncated_las_header(d: Path, limit: int) -> Path:
    path = write_sample(d, "las", 50, name="truncated_header.las")
    path.write_bytes(path.read_bytes()[:150])
    return path


def _truncated_laz(d: Path, limit: int) -> Path:
    return _cut(write_sample(d, "laz", 900, name="truncated.laz"), 0.6)


def _truncated_ply(d: Path, limit: int) -> Path:
    return _cut(write_sample(d, "ply", 500, name="truncated.ply"), 0.7)


def _truncated_pcd(d: Path, limit: int) -> Path:
    return _cut(write_sample(d, "pcd", 500, name="truncated.pcd"), 0.7)


def _truncated_pcd_compressed(d: Path, limit: int) -> Path:
    return _cut(write_sample(d, "pcd-compressed", 900, name="truncated_compressed.pcd"), 0.8)


def _png_as_las(d: Path, limit: int) -> Path:
    path = d / "image.las"
    path.write_bytes(minimal_png())
    return path


def _las_as_ply(d: Path, limit: int) -> Path:
    las = write_sample(d, "las", 200, name="really_las.las")
    path = d / "really_las.ply"
    las.rename(path)
    return path


def _garbage_pcd(d: Path, limit: int) -> Path:
    path = d / "garbage.pcd"
    path.write_bytes(np.random.default_rng(7).integers(0, 256, 4096).astype(np.uint8).tobytes())
    return path


def _text_as_npy(d: Path, limit: int) -> Path:
    path = d / "points.npy"
    path.write_text("1 2 3\n4 5 6\n")
    return path


def _png_file(d: Path, limit: int) -> Path:
    path = d / "image.png"
    path.write_bytes(minimal_png())
    return path


def _nan_coordinates(d: Path, limit: int) -> Path:
    xyz, colours = sample_cloud(200, seed=3)
    xyz[[17, 120], 1] = np.nan
    path = d / "nan.ply"
    write_ply(path, xyz, colours)
    return path


def _inf_coordinates(d: Path, limit: int) -> Path:
    xyz, _ = sample_cloud(200, seed=4, rgb=False)
    xyz[42, 2] = np.inf
    xyz[43, 0] = -np.inf
    path = d / "inf.npy"
    np.save(path, xyz)
    return path


def _single_point(d: Path, limit: int) -> Path:
    path = d / "single.xyz"
    write_text(path, np.array([[1.0, 2.0, 3.0]]))
    return path


def _identical_points(d: Path, limit: int) -> Path:
    path = d / "identical.csv"
    write_text(path, np.tile([[12.5, -3.25, 7.0]], (100, 1)), delimiter=",", header=True)
    return path


def _huge_coordinates(d: Path, limit: int) -> Path:
    xyz, colours = sample_cloud(200, seed=5, origin=(1e12, 1e12, 0.0))
    path = d / "huge.ply"
    write_ply(path, xyz, colours)
    return path


def _huge_extent(d: Path, limit: int) -> Path:
    xyz, colours = sample_cloud(200, seed=6, size=(250_000.0, 30.0, 12.0))
    path = d / "huge_extent.pcd"
    write_pcd(path, xyz, colours)
    return path


def _too_many_points(d: Path, limit: int) -> Path:
    return write_sample(d, "las", limit + 1, name="too_many.las")


def _too_many_points_xyz(d: Path, limit: int) -> Path:
    return write_sample(d, "xyz", limit + 1, name="too_many.xyz")


def _unknown_units(d: Path, limit: int) -> Path:
    return write_sample(d, "las", 300, name="fine_but_bad_units.las")


_MAKERS: dict[str, Callable[[Path, int], Path]] = {
    "empty_file": _empty_file,
    "zero_points_las": _zero_points_las,
    "header_only_csv": _header_only_csv,
    "truncated_las": _truncated_las,
    "truncated_las_header": _truncated_las_header,
    "truncated_laz": _truncated_laz,
    "truncated_ply": _truncated_ply,
    "truncated_pcd": _truncated_pcd,
    "truncated_pcd_compressed": _truncated_pcd_compressed,
    "png_as_las": _png_as_las,
    "las_as_ply": _las_as_ply,
    "garbage_pcd": _garbage_pcd,
    "text_as_npy": _text_as_npy,
    "png_file": _png_file,
    "nan_coordinates": _nan_coordinates,
    "inf_coordinates": _inf_coordinates,
    "single_point": _single_point,
    "identical_points": _identical_points,
    "huge_coordinates": _huge_coordinates,
    "huge_extent": _huge_extent,
    "too_many_points": _too_many_points,
    "too_many_points_xyz": _too_many_points_xyz,
    "unknown_units": _unknown_units,
}
assert set(_MAKERS) == set(BAD_INPUTS)


def make_bad_file(kind: str, directory: Path, *, limit: int = TOO_MANY_POINTS_LIMIT) -> Path:
    """Write the bad input ``kind`` (a key of :data:`BAD_INPUTS`) into ``directory``; returns its path.

    ``limit``: the point limit the ``too_many_points*`` kinds exceed (they write ``limit + 1`` points).
    """
    if kind not in _MAKERS:
        raise KeyError(f"unknown bad input {kind!r}; choose one of {', '.join(BAD_INPUTS)}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    return _MAKERS[kind](directory, limit)


def city_triangles(seed: int, points: int, size_m: tuple[float, float]):
    """A seeded demo city in map-local coordinates: its fine triangles (planes, then the residual pieces
    as features ``-1 - i``), their features and the points."""
    from workers.democity import FRAME_ORIGIN, CityParams, generate_city
    from workers.meshes import plane_meshes, residual_meshes
    from workers.pipeline import triangles_of
    from workers.planes import PlaneParams, extract_planes

    city = generate_city(CityParams(seed=seed, points=points, size_m=size_m))
    xyz = city.xyz - np.asarray(FRAME_ORIGIN)
    planes = extract_planes(xyz, PlaneParams(sigma_m=0.03))
    meshes = plane_meshes(planes.planes)
    residual = residual_meshes(xyz[planes.labels < 0])
    fine = {fid: (m["fine"].vertices, m["fine"].faces) for fid, m in sorted(meshes.items())}
    fine.update({-1 - i: (p["fine"].vertices, p["fine"].faces) for i, p in enumerate(residual.pieces)})
    tri, feature = triangles_of(fine)
    return tri, feature, xyz


def small_city_triangles(seed: int = 5, points: int = 150_000):
    """A seeded 100 m x 80 m demo city: its fine triangles (planes and residual pieces) and points."""
    tri, _feature, xyz = city_triangles(seed, points, (100.0, 80.0))
    return tri, xyz


def village(density_per_m2: float, *, seed: int = 11, size_m: tuple[float, float] = (130.0, 100.0),
            sigma_m: float = 0.03):
    """A seeded generated village (``workers.democity``) at ``density_per_m2`` points per m² of its site.

    Returns (xyz (N, 3) map-local metres, the village's :class:`workers.democity.DemoCity`). The
    site is at least 13,000 m² so 8 points/m² reaches the generator's minimum of 100,000 points.
    """
    import numpy as np

    from workers.democity import FRAME_ORIGIN, CityParams, generate_city

    city = generate_city(CityParams(seed=seed, points=int(round(density_per_m2 * size_m[0] * size_m[1])),
                                    size_m=size_m, sigma_m=sigma_m))
    return city.xyz - np.asarray(FRAME_ORIGIN), city


def free_street_points(city, n: int, *, low_m: float, high_m: float, away_m: float, seed: int = 0):
    """Seeded points over the streets of a :func:`village`, ``low_m`` to ``high_m`` above the true
    ground, at least ``away_m`` (horizontally) from every point of every non-ground surface (walls,
    vehicles, trees) lower than ``high_m`` + ``away_m`` above the ground. Returns (M, 3) map-local
    metres (M <= n) and their heights above the ground (M,).
    """
    import numpy as np
    from scipy.spatial import cKDTree

    from workers.democity import FRAME_ORIGIN, LABEL_OUTLIER

    t = city.truth
    origin = np.asarray(FRAME_ORIGIN)
    xyz = city.xyz - origin
    slope = np.asarray(t["ground_slope"])
    ground_ids = [p["id"] for p in t["planes"] if p["kind"] == "ground"]
    on_ground = np.isin(city.labels, ground_ids)
    rng = np.random.default_rng(seed)
    boxes = [(np.min(np.asarray(s["polygon"])[:, :2] - origin[:2], axis=0),
              np.max(np.asarray(s["polygon"])[:, :2] - origin[:2], axis=0)) for s in t["streets"]]
    area = np.array([np.prod(b[1] - b[0]) for b in boxes])
    pick = rng.choice(len(boxes), n, p=area / area.sum())
    lo = np.array([boxes[i][0] for i in pick])
    hi = np.array([boxes[i][1] for i in pick])
    xy = lo + rng.random((n, 2)) * (hi - lo)
    g = xy @ slope
    other = xyz[~on_ground & (city.labels != LABEL_OUTLIER)]
    other = other[other[:, 2] - other[:, :2] @ slope < high_m + away_m]
    d, _ = cKDTree(other[:, :2]).query(xy)
    keep = d >= away_m
    h = rng.uniform(low_m, high_m, n)[keep]
    return np.column_stack([xy[keep], g[keep] + h]), h

"""NPY reader: (N, 3) or (N, >=6) numeric arrays, or structured arrays with x, y, z fields."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from workers.io.colour import numbers_to_uint8
from workers.io.formats import PointCloud, check_point_limit, empty, malformed, truncated

_COLOUR_FIELDS = (("red", "green", "blue"), ("r", "g", "b"))


def read_npy(
    path: Path,
    *,
    max_points: int | None = None,
    progress: Callable[[float], None] | None = None,
    name: str | None = None,
) -> PointCloud:
    """Read an ``.npy`` array without pickles: columns x y z [r g b] or fields x, y, z [red, green, blue].

    The header's shape is checked against ``max_points`` before the data is read (memory-mapped).
    Returns PointCloud with xyz (N, 3) float64 and rgb (N, 3) uint8 or None.
    """
    path = Path(path)
    name = name or path.name
    size = path.stat().st_size
    if size == 0:
        raise empty(name, "npy", "0 bytes")
    with open(path, "rb") as f:
        head = f.read(16)
        f.seek(0)
        try:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            else:
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            data_offset = f.tell()
        except Exception as e:  # numpy's header parser raises ValueError, SyntaxError, tokenize's TokenError...
            raise malformed(name, "npy", head, f"the NPY header cannot be read ({e})") from e
    if dtype.hasobject:
        raise malformed(name, "npy", head, "it holds Python objects; save a numeric array")
    if any(d < 0 for d in shape):
        raise malformed(name, "npy", head, f"the shape {shape} has a negative dimension")
    structured = dtype.names is not None
    names: tuple[str, ...] = dtype.names if dtype.names is not None else ()
    if structured:
        if len(shape) != 1 or not {"x", "y", "z"} <= set(names):
            raise malformed(name, "npy", head, f"a structured array needs fields x, y, z and shape (N,), "
                            f"got fields {list(names)} shape {shape}")
        read = ["x", "y", "z"] + next((list(t) for t in _COLOUR_FIELDS if set(t) <= set(names)), [])
        odd = [f for f in read if dtype[f].kind not in "fiu" or dtype[f].shape != ()]
        if odd:
            raise malformed(name, "npy", head, "fields " + ", ".join(f"{f} ({dtype[f]})" for f in odd)
                            + " are not single numbers")
    elif len(shape) != 2 or not (shape[1] == 3 or shape[1] >= 6) or dtype.kind not in "fiu":
        raise malformed(name, "npy", head, f"expected a numeric array of shape (N, 3) or (N, >=6), "
                        f"got {dtype} {shape}")
    n = int(shape[0])
    if n == 0:
        raise empty(name, "npy", "the array has 0 rows")
    check_point_limit(n, max_points)
    expected = data_offset + int(np.prod(shape)) * dtype.itemsize
    if size < expected:
        raise truncated(name, "npy", expected, size, f"an array of shape {shape}")
    data = np.memmap(path, dtype=dtype, mode="r", offset=data_offset, shape=shape,
                     order="F" if fortran else "C")
    rgb = None
    if structured:
        xyz = np.column_stack([np.asarray(data[a], dtype=np.float64) for a in "xyz"])
        for triple in _COLOUR_FIELDS:
            if set(triple) <= set(names):
                rgb = numbers_to_uint8(np.column_stack([np.asarray(data[c]) for c in triple]))
                break
    else:
        xyz = np.array(data[:, :3], dtype=np.float64, order="C")
        if len(shape) == 2 and shape[1] >= 6:  # checked above: (N, 3) or (N, >=6)
            rgb = numbers_to_uint8(np.asarray(data[:, 3:6]))
    del data
    if progress is not None:
        progress(1.0)
    return PointCloud(xyz=xyz, rgb=rgb, units=None, source_format="npy")

"""Point-cloud formats: names, extension detection and the in-memory :class:`PointCloud`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import PurePath

import numpy as np

from schemas.errors import InputError, TooLargeError

SUPPORTED_FORMATS: tuple[str, ...] = ("las", "laz", "ply", "pcd", "xyz", "csv", "npy")

# extension (lower case, without the dot) -> format name
EXTENSIONS: dict[str, str] = {
    "las": "las",
    "laz": "laz",
    "ply": "ply",
    "pcd": "pcd",
    "xyz": "xyz",
    "txt": "xyz",
    "csv": "csv",
    "npy": "npy",
}

# leading bytes of each binary/text format, used to say what a mislabelled file really is
_MAGIC: tuple[tuple[bytes, str], ...] = (
    (b"LASF", "las"),
    (b"ply\n", "ply"),
    (b"ply\r\n", "ply"),
    (b"\x93NUMPY", "npy"),
    (b"# .PCD", "pcd"),
    (b"VERSION", "pcd"),
    (b"\x89PNG", "png"),
    (b"\xff\xd8\xff", "jpeg"),
    (b"PK\x03\x04", "zip"),
    (b"\x1f\x8b", "gzip"),
    (b"%PDF", "pdf"),
    (b"GIF8", "gif"),
)


@dataclass(frozen=True)
class PointCloud:
    """A point cloud as read from a file, before unit scaling.

    xyz: (N, 3) float64 coordinates in file units (LAS scale/offset applied).
    rgb: (N, 3) uint8 colours, or None when the file has none.
    units: "m" | "ft" | "us-ft" when the file states its (horizontal) units, else None.
    source_format: one of :data:`SUPPORTED_FORMATS`.
    dropped: entries without a return that the reader dropped (NaN pixels of organised PCD clouds).
    vertical_units: the unit of z when the file states it (LAS: a compound CRS's vertical part or
        VerticalUnitsGeoKey), else None.
    crs: the CRS the file states (``EPSG:n`` or WKT2, see :func:`workers.geo.crs_label`), else None;
        whether it places the map is :func:`workers.ingest.prepare_cloud`'s to decide.
    """

    xyz: np.ndarray
    rgb: np.ndarray | None
    units: str | None
    source_format: str
    dropped: int = 0
    vertical_units: str | None = None
    crs: str | None = None

    def __len__(self) -> int:
        return int(self.xyz.shape[0])


def detect_format(filename: str) -> str:
    """The format name of ``filename`` from its extension (case-insensitive; ``.txt`` reads as xyz).

    Raises InputError ``unsupported_format`` listing the supported extensions.
    """
    suffix = PurePath(filename).suffix.lower().lstrip(".")
    fmt = EXTENSIONS.get(suffix)
    if fmt is None:
        allowed = sorted(EXTENSIONS)
        shown = f"'.{suffix}'" if suffix else "no extension"
        raise InputError(
            f"Unsupported point-cloud file type ({shown}); upload one of "
            + ", ".join("." + e for e in allowed)
            + ".",
            code="unsupported_format",
            details={"extension": suffix or None, "supported": list(SUPPORTED_FORMATS),
                     "extensions": allowed},
        )
    return fmt


def normalise_format(fmt: str) -> str:
    """Validate an explicit format name (``"txt"`` maps to ``"xyz"``); InputError ``unsupported_format``."""
    name = fmt.lower().lstrip(".")
    name = EXTENSIONS.get(name, name)
    if name not in SUPPORTED_FORMATS:
        raise InputError(
            f"Unsupported point-cloud format '{fmt}'; use one of {', '.join(SUPPORTED_FORMATS)}.",
            code="unsupported_format",
            details={"format": fmt, "supported": list(SUPPORTED_FORMATS)},
        )
    return name


def sniff_format(head: bytes) -> str | None:
    """Best guess of what a file is from its first bytes (``None`` when unknown)."""
    for magic, name in _MAGIC:
        if head.startswith(magic):
            return name
    return None


def malformed(path_name: str, fmt: str, head: bytes, reason: str) -> InputError:
    """The ``malformed_file`` error for a file whose content is not the format its name claims."""
    detected = sniff_format(head)
    hint = ""
    if detected is not None and detected != fmt:
        hint = f" The content looks like {detected.upper()}"
        hint += "; rename the file with the matching extension." if detected in EXTENSIONS else "."
    return InputError(
        f"'{path_name}' is not a valid {fmt.upper()} file: {reason}.{hint}",
        code="malformed_file",
        details={"expected": fmt, "detected": detected, "reason": reason},
    )


def truncated(path_name: str, fmt: str, expected_bytes: int | None, actual_bytes: int, what: str) -> InputError:
    """The ``truncated_file`` error: the body is shorter than the header promises."""
    return InputError(
        f"'{path_name}' is truncated: the {fmt.upper()} header promises {what} but the file ends early "
        f"({actual_bytes} bytes). Upload the complete file.",
        code="truncated_file",
        details={"expected_bytes": expected_bytes, "actual_bytes": actual_bytes, "format": fmt},
    )


def empty(path_name: str, fmt: str, reason: str) -> InputError:
    """The ``empty_file`` error (0 bytes, or a valid header announcing zero points)."""
    return InputError(
        f"'{path_name}' holds no points ({reason}). Upload a file with points.",
        code="empty_file",
        details={"format": fmt, "reason": reason},
    )


def check_point_limit(points: int, max_points: int | None) -> None:
    """Raise TooLargeError ``too_many_points`` when ``points`` exceeds ``max_points`` (None: no limit)."""
    if max_points is not None and points > max_points:
        raise TooLargeError(
            f"The cloud has {points} points, more than the limit of {max_points}; "
            "thin or split it before uploading.",
            code="too_many_points",
            details={"points": int(points), "limit": int(max_points)},
        )

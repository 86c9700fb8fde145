"""Point-cloud readers and writers for LAS, LAZ, PLY, PCD, XYZ/CSV and NPY.

``read_point_cloud`` returns a :class:`PointCloud` in file units; ``write_point_cloud`` writes one.
Errors are :class:`schemas.errors.InputError` (or ``TooLargeError``) with stable codes:
``empty_file``, ``truncated_file``, ``malformed_file``, ``unsupported_format``, ``too_many_points``.
"""

from workers.io.formats import SUPPORTED_FORMATS, PointCloud, detect_format
from workers.io.readers import read_point_cloud
from workers.io.writers import WRITER_FORMATS, write_point_cloud

__all__ = [
    "SUPPORTED_FORMATS",
    "WRITER_FORMATS",
    "PointCloud",
    "detect_format",
    "read_point_cloud",
    "write_point_cloud",
]

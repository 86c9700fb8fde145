"""Conversions of stored colour channels to (N, 3) uint8."""

from __future__ import annotations

import numpy as np


def wide_to_uint8(wide: np.ndarray) -> np.ndarray:
    """16-bit colours (N, 3) to uint8: the high byte, unless every value fits 8 bits (then kept as is).

    Some producers (e.g. the Autzen sample) store 8-bit values in the 16-bit LAS fields.
    """
    wide = np.asarray(wide)
    if wide.size == 0 or int(wide.max()) <= 255:
        return wide.astype(np.uint8)
    return (wide >> 8).astype(np.uint8)


def numbers_to_uint8(values: np.ndarray) -> np.ndarray | None:
    """Colour channels given as numbers (N, 3) to uint8, or None when they cannot be colours.

    Integers 0..255 are kept; fractions all within 0..1 (Open3D style) are scaled by 255; integers
    up to 65535 are taken as 16-bit and shifted down. Negative, non-finite or larger values: None.
    """
    values = np.asarray(values)
    if values.size == 0:
        return values.reshape(-1, 3).astype(np.uint8)
    if values.dtype.kind in "iu":
        ilo, ihi = int(values.min()), int(values.max())
        if ilo < 0 or ihi > 65535:
            return None
        return values.astype(np.uint8) if ihi <= 255 else (values >> 8).astype(np.uint8)
    values = values.astype(np.float64, copy=False)
    if not np.isfinite(values).all():
        return None
    lo, hi = float(values.min()), float(values.max())
    if lo < 0.0 or hi > 65535.0:
        return None
    integral = bool(np.all(values == np.round(values)))
    if not integral and hi <= 1.0:
        return np.round(values * 255.0).astype(np.uint8)
    if not integral:
        return None if hi > 255.0 else np.round(values).astype(np.uint8)
    if hi <= 255.0:
        return values.astype(np.uint8)
    return (values.astype(np.uint32) >> 8).astype(np.uint8)

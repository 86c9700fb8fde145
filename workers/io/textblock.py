"""Fast parsing of blocks of numeric text lines into (rows, columns) float64 tables."""

from __future__ import annotations

import io

import numpy as np


class TextTableError(ValueError):
    """A block did not parse as a table; ``line`` is the 0-based line within the block, ``text`` that line."""

    def __init__(self, message: str, line: int, text: str):
        super().__init__(message)
        self.line = line
        self.text = text


def parse_table(block: bytes, columns: int, delimiter: str | None = None) -> np.ndarray:
    """Parse ``block`` (complete lines, each exactly ``columns`` numbers) into (rows, columns) float64.

    delimiter: None for runs of whitespace, else the single separating character.
    ``np.loadtxt`` (C tokenizer) measured faster here than ``np.fromstring``, ``str.split`` + ``np.array``
    and a vectorised byte-level parser.
    Raises :class:`TextTableError` naming the first bad line.
    """
    if not block.strip():
        return np.zeros((0, columns), dtype=np.float64)
    try:
        table = np.loadtxt(
            io.BytesIO(block), dtype=np.float64, delimiter=delimiter, ndmin=2, comments=None,
            encoding="latin-1",
        )
    except ValueError as e:
        raise _locate(block, columns, delimiter, e) from e
    if table.shape[1] != columns:
        raise _locate(block, columns, delimiter, ValueError(f"expected {columns} columns"))
    return table


def _locate(block: bytes, columns: int, delimiter: str | None, error: Exception) -> TextTableError:
    """Find the first line of ``block`` that is not ``columns`` numbers (slow path, errors only)."""
    for i, raw in enumerate(block.split(b"\n")):
        text = raw.decode("latin-1").strip()
        if not text:
            continue
        parts = text.split(delimiter) if delimiter is not None else text.split()
        if len(parts) != columns:
            return TextTableError(f"line has {len(parts)} values, expected {columns}", i, text[:200])
        try:
            [float(p) for p in parts]
        except ValueError:
            return TextTableError("line holds a value that is not a number", i, text[:200])
    return TextTableError(str(error), 0, "")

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


# byte classes of the vectorised parser: 0 other, 1 digit, 2 dot, 3 sign, 4 separator, 5 newline
_OTHER, _DIGIT, _DOT, _SIGN, _SEP, _NEWLINE = range(6)
_MAX_DIGITS = 15  # below 2**53: mantissa / 10**k is then one correctly rounded division


def _classes(delimiter: str | None) -> np.ndarray:
    table = np.full(256, _OTHER, dtype=np.uint8)
    table[ord("0") : ord("9") + 1] = _DIGIT
    table[ord(".")] = _DOT
    table[[ord("+"), ord("-")]] = _SIGN
    table[[ord(" "), ord("\t"), ord("\r")]] = _SEP
    if delimiter is not None:
        table[ord(delimiter)] = _SEP
    table[ord("\n")] = _NEWLINE
    return table


_CLASS_TABLES = {d: _classes(d) for d in (None, ",", ";")}
_POW10_INT = 10 ** np.arange(_MAX_DIGITS + 1, dtype=np.int64)
_POW10_FLOAT = 10.0 ** np.arange(_MAX_DIGITS + 1)


def parse_plain_decimals(block: bytes, columns: int, delimiter: str | None = None) -> np.ndarray | None:
    """Vectorised parse of lines of plain decimals (``[+-]digits[.digits]``, at most 15 digits each).

    Returns (rows, columns) float64 identical to ``float()`` of each token, or None when the block holds
    anything else (exponents, nan, long mantissas, ragged lines), for the general parser to handle.
    """
    table = _CLASS_TABLES.get(delimiter)
    if table is None:
        return None
    b = np.frombuffer(block, dtype=np.uint8)
    cls = table[b]
    if np.any(cls == _OTHER):
        return None
    edge = np.diff((cls <= _SIGN).view(np.int8), prepend=np.int8(0), append=np.int8(0))
    starts = np.flatnonzero(edge == 1)
    ends = np.flatnonzero(edge == -1)
    count = starts.size
    if count == 0 or count % columns:
        return None
    digit = cls == _DIGIT
    digits_before = np.zeros(b.size + 1, dtype=np.int64)
    np.cumsum(digit, out=digits_before[1:])
    ndig = digits_before[ends] - digits_before[starts]
    if ndig.min() < 1 or ndig.max() > _MAX_DIGITS:
        return None
    signs = np.flatnonzero(cls == _SIGN)
    first = cls[starts]
    if signs.size != np.count_nonzero(first == _SIGN):  # a sign anywhere but first
        return None
    dots = np.flatnonzero(cls == _DOT)
    dot_token = np.searchsorted(starts, dots, side="right") - 1
    if dots.size > 1 and np.any(np.diff(dot_token) == 0):  # two dots in one token
        return None
    # lines: every row of ``columns`` tokens on one line, consecutive rows on different lines
    newlines_before = np.zeros(b.size + 1, dtype=np.int64)
    np.cumsum(cls == _NEWLINE, out=newlines_before[1:])
    row_first = newlines_before[starts[::columns]]
    row_last = newlines_before[ends[columns - 1 :: columns]]
    if np.any(row_first != row_last) or np.any(row_first[1:] <= row_last[:-1]):
        return None
    # mantissa: sum of digit * 10**(digits after it in its token)
    total = np.cumsum(ndig)
    position = np.arange(total[-1], dtype=np.int64)
    exponent = np.repeat(total, ndig) - 1 - position
    values = (b[digit] - np.uint8(48)).astype(np.int64) * _POW10_INT[exponent]
    mantissa = np.add.reduceat(values, total - ndig)
    fraction = np.zeros(count, dtype=np.int64)
    fraction[dot_token] = digits_before[ends[dot_token]] - digits_before[dots + 1]
    out = mantissa.astype(np.float64) / _POW10_FLOAT[fraction]
    negative = b[starts] == ord("-")
    out[negative] = -out[negative]
    return out.reshape(-1, columns)


def parse_table(block: bytes, columns: int, delimiter: str | None = None) -> np.ndarray:
    """Parse ``block`` (complete lines, each exactly ``columns`` numbers) into (rows, columns) float64.

    delimiter: None for runs of whitespace, else the single separating character.
    Plain decimals take a vectorised path; anything else goes through ``np.loadtxt``.
    Raises :class:`TextTableError` naming the first bad line.
    """
    if not block.strip():
        return np.zeros((0, columns), dtype=np.float64)
    fast = parse_plain_decimals(block, columns, delimiter)
    if fast is not None:
        return fast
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

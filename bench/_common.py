"""What the benches share (`make bench` runs only the bench/*.py not starting with ``_``)."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def map_dir_or_scratch(map_dir: Path | None, name: str) -> Iterator[Path]:
    """``map_dir`` as given (a built map to reuse, or where to build one), or ``<a temporary directory>/name``,
    removed afterwards."""
    if map_dir is not None:
        yield map_dir
        return
    with tempfile.TemporaryDirectory() as tmp:
        yield Path(tmp) / name

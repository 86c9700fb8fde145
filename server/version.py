from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    VERSION = version("navtiles")
except PackageNotFoundError:  # running from a source tree without installation
    VERSION = "0.0.0"

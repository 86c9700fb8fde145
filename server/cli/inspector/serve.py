"""Serving one map's inspector on a viser server until interrupted."""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import viser

from server.cli.inspector.inspector import Inspector


def _interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt


def serve(map_dir: Path, host: str = "127.0.0.1", port: int = 8080,
          announce: Callable[[str], None] = print) -> int:
    """Serve the inspector of ``map_dir`` until interrupted (Ctrl-C, or SIGTERM when called from the
    main thread); ``announce`` gets the URL line. Returns 0."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # also when started in the background
    server = viser.ViserServer(host=host, port=port, verbose=False)
    try:
        insp = Inspector(map_dir, server)
        announce(f"navtiles inspect: {map_dir} ({len(insp.nav.cells)} cells) at "
                 f"http://{host}:{server.get_port()}/ (Ctrl-C stops)")
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        server.stop()

"""``python -m server.cli``: the ``navtiles`` command."""

import sys

from server.cli import main

sys.exit(main())

"""``python -m gcs``: the ground-station command line."""

from __future__ import annotations

import sys

from gcs.cli import main

if __name__ == "__main__":
    sys.exit(main())

"""``python -m autopilot``: see ``autopilot.loop``."""

import sys

from autopilot.loop import main

sys.exit(main())

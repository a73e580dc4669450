"""``python -m autopilot``: see ``autopilot.loop``."""

import sys

from protocols.math_threads import one_math_thread

one_math_thread()  # before numpy is imported

from autopilot.loop import main  # noqa: E402

sys.exit(main())

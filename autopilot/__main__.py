"""``python -m autopilot``: see ``autopilot.loop``. The boot announcer (``autopilot.boot``)
starts first, so that ground stations hear a HEARTBEAT while the kernels load."""

import sys

from protocols.math_threads import one_math_thread

one_math_thread()  # before numpy is imported

from autopilot.boot import start_announcer  # noqa: E402  (light: no numpy, numba, dialect)

_boot = start_announcer(sys.argv[1:])

from autopilot.loop import main  # noqa: E402

sys.exit(main(boot=_boot))

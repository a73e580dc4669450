"""Real-time scheduling for the real-time loops of the simulator and the autopilot.

``--rt-priority N`` asks the kernel to run the process under ``SCHED_FIFO`` at priority N
(Linux; needs root or CAP_SYS_NICE), as PX4 runs its threads on Linux: a FIFO task is not
preempted by ordinary processes, so a busy ground station or a compiler on the same machine no
longer delays a deadline. The kernel's RT throttling (``sched_rt_runtime_us``, 95 % by default)
keeps the rest of the machine alive. Refused (no permission, not Linux): the process says why
and runs at normal priority.
"""

from __future__ import annotations

import os


def request_fifo(priority: int) -> str | None:
    """Run this process under SCHED_FIFO at ``priority`` (1..99; 0: do nothing). None when
    granted (or not asked for), otherwise why not."""
    if priority <= 0:
        return None
    setter = getattr(os, "sched_setscheduler", None)
    if setter is None or not hasattr(os, "SCHED_FIFO"):
        return "SCHED_FIFO is not available on this platform"
    try:
        setter(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return "SCHED_FIFO not permitted (needs root or CAP_SYS_NICE)"
    except OSError as exc:
        return f"SCHED_FIFO refused: {exc.strerror}"
    return None

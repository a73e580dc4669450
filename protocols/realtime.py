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
from collections.abc import Callable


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


PREEMPTED_SHARE = 1 / 64  # a window of waits with more involuntary context switches than
# this share of its waits: the CPU is contended (a third process wants a core)
CONTENDED_WINDOWS = 8  # ... and the budget stays at 0 for this many windows after one


def involuntary_switches() -> int:
    """This process's involuntary context switches so far (``getrusage``: the kernel took the
    CPU from it for another runnable task); 0 where the platform does not count them."""
    try:
        import resource
    except ImportError:  # (not POSIX)
        return 0
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw)


class SpinBudget:
    """How long a lockstep loop polls its socket before it blocks in ``recv``.

    Polling pays when the peer answers within the budget (no wake-up through the scheduler);
    on a machine with more runnable processes than cores the peer is often descheduled, and
    polling only takes CPU from it (and from a ground station). So: ``spin_s`` while most of the
    last ``window`` waits ended within ``spin_s``, 0 (block at once) otherwise; the waits are
    timed either way, so the budget comes back when the machine does. With ``preemptions``
    (a counter such as ``involuntary_switches``) a window in which the process was preempted
    more than ``PREEMPTED_SHARE`` of its waits also sets it to 0, for ``CONTENDED_WINDOWS``
    windows: the two processes of a lockstep pair that spin keep both cores of a two-core
    machine busy, and a ground station that records them gets a core only by preempting one,
    whose peer then spins on in vain.
    """

    def __init__(self, spin_s: float, window: int = 256,
                 preemptions: Callable[[], int] | None = None) -> None:
        self.spin_s = spin_s
        self.current_s = spin_s
        self.window = window
        self.preemptions = preemptions
        self.contended = 0  # windows still to wait at 0 (preempted)
        self._n = 0
        self._quick = 0
        self._pre_mark = preemptions() if preemptions is not None else 0

    def _window_done(self) -> None:
        spin = 2 * self._quick >= self._n
        if self.preemptions is not None:
            pre = self.preemptions()
            if pre - self._pre_mark > PREEMPTED_SHARE * self._n:
                self.contended = CONTENDED_WINDOWS
            elif self.contended:
                self.contended -= 1
            self._pre_mark = pre
            spin = spin and not self.contended
        self.current_s = self.spin_s if spin else 0.0
        self._n = self._quick = 0

    def record_counts(self, waits: int, quick: int) -> None:
        """``waits`` waits, of which ``quick`` ended within ``spin_s`` (a loop that timed them
        itself: ``record`` for each, in one call)."""
        while waits > 0:
            take = min(waits, self.window - self._n)
            q = min(quick, take)
            self._n += take
            self._quick += q
            waits -= take
            quick -= q
            if self._n >= self.window:
                self._window_done()

    def record(self, wait_s: float) -> None:
        """One wait (s, from the send to the peer's datagram) has ended."""
        self._n += 1
        if wait_s <= self.spin_s:
            self._quick += 1
        if self._n >= self.window:
            self._window_done()

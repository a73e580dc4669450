"""``--rt-priority``: SCHED_FIFO for the real-time loops, refused clearly where it cannot apply."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from protocols import realtime


def test_zero_asks_for_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*a: object) -> None:
        raise AssertionError("must not be called")

    monkeypatch.setattr(os, "sched_setscheduler", boom, raising=False)
    assert realtime.request_fifo(0) is None


def test_granted_and_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[object, ...]] = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: calls.append(a), raising=False)
    assert realtime.request_fifo(40) is None
    assert calls and calls[0][0] == 0 and calls[0][2].sched_priority == 40  # type: ignore[attr-defined]

    def refuse(*a: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)
    assert "not permitted" in (realtime.request_fifo(40) or "")
    monkeypatch.delattr(os, "sched_setscheduler", raising=False)
    assert "not available" in (realtime.request_fifo(40) or "")


@pytest.mark.parametrize("module", ["autopilot", "simulator"])
@pytest.mark.parametrize("argv, why", [(["--rt-priority", "50"], "--realtime only"),
                                        (["--realtime", "--rt-priority", "100"], "[1, 99]"),
                                        (["--realtime", "--rt-priority", "x"], "not an integer")])
def test_the_processes_refuse_a_priority_they_cannot_use(module: str, argv: list[str],
                                                          why: str) -> None:
    r = subprocess.run([sys.executable, "-m", module, *argv], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and why in r.stderr, r.stderr


def test_spin_budget_follows_the_waits() -> None:
    b = realtime.SpinBudget(0.0002, window=10)
    assert b.current_s == 0.0002
    for _ in range(10):  # most waits long: the peer is descheduled, polling does not pay
        b.record(0.001)
    assert b.current_s == 0.0
    for _ in range(4):
        b.record(0.00005)
    for _ in range(6):
        b.record(0.001)
    assert b.current_s == 0.0  # 4 of 10 quick: still not
    for _ in range(5):
        b.record(0.00005)
    for _ in range(5):
        b.record(0.001)
    assert b.current_s == 0.0002  # half quick: polling again
    assert realtime.SpinBudget(0.0).current_s == 0.0


def test_spin_budget_stops_polling_while_the_process_is_preempted() -> None:
    """Waits all quick, but the kernel preempted the process more than PREEMPTED_SHARE of
    them: block at once, for CONTENDED_WINDOWS windows after the last such window."""
    switches = [0]
    b = realtime.SpinBudget(0.0002, window=64, preemptions=lambda: switches[0])
    b.record_counts(64, 64)
    assert b.current_s == 0.0002  # quick, never preempted
    switches[0] += 1
    b.record_counts(64, 64)
    assert b.current_s == 0.0002  # one in 64 waits: not more than the share
    switches[0] += 2
    b.record_counts(64, 64)
    assert b.current_s == 0.0  # two: contended
    for _ in range(realtime.CONTENDED_WINDOWS - 1):
        b.record_counts(64, 64)
        assert b.current_s == 0.0
    b.record_counts(64, 64)
    assert b.current_s == 0.0002  # quiet for CONTENDED_WINDOWS windows: polling again
    assert realtime.involuntary_switches() >= 0

"""The boot announcer keeps talking whatever holds the autopilot's GIL.

numba's compiler holds the GIL for seconds at a time on a cold cache; a thread of the
compiling process cannot send then. These tests hold the GIL on purpose (libc ``sleep``
called through ``ctypes.PyDLL``, which keeps the GIL, for a fixed wall time: the same on a
fast and a slow machine) in a process that started its announcer with ``start_announcer``, as
``python -m autopilot`` does, and measure the heartbeats on the ground port.

The bound on the gap, ``MAX_GAP_S``, is the announcer's period (1 s) plus 2 s for scheduling:
the announcing child sleeps in ``select`` and needs a few milliseconds of CPU per second; an
announcer thread in the held process misses the whole hold (``HOLD_S``, 5 s).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from procs import ROOT

from autopilot import boot
from protocols import ports
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec

HOLD_S = 5  # the GIL held this long, more than the bound below
MAX_GAP_S = boot.PERIOD_S + 2.0
START_LIMIT_S = 120.0  # generous: Python's start on a loaded machine

HOLDER = textwrap.dedent("""
    import ctypes, os, sys
    from autopilot.boot import start_announcer
    ann = start_announcer(["--instance", sys.argv[1]])
    print(getattr(ann, "child_pid", None) or -1, flush=True)  # (-1: no announcing child)
    ctypes.PyDLL(None).sleep(int(sys.argv[2]))  # (the GIL held meanwhile, as numba's compiler does)
    ann.say("Booting: done holding")
    ctypes.PyDLL(None).sleep(int(sys.argv[3]))
    ann.stop()
    print("stopped", flush=True)
""")


def _holder(tmp_path: Path, n: int, hold_s: int, then_s: int) -> subprocess.Popen[str]:
    script = tmp_path / "hold_gil.py"
    script.write_text(HOLDER)
    return subprocess.Popen([sys.executable, str(script), str(n), str(hold_s), str(then_s)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _listener(n: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((ports.LOCALHOST, ports.gcs_remote_port(n)))
    return s


def _receive_until_quiet(rx: socket.socket, proc: subprocess.Popen[str]
                         ) -> list[tuple[float, object]]:
    """(arrival s, message) of everything heard until the process exited and nothing came for
    3 periods since (its announcer, if still alive, would have sent meanwhile)."""
    codec = MavCodec(255, 190)
    got: list[tuple[float, object]] = []
    rx.settimeout(0.2)
    deadline = time.monotonic() + START_LIMIT_S
    quiet_from: float | None = None
    while True:
        try:
            data = rx.recv(2048)
        except TimeoutError:
            now = time.monotonic()
            if proc.poll() is None:
                assert got or now < deadline, "nothing heard from the starting process"
                continue
            quiet_from = quiet_from or now
            if now - quiet_from >= 3 * boot.PERIOD_S:
                return got
            continue
        quiet_from = None
        got += [(time.monotonic(), m) for m in codec.parse(data)]


def _gone(pid: int) -> bool:
    """The process ``pid`` has ended (also a zombie not reaped yet: Linux's /proc)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return True
    return "\nState:\tZ" in status


@pytest.mark.system
def test_heartbeats_come_every_period_while_the_gil_is_held(tmp_path: Path) -> None:
    n = ports.find_free_instance(360)
    rx = _listener(n)
    proc = _holder(tmp_path, n, HOLD_S, 0)
    try:
        got = _receive_until_quiet(rx, proc)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        rx.close()
    assert proc.returncode == 0, err
    assert out.split()[-1] == "stopped"
    beats = [t for t, m in got if m.get_type() == "HEARTBEAT"]  # type: ignore[attr-defined]
    assert all(m.system_status == mav.MAV_STATE_BOOT  # type: ignore[attr-defined]
               for _, m in got if m.get_type() == "HEARTBEAT")  # type: ignore[attr-defined]
    assert len(beats) >= HOLD_S  # (one each second of the hold, at least)
    gaps = [b - a for a, b in zip(beats, beats[1:], strict=False)]
    assert max(gaps) <= MAX_GAP_S, f"heartbeat gaps {[round(g, 2) for g in gaps]}"
    texts = [m.text for _, m in got if m.get_type() == "STATUSTEXT"]  # type: ignore[attr-defined]
    assert texts[0].startswith("Booting: ") and "Booting: done holding" in texts
    child = int(out.split()[0])
    assert child > 0 and _gone(child)  # (stopped: the announcer exited with the handover)


@pytest.mark.system
def test_the_announcer_says_the_autopilot_ended_and_exits_when_it_dies(tmp_path: Path) -> None:
    """A process killed while it boots (SIGKILL: no Python code runs) leaves no announcer:
    the child hears its pipe close, says so once (CRITICAL) and exits."""
    n = ports.find_free_instance(370)
    rx = _listener(n)
    proc = _holder(tmp_path, n, 600, 0)
    try:
        assert proc.stdout is not None
        child = int(proc.stdout.readline())
        os.kill(proc.pid, signal.SIGKILL)
        got = _receive_until_quiet(rx, proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=60)
        rx.close()
    last = got[-1][1]
    assert last.get_type() == "STATUSTEXT"  # type: ignore[attr-defined]
    assert last.severity == mav.MAV_SEVERITY_CRITICAL  # type: ignore[attr-defined]
    assert last.text == boot.ENDED_TEXT  # type: ignore[attr-defined]
    deadline = time.monotonic() + START_LIMIT_S
    while not _gone(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _gone(child)


@pytest.mark.system
def test_a_ground_station_hears_at_once_that_the_booting_autopilot_died(tmp_path: Path) -> None:
    """No ``stopped sending HEARTBEAT for 60 s``: the announcer's last word ends the wait."""
    from gcs.client import GcsClient, GcsError

    n = ports.find_free_instance(380)
    with GcsClient(n, truth=False) as client:
        proc = _holder(tmp_path, n, 600, 0)
        said: list[str] = []

        def on_text(text: str) -> None:  # (the boot text: the client is waiting on the load)
            said.append(text)
            if len(said) == 1:
                assert proc.stdout is not None
                assert int(proc.stdout.readline()) > 0  # (the child announces now)
                os.kill(proc.pid, signal.SIGKILL)

        try:
            with pytest.raises(GcsError, match=f"stopped while loading: {boot.ENDED_TEXT}$"):
                client.wait_heartbeat(60.0, on_text=on_text)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate(timeout=60)
    assert said[0].startswith("Booting: ") and said[-1] == boot.ENDED_TEXT

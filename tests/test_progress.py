"""The ground station's live lines (gcs.progress): drawn for a terminal, silent in a pipe.

The console is rich's, writing to a StringIO: ``force_terminal`` stands for a person's
terminal, its absence for a pipe. The clock is injected (no wall-clock verdict)."""

from __future__ import annotations

import io
import re

import pytest
from rich.console import Console

from gcs.cli import build_parser
from gcs.progress import (
    BootText,
    FlightProgress,
    StartupStatus,
    stderr_console,
    tracking_error_text,
)

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


class _Col:
    def __init__(self, p: tuple[float, float, float] | None) -> None:
        self.p = p

    def latest_truth_p(self) -> tuple[float, ...] | None:
        return self.p


class _State:
    mode_name = "OFFBOARD"


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _console(terminal: bool) -> tuple[Console, io.StringIO]:
    buf = io.StringIO()
    return Console(file=buf, force_terminal=terminal, width=160, highlight=False), buf


def test_flight_line_at_a_terminal_has_sim_and_wall_time_speed_mode_and_error() -> None:
    console, buf = _console(terminal=True)
    clock = _Clock()
    prog = FlightProgress(True, 60.0, state=_State(), console=console, clock=clock)
    prog.ref = (1.0, 2.0, -3.0)
    prog.show(0.0, 0.0, _Col((1.0, 2.0, -3.0)))
    clock.t += 2.5
    prog.show(12.5, 48.0, _Col((0.9, 2.1, -3.02)))
    prog.done()
    text = ANSI.sub("", buf.getvalue())
    last = text.strip().splitlines()[-1]
    assert "t= 12.50/60.0 s" in last
    assert "wall   2.5 s" in last
    assert "48.0x" in last
    assert "OFFBOARD" in last
    assert "err=(+0.100,-0.100,+0.020) m" in last


def test_flight_line_is_redrawn_at_most_every_tenth_of_a_second() -> None:
    console, buf = _console(terminal=True)
    clock = _Clock()
    prog = FlightProgress(True, 10.0, console=console, clock=clock)
    prog.show(1.0, 10.0, _Col(None))
    clock.t += 0.05
    prog.show(2.0, 10.0, _Col(None))  # too soon: not drawn
    text = ANSI.sub("", buf.getvalue())
    assert "t=  1.00/10.0 s" in text and "t=  2.00" not in text
    prog.done()  # the last values shown on leaving
    assert "t=  2.00/10.0 s" in ANSI.sub("", buf.getvalue())


def test_no_flight_line_in_a_pipe_or_when_turned_off() -> None:
    for terminal, enabled in ((False, True), (True, False)):
        console, buf = _console(terminal)
        prog = FlightProgress(enabled, 10.0, state=_State(), console=console, clock=_Clock())
        prog.show(1.0, 10.0, _Col((0.0, 0.0, 0.0)))
        prog.done()
        assert buf.getvalue() == ""


def test_tracking_error_is_reference_minus_truth_and_empty_while_unknown() -> None:
    assert tracking_error_text((1.0, 0.0, 0.0), (0.5, 0.25, -1.0)) == \
        "err=(+0.500,-0.250,+1.000) m"
    assert tracking_error_text(None, (0.0, 0.0, 0.0)) == ""
    assert tracking_error_text((0.0, 0.0, 0.0), None) == ""


def test_startup_status_in_a_pipe_prints_each_new_text_once_after_the_quiet_time() -> None:
    console, buf = _console(terminal=False)
    clock = _Clock()
    with StartupStatus(True, quiet_s=5.0, console=console, clock=clock) as status:
        status.say("Booting: loading compiled kernels")  # a warm start: said nothing
        clock.t += 6.0
        status.say("Booting: compiling kernels, first run (minutes)")
        status.say("Booting: compiling kernels, first run (minutes)")  # (repeated: once)
        clock.t += 1.0
        status.say("Booting: compiling 1/231 (sim_io), 0 s")  # progress: a line per 10 s
        clock.t += 9.5
        status.say("Booting: compiling 9/231 (frame), 10 s")
    assert buf.getvalue() == ("autopilot: Booting: compiling kernels, first run (minutes)\n"
                              "autopilot: Booting: compiling 9/231 (frame), 10 s\n")


def test_startup_status_at_a_terminal_shows_the_text_and_the_seconds_waited() -> None:
    console, buf = _console(terminal=True)
    clock = _Clock()
    with StartupStatus(True, quiet_s=5.0, console=console, clock=clock) as status:
        clock.t += 42.0
        status.say("Booting: compiling kernels, first run (minutes)")
    text = ANSI.sub("", buf.getvalue())
    assert "autopilot: Booting: compiling kernels, first run (minutes)  (42 s)" in text


def test_fly_and_demo_take_no_progress() -> None:
    parser = build_parser()
    assert parser.parse_args(["fly", "--no-progress"]).no_progress
    assert not parser.parse_args(["demo"]).no_progress


class _Heard:
    def __init__(self) -> None:
        self.heartbeat_wall_s: float | None = None
        self.statustexts: list[tuple[float, int, str, int]] = []


def test_boot_text_follows_the_state_before_the_first_text() -> None:
    st = _Heard()
    clock = _Clock()
    boot = BootText(clock, st)
    assert boot.current() == "waiting for its heartbeat"
    st.heartbeat_wall_s = 1.0
    assert boot.current() == "heartbeat heard, loading"
    st.statustexts.append((0.0, 6, "Booting: loading compiled kernels", 1))
    clock.t += 3.0
    assert str(boot.__rich__()) == "autopilot: Booting: loading compiled kernels  (3 s)"
    boot.text = "Booting: compiling kernels, first run (minutes)"  # what ``say`` sets
    assert boot.current() == "Booting: compiling kernels, first run (minutes)"


def test_the_default_console_is_no_terminal_in_a_pipe_even_with_force_color(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FORCE_COLOR", "1")
    assert not stderr_console(io.StringIO()).is_terminal

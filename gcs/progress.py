"""The ground station's live lines on stderr, drawn by rich: a flight's progress and what a
starting autopilot says while the ground station waits for it.

Both are for a person at a terminal. When stderr is not a terminal (a pipe, a test, a CI log)
the flight's line is off and the autopilot's words are plain lines, each once; with
``--no-progress`` a terminal gets the same.

- ``FlightProgress``: sim time / duration (a bar), wall time since the first shown sample,
  real-time factor, flight mode, tracking error (reference minus true position, NED, m).
  Redrawn at most ``REDRAW_S`` apart, by the flight loop's own calls (no thread).
- ``StartupStatus``: the autopilot's latest STATUSTEXT while it boots (its first run compiles
  the kernels: a minute or two on a quiet machine, over ten on a loaded one), with a spinner
  and the seconds waited so far, redrawn by rich's thread while the caller blocks in its poll.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from types import TracebackType
from typing import Protocol, TextIO

from rich.console import Console
from rich.live import Live
from rich.progress import BarColumn, Progress, TaskID, TextColumn
from rich.spinner import Spinner
from rich.text import Text

REDRAW_S = 0.1  # wall seconds between redraws of the flight's line
PLAIN_EVERY_S = 10.0  # wall seconds between two plain lines of what the autopilot says


class _Positions(Protocol):
    def latest_truth_p(self) -> tuple[float, ...] | None: ...


class _Mode(Protocol):
    @property
    def mode_name(self) -> str: ...


def stderr_console(file: TextIO | None = None) -> Console:
    """The console the live lines are drawn on (stderr unless ``file``): a terminal when the
    file is one, whatever the environment says (FORCE_COLOR does not draw into a pipe)."""
    out = file if file is not None else sys.stderr
    return Console(file=out, force_terminal=out.isatty(), highlight=False)


def tracking_error_text(ref: tuple[float, ...] | None, p: tuple[float, ...] | None) -> str:
    """``err=(+0.012,-0.003,+0.020) m``: reference minus true position, NED; empty while
    either is unknown."""
    if ref is None or p is None:
        return ""
    e = [ref[i] - p[i] for i in range(3)]
    return f"err=({e[0]:+.3f},{e[1]:+.3f},{e[2]:+.3f}) m"


class FlightProgress:
    """One live line for a flight of ``duration_s`` sim seconds. ``ref`` is set by the caller
    to the newest reference position (NED, m); ``show`` reads the newest true position from
    the collector and the mode from ``state``."""

    def __init__(self, enabled: bool, duration_s: float, state: _Mode | None = None,
                 console: Console | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.console = console if console is not None else stderr_console()
        self.enabled = enabled and self.console.is_terminal
        self.duration_s = duration_s
        self.state = state
        self.clock = clock
        self.ref: tuple[float, ...] | None = None
        self.p: tuple[float, ...] | None = None
        self._next_wall = 0.0
        self._wall0: float | None = None
        self._progress: Progress | None = None
        self._task = TaskID(0)
        self._last: tuple[float, float, _Positions] | None = None

    def _start(self) -> Progress:
        progress = Progress(
            TextColumn("t={task.completed:6.2f}/{task.total:.1f} s"),
            BarColumn(bar_width=24),
            TextColumn("{task.fields[wall]}"),
            TextColumn("{task.fields[rtf]}"),
            TextColumn("{task.fields[mode]}"),
            TextColumn("{task.fields[err]}"),
            console=self.console, auto_refresh=False, transient=False,
            redirect_stdout=False, redirect_stderr=True)
        self._task = progress.add_task("flight", total=self.duration_s, wall="", rtf="",
                                       mode="", err="")
        progress.start()
        return progress

    def show(self, t_s: float, rtf: float, col: _Positions, final: bool = False) -> None:
        """The flight at trajectory time ``t_s`` (sim s), at ``rtf`` sim s per wall s
        (``final``: drawn however soon after the last)."""
        if not self.enabled:
            return
        self._last = (t_s, rtf, col)
        now = self.clock()
        if now < self._next_wall and not final:
            return
        self._next_wall = now + REDRAW_S
        if self._progress is None:
            self._progress = self._start()
            self._wall0 = now
        assert self._wall0 is not None
        self.p = col.latest_truth_p()
        mode = self.state.mode_name if self.state is not None else ""
        self._progress.update(self._task, completed=min(max(t_s, 0.0), self.duration_s),
                              wall=f"wall {now - self._wall0:5.1f} s", rtf=f"{rtf:5.1f}x",
                              mode=mode, err=tracking_error_text(self.ref, self.p))
        self._progress.refresh()

    def done(self) -> None:
        """The line stays, with the last values shown; what follows goes below it."""
        if self._progress is not None:
            if self._last is not None:
                self.show(*self._last, final=True)
            self._progress.stop()
            self._progress = None


class _Heard(Protocol):
    @property
    def heartbeat_wall_s(self) -> float | None: ...

    @property
    def statustexts(self) -> list[tuple[float, int, str, int]]: ...


class BootText:
    """The autopilot's words and the seconds waited so far (rendered on each redraw). Before
    the first text said: the newest STATUSTEXT ``state`` holds, else whether a heartbeat came."""

    def __init__(self, clock: Callable[[], float], state: _Heard | None) -> None:
        self.clock = clock
        self.state = state
        self.t0 = clock()
        self.text = ""

    def current(self) -> str:
        if self.text:
            return self.text
        st = self.state
        if st is not None and st.statustexts:
            return st.statustexts[-1][2]
        if st is not None and st.heartbeat_wall_s is not None:
            return "heartbeat heard, loading"
        return "waiting for its heartbeat"

    def __rich__(self) -> Text:
        return Text(f"autopilot: {self.current()}  ({self.clock() - self.t0:.0f} s)")


class StartupStatus:
    """What a starting autopilot says (its STATUSTEXTs, ``say``) while the caller waits.

    At a terminal (and ``live``): one status line with a spinner and the seconds waited,
    from the start; gone when the wait ends. Elsewhere: each new text once, as a line
    ``autopilot: TEXT``, at most one line every ``PLAIN_EVERY_S`` (the texts between are
    skipped), and only once ``quiet_s`` wall seconds have passed (None: at once):
    a warm start says nothing. ``state`` (a ``gcs.client.VehicleState``): the status line
    also shows the texts and heartbeats that came before the first ``say``."""

    def __init__(self, live: bool = True, quiet_s: float | None = None,
                 state: _Heard | None = None, console: Console | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.console = console if console is not None else stderr_console()
        self.live = live and self.console.is_terminal
        self.quiet_s = quiet_s
        self.clock = clock
        self.t0 = clock()
        self.said: list[str] = []
        self._plain_at: float | None = None  # when a plain line was last written
        self._waited = BootText(clock, state)
        self._live: Live | None = None
        if self.live:
            self._live = Live(Spinner("dots", self._waited), console=self.console,
                              refresh_per_second=4, transient=True, redirect_stdout=False,
                              redirect_stderr=True)
            self._live.start()

    def say(self, text: str) -> None:
        """The autopilot said ``text`` (it repeats its text every few seconds)."""
        if self.said and self.said[-1] == text:
            return
        if self._live is not None:
            self.said.append(text)
            self._waited.text = text
            self._live.refresh()
        elif self.quiet_s is None or self.clock() - self.t0 > self.quiet_s:
            now = self.clock()
            if self._plain_at is not None and now - self._plain_at < PLAIN_EVERY_S:
                return  # (a compile's progress changes every second: a line every 10 s)
            self._plain_at = now
            self.said.append(text)
            self.console.file.write(f"autopilot: {text}\n")
            self.console.file.flush()

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None

    def __enter__(self) -> StartupStatus:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

"""Start and stop the simulator and autopilot processes of one SITL instance, with no orphans.

Each child runs in its own session (its own process group), so a Ctrl-C in the terminal reaches
only the ground station, which then stops the children in order. Cleanup is guaranteed on every
path we can see:

- ``with ProcessGroup(...)`` / ``try/finally``: ``stop_all`` on normal exit and on exceptions;
- SIGINT arrives as KeyboardInterrupt; SIGTERM and SIGHUP are turned into ``SystemExit`` while
  a group is running, so the ``finally`` runs;
- ``atexit``: any group still running when the interpreter exits is stopped;
- Linux ``PR_SET_PDEATHSIG``: if the ground station dies without running Python code
  (SIGKILL, a segfault), the kernel sends each child SIGTERM.

Stopping a child: SIGINT to its group, then SIGTERM, then SIGKILL, each after a grace period.
A child's stdout and stderr go to ``<out_dir>/<name>.log`` / ``<name>.stderr``.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
import weakref
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType, TracebackType
from typing import IO, Any

from gcs.lab.scenarios import FlightSpec

_PR_SET_PDEATHSIG = 1


def _pdeathsig() -> None:  # runs in the child between fork and exec
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass


CPU_LAYOUTS = ("auto", "shared", "free")
"""``gcs demo --cpu-layout``: where its three processes run (``cpu_layout``)."""


def cpu_layout(available: Iterable[int], instance: int,
               choice: str) -> tuple[frozenset[int], frozenset[int]] | None:
    """(the simulator's and the autopilot's CPUs, the ground station's) for ``gcs demo``, or
    None: the scheduler places them (``free``, one CPU, or ``auto`` with other than two).

    ``shared``: the lockstep pair on one CPU (chosen by ``instance``, so that parallel demos
    spread), the ground station on the others. The pair alternates (one computes while the
    other waits for its datagram), so one CPU loses it little: its hand-overs become switches
    on that CPU instead of wake-ups across CPUs, which cost more, and more still in a virtual
    machine. Left to the scheduler on two CPUs, the ground station takes a CPU from the pair
    now and then, and the pair's waits turn from polls into wake-ups across CPUs (``auto``
    picks ``shared`` on exactly two CPUs: docs/benchmarks.md has the speeds)."""
    cpus = sorted(set(available))
    if choice not in CPU_LAYOUTS:
        raise ValueError(f"cpu layout {choice!r}: one of {', '.join(CPU_LAYOUTS)}")
    if choice == "free" or len(cpus) < 2 or (choice == "auto" and len(cpus) != 2):
        return None
    pair = cpus[instance % len(cpus)]
    return frozenset({pair}), frozenset(cpus) - {pair}


def available_cpus() -> frozenset[int]:
    """The CPUs this process may run on (all of ``os.cpu_count`` where affinity is unknown)."""
    if hasattr(os, "sched_getaffinity"):
        return frozenset(os.sched_getaffinity(0))
    return frozenset(range(os.cpu_count() or 1))


@contextlib.contextmanager
def running_on(cpus: frozenset[int] | None) -> Iterator[None]:
    """The calling thread (and the threads it starts meanwhile) on ``cpus``; None: unchanged.
    Restored on exit."""
    if cpus is None or not hasattr(os, "sched_setaffinity"):
        yield
        return
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, cpus)
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


class ChildExitedError(RuntimeError):
    """A managed process ended while it was needed; the message has the tail of its stderr."""

    def __init__(self, name: str, returncode: int, stderr_tail: str) -> None:
        self.name = name
        self.returncode = returncode
        tail = f"\n--- last lines of its stderr ---\n{stderr_tail}" if stderr_tail else ""
        super().__init__(f"{name} exited with code {returncode}{tail}")


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen[bytes]
    stderr_path: Path
    stdout_path: Path
    files: tuple[IO[bytes], IO[bytes]]

    def stderr_tail(self, lines: int = 15) -> str:
        try:
            text = self.stderr_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


_LIVE: weakref.WeakSet[ProcessGroup] = weakref.WeakSet()
_handlers_installed = False
_prev_handlers: dict[int, Any] = {}


def _on_signal(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)


def _install_handlers() -> None:
    global _handlers_installed
    if _handlers_installed or threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGTERM, signal.SIGHUP):
        prev = signal.getsignal(sig)
        if prev in (signal.SIG_DFL, None):
            _prev_handlers[sig] = prev
            signal.signal(sig, _on_signal)
    _handlers_installed = True


@atexit.register
def _stop_everything() -> None:
    for group in list(_LIVE):
        group.stop_all()


class ProcessGroup:
    """Named child processes, stopped in reverse start order. A context manager."""

    def __init__(self, out_dir: str | Path, *, grace_s: float = 3.0) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.grace_s = grace_s
        self.children: list[Child] = []
        _LIVE.add(self)
        _install_handlers()

    def start(self, name: str, argv: Sequence[str], env: dict[str, str] | None = None) -> Child:
        stderr_path = self.out_dir / f"{name}.stderr"
        stdout_path = self.out_dir / f"{name}.log"
        err = stderr_path.open("wb")
        out = stdout_path.open("wb")
        try:
            proc = subprocess.Popen(
                list(argv), stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                start_new_session=True, env=env,
                preexec_fn=_pdeathsig if sys.platform.startswith("linux") else None,
            )
        except BaseException:
            err.close()
            out.close()
            raise
        child = Child(name, list(argv), proc, stderr_path, stdout_path, (out, err))
        self.children.append(child)
        return child

    def move_to(self, cpus: frozenset[int]) -> None:
        """Every thread of every child on ``cpus`` (``cpu_layout``; Linux, else nothing). The
        demo moves the pair once both have loaded their kernels: a first run compiles them on
        every CPU."""
        if not hasattr(os, "sched_setaffinity"):
            return
        for child in self.children:
            try:
                tids = [int(t) for t in os.listdir(f"/proc/{child.proc.pid}/task")]
            except OSError:  # (gone, or no /proc)
                tids = [child.proc.pid]
            for tid in tids:
                with contextlib.suppress(OSError):  # (a thread that ended meanwhile)
                    os.sched_setaffinity(tid, cpus)

    def check(self) -> None:
        """Raise ``ChildExitedError`` if any child has ended (they are all meant to run until
        stopped)."""
        for c in self.children:
            rc = c.proc.poll()
            if rc is not None:
                raise ChildExitedError(c.name, rc, c.stderr_tail())

    def stop(self, child: Child) -> int | None:
        """SIGINT, SIGTERM, SIGKILL to the child's process group, ``grace_s`` apart."""
        p = child.proc
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if p.poll() is not None:
                break
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, sig)
            try:
                p.wait(timeout=self.grace_s if sig != signal.SIGKILL else 10.0)
            except subprocess.TimeoutExpired:
                continue
        # The leader is gone; anything it left in its group goes too.
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGKILL)
        for f in child.files:
            with contextlib.suppress(OSError):
                f.close()
        return p.returncode

    def stop_all(self) -> dict[str, int | None]:
        codes: dict[str, int | None] = {}
        # Block Ctrl-C etc. from interrupting the cleanup half-way.
        for c in reversed(self.children):
            while True:
                try:
                    codes[c.name] = self.stop(c)
                    break
                except (KeyboardInterrupt, SystemExit):
                    continue
        self.children.clear()
        _LIVE.discard(self)
        return codes

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop_all()


def simulator_argv(spec: FlightSpec, instance: int, realtime: bool,
                   python: str = sys.executable) -> list[str]:
    """``python -m simulator`` for ``spec`` (IMU rate = control rate)."""
    a, b, c = spec.wind_moment_frd_nm
    argv = [python, "-m", "simulator", "--instance", str(instance), "--vehicle", spec.vehicle,
            f"--wind-moment={a!r},{b!r},{c!r}", "--physics-rate", repr(spec.physics_rate_hz),
            "--imu-rate", repr(spec.control_rate_hz), "--sensors", spec.sensors,
            "--seed", str(spec.seed), "--ground" if spec.ground else "--no-ground",
            "--truth-rate", repr(spec.log_rate_hz)]
    wn, we, wd = spec.wind_ned_m_s
    argv.append(f"--wind-ned={wn!r},{we!r},{wd!r}")
    if spec.estimator == "ekf":  # the EKF fuses GPS: the simulator sends HIL_GPS
        argv += ["--gps", "--gps-receiver", spec.gps_receiver]
    if spec.gps_loss is not None:
        argv.append(f"--gps-loss={spec.gps_loss[0]!r},{spec.gps_loss[1]!r}")
    if not spec.ground:  # on a stand until armed thrust lifts it: the autopilot idles its rotors
        argv += ["--stand-release", "liftoff"]  # armed until its first climb setpoint
    if realtime:
        argv.append("--realtime")
    else:  # the ground station runs the clock (gcs.lab.flight: held while it sets up)
        argv.append("--paused")
    return argv


def autopilot_argv(spec: FlightSpec, instance: int, realtime: bool,
                   python: str = sys.executable, params: Path | None = None) -> list[str]:
    """``python -m autopilot`` for ``spec`` (``params``: its ``--params`` file)."""
    argv = [python, "-m", "autopilot", "--instance", str(instance), "--vehicle", spec.vehicle,
            "--model-scale", repr(spec.model_scale),
            "--adaptive" if spec.adaptive else "--no-adaptive",
            "--rate", repr(spec.control_rate_hz), "--estimator", spec.estimator,
            "--controller", spec.controller, "--xy-loop", spec.xy_loop]
    if params is not None:
        argv += ["--params", str(params)]
    if realtime:
        argv.append("--realtime")
    return argv


def start_sitl(group: ProcessGroup, spec: FlightSpec, instance: int, realtime: bool,
               settle_s: float = 0.3, params: Path | None = None) -> None:
    """Simulator first (it binds 4560+N), then the autopilot (``params``: its parameter file,
    applied at start). Raises ``ChildExitedError`` if either dies at once (bad options, port
    in use)."""
    group.start("simulator", simulator_argv(spec, instance, realtime))
    group.start("autopilot", autopilot_argv(spec, instance, realtime, params=params))
    deadline = time.monotonic() + settle_s
    while time.monotonic() < deadline:
        group.check()
        time.sleep(0.02)

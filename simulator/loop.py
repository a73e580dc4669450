"""The simulator process's IO loop: sockets and the wall clock around ``SimulatorCore``.

Everything the vehicle does is in ``simulator.core``; this module only moves bytes and keeps
time (docs/PROTOCOL.md):

- Binds ``4560 + N`` (UDP) and waits for a packet from the autopilot; the sender's address is
  where frames go. A packet from a new address (autopilot restarted) replaces it and the
  current frame is sent there at once; so does a HEARTBEAT after a second of silence.
- A frame's messages travel in one datagram (HIL_STATE_QUATERNION, [HIL_GPS], HIL_SENSOR,
  concatenated in that order): one send and one receive per frame. In lockstep the receive is
  a blocking ``recv_into`` of the core's buffer with a kernel timeout (SO_RCVTIMEO: one system
  call per datagram, no select/poll), and a reply that is one HIL_ACTUATOR_CONTROLS goes
  straight to ``SimulatorCore.lockstep_reply`` (parse, step and next frame in one kernel call).
- Lockstep: after sending frame t, wait for the HIL_ACTUATOR_CONTROLS of frame t (the core
  ignores every other reply); no reply within ``resend_timeout_s`` of wall time -> resend the
  same bytes. With ``speed_factor`` frames are also paced to at most that multiple of real time.
- Real time: frame k goes out at wall time ``t0 + k dt / speed_factor``; the plant integrates
  each interval with the newest controls received; it never waits for the autopilot. Paced as
  the autopilot's real-time loop: ``select`` until ``_RT_SPIN_S`` before the deadline, then
  non-blocking polls to it; the frame kernel and the codecs are warmed up and the collector's
  heap frozen (``gc.freeze``) before ``t0``. A frame sent more than half a frame period after
  its deadline counts as late.
- Truth (``24560 + N``): what ``SimulatorCore.truth_messages`` says is due, fire and forget.
- SIGINT / SIGTERM stop the loop within one receive slice; sockets are closed and a one-line
  summary is printed. State lives in memory only.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import select
import signal
import socket
import struct
import time
from dataclasses import dataclass, field
from types import FrameType

from protocols.mavlink import HilActuatorControls
from protocols.ports import simulator_port, truth_port
from protocols.realtime import SpinBudget
from simulator.core import SimulatorCore

log = logging.getLogger("simulator")

_SLICE_S = 0.05  # longest blocking receive: bounds the reaction time to a signal
_SILENCE_S = 1.0  # a HEARTBEAT after this much silence re-sends the current frame at once
_RECV_BYTES = 65535
_STEP_BINS = 500
_SPIN_S = 0.0002  # lockstep: poll for the reply this long before blocking in recv (a blocking
# receive costs a wake-up through the scheduler, 10-30 us a frame on a VM; the reply usually
# comes within 100 us)
_RT_SPIN_S = 0.0004  # real time: sleep in select until this long before a deadline, then spin
# (as the autopilot's SPIN_S: a select wake-up is 50-300 us late on a loaded VM)


class PortInUseError(OSError):
    """The simulator's UDP port is bound by another process."""


@dataclass(frozen=True)
class LoopOptions:
    instance: int = 0
    bind_host: str = "127.0.0.1"
    realtime: bool = False
    speed_factor: float | None = None  # lockstep: pace at F x real time; real time: default 1
    resend_timeout_s: float = 0.05
    duration_s: float | None = None  # stop when sim time reaches this; None: until stopped


@dataclass
class LoopStats:
    frames: int = 0  # frames sent for the first time
    resends: int = 0
    late: int = 0  # real time only
    autopilot_changes: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    # lockstep: reply received -> next frame sent (the simulator's share of the round trip),
    # 2 us bins up to 1 ms, then everything beyond
    step_hist: list[int] = field(default_factory=lambda: [0] * (_STEP_BINS + 1))

    def step_p50_us(self) -> float | None:
        n = sum(self.step_hist)
        acc = 0
        for i, c in enumerate(self.step_hist):
            acc += c
            if n and acc >= 0.5 * n:
                return (i + 1) * 2.0
        return None

    def summary(self, core: SimulatorCore, realtime: bool) -> str:
        rtf = self.sim_s / self.wall_s if self.wall_s > 0.0 else math.nan
        late = f", {self.late} late" if realtime else ""
        p50 = None if realtime else self.step_p50_us()
        step = f", step p50 {p50:.0f} us" if p50 is not None else ""
        return (
            f"simulator: {self.sim_s:.3f} s sim, {self.frames} frames, {self.resends} resends, "
            f"{core.stale_replies} stale replies{late}, {self.wall_s:.2f} s wall, "
            f"{rtf:.1f}x real time{step}"
        )


def open_sim_socket(host: str, instance: int) -> socket.socket:
    """The bound HIL-link socket; ``PortInUseError`` when another process holds the port."""
    port = simulator_port(instance)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        if exc.errno in (98, 48, 10048):  # EADDRINUSE on Linux, macOS, Windows
            raise PortInUseError(
                f"port {port} in use: is another instance running? use --instance"
            ) from None
        raise
    return sock


class SimulatorLoop:
    """Runs a ``SimulatorCore`` against the autopilot over UDP until stopped."""

    def __init__(self, core: SimulatorCore, options: LoopOptions,
                 sock: socket.socket | None = None) -> None:
        self.core = core
        self.opt = options
        self.sock = sock if sock is not None else open_sim_socket(options.bind_host,
                                                                   options.instance)
        self.truth_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        truth_host = "127.0.0.1" if options.bind_host in ("0.0.0.0", "") else options.bind_host
        self.truth_addr = (truth_host, truth_port(options.instance))
        self.autopilot: tuple[str, int] | None = None
        self.stats = LoopStats()
        self._stop = False
        self._last_rx = 0.0  # wall time of the last packet from the autopilot
        self._resend_now = False
        self._end_usec = (
            None if options.duration_s is None else round(options.duration_s * 1e6)
        )

    # -- control ----------------------------------------------------------------------------------

    def stop(self, signum: int | None = None, frame: FrameType | None = None) -> None:
        """Ask the loop to end (signal-handler compatible)."""
        self._stop = True

    def install_signal_handlers(self) -> None:
        signal.signal(signal.SIGINT, self.stop)
        signal.signal(signal.SIGTERM, self.stop)

    def close(self) -> None:
        self.sock.close()
        self.truth_sock.close()

    def run(self) -> LoopStats:
        """Wait for the autopilot, then run frames until the duration or ``stop``."""
        self.sock.settimeout(_SLICE_S)
        t_start = time.monotonic()
        try:
            if self._wait_for_autopilot():
                t_start = time.monotonic()
                if self.opt.realtime:
                    self._run_realtime()
                else:
                    self._run_lockstep()
        finally:
            self.stats.wall_s = time.monotonic() - t_start
            self.stats.sim_s = self.core.t_s
        return self.stats

    # -- receiving --------------------------------------------------------------------------------

    def _wait_for_autopilot(self) -> bool:
        log.info("waiting for the autopilot on %s:%d", *self.sock.getsockname())
        while not self._stop:
            try:
                data, addr = self.sock.recvfrom(_RECV_BYTES)
            except TimeoutError:
                continue
            except OSError:  # ICMP errors of an earlier peer on some platforms
                continue
            if self.core.codec.parse_si(data):
                self._set_autopilot(addr)
                self._last_rx = time.monotonic()
                self._resend_now = False
                self._send_truth()  # "simulator started" and the state at t = 0
                return True
        return False

    def _set_autopilot(self, addr: tuple[str, int]) -> None:
        if self.autopilot is not None:
            self.stats.autopilot_changes += 1
            log.info("autopilot moved %s:%d -> %s:%d (restart?)", *self.autopilot, *addr)
            self.core.post_event(f"autopilot at {addr[0]}:{addr[1]}")
        else:
            log.info("autopilot at %s:%d", *addr)
        self.autopilot = addr

    def _handle(self, data: bytes, addr: tuple[str, int], lockstep: bool) -> bool:
        """Consume one datagram. Lockstep: True when it advanced the frame."""
        msgs = self.core.codec.parse_si(data)
        if not msgs:
            return False
        now = time.monotonic()
        if addr != self.autopilot:
            self._set_autopilot(addr)
            self._resend_now = True
        elif now - self._last_rx > _SILENCE_S:
            self._resend_now = True  # back after silence (restarted behind the same address)
        self._last_rx = now
        advanced = False
        core = self.core
        for m in msgs:
            if type(m) is HilActuatorControls:
                if lockstep:
                    advanced = core.apply_actuators(m) or advanced
                else:
                    core.hold_actuators(m)
        return advanced

    # -- sending ----------------------------------------------------------------------------------

    def _send(self, datagram: bytes | memoryview) -> None:
        try:
            self.sock.sendto(datagram, self.autopilot)  # type: ignore[arg-type]
        except OSError as exc:  # e.g. the autopilot's host went away: keep resending
            log.debug("send failed: %s", exc)

    def _send_truth(self) -> None:
        msgs = self.core.truth_messages(self.core.time_usec)
        if msgs:
            with contextlib.suppress(OSError):  # fire and forget
                self.truth_sock.sendto(b"".join(msgs), self.truth_addr)

    def _done(self) -> bool:
        return self._stop or (self._end_usec is not None
                              and self.core.time_usec >= self._end_usec)

    # -- lockstep ---------------------------------------------------------------------------------

    def _run_lockstep(self) -> None:
        core, stats = self.core, self.stats
        timeout = self.opt.resend_timeout_s
        pace = self.opt.speed_factor
        period = core.dt_s / pace if pace else 0.0
        t0 = time.monotonic()
        k0 = core.frame_index
        sock = self.sock
        handle = self._handle
        monotonic = time.monotonic
        recv_into = sock.recvfrom_into
        rx = core.rx_buffer
        fast = self._kernel_timeout(min(timeout, _SLICE_S))
        if not fast:
            sock.settimeout(min(timeout, _SLICE_S))
        lockstep_reply = core.lockstep_reply
        sendto = sock.sendto
        dontwait = getattr(socket, "MSG_DONTWAIT", 0)
        budget = self.spin_budget = SpinBudget(_SPIN_S if dontwait else 0.0)
        record = budget.record
        perf = time.perf_counter
        hist = stats.step_hist
        t_reply = -1.0
        while not self._done():
            if pace:
                delay = t0 + (core.frame_index - k0) * period - monotonic()
                if delay > 0.0:
                    time.sleep(delay)
            datagram = core.datagram()
            self._send(datagram)
            if t_reply >= 0.0:
                hist[min(int((perf() - t_reply) * 5e5), _STEP_BINS)] += 1
            sent_at = monotonic()
            self._resend_now = False
            stats.frames += 1
            self._send_truth()
            t_wait = perf()
            spin_s = budget.current_s
            spin_end = t_wait + spin_s
            while True:
                try:
                    if spin_s:
                        try:
                            n, addr = recv_into(rx, 0, dontwait)
                        except BlockingIOError:
                            if perf() < spin_end:
                                continue
                            n, addr = recv_into(rx)
                    else:
                        n, addr = recv_into(rx)
                except (TimeoutError, BlockingIOError):
                    pass
                except OSError as exc:  # ICMP errors of a vanished peer on some platforms
                    log.debug("receive failed: %s", exc)
                else:
                    t_rx = perf()
                    record(t_rx - t_wait)
                    r = lockstep_reply(n)
                    if r >= 0:  # a reply to this frame (1) or an old one (0)
                        now = monotonic()
                        if addr != self.autopilot:
                            self._set_autopilot(addr)
                            self._resend_now = True
                        elif now - self._last_rx > _SILENCE_S:
                            self._resend_now = True
                        self._last_rx = now
                        if r:
                            t_reply = t_rx
                            break
                    elif handle(bytes(rx[:n]), addr, True):
                        t_reply = t_rx
                        break
                if self._stop:
                    return
                now = monotonic()
                if self._resend_now or now - sent_at >= timeout:
                    self._resend_now = False
                    try:
                        sendto(datagram, self.autopilot)  # type: ignore[arg-type]
                    except OSError as exc:
                        log.debug("send failed: %s", exc)
                    stats.resends += 1
                    sent_at = now

    def _kernel_timeout(self, timeout_s: float) -> bool:
        """Blocking socket with SO_RCVTIMEO (one system call per receive); False where the
        platform does not take it (then the socket's own timeout is used)."""
        if not hasattr(socket, "SO_RCVTIMEO"):
            return False
        sec = int(timeout_s)
        usec = max(1, round((timeout_s - sec) * 1e6))
        try:
            self.sock.settimeout(None)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                                 struct.pack("@ll", sec, usec))
        except OSError:
            return False
        return True

    # -- real time --------------------------------------------------------------------------------

    def _run_realtime(self) -> None:
        """Frame k at ``t0 + k period``, paced like the autopilot's real-time loop: block in
        ``select`` until ``_RT_SPIN_S`` before the deadline, then poll the socket without
        blocking and spin to it; every datagram that arrives while waiting is taken (the
        newest controls win). The frame is integrated and encoded at the deadline (with the
        controls held then) and counted late when it goes out more than half a period after.
        A frame whose deadline has passed goes out at once (sim time keeps up with the wall
        clock: after a stall the frames due follow back to back, each counted late)."""
        core, sock, stats = self.core, self.sock, self.stats
        period = core.dt_s / (self.opt.speed_factor or 1.0)
        late_s = 0.5 * period
        spin_s = _RT_SPIN_S
        # first calls load code (the frame kernel: ~10 ms, five frames at 500 Hz) and a full
        # collection walks every object numba and pymavlink made (~15 ms): both before t0
        core.warm_up()
        gc.collect()
        gc.freeze()
        sock.setblocking(False)
        rlist = [sock]
        drain = self._drain_realtime
        monotonic = time.monotonic
        select_ = select.select
        send = self._send
        send_truth = self._send_truth
        try:
            t0 = monotonic()
            n = 0  # frames sent by this loop: the next one is due at t0 + n period
            first = True
            while not self._stop:
                deadline = t0 + n * period
                drain()
                now = monotonic()
                while now < deadline and not self._stop:
                    wait = deadline - now
                    if wait > spin_s:  # far from the deadline: sleep in select (a signal
                        # ends it: the handler runs, select resumes, PEP 475)
                        select_(rlist, [], [], min(wait - spin_s, _SLICE_S))
                    drain()  # within spin_s of it: poll and spin
                    now = monotonic()
                if self._stop:
                    break
                if not first:
                    core.advance()
                    if self._done():
                        break
                first = False
                datagram = core.datagram()
                if monotonic() - deadline > late_s:
                    stats.late += 1
                send(datagram)
                n += 1
                stats.frames += 1
                send_truth()
        finally:
            sock.settimeout(_SLICE_S)
            gc.unfreeze()  # for a caller that goes on in this process (tests)

    def _drain_realtime(self) -> None:
        """Take every datagram already queued (the newest controls win), without waiting
        (the socket is non-blocking in real time)."""
        recvfrom = self.sock.recvfrom
        handle = self._handle
        while True:
            try:
                data, addr = recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP errors of a vanished peer on some platforms
                continue
            handle(data, addr, False)

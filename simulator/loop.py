"""The simulator process's IO loop: sockets and the wall clock around ``SimulatorCore``.

Everything the vehicle does is in ``simulator.core`` / ``simulator.frame``; this module only
moves bytes and keeps time (docs/PROTOCOL.md):

- Binds ``4560 + N`` (UDP) on ``--bind`` and waits for a valid MAVLink packet: its sender is
  the autopilot, the one address frames go to and replies are taken from (the lock). Datagrams
  from any other address are ignored and counted (``LoopStats.foreign``). The lock moves to a
  new address only once the autopilot has been silent for ``LoopOptions.autopilot_silence_s``
  of wall time (it died or restarted on another port); the current frame is then sent there
  at once. The same address back after a second of silence also gets it at once.
- A frame's messages travel in one datagram: one send and one receive per frame. Lockstep:
  after sending frame t, wait for the HIL_ACTUATOR_CONTROLS of frame t; no reply within
  ``resend_timeout_s`` of wall time -> resend the same bytes. With ``speed_factor`` frames are
  also paced to at most that multiple of real time. Where the platform has the C library's
  calls in kernels (``protocols.udp_io``: Linux) the wait, the frame and the next frame's send
  are one call (``simulator.sim_io.serve``), frame after frame while nothing needs Python;
  elsewhere Python's ``recvfrom_into`` around the same frame (``SimulatorCore.lockstep_reply``).
  Either way the frame is ``simulator.frame.run_frame``; the loop does what it returns as an
  event and what the kernel left unsent. An autopilot silent for ``autopilot_silence_s`` holds
  the clock at the unanswered frame; that is said once (log, truth STATUSTEXT, the summary's
  count) and again when an autopilot answers.
- Real time: frame k goes out at wall time ``t0 + k dt / speed_factor``; the plant integrates
  each interval with the newest controls received; it never waits for the autopilot. Paced as
  the autopilot's real-time loop: ``select`` until ``_RT_SPIN_S`` before the deadline, then
  non-blocking polls to it. A frame sent more than half a frame period after its deadline
  counts as late. Controls older than ``controls_timeout_s`` of sim time are dropped by the
  frame (motors off: a dead autopilot's vehicle falls), said once per lapse.
- Truth (``24560 + N``): what ``SimulatorCore.truth_messages`` says is due, fire and forget,
  from a socket bound on ``--bind`` and connected to the truth port (so it receives nothing
  from anyone else). Lockstep flow control (docs/PROTOCOL.md): the ground station there may
  answer with SIM_CLOCK_CONSUMED; a frame stamped past its ``time_usec + lead_usec`` is then
  held (at most ``FLOW_HOLD_S`` of wall time) until a newer report allows it. It may hold the
  clock (SIM_CLOCK_HOLD: no frame past its ``time_usec`` for as long as it repeats the hold),
  and ``LoopOptions.paused`` starts the clock held at its first frame until a ground station
  moves or releases the hold. While held so, the simulator's HEARTBEAT goes to the autopilot
  and SIM_CLOCK_HOLD (the time it stands at) to the ground station every
  ``FLOW_KEEPALIVE_S``.
- A crash is announced on the truth link when it happens ("crash: ..."). The simulator's state
  is answered on request: a COMMAND_LONG MAV_CMD_REQUEST_MESSAGE from the truth port's ground
  station (its sender is the address the truth socket is connected to) on the HIL port gets,
  at once and in one truth datagram, "crashed at T s: <reason>" when the vehicle crashed,
  "autopilot silent N s: clock held at T s" while lockstep holds the clock, the truth due,
  then a COMMAND_ACK (ACCEPTED) of the request. So a ground station that starts late learns
  the crash from its first contact, also while lockstep waits for an autopilot that is gone.
  A request is not a foreign datagram and never takes the lock.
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
from collections.abc import Callable
from dataclasses import dataclass, field
from types import FrameType

from protocols import udp_io
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec
from protocols.ports import simulator_port, truth_port
from protocols.realtime import SpinBudget, involuntary_switches
from simulator import sim_io
from simulator.core import SimulatorCore

log = logging.getLogger("simulator")

_SLICE_S = 0.05  # longest blocking receive: bounds the reaction time to a signal
FLOW_HOLD_S = 0.1  # flow control: longest hold of one frame for a ground station (wall; the
# autopilot's wall-clock sensor timeout, COM_SENS_TO 0.5 s, must not expire)
FLOW_READ_FRAMES = 8  # flow control: the truth socket is read every this many frames
FLOW_SILENCE_S = 2.0  # a ground station silent this long (wall) no longer holds frames back
FLOW_KEEPALIVE_S = 0.1  # while a SIM_CLOCK_HOLD holds the clock: the simulator's HEARTBEAT to
# the autopilot (its wall-clock sensor timeout, COM_SENS_TO 0.5 s) and SIM_CLOCK_HOLD to the
# ground station this often (wall)
NO_FLOW_LIMIT = sim_io.NO_END
AUTOPILOT_SILENCE_S = 2.0  # the lock on the autopilot's address may move after this silence
# (lockstep: the clock is held and the silence reported once it lasts this long)
CONTROLS_TIMEOUT_S = 0.5  # real time: controls older than this (sim s) are dropped, motors
# off (simulator.frame, ``lapse_frames``): a dead autopilot's vehicle falls
_SILENCE_S = 1.0  # the autopilot back after this much silence gets the current frame at once
REPLY_WAIT_SAID_S = 0.5  # lockstep: the summary says the longest wait for a reply from this
_RECV_BYTES = 65535
_STEP_BINS = 500
_SPIN_S = 0.0002  # lockstep: poll for the reply this long before blocking in recv (a blocking
# receive costs a wake-up through the scheduler, 10-30 us a frame on a VM; the reply usually
# comes within 100 us)
BURST_MAX_FRAMES = 4096  # lockstep: most frames flown in one kernel call
BURST_DEADLINE_S = 0.005  # and the wall time after which it gives control back (signals,
# resends, flow-control reads)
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
    autopilot_silence_s: float = AUTOPILOT_SILENCE_S  # the lock may move after this silence
    controls_timeout_s: float = CONTROLS_TIMEOUT_S  # real time: older controls -> motors off
    paused: bool = False  # lockstep: the clock held at its first frame until a ground station
    # moves or releases the hold (SIM_CLOCK_HOLD)


@dataclass
class LoopStats:
    frames: int = 0  # frames sent for the first time
    kernel_frames: int = 0  # of those, sent by the lockstep IO kernel (sim_io.serve)
    flow_holds: int = 0  # frames held back for a ground station (flow control)
    flow_hold_s: float = 0.0  # wall time they were held, in all
    resends: int = 0
    late: int = 0  # real time only
    autopilot_changes: int = 0
    autopilot_silences: int = 0  # lockstep: the autopilot fell silent, the clock was held
    controls_lapses: int = 0  # real time: controls timed out, motors off
    foreign: int = 0  # datagrams from another address than the autopilot's, ignored
    state_requests: int = 0  # the truth port's ground station asked for the state (answered)
    reply_wait_s: float = 0.0  # lockstep: the longest wait for a frame's reply (wall, its
    reply_wait_at_s: float = 0.0  # resends included), and the frame's sim time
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
        held = (f", {self.flow_holds} frames held {self.flow_hold_s:.2f} s for the ground "
                f"station" if self.flow_holds else "")
        foreign = (f", {self.foreign} datagrams from other addresses ignored" if self.foreign
                   else "")
        silent = (f", autopilot silent {self.autopilot_silences} times (clock held)"
                  if self.autopilot_silences else "")
        lapses = (f", controls timed out {self.controls_lapses} times (motors off)"
                  if self.controls_lapses else "")
        waited = (f", waited {self.reply_wait_s:.2f} s for the reply at "
                  f"{self.reply_wait_at_s:.3f} s" if self.reply_wait_s >= REPLY_WAIT_SAID_S
                  else "")
        tc = core.crash_time_usec
        crash = (f", CRASHED at {tc * 1e-6:.3f} s ({core.plant.crash_reason})" if tc is not None
                 else "")
        return (
            f"simulator: {self.sim_s:.3f} s sim, {self.frames} frames, {self.resends} resends, "
            f"{core.stale_replies} stale replies{late}, {self.wall_s:.2f} s wall, "
            f"{rtf:.1f}x real time{step}{held}{waited}{foreign}{silent}{lapses}{crash}"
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


class FlowControl:
    """Lockstep flow control, the simulator's side (docs/PROTOCOL.md, "Ground station ->
    simulator"): the SIM_CLOCK_CONSUMED and SIM_CLOCK_HOLD reports on the truth socket
    (connected to the truth port: nobody else's datagrams arrive there) and the frame time they
    allow. A SIM_CLOCK_CONSUMED limit holds a frame for at most ``FLOW_HOLD_S``; a
    SIM_CLOCK_HOLD holds it for as long as the ground station repeats it, and ``keepalive``
    is called every ``FLOW_KEEPALIVE_S`` meanwhile. ``paused``: held at time 0 until the first
    SIM_CLOCK_HOLD (no silence releases it before)."""

    def __init__(self, sock: socket.socket, codec: MavCodec, stats: LoopStats,
                 paused: bool = False) -> None:
        self.sock, self.codec, self.stats = sock, codec, stats
        self.until_usec = NO_FLOW_LIMIT  # latest report: time + lead
        self.heard = -math.inf  # wall time it came
        self.hold_usec = 0 if paused else NO_FLOW_LIMIT  # latest SIM_CLOCK_HOLD's time
        self.hold_heard = math.inf if paused else -math.inf  # wall time it came
        self.calls = 0  # reads asked for (every FLOW_READ_FRAMES-th one reads)
        self.clock: Callable[[], float] = time.monotonic  # wall clock (s) of holds and silence
        self.keepalive: Callable[[int], None] = lambda t_usec: None
        """Called with the held frame's time every ``FLOW_KEEPALIVE_S`` of a clock hold."""
        self.other: tuple[socket.socket, Callable[[], None]] | None = None
        """A socket watched while a frame is held, and what takes its datagrams then."""

    def read(self, now: bool = False) -> None:
        """Take the reports queued on the truth socket (nothing else is read there): every
        ``FLOW_READ_FRAMES``-th call (a receive that finds nothing costs more than a frame's
        bookkeeping should), or ``now``."""
        self.calls += 1
        if not now and self.calls % FLOW_READ_FRAMES:
            return
        for _ in range(64):
            try:
                data = self.sock.recv(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP: nobody listened to an earlier truth datagram
                continue
            for m in self.codec.parse(data):
                mid = m.get_msgId()
                if mid == mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED:
                    lead = int(m.lead_usec)
                    self.until_usec = (min(int(m.time_usec) + lead, NO_FLOW_LIMIT)
                                       if lead > 0 else NO_FLOW_LIMIT)
                    self.heard = self.clock()
                elif mid == mav.MAVLINK_MSG_ID_SIM_CLOCK_HOLD:
                    self.hold_usec = (min(int(m.time_usec), NO_FLOW_LIMIT) if m.hold
                                      else NO_FLOW_LIMIT)
                    self.hold_heard = self.clock()

    def hold_limit_usec(self, now: float) -> int:
        """The latest frame time a SIM_CLOCK_HOLD (or the pause) allows now."""
        if now - self.hold_heard > FLOW_SILENCE_S:
            return NO_FLOW_LIMIT
        return self.hold_usec

    def limit_usec(self, now: float) -> int:
        """The latest frame time the ground station allows now (``NO_FLOW_LIMIT``: none)."""
        lead = NO_FLOW_LIMIT if now - self.heard > FLOW_SILENCE_S else self.until_usec
        return min(lead, self.hold_limit_usec(now))

    def hold(self, t_usec: int, stopped: Callable[[], bool]) -> None:
        """Before a frame stamped ``t_usec`` goes out: hold it while it is past what the
        ground station allows: for at most ``FLOW_HOLD_S`` for a SIM_CLOCK_CONSUMED limit,
        for as long as the hold lasts for a SIM_CLOCK_HOLD (``keepalive`` every
        ``FLOW_KEEPALIVE_S``), or until ``stopped()``."""
        now = self.clock()
        if t_usec <= self.limit_usec(now):
            return
        self.read(now=True)  # (a newer report may be waiting)
        if t_usec <= self.limit_usec(now):
            return
        start = now
        end = now + FLOW_HOLD_S
        alive_at = now  # the next keepalive of a clock hold
        self.stats.flow_holds += 1
        while not stopped():
            clock_held = t_usec > self.hold_limit_usec(now)
            if clock_held and now >= alive_at:
                self.keepalive(t_usec)
                alive_at = now + FLOW_KEEPALIVE_S
            wake = alive_at if clock_held else end
            socks = [self.sock] if self.other is None else [self.sock, self.other[0]]
            ready: list[socket.socket] = []
            with contextlib.suppress(InterruptedError, OSError):
                ready = select.select(socks, [], [], max(0.0, wake - now))[0]
            if self.other is not None and self.other[0] in ready:
                self.other[1]()
            self.read(now=True)
            now = self.clock()
            if t_usec <= self.limit_usec(now):
                break
            if now >= end and t_usec <= self.hold_limit_usec(now):
                break
        self.stats.flow_hold_s += now - start


class SimulatorLoop:
    """Runs a ``SimulatorCore`` against the autopilot over UDP until stopped."""

    def __init__(self, core: SimulatorCore, options: LoopOptions,
                 sock: socket.socket | None = None) -> None:
        self.core = core
        self.opt = options
        self.sock = sock if sock is not None else open_sim_socket(options.bind_host,
                                                                   options.instance)
        truth_host = "127.0.0.1" if options.bind_host in ("0.0.0.0", "") else options.bind_host
        self.truth_addr = (truth_host, truth_port(options.instance))
        self.truth_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.truth_sock.bind((options.bind_host, 0))
            # connected: it receives (flow control) from the truth port's ground station only
            self.truth_sock.connect(self.truth_addr)
        except OSError:
            self.truth_sock.close()
            if sock is None:
                self.sock.close()
            raise
        self.truth_sock.setblocking(False)  # (fire and forget; read for flow control)
        self.autopilot: tuple[str, int] | None = None
        self.stats = LoopStats()
        self.flow = FlowControl(self.truth_sock,
                                MavCodec(core.codec.system_id, core.codec.component_id),
                                self.stats, paused=options.paused and not options.realtime)
        self.flow.keepalive = self._clock_held
        self.flow.other = (self.sock, self._while_held)
        self._stop = False
        self._last_rx = 0.0  # wall time of the last packet from the autopilot
        self._silence_reported: float | None = None  # lockstep: the clock (s) a silence held
        self._lapses = 0  # real time: the frame record's ``lapses`` last seen
        self._resend_now = False
        self._end_usec = (
            None if options.duration_s is None else round(options.duration_s * 1e6)
        )
        self.kernel_io = udp_io.AVAILABLE and self.sock.family == socket.AF_INET
        """Lockstep through ``sim_io.serve`` (False: Python's sockets, the same frame)."""
        self.burst_max_frames = BURST_MAX_FRAMES
        self.burst_deadline_s = BURST_DEADLINE_S
        self._ta = sim_io.Turnaround(_STEP_BINS)
        self._ta.set_truth(self.truth_sock.fileno())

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
        if not self.opt.realtime:
            self.warm_up()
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
            hist = self.stats.step_hist
            for i in self._ta.hist.nonzero()[0]:  # the step times of the kernel's frames
                hist[i] += int(self._ta.hist[i])
            self._ta.hist[:] = 0
        return self.stats

    def warm_up(self) -> None:
        """Lockstep: load (or, with a cold numba cache, compile) the frame's kernels before the
        first frame, so that they do not stall the flight while the autopilot's sensor timeout
        runs (``SimulatorCore.warm_up``, and with ``kernel_io`` ``sim_io.warm_up``). Nothing of
        the core changes."""
        self.core.warm_up()
        if self.kernel_io and not sim_io.warm_up(self.core):
            log.debug("lockstep IO kernel warm-up: no frame came back through the pair")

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
            if addr == self.truth_addr:
                self._answer_state(data)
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
        self._ta.set_peer(addr)

    def _heard_from_autopilot(self) -> None:
        """A packet from the autopilot: back after silence (restarted behind the same
        address), it gets the current frame at once (``_resend_due``)."""
        now = time.monotonic()
        if now - self._last_rx > _SILENCE_S:
            self._resend_now = True
        self._last_rx = now
        if self._silence_reported is not None:
            text = f"autopilot back: clock runs from {self._silence_reported:.3f} s"
            self._silence_reported = None
            log.warning("%s", text)
            self.core.post_event(text)

    def _check_silence(self) -> None:
        """Lockstep, waiting for a reply: an autopilot silent for ``autopilot_silence_s``
        (killed, stopped, restarting) is reported once (a log warning, a STATUSTEXT on the truth
        link, ``LoopStats.autopilot_silences``); the clock stays at the current frame, which is
        resent until an autopilot answers it."""
        silent = time.monotonic() - self._last_rx
        if self._silence_reported is not None or silent < self.opt.autopilot_silence_s:
            return
        self._silence_reported = self.core.t_s
        self.stats.autopilot_silences += 1
        text = f"autopilot silent {silent:.1f} s: clock held at {self.core.t_s:.3f} s"
        log.warning("%s", text)
        self.core.post_event(text, mav.MAV_SEVERITY_WARNING)
        self._send_truth()

    def _from_other(self, addr: tuple[str, int] | None, n: int) -> None:
        """A datagram of ``n`` bytes (in the core's ``rx_buffer``) from another address than the
        autopilot's: ignored and counted, unless the autopilot has been silent for
        ``autopilot_silence_s`` and it is valid MAVLink (the lock moves there). From the truth
        port's ground station it is a state request (``_answer_state``)."""
        if addr == self.truth_addr:
            self._answer_state(bytes(self.core.rx_buffer[:n]))
            return
        silent = time.monotonic() - self._last_rx
        if (addr is None or silent < self.opt.autopilot_silence_s
                or not self.core.codec.parse_si(bytes(self.core.rx_buffer[:n]))):
            self.stats.foreign += 1
            return
        self._set_autopilot(addr)
        self._last_rx = time.monotonic()
        self._resend_now = True

    def _receive_python(self) -> tuple[int, tuple[str, int] | None]:
        """One datagram into the core's ``rx_buffer`` with Python's socket (blocking up to
        the socket's timeout): its length and sender, or (-1, None)."""
        try:
            n, addr = self.sock.recvfrom_into(self.core.rx_buffer)
        except (TimeoutError, BlockingIOError, InterruptedError):
            return -1, None
        except OSError as exc:  # ICMP errors of a vanished peer on some platforms
            log.debug("receive failed: %s", exc)
            return -1, None
        return n, addr

    def _resend_due(self, datagram: bytes | memoryview, sent_at: float) -> float:
        """Lockstep, while waiting for the reply: send the current frame again when a new or
        returning autopilot asked for it or ``resend_timeout_s`` passed; when it last went."""
        now = time.monotonic()
        if not (self._resend_now or now - sent_at >= self.opt.resend_timeout_s):
            return sent_at
        self._resend_now = False
        self._send(datagram)
        self.stats.resends += 1
        return now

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
                self.truth_sock.send(b"".join(msgs))

    def _answer_state(self, data: bytes) -> None:
        """A datagram from the truth port's ground station on the HIL port: each COMMAND_LONG
        MAV_CMD_REQUEST_MESSAGE in it is answered on the truth link at once, in one datagram:
        the crash ("crashed at T s: <reason>"), the held clock ("autopilot silent N s: clock
        held at T s"), the truth due, then its COMMAND_ACK. Anything else is ignored."""
        core = self.core
        for m in self.flow.codec.parse(data):
            if (m.get_msgId() != mav.MAVLINK_MSG_ID_COMMAND_LONG
                    or m.command != mav.MAV_CMD_REQUEST_MESSAGE):
                continue
            self.stats.state_requests += 1
            tc = core.crash_time_usec
            if tc is not None:
                core.post_event(f"crashed at {tc * 1e-6:.3f} s: {core.plant.crash_reason}",
                                mav.MAV_SEVERITY_CRITICAL)
            if self._silence_reported is not None:
                silent = time.monotonic() - self._last_rx
                core.post_event(f"autopilot silent {silent:.1f} s: clock held at "
                                f"{self._silence_reported:.3f} s", mav.MAV_SEVERITY_WARNING)
            out = core.truth_messages(core.time_usec)
            codec, rec = core.truth_codec, core.record[0]
            codec.mav.seq = int(rec["truth_seq"])
            out.append(codec.encode(codec.mav.command_ack_encode(
                m.command, mav.MAV_RESULT_ACCEPTED, 0, 0, m.get_srcSystem(),
                m.get_srcComponent())))
            rec["truth_seq"] = codec.mav.seq
            with contextlib.suppress(OSError):  # (the ground station went away)
                self.truth_sock.send(b"".join(out))

    def _clock_held(self, t_usec: int) -> None:
        """A SIM_CLOCK_HOLD holds the frame stamped ``t_usec``: the simulator's HEARTBEAT to
        the autopilot (alive, its clock standing: no sensor timeout) and SIM_CLOCK_HOLD with
        the time of the last frame sent (where the clock stands) to the ground station."""
        codec = self.flow.codec
        self._send(codec.pack(mav.MAVLink_heartbeat_message, mav.MAV_TYPE_GENERIC,
                              mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3))
        t_sent = max(t_usec - self.core.dt_usec, 0)
        with contextlib.suppress(OSError):  # fire and forget
            self.truth_sock.send(codec.pack(mav.MAVLink_sim_clock_hold_message, t_sent, 1))

    def _while_held(self) -> None:
        """Lockstep, a frame held for the ground station: the datagrams queued on the HIL
        port. A state request is answered (``_answer_state``); the autopilot's datagrams
        answer no frame now (the next one is not sent yet); others are counted."""
        for _ in range(64):
            try:
                data, addr = self.sock.recvfrom(_RECV_BYTES, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError, TimeoutError):
                return
            except OSError:  # ICMP errors of an earlier peer on some platforms
                continue
            if addr == self.truth_addr:
                self._answer_state(data)
            elif addr == self.autopilot:
                self._heard_from_autopilot()
            else:
                self.stats.foreign += 1

    def _done(self) -> bool:
        return self._stop or (self._end_usec is not None
                              and self.core.time_usec >= self._end_usec)

    # -- lockstep ---------------------------------------------------------------------------------

    def _run_lockstep(self) -> None:
        """Send the current frame (paced, held for the ground station), then wait for its
        reply: ``_turnaround`` takes the datagrams, runs the frame on the autopilot's and, with
        ``kernel_io``, sends the frames that follow from the kernel for as long as none needs
        Python. What it returns: frames advanced (their events done here), the last one sent
        or not (then the top of this loop sends it), its truth sent or not."""
        core, stats = self.core, self.stats
        timeout = min(self.opt.resend_timeout_s, _SLICE_S)
        kernel = self.kernel_io and self._kernel_timeout(timeout)
        if not kernel:
            self.sock.settimeout(timeout)
        pace = self.opt.speed_factor
        period = core.dt_s / pace if pace else 0.0
        t0 = time.monotonic()
        k0 = core.frame_index
        self.spin_budget = SpinBudget(_SPIN_S if kernel else 0.0,
                                      preemptions=involuntary_switches)
        perf = time.perf_counter
        while not self._done():
            if pace:
                delay = t0 + (core.frame_index - k0) * period - time.monotonic()
                if delay > 0.0:
                    time.sleep(delay)
            self.flow.hold(core.time_usec, lambda: self._stop)
            datagram = core.datagram()
            self._send(datagram)
            sent_at = first_sent = time.monotonic()
            self._resend_now = False
            stats.frames += 1
            self._send_truth()
            self.flow.read()
            while True:
                if kernel:
                    frames, sent, truth_sent = self._turnaround_kernel(pace)
                else:
                    frames, sent, truth_sent = self._turnaround_python()
                if self._stop:
                    return
                if frames and not sent:
                    break  # the top of the loop sends it (or ends the run)
                if frames:
                    t_sent = float(self._ta.q["t_sent"]) if kernel else perf()
                    sent_at = first_sent = t_sent
                    datagram = core.datagram()  # (for a resend)
                    if not truth_sent:
                        self._send_truth()
                    self.flow.read()
                    continue
                sent_at = self._resend_due(datagram, sent_at)
                self._check_silence()
                waited = time.monotonic() - first_sent
                if waited > stats.reply_wait_s:
                    stats.reply_wait_s, stats.reply_wait_at_s = waited, core.t_s

    def _turnaround_python(self) -> tuple[int, bool, bool]:
        """One datagram with Python's socket; the autopilot's runs the frame
        (``lockstep_reply``). Frames advanced (0 or 1); nothing sent."""
        n, addr = self._receive_python()
        if n < 0:
            return 0, False, False
        if addr != self.autopilot:
            self._from_other(addr, n)
            return 0, False, False
        self._heard_from_autopilot()
        return (1 if self.core.lockstep_reply(n) == 1 else 0), False, False

    def _turnaround_kernel(self, pace: float | None) -> tuple[int, bool, bool]:
        """``sim_io.serve``: frames advanced, the last one sent, its truth sent."""
        core, stats, ta = self.core, self.stats, self._ta
        q = ta.q
        now = time.monotonic()
        budget = self.spin_budget
        q["spin_s"], q["quick_s"] = budget.current_s, budget.spin_s
        q["end_usec"] = sim_io.NO_END if self._end_usec is None else self._end_usec
        q["limit_usec"] = self.flow.limit_usec(self.flow.clock())
        q["send"] = 0 if (pace or self._stop) else 1  # paced: the loop's top sends it
        q["truth_ok"] = 0 if core.events_pending else 1
        q["max_frames"] = max(1, self.burst_max_frames)
        q["deadline"] = now + self.burst_deadline_s
        q["flow_calls"], q["flow_every"] = self.flow.calls, FLOW_READ_FRAMES
        q["fd"] = self.sock.fileno()
        frames = ta.serve(core)
        budget.record_counts(int(q["waits"]), int(q["quick"]))
        r = int(q["r"])
        sent, truth_sent = bool(q["sent"]), bool(q["truth_sent"])
        if frames:
            core.after_frames(r, frames)
            n_sent = frames - (0 if sent else 1)
            stats.frames += n_sent
            stats.kernel_frames += n_sent
            self.flow.calls += frames - 1  # (the loop counts the last frame's read itself)
            self._heard_from_autopilot()
        elif r != sim_io.NOT_RUN:
            self._heard_from_autopilot()
        if q["other"]:
            self._from_other(ta.sender(), int(q["n"]))
        return frames, sent, truth_sent

    def _kernel_timeout(self, timeout_s: float) -> bool:
        """Blocking socket with SO_RCVTIMEO (one system call per receive); False where the
        platform does not take it."""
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
        self.core.record[0]["lapse_frames"] = max(
            1, math.ceil(self.opt.controls_timeout_s / core.dt_s - 1e-9))
        rlist = [sock]
        drain = self._drain_realtime
        monotonic = time.monotonic
        select_ = select.select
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
                    self._check_lapse()
                    if self._done():
                        break
                first = False
                datagram = core.datagram()
                if monotonic() - deadline > late_s:
                    stats.late += 1
                self._send(datagram)
                n += 1
                stats.frames += 1
                self._send_truth()
        finally:
            sock.settimeout(_SLICE_S)
            gc.unfreeze()  # for a caller that goes on in this process (tests)

    def _check_lapse(self) -> None:
        """Real time: the frame dropped the autopilot's controls (``simulator.frame``,
        ``lapse_frames``): reported once per lapse (a log warning, a STATUSTEXT, the stats)."""
        lapses = int(self.core.record[0]["lapses"])
        if lapses == self._lapses:
            return
        self._lapses = lapses
        self.stats.controls_lapses += 1
        text = (f"no controls for {self.opt.controls_timeout_s:g} s: motors off at "
                f"{self.core.t_s:.3f} s")
        log.warning("%s", text)
        self.core.post_event(text, mav.MAV_SEVERITY_WARNING)

    def _drain_realtime(self) -> None:
        """Take every datagram already queued (the newest controls win), without waiting
        (the socket is non-blocking in real time)."""
        while True:
            n, addr = self._receive_python()
            if n < 0:
                return
            if addr != self.autopilot:
                self._from_other(addr, n)
                continue
            self._heard_from_autopilot()
            self.core.hold_reply(n)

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
  Where the platform has the C library's calls in kernels (``protocols.udp_io``: Linux) the
  wait for the reply, that kernel and the next frame's send are one call
  (``simulator.sim_io``, ``SimulatorLoop.fused_io``): the frame's Python bookkeeping runs after
  it is out, while the autopilot flies it; every unusual datagram takes the Python path. By
  default (``SimulatorLoop.bursts``) plain frames in a row stay in one kernel call
  (``sim_io.receive_step_burst``: the truth link's per-frame pair sent from there too) for up
  to ``BURST_DEADLINE_S`` of wall time, their bookkeeping once per burst; the frame that needs
  Python (an event, the 1 Hz wind, a sensor refill, a flow report, ...) ends the burst and is
  taken as one frame at a time.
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
  Lockstep flow control (docs/PROTOCOL.md): a ground station may answer on that link with
  SIM_CLOCK_CONSUMED; a frame stamped past its ``time_usec + lead_usec`` is then held (at most
  ``FLOW_HOLD_S`` of wall time) until a newer report allows it.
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

import numpy as np

from protocols import udp_io
from protocols.dialect import eulerfl as mav
from protocols.mavlink import HilActuatorControls, MavCodec
from protocols.ports import simulator_port, truth_port
from protocols.realtime import SpinBudget
from simulator import sim_io
from simulator.core import SimulatorCore

log = logging.getLogger("simulator")

_SLICE_S = 0.05  # longest blocking receive: bounds the reaction time to a signal
FLOW_HOLD_S = 0.1  # flow control: longest hold of one frame for a ground station (wall; the
# autopilot's wall-clock sensor timeout, COM_SENS_TO 0.5 s, must not expire)
FLOW_READ_FRAMES = 8  # flow control: the truth socket is read every this many frames
FLOW_SILENCE_S = 2.0  # a ground station silent this long (wall) no longer holds frames back
NO_FLOW_LIMIT = sim_io.NO_END
_SILENCE_S = 1.0  # a HEARTBEAT after this much silence re-sends the current frame at once
_RECV_BYTES = 65535
_STEP_BINS = 500
_SPIN_S = 0.0002  # lockstep: poll for the reply this long before blocking in recv (a blocking
# receive costs a wake-up through the scheduler, 10-30 us a frame on a VM; the reply usually
# comes within 100 us)
BURST_MAX_FRAMES = 4096  # lockstep bursts: most frames flown in one kernel call
BURST_DEADLINE_S = 0.005  # and the wall time after which a burst gives control back (signals,
# resends, the truth socket's flow-control reads)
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
    fused_frames: int = 0  # of those, sent by the lockstep IO kernel (sim_io)
    burst_frames: int = 0  # of those, flown in bursts (sim_io.receive_step_burst)
    bursts: int = 0  # burst kernel calls that flew at least one frame
    flow_holds: int = 0  # frames held back for a ground station (flow control)
    flow_hold_s: float = 0.0  # wall time they were held, in all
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
        held = (f", {self.flow_holds} frames held {self.flow_hold_s:.2f} s for the ground "
                f"station" if self.flow_holds else "")
        tc = core.crash_time_usec
        crash = (f", CRASHED at {tc * 1e-6:.3f} s ({core.plant.crash_reason})" if tc is not None
                 else "")
        return (
            f"simulator: {self.sim_s:.3f} s sim, {self.frames} frames, {self.resends} resends, "
            f"{core.stale_replies} stale replies{late}, {self.wall_s:.2f} s wall, "
            f"{rtf:.1f}x real time{step}{held}{crash}"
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
        self.truth_sock.setblocking(False)  # (fire and forget; read for flow control)
        self._flow_codec = MavCodec(core.codec.system_id, core.codec.component_id)
        self._flow_until_usec = NO_FLOW_LIMIT  # latest SIM_CLOCK_CONSUMED: time + lead
        self._flow_heard = -math.inf  # wall time it came
        self._flow_calls = 0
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
        # Lockstep: the reply's wait, the step and the next frame's send in one kernel call
        # (sim_io), where the platform has the C calls (protocols.udp_io); False: the Python
        # receive loop.
        self.fused_io = udp_io.AVAILABLE
        # With fused_io: plain frames in a row in one kernel call (sim_io.receive_step_burst),
        # their bookkeeping once per burst; False: one frame per kernel call.
        self.bursts = True
        self.burst_max_frames = BURST_MAX_FRAMES
        self.burst_deadline_s = BURST_DEADLINE_S
        self._burst_hist = np.zeros(_STEP_BINS + 1, np.int64)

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
        return self.stats

    def warm_up(self) -> None:
        """Lockstep: load (or, with a cold numba cache, compile) the kernels of the frame path
        before the first frame, so that they do not stall the flight while the autopilot's
        sensor timeout runs: the core's frame kernel and codecs (``SimulatorCore.warm_up``)
        and, with ``fused_io``, the IO kernel through a loopback socket pair
        (``sim_io.warm_up``) and, with ``bursts``, the burst kernel
        (``sim_io.warm_up_burst``). Nothing of the core changes."""
        self.core.warm_up()
        if self._fused() and not sim_io.warm_up(self.core):
            log.debug("lockstep IO kernel warm-up: no frame came back through the pair")
        if self._fused() and self.bursts and not sim_io.warm_up_burst(self.core):
            log.debug("lockstep burst kernel warm-up: no frame came back through the pair")

    def _fused(self) -> bool:
        """The lockstep loop can take the IO kernel (``sim_io``): asked for, the core's fast
        path, an IPv4 socket."""
        return (self.fused_io and udp_io.AVAILABLE and self.core.fast
                and self.sock.family == socket.AF_INET)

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

    def _heard_from(self, addr: tuple[str, int]) -> None:
        """A packet from ``addr``: a new autopilot address, or the same one back after silence
        (restarted behind it), gets the current frame at once (``_resend_due``)."""
        now = time.monotonic()
        if addr != self.autopilot:
            self._set_autopilot(addr)
            self._resend_now = True
        elif now - self._last_rx > _SILENCE_S:
            self._resend_now = True
        self._last_rx = now

    def _resend_due(self, datagram: bytes | memoryview, sent_at: float) -> float:
        """Lockstep, while waiting for the reply: send the current frame again when a new or
        returning autopilot asked for it or ``resend_timeout_s`` passed; when it last went."""
        now = time.monotonic()
        if not (self._resend_now or now - sent_at >= self.opt.resend_timeout_s):
            return sent_at
        self._resend_now = False
        try:
            self.sock.sendto(datagram, self.autopilot)  # type: ignore[arg-type]
        except OSError as exc:
            log.debug("send failed: %s", exc)
        self.stats.resends += 1
        return now

    def _handle(self, data: bytes, addr: tuple[str, int], lockstep: bool) -> bool:
        """Consume one datagram. Lockstep: True when it advanced the frame."""
        msgs = self.core.codec.parse_si(data)
        if not msgs:
            return False
        self._heard_from(addr)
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

    # -- flow control (lockstep) ------------------------------------------------------------------

    def _read_flow(self, now: bool = False) -> None:
        """Take the SIM_CLOCK_CONSUMED reports queued on the truth socket (nothing else is
        read there): every ``FLOW_READ_FRAMES``-th call (a receive that finds nothing costs
        more than a frame's bookkeeping should), or ``now``."""
        self._flow_calls += 1
        if not now and self._flow_calls % FLOW_READ_FRAMES:
            return
        for _ in range(64):
            try:
                data = self.truth_sock.recv(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP: nobody listened to an earlier truth datagram
                continue
            for m in self._flow_codec.parse(data):
                if m.get_msgId() == mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED:
                    lead = int(m.lead_usec)
                    self._flow_until_usec = (min(int(m.time_usec) + lead, NO_FLOW_LIMIT)
                                             if lead > 0 else NO_FLOW_LIMIT)
                    self._flow_heard = time.monotonic()

    def _flow_limit_usec(self, now: float) -> int:
        """The latest frame time the ground station allows now (``NO_FLOW_LIMIT``: none)."""
        if now - self._flow_heard > FLOW_SILENCE_S:
            return NO_FLOW_LIMIT
        return self._flow_until_usec

    def _hold_for_ground_station(self) -> None:
        """Before the current frame goes out: hold it while it is stamped past what the ground
        station allows, for at most ``FLOW_HOLD_S``."""
        t_usec = self.core.time_usec
        now = time.monotonic()
        if t_usec <= self._flow_limit_usec(now):
            return
        self._read_flow(now=True)  # (a newer report may be waiting)
        if t_usec <= self._flow_limit_usec(now):
            return
        end = now + FLOW_HOLD_S
        self.stats.flow_holds += 1
        while not self._stop:
            with contextlib.suppress(InterruptedError, OSError):
                select.select([self.truth_sock], [], [], max(0.0, end - now))
            self._read_flow(now=True)
            now = time.monotonic()
            if t_usec <= self._flow_limit_usec(now) or now >= end:
                break
        self.stats.flow_hold_s += now - (end - FLOW_HOLD_S)

    def _done(self) -> bool:
        return self._stop or (self._end_usec is not None
                              and self.core.time_usec >= self._end_usec)

    # -- lockstep ---------------------------------------------------------------------------------

    def _run_lockstep(self) -> None:
        timeout = self.opt.resend_timeout_s
        fast = self._kernel_timeout(min(timeout, _SLICE_S))
        if not fast:
            self.sock.settimeout(min(timeout, _SLICE_S))
        if fast and self._fused():
            try:
                self._run_lockstep_fused()
            finally:  # the step times of the frames the bursts flew
                hist = self.stats.step_hist
                for i in self._burst_hist.nonzero()[0]:
                    hist[i] += int(self._burst_hist[i])
                self._burst_hist[:] = 0
        else:
            self._run_lockstep_python()

    def _run_lockstep_python(self) -> None:
        """The lockstep loop in Python: ``recvfrom_into`` (polled, then blocking), the core's
        ``lockstep_reply`` (or ``_handle``), then the next frame's send."""
        core, stats = self.core, self.stats
        pace = self.opt.speed_factor
        period = core.dt_s / pace if pace else 0.0
        t0 = time.monotonic()
        k0 = core.frame_index
        sock = self.sock
        handle = self._handle
        monotonic = time.monotonic
        recv_into = sock.recvfrom_into
        rx = core.rx_buffer
        lockstep_reply = core.lockstep_reply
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
            self._read_flow()
            self._hold_for_ground_station()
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
                        self._heard_from(addr)
                        if r:
                            t_reply = t_rx
                            break
                    elif handle(bytes(rx[:n]), addr, True):
                        t_reply = t_rx
                        break
                if self._stop:
                    return
                sent_at = self._resend_due(datagram, sent_at)

    def _run_lockstep_fused(self) -> None:
        """``_run_lockstep_python`` with the wait, the step and the send in one kernel call
        (``sim_io.receive_step_send``): a plain reply from the autopilot's address (its
        ``sockaddr`` bytes) is turned into the next frame, which the kernel sends at once;
        the Python bookkeeping of that frame (``core.lockstep_replied``, the truth link, the
        statistics) runs after it is out. Every other case takes the Python path's steps, in
        its order: a datagram from another address (the frame kernel did not run: the core's
        ``lockstep_reply`` on it, the address change), a stale reply, one the core's fast path
        does not take (``_handle``), a frame the kernel did not send (past the run's end,
        pacing, past what a ground station's flow control allows, a value the kernels do not
        encode, a stop asked for: sent from here or not at all, as there), resends after the
        timeout. A signal during the kernel's poll is seen
        when it returns: a plain reply then still goes out (as if the signal had come just
        after it).

        With ``bursts`` (not while pacing, a stop asked for or events wait for the truth link)
        the kernel call is ``sim_io.receive_step_burst``: plain frames in a row, each one's
        truth pair sent from the kernel, until a frame needs Python, nothing came, the frame
        limit or ``burst_deadline_s`` of wall time; the bookkeeping of the frames it flew
        (``core.lockstep_burst_done``, the truth schedule, counters, spin budget, flow-read
        count) here, then the datagram that stopped it exactly as after ``receive_step_send``."""
        core, stats = self.core, self.stats
        pace = self.opt.speed_factor
        period = core.dt_s / pace if pace else 0.0
        t0 = time.monotonic()
        k0 = core.frame_index
        sock = self.sock
        handle = self._handle
        monotonic = time.monotonic
        perf = time.perf_counter
        rx = core.rx_buffer
        lockstep_reply = core.lockstep_reply
        lockstep_replied = core.lockstep_replied
        budget = self.spin_budget = SpinBudget(_SPIN_S)
        record = budget.record
        hist = stats.step_hist
        mav = core.codec.mav
        kernel = sim_io.receive_step_send
        arrays = core.kernel_arrays()
        times, ts, io, sa, sa_len, peer, bk, bhist, truth_sa, pk, tb = sim_io.new_burst_io(
            _STEP_BINS)
        self._burst_hist = bhist
        burst = sim_io.receive_step_burst
        truth_len = udp_io.sockaddr_in(self.truth_addr, truth_sa)
        bursts = self.bursts and truth_len > 0
        bk[sim_io.BK_FD_TRUTH] = self.truth_sock.fileno()
        bk[sim_io.BK_TRUTH_LEN] = truth_len
        bk[sim_io.BK_PEEK_FLAGS] = socket.MSG_PEEK | udp_io.MSG_DONTWAIT
        bk[sim_io.BK_FLOW_EVERY] = FLOW_READ_FRAMES
        bk[sim_io.BK_MAX_FRAMES] = max(1, self.burst_max_frames)
        deadline_s = self.burst_deadline_s
        t_deadline_i, t_last_sent_i = sim_io.T_DEADLINE, sim_io.T_LAST_SENT
        fd = sock.fileno()
        dontwait, clock_id = udp_io.MSG_DONTWAIT, udp_io.CLOCK_ID
        end_usec = sim_io.NO_END if self._end_usec is None else self._end_usec
        not_run, io_code, io_sent = sim_io.NOT_RUN, sim_io.IO_CODE, sim_io.IO_SENT
        t_wait_i, t_rx_i, t_sent_i = sim_io.T_WAIT, sim_io.T_RX, sim_io.T_SENT
        peer_of: tuple[str, int] | None = None
        peer_len = -1
        sent = False  # the kernel sent the current frame
        t_reply = -1.0
        while True:
            if sent:  # out already: its bookkeeping
                sent = False
                if io[io_sent] < 0:
                    log.debug("send failed")
                sent_at = float(times[t_sent_i])
                hist[min(int((sent_at - t_reply) * 5e5), _STEP_BINS)] += 1
                datagram = core.datagram()  # (the frame's bytes, for a resend)
                stats.fused_frames += 1
            else:
                if self._done():
                    break
                if pace:
                    delay = t0 + (core.frame_index - k0) * period - monotonic()
                    if delay > 0.0:
                        time.sleep(delay)
                self._hold_for_ground_station()
                datagram = core.datagram()
                self._send(datagram)
                if t_reply >= 0.0:
                    hist[min(int((perf() - t_reply) * 5e5), _STEP_BINS)] += 1
                sent_at = monotonic()
            self._resend_now = False
            stats.frames += 1
            self._send_truth()
            self._read_flow()
            while True:
                if self.autopilot is not peer_of:
                    peer_of = self.autopilot
                    peer_len = -1 if peer_of is None else udp_io.sockaddr_in(peer_of, peer)
                limit = min(end_usec, self._flow_limit_usec(monotonic()) + 1)
                sched = core.truth_schedule() if bursts and not (pace or self._stop) else None
                if sched is not None:  # plain frames in a row, their bookkeeping here after
                    (bk[sim_io.BK_TRUTH_LO], bk[sim_io.BK_TRUTH_HI], bk[sim_io.BK_TRUTH_PERIOD],
                     bk[sim_io.BK_WIND_LO], bk[sim_io.BK_WIND_HI], bk[sim_io.BK_TRUTH_SEQ]) = sched
                    bk[sim_io.BK_FLOW_CALLS] = self._flow_calls
                    times[t_deadline_i] = monotonic() + deadline_s
                    times[sim_io.T_QUICK] = budget.spin_s
                    n = burst(fd, dontwait, budget.current_s, clock_id, times, ts, io, sa,
                              sa_len, peer, peer_len, mav.seq, limit, bk, bhist, truth_sa, pk,
                              tb, *arrays)
                    flown = int(bk[sim_io.BK_FLOWN])
                    if flown:
                        core.lockstep_burst_done(flown)
                        core.set_truth_schedule(int(bk[sim_io.BK_TRUTH_LO]),
                                                int(bk[sim_io.BK_TRUTH_HI]),
                                                int(bk[sim_io.BK_TRUTH_SEQ]))
                        budget.record_counts(flown, int(bk[sim_io.BK_QUICK]))
                        stats.frames += flown
                        stats.fused_frames += flown
                        stats.burst_frames += flown
                        stats.bursts += 1
                        self._flow_calls += flown
                        self._last_rx = monotonic()
                        sent_at = float(times[t_last_sent_i])
                        datagram = core.datagram()  # (the frame's bytes, for a resend)
                else:
                    n = kernel(fd, dontwait, budget.current_s, clock_id, times, ts, io, sa,
                               sa_len, peer, peer_len, mav.seq, not (pace or self._stop), limit,
                               *arrays)
                if n >= 0:
                    t_rx = float(times[t_rx_i])
                    record(t_rx - float(times[t_wait_i]))
                    code = int(io[io_code])
                    if code == not_run:  # another sender: all of it as the Python path
                        addr = sim_io.address_of(sa, int(sa_len[0]))
                        r = lockstep_reply(n)
                        if r >= 0:
                            self._heard_from(addr)  # type: ignore[arg-type]
                            if r:
                                t_reply = t_rx
                                break
                        elif handle(bytes(rx[:n]), addr, True):  # type: ignore[arg-type]
                            t_reply = t_rx
                            break
                    else:  # the autopilot's: the frame kernel ran on it
                        r = lockstep_replied(code)
                        if r >= 0:
                            self._heard_from(self.autopilot)  # type: ignore[arg-type]
                            if r:
                                t_reply = t_rx
                                sent = io[io_sent] != 0
                                break
                        elif handle(bytes(rx[:n]), self.autopilot,  # type: ignore[arg-type]
                                    True):
                            t_reply = t_rx
                            break
                if self._stop:
                    return
                sent_at = self._resend_due(datagram, sent_at)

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

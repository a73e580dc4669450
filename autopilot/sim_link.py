"""The autopilot's sim link: the simulator's frames in, one HIL_ACTUATOR_CONTROLS out per
consumed HIL_SENSOR (lockstep). IO: a socket connected to the simulator and the wall clock.

Every frame goes through ``AutopilotCore``'s frame (``autopilot.frame``): where the platform
has the C calls (``protocols.udp_io``), ``sim_io.fly_frames`` receives, flies and answers the
frames in one kernel call while they need nothing of Python, and the core continues a frame
that stopped at an event (``AutopilotCore.resume``); elsewhere Python's socket receives each
datagram and ``AutopilotCore.lockstep_frame`` flies it. A datagram that is not the plain
lockstep frame (a duplicate, an older frame, a restarted clock, other messages) is parsed and
taken by ``on_datagram``.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import socket
import struct
import time
from collections.abc import Callable
from typing import Any, Protocol
from weakref import finalize

import numpy as np

from autopilot import frame as fr
from autopilot import sim_io
from autopilot.gcs_link import GcsLink
from autopilot.vehicle import AutopilotCore
from protocols import udp_io
from protocols.dialect import eulerfl as mav
from protocols.mavlink import HilGps, HilSensor, HilStateQuaternion, MavCodec
from protocols.realtime import SpinBudget, involuntary_switches

log = logging.getLogger("autopilot")
SIM_WAIT_S = 0.01  # lockstep: longest blocking receive on the sim link before housekeeping
LOCKSTEP_SPIN_S = 0.0002  # lockstep: poll the sim link up to this long before blocking in recv
# (protocols.realtime.SpinBudget: only while polling pays; the next frame usually comes within
# 50-100 us, and a blocking receive costs a wake-up through the scheduler, 10-30 us a frame
# on a VM, where a non-blocking poll that finds the datagram does not)
_NEVER_US = 1 << 62  # a frame time no run reaches (us)
TURNAROUND_BINS = 500  # lockstep turnaround histogram: 2 us bins up to 1 ms, then one more
BURST_MAX_FRAMES = 1000  # lockstep: most frames flown in one kernel call (sim_io.fly_frames)
RECV_BYTES = 65535
PROBE_S = 0.1  # lockstep: a silent simulator's port is probed at most this often (wall s)


class Ground(Protocol):
    """What the sim link needs of the ground links: sending ``GcsLink`` output, and for the
    IO kernel's own telemetry the peers (``burst_targets``) and what it did (``burst_sent``)."""

    def send_out(self, out: list[tuple[Any, bytes]]) -> None: ...

    def burst_targets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None: ...

    def burst_sent(self, silent_len: int, errors: int) -> None: ...


def blocking_recv(sock: socket.socket) -> bool:
    """Make ``sock`` block in ``recv`` for at most ``SIM_WAIT_S``: one system call per frame
    (a Python socket timeout would poll() before every recv). False where the platform has no
    SO_RCVTIMEO (Python's timeout then)."""
    try:
        sock.setblocking(True)
        usec = round(SIM_WAIT_S * 1e6)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", 0, usec))
    except (OSError, AttributeError, struct.error):  # no SO_RCVTIMEO: Python's timeout
        sock.settimeout(SIM_WAIT_S)
        return False
    return True


class SimLink:
    """The sim link's socket and counters around the core's frame."""

    def __init__(self, core: AutopilotCore, gcs: GcsLink, sock: socket.socket, ground: Ground,
                 realtime: bool = False, peek: tuple[int, int] = (-1, -1)) -> None:
        self.core = core
        self.gcs = gcs
        self.sock = sock
        self.ground = ground
        self.realtime = realtime
        self.codec = MavCodec(core.config.sys_id, 1, home=core.origin)
        if realtime:
            core.fs[0]["reply_flags"] = 0  # (lockstep: HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP)
        self.frames = 0
        self.duplicates = 0
        self.stale = 0
        self.send_errors = 0
        self.last_reply = b""
        self.last_frame_wall: float | None = None
        self.held_wall: float | None = None  # the simulator's last HEARTBEAT (lockstep: it
        # holds its clock for a ground station, SIM_CLOCK_HOLD; alive, no sensor timeout)
        self._probed_wall = -math.inf
        self.turnaround_hist = np.zeros(TURNAROUND_BINS + 1, np.int64)
        self.bursts = 0
        self.burst_stops = [0] * len(sim_io.WHY_NAMES)
        self.burst_telemetry_ticks = 0
        self.gcs_waiting = False  # a run stopped for a datagram on the GCS or API socket
        self.fused = False
        self.spin_budget = SpinBudget(LOCKSTEP_SPIN_S if udp_io.MSG_DONTWAIT else 0.0,
                                      preemptions=involuntary_switches)
        self._rx_buf = bytearray(RECV_BYTES)
        self._rx = np.frombuffer(self._rx_buf, np.uint8)
        self._bk = np.zeros(sim_io.BK_N, np.int64)
        self._bk[sim_io.BK_FD_GCS], self._bk[sim_io.BK_FD_API] = peek
        self._bk[sim_io.BK_PEEK_FLAGS] = socket.MSG_PEEK | udp_io.MSG_DONTWAIT
        self._pk = np.zeros(1, np.uint8)
        self._times, self._ts = udp_io.new_scratch(sim_io.T_N)
        z3 = np.zeros(3)
        self._no_telemetry = (np.zeros(1, np.int64), np.zeros((1, 1), np.int64), (z3,) * 7, z3)
        self._no_ground = (z3, np.zeros((0, sim_io.PEER_N), np.int64),
                           np.zeros((0, udp_io.SOCKADDR_BYTES), np.uint8), np.zeros(0, np.uint8),
                           np.zeros(0, np.uint8))
        # the IO kernel's packing buffer for the heard peers' telemetry (as large as the
        # silent peers' buffer; empty again at the end of each run: sim_io.fly_frames)
        self._heard = np.zeros(0, np.uint8)

    # --- sending ----------------------------------------------------------------------------
    def send(self, data: bytes) -> None:
        try:
            self.sock.send(data)  # connected to the simulator (no address per call)
        except OSError:  # simulator not (yet) listening: ICMP unreachable, refused
            self.send_errors += 1

    def port_closed(self, probe: Callable[[], bytes], now: float) -> bool:
        """Lockstep: whether nothing listens at the simulator's port (it died): ``probe()`` (a
        HEARTBEAT) sent, at most every ``PROBE_S`` of wall time (``now``, monotonic s), and
        refused by its host with ICMP port unreachable (at once on loopback). A simulator
        that is alive but starved of CPU still holds its port: False."""
        if now - self._probed_wall < PROBE_S:
            return False
        self._probed_wall = now
        sock = self.sock
        try:
            sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)  # (clears an older error)
            sock.send(probe())
        except ConnectionRefusedError:
            return True
        except OSError:
            self.send_errors += 1
            return False
        return sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR) == errno.ECONNREFUSED

    def _reply(self, data: bytes, t_rx: float) -> None:
        self.last_reply = data
        self.send(data)
        dt = time.perf_counter() - t_rx
        if dt >= 0.0:
            self.turnaround_hist[min(int(dt * 5e5), TURNAROUND_BINS)] += 1

    def _after_frame(self) -> None:
        self.frames += 1
        self.last_frame_wall = time.monotonic()
        out = self.gcs.poll()
        if out:
            self.ground.send_out(out)

    # --- receiving --------------------------------------------------------------------------
    def start_lockstep(self) -> None:
        """Lockstep: a blocking receive (bounded by ``SIM_WAIT_S``); the IO kernel where the
        platform has it."""
        blocking = blocking_recv(self.sock)
        self.fused = udp_io.AVAILABLE and blocking and bool(udp_io.MSG_DONTWAIT)

    def take(self, deadline: float) -> int:
        """Lockstep: the datagrams that arrive now (the IO kernel runs until ``deadline``, a
        ``time.monotonic`` instant, at the latest); how many were taken (0: none came)."""
        if self.fused:
            return self._take_fused(deadline)
        try:
            n = self.sock.recv_into(self._rx_buf)
        except OSError:  # SO_RCVTIMEO expired (EAGAIN), timeout, ICMP refused
            return 0
        self.take_datagram(n, time.perf_counter())
        return 1

    def take_datagram(self, n: int, t_rx: float) -> None:
        """The datagram in the receive buffer ``[:n]``, received at ``t_rx`` (perf_counter)."""
        core = self.core
        k = core.lockstep_frame(self._rx, n)
        if k:
            self._reply(core.tx[:k].tobytes(), t_rx)
            self._after_frame()
        else:
            self.on_datagram(self._rx[:n].tobytes())

    def _take_fused(self, deadline: float) -> int:
        core, gcs, bk, times = self.core, self.gcs, self._bk, self._times
        quiet = gcs.quiet_until_us()
        bk[sim_io.BK_MAX_FRAMES] = BURST_MAX_FRAMES
        if quiet <= core.t_us + 1:  # something to send now: one frame, then Python polls
            bk[sim_io.BK_STOP_US] = -_NEVER_US
        else:  # (the first frame at which ``poll`` would find telemetry due)
            bk[sim_io.BK_STOP_US] = _NEVER_US if quiet >= _NEVER_US else math.ceil(quiet)
        times[sim_io.T_DEADLINE] = deadline
        times[sim_io.T_QUICK] = self.spin_budget.spin_s
        targets = self.ground.burst_targets()
        tel = (gcs.telemetry.kernel_inputs()
               if targets is not None and bk[sim_io.BK_STOP_US] > -_NEVER_US else None)
        if tel is None or targets is None:
            bk[sim_io.BK_TEL_ON] = 0
            tel, ground = self._no_telemetry, self._no_ground
        else:
            peers, peer_sa, silent, silent_len = targets
            bk[sim_io.BK_TEL_ON] = 1
            bk[sim_io.BK_TEL_SEQ] = gcs.codec.mav.seq
            bk[sim_io.BK_SILENT_LEN] = silent_len
            if self._heard.size != silent.size:
                self._heard = np.zeros(silent.size, np.uint8)
            ground = (core.flight.observer.state_view, peers, peer_sa, silent, self._heard)
        errors = int(bk[sim_io.BK_SEND_ERRORS])
        n = sim_io.fly_frames(self.sock.fileno(), udp_io.MSG_DONTWAIT,
                              self.spin_budget.current_s, udp_io.CLOCK_ID, times, self._ts, bk,
                              self.turnaround_hist, self._pk, core.fs, self._rx,
                              core.frame_args(), tel, ground)
        self._burst_done(errors, tel is not self._no_telemetry)
        flown = int(bk[sim_io.BK_FLOWN])
        self.frames += flown
        if flown:
            self.last_frame_wall = time.monotonic()
            self.last_reply = core.tx[:int(core.fs[0]["n_tx"])].tobytes()
        if n < 0:
            return flown
        t_rx = time.perf_counter()
        code = int(bk[sim_io.BK_CODE])
        if code == fr.NOT_DECODED:
            self.on_datagram(self._rx[:n].tobytes())
        elif code == fr.DONE:  # (flown and answered in the kernel)
            out = gcs.poll()
            if out:
                self.ground.send_out(out)
        else:
            core.resume(code)
            self._reply(core.tx[:int(core.fs[0]["n_tx"])].tobytes(), t_rx)
            self._after_frame()
        return flown + int(code != fr.DONE)

    def _burst_done(self, errors: int, tel_on: bool) -> None:
        bk = self._bk
        self.bursts += 1
        self.burst_stops[int(bk[sim_io.BK_WHY])] += 1
        self.send_errors += int(bk[sim_io.BK_SEND_ERRORS]) - errors
        self.spin_budget.record_counts(int(bk[sim_io.BK_WAITS]), int(bk[sim_io.BK_QUICK]))
        self.gcs_waiting = int(bk[sim_io.BK_WHY]) == sim_io.WHY_GCS
        if not tel_on:
            return
        self.ground.burst_sent(int(bk[sim_io.BK_SILENT_LEN]), int(bk[sim_io.BK_TEL_ERRORS]))
        ticks = int(bk[sim_io.BK_TEL_TICKS])
        if ticks:
            self.gcs.codec.mav.seq = int(bk[sim_io.BK_TEL_SEQ])
            self.gcs.telemetry.kernel_ticked(int(bk[sim_io.BK_TEL_EARLIEST]),
                                             int(bk[sim_io.BK_TEL_NOT_LITE]))
            self.burst_telemetry_ticks += ticks

    def on_datagram(self, data: bytes) -> None:
        """Any datagram from the simulator, parsed: the truth, then each HIL_SENSOR (a new
        frame is flown and answered; a duplicate answered with the last reply; an older one
        ignored; a clock gone back restarts the core)."""
        core = self.core
        for m in self.codec.parse_si(data):
            tm = type(m)
            if tm is HilSensor:
                kind = core.classify(m.time_usec)
                if kind == 1:
                    self.duplicates += 1
                    if self.last_reply and not self.realtime:
                        self.send(self.last_reply)
                    continue
                if kind == 2:
                    self.stale += 1
                    continue
                if kind == 3:
                    log.warning("simulator clock restarted at %d us", m.time_usec)
                    core.restart()
                if self.realtime:
                    self.frames += 1
                    self.last_frame_wall = time.monotonic()
                    core.on_sensor(m, control=False)
                else:
                    t_rx = time.perf_counter()
                    core.on_sensor(m)
                    self._reply(core.encode_reply(), t_rx)
                    self._after_frame()
            elif tm is HilStateQuaternion:
                core.on_truth(m)
            elif tm is HilGps:
                core.put_gps(m)
            elif tm is mav.MAVLink_vision_position_estimate_message:
                core.put_vision(m)
            elif tm is mav.MAVLink_heartbeat_message and not self.realtime:
                self.held_wall = time.monotonic()


class _Nowhere:
    """Ground links that send nothing (the warm-up's)."""

    def send_out(self, out: list[tuple[Any, bytes]]) -> None:
        pass

    def burst_targets(self) -> None:
        return None

    def burst_sent(self, silent_len: int, errors: int) -> None:
        pass


def warm_up_link(core: AutopilotCore, gcs: GcsLink) -> Callable[[bytes], None]:
    """What flies one datagram through a ``SimLink`` of a throwaway core and link on a socket
    pair (the lockstep loop's warm-up: the IO kernel is loaded before the first real frame);
    it sends nothing anywhere else. The pair closes with the returned function."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    link = SimLink(core, gcs, a, _Nowhere())
    link.start_lockstep()
    finalize(link, a.close)
    finalize(link, b.close)

    def fly(raw: bytes) -> None:
        b.send(raw)
        link.take(-math.inf)  # (one frame: the deadline is past)
        with contextlib.suppress(BlockingIOError):
            b.recv(RECV_BYTES, socket.MSG_DONTWAIT)

    return fly

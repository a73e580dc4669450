"""Ground-station MAVLink client for one SITL instance (docs/PROTOCOL.md).

The only module of the ground station with sockets. It binds, like MAVSDK, the API port
14540+N (the autopilot sends there from 14580+N) and the truth port 24560+N (the simulator's
ground truth), and sends to the autopilot's 14580+N as system 255 / component 190.

Single-threaded: ``poll(timeout)`` drains both sockets into one buffer, at most every
``GATHER_S`` of wall time (a lockstep pair's telemetry waits in the socket buffers meanwhile:
one run of many datagrams costs far less than a wake-up per datagram), with a compiled receive
loop (``drain_kernel``), and hands the run of datagrams to the compiled batch decoder
(``gcs.rxbatch``): it checks the frames and the clocks,
builds the ``.tlog`` records of every frame (written in one call per run to an optional
``TlogWriter``, both directions, both links) and decodes the recorded streams into columns,
which go to the ``batch_listeners`` (stream name -> structured rows); every other message
becomes a pymavlink object, updates the vehicle state and goes to the ``listeners``. A datagram
that is not plain good MAVLink 2 (garbage, MAVLink 1, signed) is parsed the general way, in
its place. Blocking helpers (``command``, ``param_*``, ``wait_*``) call ``poll`` until their
answer arrives, so telemetry keeps flowing while they wait.

Signing (``signing``: a ``protocols.signing.Signing`` with the key): every frame sent to the
autopilot is signed, and every message on the API link must pass ``Signing.check`` (signed with
the key, not replayed, a new stream within a minute) or it is dropped and counted in
``signing_refused`` before anything reads it. The truth link (the simulator) is not signed.

The truth link locks onto its simulator as the simulator locks onto its autopilot: the sender
of the first datagram on 24560+N that holds a valid MAVLink message is the simulator
(``truth_peer``, where flow control goes); datagrams from any other address are dropped before
anything reads them and counted in ``truth_foreign``. The lock moves only once the simulator
has been silent for ``TRUTH_SILENCE_S`` of wall time (a restarted simulator sends from a new
port), and only to a sender of valid MAVLink. ``request_simulator_state`` asks the simulator
for its state (docs/PROTOCOL.md): it answers on the truth link with its crash, if any, and a
COMMAND_ACK.

Clocks: ``vehicle_time_s`` is the autopilot's clock, which is the simulator's time: the newest
``time_boot_ms``/``time_usec`` of its telemetry or of the truth stream; timeouts are wall-clock
(``time.monotonic``).
"""

from __future__ import annotations

import contextlib
import math
import selectors
import socket
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from gcs import rxbatch as rx
from gcs.tlog import LINK_API, LINK_TRUTH, TlogWriter
from protocols import param_wire as pp
from protocols import ports, px4_modes, udp_io
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec, MavMessage
from protocols.signing import Signing, load_key
from protocols.types import F64Array
from protocols.udp_io import c_recv, c_recvfrom

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = int(mav.MAV_COMP_ID_MISSIONPLANNER)  # 190
AUTOPILOT_COMPONENT_ID = int(mav.MAV_COMP_ID_AUTOPILOT1)
SIMULATOR_COMPONENT_ID = int(mav.MAV_COMP_ID_USER1)  # 25
LOAD_LIMIT_S = 1800.0  # longest wait for an autopilot that says it is loading (a first run on a
# slow machine compiles its kernels for minutes)

SET_ANSWERS = 3  # PARAM_VALUEs of another value, each to a new PARAM_SET, that make a refusal

RESULT_NAMES = {int(k): v.name for k, v in mav.enums["MAV_RESULT"].items()}

# SET_POSITION_TARGET_LOCAL_NED: use position, velocity, yaw and yaw rate; ignore acceleration.
POSITION_TARGET_TYPE_MASK = int(
    mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)

# A hold point: position and yaw; velocity and yaw rate ignored (= zero), acceleration ignored.
HOLD_TYPE_MASK = int(
    POSITION_TARGET_TYPE_MASK
    | mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)

MAX_SPEED = rx.MAX_SPEED  # sim s per wall s no pair reaches: a faster clock is not believed
CLOCK_SLACK_S = rx.CLOCK_SLACK_S  # sim s a clock may jump ahead beyond that (bursts, startup)
MAX_DATAGRAM = 1400  # bytes: setpoints go out many to a datagram (well under loopback's MTU)
_RCVBUF = 4 * 1024 * 1024  # the simulator may run 50x real time: absorb bursts
_RX_BYTES = 1 << 20  # datagrams received per run of the batch decoder, at most ...
_RX_DATAGRAMS = 4096  # ... and at most this many
_MAX_DATAGRAM_IN = 65535
FLOW_REPORT_S = 0.05  # flow control: SIM_CLOCK_CONSUMED at least this often (wall) while on
FLOW_STEP = 0.25  # ... and when what was taken in moved on by this share of the lead
FLOW_CREDIT_WALL_S = 0.25  # the lead granted is at least this much wall time at the clock's
# measured speed (``flow_lead_now_s``): a pause of the receive path shorter than that (a block
# of the .rrd, a collection, a wake-up on a busy core) holds nothing back ...
FLOW_BUFFER_SHARE = 0.5  # ... within this share of the receive buffers, counted as the kernel
FLOW_DATAGRAM_COST = 768  # counts a queued datagram: twice its bytes plus this (Linux's
# ``truesize`` on loopback: 832 bytes for a datagram of 100, 1280 for 300, 2305 for 1000)
TRUTH_SILENCE_S = 2.0  # the truth link's lock may move after its simulator was this long silent
TRY_GUARD = 20.0  # a command try lasts at most this many times its timeout (wall)
STATE_RESEND_S = 0.5  # request_simulator_state: the request again after this long unanswered
GATHER_S = 0.001  # poll drains at most this often (wall): the datagrams between gather in the
# socket buffers, and one run of many costs the decoder far less than many runs of a few ...
GATHER_SIM_S = 0.2  # ... and, below 200x real time, not before a run holds this much of the
GATHER_MAX_S = 0.01  # vehicle's clock (sim s), waiting up to this (wall s): a run costs
# ~0.1-0.2 ms of Python whatever it holds, so runs of a tick or two would cost the ground
# station more CPU per sim second than the two processes it records (0.05 s of sim, 1 ms of
# wall at the demo's 60-80x: 3.5 against 4.6 ms of CPU per sim s, docs/benchmarks.md,
# 2026-12-18, eighth session). The view of the clock lags by at most this much sim time, far
# less than the flow credit (FLOW_CREDIT_WALL_S of wall at the measured speed)
SPEED_WINDOW_S = 0.05  # wall s over which the clock's speed is measured for the gather


@njit(cache=True, nogil=True)
def drain_kernel(fd: int, buf: Any, off: int, limit: int, dgrams: Any, nd: int, link: int,
                 sender_len: int, peer_sa: Any, sa: Any, sa_len: Any) -> tuple[int, int, int]:
    """Datagrams of the non-blocking socket ``fd`` received into ``buf`` from ``off`` (each
    with room for ``_MAX_DATAGRAM_IN`` bytes) and listed in ``dgrams`` from row ``nd``
    (offset, length, ``link``), until a receive finds nothing (or fails: the caller's receive
    after it tells which), the rows are full or the offset passes ``limit``. ``sender_len`` >=
    0: only datagrams from ``peer_sa[:sender_len]`` are listed (0: none); one from any other
    sender stops the run, received at the returned offset but not listed, its sender in
    ``sa[:sa_len[0]]``. Returns (rows listed, the next offset, the other sender's datagram's
    length or -1)."""
    while nd < dgrams.shape[0] and off <= limit:
        if sender_len < 0:
            n = c_recv(fd, buf, off, _MAX_DATAGRAM_IN, 0)
        else:
            sa_len[0] = sa.size
            n = c_recvfrom(fd, buf, off, _MAX_DATAGRAM_IN, 0, sa, sa_len)
        if n < 0:
            return nd, off, -1
        if sender_len >= 0:
            same = int(sa_len[0]) == sender_len and sender_len > 0
            for i in range(sender_len):
                same = same and sa[i] == peer_sa[i]
            if not same:
                return nd, off, n
        dgrams[nd, 0], dgrams[nd, 1], dgrams[nd, 2] = off, n, link
        off += n
        nd += 1
    return nd, off, -1


def _sockaddr_host_port(sa: np.ndarray, n: int) -> tuple[str, int] | None:
    """The (IPv4 host, port) of the ``sockaddr_in`` bytes ``sa[:n]`` (None: not one)."""
    if n < 8 or int.from_bytes(bytes(sa[:2]), sys.byteorder) != socket.AF_INET:
        return None
    return socket.inet_ntoa(bytes(sa[4:8])), int.from_bytes(bytes(sa[2:4]), "big")


class GcsError(RuntimeError):
    """The autopilot did not answer, or refused; the message says which and why."""


class CommandRefusedError(GcsError):
    def __init__(self, command: int, result: int, text: str = "") -> None:
        self.command = command
        self.result = result
        name = _command_name(command)
        extra = f": {text}" if text else ""
        super().__init__(f"{name} refused: {RESULT_NAMES.get(result, result)}{extra}")


def _command_name(command: int) -> str:
    entry = mav.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"command {command}"


@dataclass
class VehicleState:
    """What the ground station knows of the vehicle (from HEARTBEAT, EXTENDED_SYS_STATE...)."""

    heartbeat_wall_s: float | None = None
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    landed_state: int = int(mav.MAV_LANDED_STATE_UNDEFINED)
    vehicle_time_s: float = 0.0  # newest sim time seen on either link, s (the autopilot's clock)
    vehicle_time_wall_s: float = 0.0  # when it was seen (monotonic)
    attitude_ypr: tuple[float, float, float] | None = None
    p_ned: tuple[float, float, float] | None = None
    truth_time_s: float = 0.0
    autopilot_time_s: float = 0.0  # newest time on the autopilot's own streams, s
    clock_held_s: float | None = None  # a held lockstep clock stands here (the simulator's
    # SIM_CLOCK_HOLD: the last frame it sent), s; None: not known to be held
    statustexts: list[tuple[float, int, str, int]] = field(default_factory=list)
    """(vehicle time s, severity, text, source component) of every STATUSTEXT."""

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> tuple[int, int]:
        return px4_modes.decode_custom_mode(self.custom_mode)

    @property
    def mode_name(self) -> str:
        return px4_modes.mode_name(*self.mode)

    @property
    def offboard(self) -> bool:
        return self.mode[0] == px4_modes.MainMode.OFFBOARD


Listener = Callable[[MavMessage, int], None]
BatchListener = Callable[[dict[str, np.ndarray]], None]


class GcsClient:
    """MAVLink client of one SITL instance. Use as a context manager (closes the sockets)."""

    def __init__(self, instance: int = 0, *, host: str = ports.LOCALHOST,
                 autopilot_addr: tuple[str, int] | None = None, truth: bool = True,
                 tlog: TlogWriter | None = None, heartbeat_period_s: float = 1.0,
                 api_port: int | None = None, truth_port: int | None = None,
                 flow_lead_s: float = 0.0, signing: Signing | None = None,
                 simulator_addr: tuple[str, int] | None = None,
                 gather_s: float = GATHER_S) -> None:
        self.instance = instance
        self.signing = signing
        self.signing_refused = 0  # API-link messages dropped by ``signing.check``
        self.autopilot_addr = autopilot_addr or (host, ports.api_local_port(instance))
        self.codec = MavCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        self.tlog = tlog
        self.state = VehicleState()
        self.listeners: list[Listener] = []
        self.batch_listeners: list[BatchListener] = []
        """Called with the rows of the recorded streams of each run of datagrams (name ->
        (k, width) float64 in the columns of ``gcs.rxbatch.STREAMS``; views valid during the
        call); those messages do not go to ``listeners``."""
        self.ack_clock_s: dict[int, float | None] = {}
        """Command -> the autopilot's clock on the first timestamped message after the first
        COMMAND_ACK of that command since its entry was removed (None until one came): an
        upper bound of the clock at which the autopilot handled it (and everything sent before
        it: one socket, in order). Pop an entry to wait for the next ACK."""
        self._acks_waiting: list[int] = []
        self._scanner = rx.BatchScanner()
        self._rx = np.zeros(_RX_BYTES + _MAX_DATAGRAM_IN, dtype=np.uint8)
        self._rx_view = memoryview(self._rx)  # type: ignore[arg-type]
        self._dgrams = np.zeros((_RX_DATAGRAMS, 3), dtype=np.int64)
        self.heartbeat_period_s = heartbeat_period_s
        self.gather_s = gather_s
        """Wall s between drains at least (``poll``): a run of telemetry that arrives sooner
        waits in the socket buffers for the rest of it (0: every datagram at once)."""
        self._drained_wall = -math.inf
        self.clock_speed = 0.0  # sim s per wall s of the vehicle's clock, latest window (0: none)
        self._speed_mark = (0.0, -math.inf)  # (vehicle time s, wall s) where the window began
        # Flow control of a lockstep simulator (SIM_CLOCK_CONSUMED on its truth link): > 0, it
        # may run at most this much sim time ahead of what this client has taken in
        self.flow_lead_s = flow_lead_s
        self.truth_peer: tuple[str, int] | None = None  # the simulator's truth link (locked)
        self.truth_foreign = 0
        """Truth-port datagrams from another address than ``truth_peer``'s, dropped."""
        self._truth_heard = -math.inf  # wall time of the last datagram from ``truth_peer``
        self._truth_sa = np.zeros(udp_io.SOCKADDR_BYTES, np.uint8)  # its sockaddr ...
        self._truth_sa_len = 0  # ... and length (0: no peer yet)
        self._sa = np.zeros(udp_io.SOCKADDR_BYTES, np.uint8)  # a datagram's sender
        self._sa_len = np.zeros(1, np.uint32)
        self.simulator_addr = simulator_addr or (host, ports.simulator_port(instance))
        """Where ``request_simulator_state`` asks (the simulator's HIL port)."""
        self.simulator_answers = 0  # COMMAND_ACKs of state requests on the truth link
        self.flow_cover_s = math.inf
        """Flow control: the vehicle's clock is never let past this (sim s): the newest stamp of
        a setpoint stream that must stay fresh (``gcs.lab.flight`` moves it as it sends; inf:
        nothing to cover)."""
        self._flow_sent_us = -1
        self._flow_sent_lead_us = 0  # the lead of the latest report
        self._flow_sent_wall = -math.inf
        self._flow_end_us: int | None = None
        """After ``end_flow_control``: the last limit the simulator was given (us), while the
        vehicle's clock has not been seen past it: the end report repeats until it has."""
        self.rx_buffer_bytes = 0
        """The smallest receive buffer of the sockets, as the kernel counts it (SO_RCVBUF)."""
        self.rx_load = 0.0
        """Receive-buffer bytes (``FLOW_DATAGRAM_COST``) per sim s of the vehicle's clock over the
        latest ``SPEED_WINDOW_S`` (0: not measured yet)."""
        self._rx_cost = 0  # receive-buffer bytes taken in so far
        self._rx_cost_mark = 0  # ... where the speed window began
        self.clock_hold_s: float | None = None
        """A lockstep simulator's clock held here (SIM_CLOCK_HOLD, ``hold_clock``), sim s."""
        self._hold_sent_wall = -math.inf
        self._held_floor_s = -math.inf  # the simulator's SIM_CLOCK_HOLD counts above this
        self._released_s: float | None = None
        """The clock hold released last (sim s), while the vehicle's clock has not been seen
        past it: the release (SIM_CLOCK_HOLD, hold 0) repeats until it has (``hold_clock``)."""
        self.target_system = 1
        self.target_component = AUTOPILOT_COMPONENT_ID
        self.rx_messages = 0
        self.times_rejected = 0
        """Messages dropped because their clock lies implausibly far ahead of the last one seen
        (more than ``CLOCK_SLACK_S`` + ``MAX_SPEED`` x the wall time since): forged or broken."""
        self.last_command_tries = 0
        self.last_command_latency = (0.0, 0.0)  # (sim s, wall s) from first send to the ACK
        self.pump: Callable[[], None] | None = None
        """Called after every ``poll``, so whatever must keep flowing (a setpoint stream ahead
        of a clock running 50x real time) keeps flowing while a blocking helper waits."""
        self._sel = selectors.DefaultSelector()
        self._socks: list[socket.socket] = []
        self._ready_all: list[tuple[socket.socket, int]] = []  # every socket, with its link
        self._last_hb_sent = -math.inf
        # replies the blocking helpers wait for
        self._acks: list[MavMessage] = []
        self._param_values: list[MavMessage] = []
        try:
            self.api_sock = self._bind(host, api_port if api_port is not None
                                       else ports.api_remote_port(instance), LINK_API)
            self.truth_sock = (self._bind(host, truth_port if truth_port is not None
                                          else ports.truth_port(instance), LINK_TRUTH)
                               if truth else None)
        except OSError:
            self.close()
            raise

    def _bind(self, host: str, port: int, link: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socks.append(s)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF)
        got = s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self.rx_buffer_bytes = got if not self.rx_buffer_bytes else min(self.rx_buffer_bytes, got)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise GcsError(f"cannot bind {host}:{port} ({exc.strerror}): another ground station "
                           f"on instance {self.instance}?") from exc
        s.setblocking(False)
        self._sel.register(s, selectors.EVENT_READ, link)
        self._ready_all.append((s, link))
        return s

    def close(self) -> None:
        for s in self._socks:
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(s)
            s.close()
        self._socks.clear()
        self._ready_all.clear()
        self._sel.close()

    def __enter__(self) -> GcsClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- sending

    def send(self, msg: MavMessage) -> None:
        frame = self.codec.encode(msg)
        if self.signing is not None:
            frame = self.signing.sign(frame)
        self.api_sock.sendto(frame, self.autopilot_addr)
        if self.tlog is not None:
            self.tlog.write_frame(frame, LINK_API)

    def send_heartbeat(self) -> None:
        self.send(self.codec.mav.heartbeat_encode(
            mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3))
        self._last_hb_sent = time.monotonic()

    def send_position_target(self, time_boot_ms: int, p_ned: Sequence[float] | F64Array,
                             v_ned: Sequence[float] | F64Array, yaw: float,
                             yaw_rate: float, *, hold: bool = False) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED), stamped ``time_boot_ms``.

        ``hold``: a hold point (``HOLD_TYPE_MASK``: velocity and yaw rate ignored, which means
        zero), so that a log tells hold setpoints from the trajectory's."""
        self.send_frames([self.position_target_frame(time_boot_ms, p_ned, v_ned, yaw, yaw_rate,
                                                     hold=hold)])

    def position_target_frame(self, time_boot_ms: int, p_ned: Sequence[float] | F64Array,
                              v_ned: Sequence[float] | F64Array, yaw: float, yaw_rate: float,
                              *, hold: bool = False) -> bytes:
        """The frame ``send_position_target`` sends (for ``send_frames``)."""
        return self.codec.pack(
            mav.MAVLink_set_position_target_local_ned_message, time_boot_ms,
            self.target_system, self.target_component, mav.MAV_FRAME_LOCAL_NED,
            HOLD_TYPE_MASK if hold else POSITION_TARGET_TYPE_MASK,
            float(p_ned[0]), float(p_ned[1]), float(p_ned[2]),
            0.0 if hold else float(v_ned[0]), 0.0 if hold else float(v_ned[1]),
            0.0 if hold else float(v_ned[2]), 0.0, 0.0, 0.0, float(yaw),
            0.0 if hold else float(yaw_rate))

    def send_frames(self, frames: Sequence[bytes]) -> None:
        """Send frames to the autopilot packed into datagrams of up to ``MAX_DATAGRAM`` bytes
        (it parses every message of a datagram). A burst of one datagram per setpoint would
        overflow its socket buffer after a few hundred and lose setpoints and commands."""
        run: list[bytes] = []
        size = 0
        if self.signing is not None:
            frames = self.signing.sign_each(frames)
        for f in frames:
            if run and size + len(f) > MAX_DATAGRAM:
                self.api_sock.sendto(b"".join(run), self.autopilot_addr)
                run, size = [], 0
            run.append(f)
            size += len(f)
            if self.tlog is not None:
                self.tlog.write_frame(f, LINK_API)
        if run:
            self.api_sock.sendto(b"".join(run), self.autopilot_addr)

    # ---------------------------------------------------------------- receiving

    def poll(self, timeout: float = 0.0) -> int:
        """Wait up to ``timeout`` s for datagrams, then drain both sockets. Returns messages."""
        now = time.monotonic()
        if now - self._last_hb_sent >= self.heartbeat_period_s:
            self.send_heartbeat()
        n = 0
        ready: Sequence[tuple[Any, int]] = [(key.fileobj, key.data)
                                            for key, _ in self._sel.select(timeout)]
        if ready:
            wait = self._drained_wall + self.gather_wall_s() - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)
                ready = self._ready_all  # (a receive that finds nothing is cheaper than a select)
            self._drained_wall = time.monotonic()
        for _ in range(64):  # bounded drain: runs of up to _RX_DATAGRAMS datagrams
            nd = 0
            for sock, link in ready:
                if nd < _RX_DATAGRAMS:
                    nd = self._receive(sock, link, nd)
            if nd == 0:
                break
            n += self._handle_run(nd)
            if nd < _RX_DATAGRAMS:
                break
        if n:
            self._measure_speed()
        if self.pump is not None:  # (first: what it sends may move ``flow_cover_s`` on)
            self.pump()
        if self.flow_lead_s > 0.0:
            self._report_consumed(now)
        elif self._flow_end_pending() and now - self._flow_sent_wall >= FLOW_REPORT_S:
            self._send_flow_end(now)
        if ((self.clock_hold_s is not None or self._release_pending())
                and now - self._hold_sent_wall >= FLOW_REPORT_S):
            self._send_hold()
        return n

    def gather_wall_s(self) -> float:
        """Wall s between drains now: ``gather_s``, longer (up to ``GATHER_MAX_S``) while the
        vehicle's clock runs so slowly that ``gather_s`` holds less than ``GATHER_SIM_S`` of it;
        0 stays 0 (every datagram at once)."""
        g = self.gather_s
        if g <= 0.0 or self.clock_speed <= 0.0:
            return g
        return max(g, min(GATHER_SIM_S / self.clock_speed, GATHER_MAX_S))

    def _measure_speed(self) -> None:
        """``clock_speed`` and ``rx_load`` over the latest ``SPEED_WINDOW_S`` of wall time."""
        t, w = self.state.vehicle_time_s, self.state.vehicle_time_wall_s
        t0, w0 = self._speed_mark
        if w - w0 >= SPEED_WINDOW_S:
            if math.isfinite(w0):
                self.clock_speed = max(0.0, t - t0) / (w - w0)
                if t > t0:
                    self.rx_load = (self._rx_cost - self._rx_cost_mark) / (t - t0)
            self._speed_mark = (t, w)
            self._rx_cost_mark = self._rx_cost

    def _receive(self, sock: socket.socket, link: int, nd: int) -> int:
        """Datagrams of ``sock`` appended to the run buffer (``nd`` datagrams in it so far)
        until the socket is empty or the run full: through ``drain_kernel`` (one call for the
        run of datagrams), each datagram from another sender than the truth link's locked peer
        judged here (``_from_truth_peer``), the last receive here too (it tells an ICMP error
        from an empty socket). Returns the datagrams in the run."""
        view, dg = self._rx_view, self._dgrams
        off = int(dg[nd - 1, 0] + dg[nd - 1, 1]) if nd else 0
        truth = link == LINK_TRUTH
        if udp_io.AVAILABLE:
            fd = sock.fileno()
            while nd < _RX_DATAGRAMS and off <= _RX_BYTES:
                n0 = nd
                nd, off, other = drain_kernel(fd, self._rx, off, _RX_BYTES, dg, nd, link,
                                              self._truth_sa_len if truth else -1,
                                              self._truth_sa, self._sa, self._sa_len)
                if truth and nd > n0:
                    self._truth_heard = time.monotonic()
                if other < 0:
                    break
                addr = _sockaddr_host_port(self._sa, int(self._sa_len[0]))
                if addr is None or not self._from_truth_peer(addr, view[off:off + other]):
                    self.truth_foreign += 1
                    continue
                dg[nd, 0], dg[nd, 1], dg[nd, 2] = off, other, link
                off += other
                nd += 1
        while nd < _RX_DATAGRAMS and off <= _RX_BYTES:
            try:
                if truth:
                    size, addr = sock.recvfrom_into(view[off:], _MAX_DATAGRAM_IN)
                    if not self._from_truth_peer(addr, view[off:off + size]):
                        self.truth_foreign += 1
                        continue
                else:
                    size = sock.recv_into(view[off:], _MAX_DATAGRAM_IN)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP from an earlier send: nobody listens yet
                continue
            dg[nd, 0], dg[nd, 1], dg[nd, 2] = off, size, link
            off += size
            nd += 1
        return nd

    def _from_truth_peer(self, addr: tuple[str, int], data: memoryview) -> bool:
        """Whether a truth-port datagram is the simulator's (module doc: the lock)."""
        now = time.monotonic()
        if addr != self.truth_peer:
            if (self.truth_peer is not None and now - self._truth_heard < TRUTH_SILENCE_S
                    or not self.codec.parse(bytes(data))):
                return False
            self.truth_peer = addr
            n = udp_io.sockaddr_in(addr, self._truth_sa)
            self._truth_sa_len = max(0, n)  # (the kernel lists the peer's datagrams)
        self._truth_heard = now
        return True

    def _handle_run(self, nd: int) -> int:
        """The run of ``nd`` datagrams in the buffer through the batch decoder (module doc)."""
        sc = self._scanner
        clock = sc.clock
        now = time.monotonic()
        self._state_to_clock(now)
        wall_us = int(time.time() * 1e6)
        dgrams = self._dgrams[:nd]
        self._rx_cost += 2 * int(dgrams[:, 1].sum()) + FLOW_DATAGRAM_COST * nd
        d = 0
        n = 0
        while d < nd:
            sc.reset()
            exit_code, d_next = sc.scan(self._rx, dgrams, d, wall_us)
            n += sc.accepted()
            self.times_rejected += int(clock[rx.C_REJECTED])
            clock[rx.C_REJECTED] = 0.0
            if self.flow_lead_s > 0.0:  # (out of the socket buffers: taken in, before the
                # listeners record it, which may take a while)
                self._report_consumed(now, float(clock[rx.C_AUTOPILOT_S]),
                                      float(clock[rx.C_TRUTH_S]))
            self._take(sc, now)
            d = d_next
            if exit_code == rx.GENERAL:
                off, size, link = (int(v) for v in dgrams[d])
                n += self._handle_datagram(bytes(self._rx_view[off:off + size]), link)
                self._state_to_clock(now)
                d += 1
        self.rx_messages += n
        return n

    def _state_to_clock(self, now: float) -> None:
        st, clock = self.state, self._scanner.clock
        clock[rx.C_VEHICLE_S] = st.vehicle_time_s
        clock[rx.C_AUTOPILOT_S] = st.autopilot_time_s
        clock[rx.C_TRUTH_S] = st.truth_time_s
        clock[rx.C_SINCE_WALL_S] = (now - st.vehicle_time_wall_s
                                    if st.vehicle_time_wall_s > 0.0 else -1.0)

    def _take(self, sc: rx.BatchScanner, now: float) -> None:
        """The outputs of one kernel call: tlog records, stream rows, the other messages."""
        st, clock = self.state, sc.clock
        if self.tlog is not None and sc.accepted():
            self.tlog.write_records(sc.tlog_bytes(), sc.accepted())
        if clock[rx.C_FIRST_API_S] >= 0.0:
            self._acks_done(float(clock[rx.C_FIRST_API_S]))
        streams = sc.streams()
        if streams:
            att = streams.get("attitude")  # t, yaw, pitch, roll
            if att is not None:
                _, yaw, pitch, roll = att[-1].tolist()
                st.attitude_ypr = (yaw, pitch, roll)
            for bcb in self.batch_listeners:
                bcb(streams)
        frames, clocks = sc.listed()
        if len(frames):
            buf = self._rx_view
            rows = frames.tolist()
            after = clocks.tolist()
            for (start, total, _, link, _), (t_v, t_a, t_t, t_after) in zip(rows, after,
                                                                            strict=True):
                msgs = self.codec.parse(bytes(buf[start:start + total]))
                if not msgs:
                    continue
                msg = msgs[0]
                st.vehicle_time_s, st.autopilot_time_s, st.truth_time_s = t_v, t_a, t_t
                self._update_state(msg, link, clocks=False)
                if (link == LINK_API and msg.get_msgId() == mav.MAVLINK_MSG_ID_COMMAND_ACK
                        and msg.command not in self.ack_clock_s):
                    self.ack_clock_s[msg.command] = t_after if t_after >= 0.0 else None
                    if t_after < 0.0:
                        self._acks_waiting.append(msg.command)
                for cb in self.listeners:
                    cb(msg, link)
        st.vehicle_time_s = float(clock[rx.C_VEHICLE_S])
        st.autopilot_time_s = float(clock[rx.C_AUTOPILOT_S])
        st.truth_time_s = float(clock[rx.C_TRUTH_S])
        if clock[rx.C_MOVED]:
            st.vehicle_time_wall_s = now

    def _acks_done(self, t_s: float) -> None:
        """A timestamped autopilot message at ``t_s`` came after the ACKs still waiting."""
        for command in self._acks_waiting:
            if self.ack_clock_s.get(command, 0.0) is None:
                self.ack_clock_s[command] = t_s
        self._acks_waiting.clear()

    def flow_lead_now_s(self) -> float:
        """The lead granted now (sim s): ``flow_lead_s``, or more while the clock runs fast:
        ``FLOW_CREDIT_WALL_S`` of wall time at its measured speed, as far as the receive
        buffers hold it (``FLOW_BUFFER_SHARE`` of them at the measured ``rx_load``). The
        simulator runs ahead of what was taken in by the lead, so the lead's worth of
        telemetry is what may wait in the buffers: the credit never fills them; the window
        protocol's speed, lead over the report's round trip, no longer falls with the speed
        at which a pause of this process costs sim time. 0: flow control off."""
        if self.flow_lead_s <= 0.0 or self.rx_load <= 0.0 or self.clock_speed <= 0.0:
            return self.flow_lead_s
        credit = min(self.clock_speed * FLOW_CREDIT_WALL_S,
                     FLOW_BUFFER_SHARE * self.rx_buffer_bytes / self.rx_load)
        return max(self.flow_lead_s, credit)

    def _report_consumed(self, now: float, t_autopilot_s: float | None = None,
                         t_truth_s: float | None = None) -> None:
        """Flow control (``flow_lead_s``): tell the simulator, on its truth link, how far this
        client has taken in the autopilot's streams (SIM_CLOCK_CONSUMED) and how far past that
        it may run: the lead ``flow_lead_now_s``, cut so that the limit (time + lead) is not
        past ``flow_cover_s`` (the simulator stops where the setpoints sent end, so no credit
        lets an offboard stream go stale, COM_OF_LOSS_T, while this process records a run
        before it sends the next ones). A report goes out once what was taken in moved on by
        ``FLOW_STEP`` of the last report's lead, or the simulator's clock (the truth stream's)
        came within half that lead of the limit it was given, or the limit allowed now moved
        ``FLOW_STEP`` of the lead past the one given (the cover or the credit grew), and at
        least every ``FLOW_REPORT_S`` of wall time: each report costs the simulator a pass
        through Python, and at a few sim s per wall s a report per poll was one every few
        frames. The clocks are the state's, or those given (a run's, before its listeners
        have taken it)."""
        peer = self.truth_peer
        if peer is None or self.truth_sock is None:
            return
        st = self.state
        t_ap = st.autopilot_time_s if t_autopilot_s is None else t_autopilot_s
        t_truth = st.truth_time_s if t_truth_s is None else t_truth_s
        t_us = round(t_ap * 1e6)
        credit_us = round(self.flow_lead_now_s() * 1e6)
        limit_us = t_us + credit_us
        if math.isfinite(self.flow_cover_s):
            limit_us = min(limit_us, round(self.flow_cover_s * 1e6))
        lead_us = max(limit_us - t_us, 1)  # (a lead of 0 ends flow control: 1 us holds at t)
        sent, sent_lead = self._flow_sent_us, self._flow_sent_lead_us
        due = (t_us != sent and (t_us - sent >= FLOW_STEP * sent_lead
                                 or t_truth * 1e6 >= sent + 0.5 * sent_lead)
               or t_us + lead_us - (sent + sent_lead) >= FLOW_STEP * credit_us)
        if not due and now - self._flow_sent_wall < FLOW_REPORT_S:
            return
        self._flow_sent_us, self._flow_sent_wall = t_us, now
        self._flow_sent_lead_us = lead_us
        frame = self.codec.pack(mav.MAVLink_sim_clock_consumed_message, t_us, lead_us)
        with contextlib.suppress(OSError):  # the simulator is gone: nothing to hold back
            self.truth_sock.sendto(frame, peer)

    def end_flow_control(self) -> None:
        """Stop holding the simulator back (SIM_CLOCK_CONSUMED with no lead), repeated every
        ``FLOW_REPORT_S`` while this client polls until the vehicle's clock is seen past the
        last limit given (a lost end report costs one period, not the simulator's
        ``FLOW_SILENCE_S`` of frames held)."""
        if self.flow_lead_s > 0.0 and self._flow_sent_us >= 0:
            # the limit of the latest report (its lead: the credit, or cut by the cover)
            self._flow_end_us = self._flow_sent_us + self._flow_sent_lead_us
        self.flow_lead_s = 0.0
        self._send_flow_end(time.monotonic())

    def _flow_end_pending(self) -> bool:
        """An end report not yet proven: the vehicle's clock not seen past the last limit."""
        if self._flow_end_us is None:
            return False
        if self.state.vehicle_time_s * 1e6 > self._flow_end_us:
            self._flow_end_us = None
            return False
        return True

    def _send_flow_end(self, now: float) -> None:
        self._flow_sent_wall = now
        if self.truth_peer is not None and self.truth_sock is not None:
            frame = self.codec.pack(mav.MAVLink_sim_clock_consumed_message,
                                    round(self.state.autopilot_time_s * 1e6), 0)
            with contextlib.suppress(OSError):
                self.truth_sock.sendto(frame, self.truth_peer)

    def hold_clock(self, t_s: float | None) -> None:
        """Hold a lockstep simulator's clock at ``t_s`` (sim s): SIM_CLOCK_HOLD on its truth
        link, repeated every ``FLOW_REPORT_S`` while this client polls, so that no frame
        stamped past ``t_s`` goes out; None releases it, and the release repeats the same way
        until the vehicle's clock is seen past where it stood (a lost release costs one
        period, not the simulator's ``FLOW_SILENCE_S``). ``state.clock_held_s`` is then where
        the simulator says its clock stands, once it says so past the previous hold."""
        st = self.state
        before = max(self.clock_hold_s if self.clock_hold_s is not None else -math.inf,
                     st.clock_held_s if st.clock_held_s is not None else -math.inf)
        self._released_s = before if t_s is None and math.isfinite(before) else None
        # moved on: a SIM_CLOCK_HOLD of the previous hold still on its way is not this one's
        self._held_floor_s = before if t_s is not None and t_s > before else -math.inf
        st.clock_held_s = None
        self.clock_hold_s = t_s
        self._send_hold()

    def _release_pending(self) -> bool:
        """A released hold whose release is not yet proven: the vehicle's clock not seen past
        where the hold stood."""
        if self._released_s is None:
            return False
        if self.state.vehicle_time_s > self._released_s:
            self._released_s = None
            return False
        return True

    def _send_hold(self) -> None:
        self._hold_sent_wall = time.monotonic()
        peer = self.truth_peer
        if peer is None or self.truth_sock is None:
            return
        t = self.clock_hold_s
        frame = self.codec.pack(mav.MAVLink_sim_clock_hold_message,
                                0 if t is None else round(t * 1e6), 0 if t is None else 1)
        with contextlib.suppress(OSError):  # the simulator is gone: nothing to hold
            self.truth_sock.sendto(frame, peer)

    def request_simulator_state(self, timeout_s: float, check: Callable[[], None] | None = None
                                ) -> bool:
        """Ask the simulator for its state (COMMAND_LONG MAV_CMD_REQUEST_MESSAGE from the truth
        port to its HIL port, resent every ``STATE_RESEND_S``) and take in its answer on the
        truth link: its crash STATUSTEXT, if any, reaches the listeners before the COMMAND_ACK
        that ends the wait. False when no answer came within ``timeout_s`` (no simulator, or
        no truth link)."""
        if self.truth_sock is None:
            return False
        frame = self.codec.pack(mav.MAVLink_command_long_message, 1, SIMULATOR_COMPONENT_ID,
                                mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                float(mav.MAVLINK_MSG_ID_STATUSTEXT), 0, 0, 0, 0, 0, 0)
        answers = self.simulator_answers
        deadline = time.monotonic() + timeout_s
        next_send = -math.inf
        while self.simulator_answers == answers:
            now = time.monotonic()
            if now > deadline:
                return False
            if now >= next_send:
                with contextlib.suppress(OSError):  # (nobody there yet: ICMP)
                    self.truth_sock.sendto(frame, self.simulator_addr)
                next_send = now + STATE_RESEND_S
            if check is not None:
                check()
            self.poll(0.01)
        return True

    def _handle_datagram(self, data: bytes, link: int) -> int:
        """A datagram the batch decoder leaves to the general parser: message by message."""
        msgs = self.codec.parse(data)  # (fast for every stream: protocols.mavlink.FastDecoder)
        if self.signing is not None and link == LINK_API and msgs:
            check = self.signing.check
            kept = [m for m in msgs if not check(m.get_msgbuf(), m.get_msgId())]
            self.signing_refused += len(msgs) - len(kept)
            msgs = kept
        tlog = self.tlog
        now = time.time()
        for msg in msgs:
            if not self._plausible_time(msg, link):
                self.times_rejected += 1
                continue
            if tlog is not None:
                tlog.write_frame(bytes(msg.get_msgbuf()), link, now)
            mid = msg.get_msgId()
            if link == LINK_API:
                t = vehicle_time_s(msg, mid)
                if t is not None:
                    self._acks_done(t)
                elif mid == mav.MAVLINK_MSG_ID_COMMAND_ACK and msg.command not in self.ack_clock_s:
                    self.ack_clock_s[msg.command] = None
                    self._acks_waiting.append(msg.command)
            self._update_state(msg, link)
            for cb in self.listeners:
                cb(msg, link)
        return len(msgs)

    def _plausible_time(self, msg: MavMessage, link: int) -> bool:
        """False for a message whose clock (``vehicle_time_s``, or a truth ``time_usec``) is
        further ahead of the newest clock seen than any pair runs in the wall time since."""
        st = self.state
        if st.vehicle_time_wall_s <= 0.0:
            return True  # no clock seen yet: nothing to compare with
        mid = msg.get_msgId()
        t = (msg.time_usec * 1e-6 if link == LINK_TRUTH and mid in _TRUTH_CLOCK
             else vehicle_time_s(msg, mid))
        if t is None:
            return True
        wall_s = time.monotonic() - st.vehicle_time_wall_s
        return t - st.vehicle_time_s <= CLOCK_SLACK_S + MAX_SPEED * wall_s

    def _update_state(self, msg: MavMessage, link: int, clocks: bool = True) -> None:
        """The vehicle state from one message; ``clocks=False``: all but the clocks (the
        batch decoder tracks those)."""
        st = self.state
        mid = msg.get_msgId()
        if link == LINK_TRUTH:
            if mid in _TRUTH_CLOCK:
                if not clocks:
                    return
                st.truth_time_s = msg.time_usec * 1e-6
                # The autopilot's clock is the simulator's time (PROTOCOL.md rule 6), and the
                # truth stream comes every frame due, while the autopilot's own streams may be
                # sparse on the ground: the fresher view of the same clock.
                if st.truth_time_s > st.vehicle_time_s:
                    st.vehicle_time_s = st.truth_time_s
                    st.vehicle_time_wall_s = time.monotonic()
            elif mid == mav.MAVLINK_MSG_ID_STATUSTEXT:
                st.statustexts.append((st.truth_time_s, msg.severity, _text(msg.text),
                                       msg.get_srcComponent()))
            elif (mid == mav.MAVLINK_MSG_ID_COMMAND_ACK
                  and msg.command == mav.MAV_CMD_REQUEST_MESSAGE):
                self.simulator_answers += 1
            elif mid == mav.MAVLINK_MSG_ID_SIM_CLOCK_HOLD:
                t_held = msg.time_usec * 1e-6
                if msg.hold and self.clock_hold_s is not None and t_held > self._held_floor_s:
                    st.clock_held_s = t_held
            return
        t = vehicle_time_s(msg, mid) if clocks else None
        if t is not None and t > st.autopilot_time_s:
            st.autopilot_time_s = t
            if t > st.vehicle_time_s:
                st.vehicle_time_s = t
                st.vehicle_time_wall_s = time.monotonic()
        if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            if msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID or msg.type == mav.MAV_TYPE_GCS:
                return
            self.target_system = msg.get_srcSystem()
            st.heartbeat_wall_s = time.monotonic()
            st.base_mode = msg.base_mode
            st.custom_mode = msg.custom_mode
            st.system_status = msg.system_status
        elif mid == mav.MAVLINK_MSG_ID_COMMAND_ACK:
            self._acks.append(msg)
        elif mid == mav.MAVLINK_MSG_ID_PARAM_VALUE:
            self._param_values.append(msg)
        elif mid == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            st.landed_state = msg.landed_state
        elif mid == mav.MAVLINK_MSG_ID_ATTITUDE:
            st.attitude_ypr = (msg.yaw, msg.pitch, msg.roll)
        elif mid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            st.p_ned = (msg.x, msg.y, msg.z)
        elif mid == mav.MAVLINK_MSG_ID_STATUSTEXT:
            st.statustexts.append((st.vehicle_time_s, msg.severity, _text(msg.text),
                                   msg.get_srcComponent()))

    # ---------------------------------------------------------------- waiting

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float,
                   poll_s: float = 0.005) -> bool:
        """Poll until ``predicate()`` holds (True) or ``timeout_s`` wall seconds pass (False)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate():
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.poll(min(poll_s, left))

    @property
    def autopilot_loading(self) -> bool:
        """The autopilot's HEARTBEAT says MAV_STATE_BOOT and carries no mode: it is loading its
        kernels and answers nothing else yet (``autopilot.boot``)."""
        st = self.state
        return (st.heartbeat_wall_s is not None and st.system_status == mav.MAV_STATE_BOOT
                and not st.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)

    def wait_heartbeat(self, timeout_s: float = 5.0, load_limit_s: float = LOAD_LIMIT_S,
                       on_text: Callable[[str], None] | None = None,
                       check: Callable[[], None] | None = None) -> None:
        """The autopilot's first HEARTBEAT within ``timeout_s``; then, while it is loading
        (``autopilot_loading``), as long as its heartbeats keep coming (none missing for
        ``timeout_s``; without ``check``, no CRITICAL STATUSTEXT: its process ended) and for at
        most ``load_limit_s``, until it answers. ``on_text`` gets each STATUSTEXT that arrives
        meanwhile (what it is waiting for); ``check`` is called on every poll (it may raise:
        the caller's test that the process it started still runs). ``GcsError`` when the
        autopilot is not there."""
        st = self.state
        st.heartbeat_wall_s = None
        seen = len(st.statustexts)  # (the boot text comes with the first heartbeat)
        where = (f"the autopilot at {self.autopilot_addr[0]}:{self.autopilot_addr[1]} "
                 f"(is it running on instance {self.instance}?)")

        def heard() -> bool:
            if check is not None:
                check()
            return st.heartbeat_wall_s is not None

        if not self.wait_until(heard, timeout_s):
            refused = (f"; {self.signing_refused} messages refused: not signed with this key"
                       if self.signing_refused else "")
            raise GcsError(f"no HEARTBEAT from {where} within {timeout_s:g} s{refused}")
        t0 = time.monotonic()

        # a CRITICAL text while loading: its process ended (autopilot.boot); with ``check``
        # (the caller started the process) its exit and stderr are the better news
        ended = ""

        def loaded_or_silent() -> bool:
            nonlocal seen, ended
            if check is not None:
                check()
            for _, severity, text, _ in st.statustexts[seen:]:
                if on_text is not None:
                    on_text(text)
                if (severity <= mav.MAV_SEVERITY_CRITICAL and self.autopilot_loading
                        and check is None):
                    ended = text
            seen = len(st.statustexts)
            hb = st.heartbeat_wall_s
            return bool(ended) or not self.autopilot_loading or (
                hb is not None and time.monotonic() - hb > timeout_s)

        if not self.wait_until(loaded_or_silent, load_limit_s):
            raise GcsError(f"{where} was still loading after {time.monotonic() - t0:.0f} s")
        if ended:
            raise GcsError(f"{where} stopped while loading: {ended}")
        if self.autopilot_loading:
            raise GcsError(f"{where} stopped sending HEARTBEAT for {timeout_s:g} s while "
                           "loading")

    def wait_vehicle_time(self, t_s: float, timeout_s: float) -> bool:
        """Wait until the autopilot's clock reaches ``t_s`` (sim time)."""
        return self.wait_until(lambda: self.state.vehicle_time_s >= t_s, timeout_s)

    # ---------------------------------------------------------------- commands

    def command(self, command: int, params: Sequence[float] = (), *, timeout_s: float = 0.5,
                retries: int = 9, check: bool = True) -> int:
        """COMMAND_LONG, resent with confirmation 1, 2, ... until its COMMAND_ACK arrives.

        Returns the MAV_RESULT. With ``check``, anything but ACCEPTED raises
        ``CommandRefusedError``; no ACK after ``retries`` resends raises ``GcsError``.
        IN_PROGRESS waits on for the final ACK without resending.

        A try lasts ``timeout_s`` of wall time and, while the vehicle's clock runs, until that
        clock advanced ``timeout_s`` too (at most ``TRY_GUARD`` x ``timeout_s`` of wall time):
        on a machine so busy that the pair runs slower than real time, the links and the
        autopilot get the same vehicle time to answer as on a fast one, so the verdict "no
        ACK" does not depend on the machine's speed; a stopped clock ends a try on the wall
        clock.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        st = self.state
        t_sent = st.vehicle_time_s
        w_sent = time.monotonic()
        for confirmation in range(retries + 1):
            self.last_command_tries = confirmation + 1
            self._acks = [a for a in self._acks if a.command != command]
            self.send(self.codec.mav.command_long_encode(
                self.target_system, self.target_component, command, confirmation, *p))
            deadline = time.monotonic() + timeout_s
            t_try = st.vehicle_time_s
            while not self._try_over(deadline, timeout_s, t_try):
                self.poll(0.005)
                for ack in self._acks:
                    if ack.command != command:
                        continue
                    self._acks.remove(ack)
                    if ack.result == mav.MAV_RESULT_IN_PROGRESS:
                        deadline = time.monotonic() + timeout_s
                        t_try = st.vehicle_time_s
                        break
                    self.last_command_latency = (self.state.vehicle_time_s - t_sent,
                                                 time.monotonic() - w_sent)
                    if check and ack.result != mav.MAV_RESULT_ACCEPTED:
                        raise CommandRefusedError(command, ack.result, self._last_text())
                    return int(ack.result)
        raise GcsError(f"{_command_name(command)}: no COMMAND_ACK after {retries + 1} tries "
                       f"({timeout_s:g} s each)")

    def _try_over(self, deadline: float, timeout_s: float, t_try_s: float) -> bool:
        """A command try that began at vehicle time ``t_try_s`` and may end at wall time
        ``deadline`` is over (``command``'s docstring)."""
        now = time.monotonic()
        if now < deadline:
            return False
        if now >= deadline + (TRY_GUARD - 1.0) * timeout_s:
            return True
        st = self.state
        running = now - st.vehicle_time_wall_s < timeout_s if st.vehicle_time_wall_s else False
        return not running or st.vehicle_time_s - t_try_s >= timeout_s

    def _last_text(self, within_s: float = 1.0) -> str:
        """The newest autopilot STATUSTEXT, as the reason of a refusal."""
        for t, _, text, comp in reversed(self.state.statustexts):
            if comp == AUTOPILOT_COMPONENT_ID and self.state.vehicle_time_s - t <= within_s:
                return text
        return ""

    def arm(self, arm: bool = True, *, force: bool = False, **kw: Any) -> int:
        return self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM,
                            (1.0 if arm else 0.0, 21196.0 if force else 0.0), **kw)

    def set_mode(self, main: int, sub: int = 0, **kw: Any) -> int:
        """MAV_CMD_DO_SET_MODE with PX4 custom mode (base mode CUSTOM_MODE_ENABLED)."""
        return self.command(mav.MAV_CMD_DO_SET_MODE,
                            (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main),
                             float(sub)), **kw)

    def set_offboard(self, **kw: Any) -> int:
        return self.set_mode(px4_modes.MainMode.OFFBOARD, 0, **kw)

    def land(self, **kw: Any) -> int:
        return self.command(mav.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan,
                                                   math.nan, math.nan), **kw)

    def request_message(self, msg_id: int, **kw: Any) -> int:
        """MAV_CMD_REQUEST_MESSAGE: the autopilot sends ``msg_id`` once, right after the ACK."""
        return self.command(mav.MAV_CMD_REQUEST_MESSAGE, (float(msg_id),), **kw)

    def set_message_interval(self, msg_id: int, rate_hz: float, **kw: Any) -> int:
        """Stream ``msg_id`` at ``rate_hz`` of sim time; 0 disables, < 0 restores the default."""
        interval = -1.0 if rate_hz == 0 else (0.0 if rate_hz < 0 else 1e6 / rate_hz)
        return self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), interval), **kw)

    # ---------------------------------------------------------------- parameters

    def param_list(self, timeout_s: float = 3.0,
                   resend_s: float = 0.2) -> dict[str, pp.ParamValueT]:
        """PARAM_REQUEST_LIST, resent every ``resend_s`` without an answer; once the count is
        known, the missing indices re-requested with PARAM_REQUEST_READ (as QGroundControl
        does). Gives up after ``timeout_s`` without a new value (a lossy link that answers
        slowly but steadily completes). Name -> value in index order."""
        self._param_values.clear()
        got: dict[int, tuple[str, pp.ParamValueT]] = {}
        count: int | None = None
        deadline = time.monotonic() + timeout_s
        last_rx = -math.inf  # nothing asked yet: ask now
        while time.monotonic() < deadline:
            if time.monotonic() - last_rx > resend_s:
                self._request_params(count, got)
                last_rx = time.monotonic()
            self.poll(0.01)
            while self._param_values:
                m = self._param_values.pop(0)
                count = m.param_count
                if m.param_index not in got:
                    deadline = time.monotonic() + timeout_s
                got[m.param_index] = (pp.decode_param_id(m.param_id),
                                      pp.value_from_wire(m.param_value, m.param_type))
                last_rx = time.monotonic()
            if count is not None and len(got) >= count:
                break
        if count is None:
            raise GcsError(f"no PARAM_VALUE within {timeout_s:g} s")
        if len(got) < count:
            raise GcsError(f"parameter list incomplete: {len(got)} of {count}")
        return {name: value for _, (name, value) in sorted(got.items())}

    def _request_params(self, count: int | None, got: dict[int, Any]) -> None:
        """The whole list while its size is unknown, else each missing index."""
        if count is None:
            self.send(self.codec.mav.param_request_list_encode(self.target_system,
                                                               self.target_component))
            return
        for i in range(count):
            if i not in got:
                self.send(self.codec.mav.param_request_read_encode(
                    self.target_system, self.target_component, b"", i))

    def _wait_param(self, name: str, timeout_s: float, resend: Callable[[], None],
                    retries: int) -> MavMessage | None:
        for _ in range(retries + 1):
            resend()
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                self.poll(0.005)
                for m in self._param_values:
                    if pp.decode_param_id(m.param_id) == name:
                        self._param_values.remove(m)
                        return m
        return None

    def param_get(self, name: str, *, timeout_s: float = 0.5,
                  retries: int = 9) -> tuple[pp.ParamValueT, int]:
        """(value, MAV_PARAM_TYPE) of ``name``; GcsError if the autopilot does not know it."""
        pid = pp.encode_param_id(name)
        self._param_values.clear()
        m = self._wait_param(name, timeout_s, lambda: self.send(
            self.codec.mav.param_request_read_encode(self.target_system,
                                                     self.target_component, pid, -1)), retries)
        if m is None:
            raise GcsError(f"parameter {name!r}: no answer (unknown to the autopilot?)")
        return pp.value_from_wire(m.param_value, m.param_type), int(m.param_type)

    def enable_stamped_setpoints(self) -> None:
        """Ask the autopilot to schedule setpoints by their ``time_boot_ms`` (EFL_SP_STAMPED=1:
        one stamped ahead of its clock waits for that time), which timestamped trajectories
        need; by default it applies every setpoint on receipt, as PX4 does."""
        self.param_set("EFL_SP_STAMPED", 1)

    def param_set(self, name: str, value: float, *, timeout_s: float = 0.5,
                  retries: int = 9) -> pp.ParamValueT:
        """Set ``name``; the autopilot's answer (its current value) must equal what was sent,
        else GcsError (refused: out of range, read-only...). Returns the value now held.
        A value the parameter's type cannot hold is a ValueError, and nothing is sent."""
        if not math.isfinite(value):
            raise ValueError(f"{name}: value {value} is not finite")
        _, ptype = self.param_get(name, timeout_s=timeout_s, retries=retries)
        try:
            wire = pp.wire_float(int(value) if ptype == pp.INT32 and value == int(value)
                                 else value, ptype)
        except pp.ParamWireError as exc:
            raise ValueError(f"{name}: {exc}") from None
        pid = pp.encode_param_id(name)
        want = int(value) if ptype == pp.INT32 else pp.f32(float(value))
        now: pp.ParamValueT = want
        # A PARAM_VALUE of the old value is a refusal only when it answers the PARAM_SET: on a
        # link that delays and duplicates, a late answer to the read above can come first, so
        # the set is sent again, and refused only when SET_ANSWERS answers in a row disagree.
        for _ in range(SET_ANSWERS):
            self._param_values.clear()
            m = self._wait_param(name, timeout_s, lambda: self.send(
                self.codec.mav.param_set_encode(self.target_system, self.target_component, pid,
                                                wire, ptype)), retries)
            if m is None:
                raise GcsError(f"PARAM_SET {name}: no PARAM_VALUE answer")
            now = pp.value_from_wire(m.param_value, m.param_type)
            if now == want:
                return now
        reason = self._last_text()
        raise GcsError(f"PARAM_SET {name}={value} refused, value stays {now}"
                       + (f": {reason}" if reason else ""))


def client_signing(key_file: str | None) -> Signing | None:
    """The signing state of a client with the key in ``key_file`` (None: no key, signing off;
    ``protocols.signing.KeyFileError`` when the file cannot be read or holds no key)."""
    if key_file is None:
        return None
    return Signing(load_key(key_file), time.time)


def _text(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", errors="replace")
    return raw.split("\0", 1)[0]


_TIME_BOOT_MS = rx.TIME_BOOT_MS
_TIME_USEC = rx.TIME_USEC
_TRUTH_CLOCK = rx.TRUTH_CLOCK


def vehicle_time_s(msg: MavMessage, mid: int) -> float | None:
    """The autopilot clock a telemetry message carries (sim time, s), if any."""
    if mid in _TIME_BOOT_MS:
        return float(msg.time_boot_ms) * 1e-3
    if mid in _TIME_USEC:
        return float(msg.time_usec) * 1e-6
    return None

"""The autopilot process: sockets, clocks and signals around ``AutopilotCore`` and ``GcsLink``.

This is the only module of the autopilot that does IO. Links (docs/PROTOCOL.md):

- sim link: an ephemeral UDP socket sending to the simulator at 4560+N; HIL_STATE_QUATERNION /
  HIL_GPS / HIL_SENSOR in, one HIL_ACTUATOR_CONTROLS out per consumed HIL_SENSOR (lockstep).
- GCS link bound on 18570+N (default peer 14550+N), API link bound on 14580+N (default peer
  14540+N); both answer whoever talks to them and stream telemetry to every known peer.

Lockstep (default): frames drive everything; a duplicate frame is answered with the last reply,
an older one ignored, a newer one after a gap runs with the true dt. The sim clock stops when
the simulator dies, so sensor loss is detected here on the wall clock (COM_SENS_TO).
``--realtime``: the controller runs on time.monotonic at ``--rate`` with deadline scheduling;
lateness and overruns are counted and written to ``--stats-out``.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import logging
import math
import os
import select
import signal
import socket
import struct
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from autopilot import frame_path as fp
from autopilot import sim_io
from autopilot.commands import _NEVER_US
from autopilot.control import CONTROLLER_NAMES
from autopilot.gcs_link import GcsLink
from autopilot.params import ParamError
from autopilot.state_machine import StatusText
from autopilot.vehicle import ESTIMATORS, AutopilotConfig, AutopilotCore
from protocols import ports, px4_modes, udp_io
from protocols.cli_args import instance_number, positive_number, rt_priority
from protocols.dialect import eulerfl as mav
from protocols.mavlink import (
    HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
    LOCKSTEP_RX_FLOATS,
    MAV_MODE_FLAG_SAFETY_ARMED,
    WIRE_BAD,
    HilSensor,
    HilStateQuaternion,
    MavCodec,
    hil_actuator_controls_encode_kernel,
    lockstep_frame_kernel,
)
from protocols.realtime import SpinBudget, request_fifo
from protocols.vehicle import VehicleConfigError, load_vehicle

log = logging.getLogger("autopilot")
SIM_LINK, GCS_LINK, API_LINK = 0, 1, 2
WALL_HEARTBEAT_S = 1.0
MAX_WAIT_S = 0.05  # select timeout: bounds the reaction time to a signal
SIM_WAIT_S = 0.01  # lockstep: longest blocking receive on the sim link before housekeeping
SPIN_S = 0.0004  # real time: sleep in select until this long before a deadline, then spin
# (a select wake-up is 50-300 us late on a loaded VM; spinning the last 0.4 ms makes the tick
# start within microseconds of its deadline, at the cost of 20 % of a core at 500 Hz)
LOCKSTEP_SPIN_S = 0.0002  # lockstep: poll the sim link up to this long before blocking in recv
# (protocols.realtime.SpinBudget: only while polling pays)
# (the next frame usually comes within 50-100 us; a blocking receive costs a wake-up through the
# scheduler, 10-30 us a frame on a VM, a non-blocking poll that finds the datagram does not)
GC_GEN0_OBJECTS = 700  # real time: collect generation 0 after this many allocations (as
GC_GEN1_EVERY = 10  # CPython's default threshold), generation 1 every tenth time,
GC_MIN_SLACK_S = 0.001  # and only with this much time before the spin
DRAIN_GUARD_S = 0.0006  # real time: no datagram is started this long before the spin (one
# datagram of setpoints takes up to ~0.5 ms to parse)
TURNAROUND_BINS = 500  # lockstep turnaround histogram: 2 us bins up to 1 ms, then one more
LOCKSTEP_PATHS = ("python", "kernel", "burst")
BURST_MAX_FRAMES = 1000  # lockstep: most frames flown in one kernel call (sim_io.fly_burst)
GCS_POLL_FRAMES = 8  # lockstep: the GCS and API sockets are read every this many frames ...
GCS_POLL_S = 0.002  # ... or after this much wall time, whichever comes first
RECV_BYTES = 65535
RCVBUF_BYTES = 4 * 1024 * 1024  # receive buffer of each link: a ground station sends a whole
# trajectory at once (thousands of setpoints); with the default ~200 kB a loaded autopilot that
# drained it too slowly dropped setpoints, and the commands sent behind them
MAX_DATAGRAM = 1400  # telemetry to a peer that is not talking to us shares datagrams up to
# this size, over ticks until the next housekeeping pass (as PX4's mavlink module packs its
# buffer). A peer that talks to us gets one message per datagram: packed, a ground station
# that reads slower than the streams (a loaded machine) queued seconds of telemetry in its
# socket buffer and its ACKs came too late (beside two CPU hogs, 2 of 4 demos failed packed;
# 0 of 4 and 1 of 4 unpacked).
HEARD_TIMEOUT_S = 3.0  # a peer silent this long (wall) is not talking to us any more
GCS_DRAIN_S = 0.002  # lockstep: longest pass over the GCS and API sockets (a whole trajectory
# upload is parsed over several passes; one long pass stopped the frames for longer than the
# wall-clock sensor timeout, COM_SENS_TO, and the vehicle disarmed in a failsafe)
MAX_LATENESS_SAMPLES = 2_000_000
MAX_CLOCK_TRACE = 1_000_000  # housekeeping passes kept (10 ms each in lockstep: ~3 hours)
CLOCK_TRACE_OUT = 2000  # at most this many of them in the statistics
PATH_COUNTERS = ("fast_frames", "steady_frames", "bursts", "burst_stops", "burst_chained",
                 "burst_telemetry_ticks")
"""Keys of ``Loop.stats`` that count which code path took the frames (not what happened)."""


class OptionError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise OptionError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m autopilot", description="EulerFL SITL autopilot (PX4-like).")
    p.add_argument("--instance", type=instance_number, default=0, help="SITL instance N (ports +N)")
    p.add_argument("--bind", default=ports.LOCALHOST, help="address to bind and talk on")
    p.add_argument("--vehicle", default="paper", help="vehicle preset name or .toml file")
    p.add_argument("--model-scale", type=positive_number, default=1.0,
                   help="controller model = preset with m, I, d scaled by K")
    p.add_argument("--controller", default="euler-fl", choices=CONTROLLER_NAMES)
    ad = p.add_mutually_exclusive_group()
    ad.add_argument("--adaptive", dest="adaptive", action="store_true", default=False)
    ad.add_argument("--no-adaptive", dest="adaptive", action="store_false")
    p.add_argument("--rate", type=positive_number, default=250.0, help="control rate, Hz")
    p.add_argument("--estimator", choices=ESTIMATORS, default="onboard")
    p.add_argument("--realtime", action="store_true", help="run on the wall clock (no lockstep)")
    p.add_argument("--rt-priority", type=rt_priority, default=0, metavar="N",
                   help="with --realtime: run under SCHED_FIFO at priority N (1-99; Linux, "
                        "needs root or CAP_SYS_NICE; default 0: normal scheduling)")
    p.add_argument("--lockstep-path", choices=LOCKSTEP_PATHS, default="burst",
                   help="how lockstep frames are taken, for comparing and debugging (the same "
                        "flight, bit for bit): 'python' (receive and send from Python), "
                        "'kernel' (one frame per IO kernel call), 'burst' (default: steady "
                        "frames in a row in one call; 'kernel' where the platform lacks it)")
    p.add_argument("--params", type=Path, default=None, help="parameter file (load/save)")
    p.add_argument("--stats-out", type=Path, default=None, help="write loop statistics (JSON)")
    p.add_argument("--log-level", default="WARNING",
                   choices=("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"))
    return p


def _bind(host: str, port: int, what: str) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        if e.errno in (98, 48):  # EADDRINUSE (Linux, BSD)
            raise OptionError(f"UDP port {port} on {host} ({what}) is already in use; "
                              "another instance? choose --instance N") from None
        raise OptionError(f"cannot bind {what} to {host}:{port}: {e.strerror}") from None
    s.setblocking(False)
    with contextlib.suppress(OSError):  # capped by net.core.rmem_max; the default if refused
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
    return s


class Loop:
    """Sockets and clocks around the pure cores."""

    def __init__(self, args: argparse.Namespace, core: AutopilotCore) -> None:
        self.args = args
        self.core = core
        self.gcs = GcsLink(core)
        host = args.bind
        n = args.instance
        self.sim_addr = (host, ports.simulator_port(n))
        self.sim_sock = _bind(host, 0, "sim link")
        self.gcs_sock = _bind(host, ports.gcs_local_port(n), "GCS link")
        try:
            self.api_sock = _bind(host, ports.api_local_port(n), "API link")
        except OptionError:
            self.gcs_sock.close()
            self.sim_sock.close()
            raise
        self.socks = {SIM_LINK: self.sim_sock, GCS_LINK: self.gcs_sock, API_LINK: self.api_sock}
        self.peers: dict[int, list[tuple[str, int]]] = {
            GCS_LINK: [(host, ports.gcs_remote_port(n))],
            API_LINK: [(host, ports.api_remote_port(n))],
        }
        # peers that sent us something -> wall time they last did
        self._heard: dict[tuple[int, tuple[str, int]], float] = {}
        self._heard_targets: list[tuple[socket.socket, tuple[str, int]]] = []
        self._silent_targets: list[tuple[socket.socket, tuple[str, int]]] = []
        # telemetry for the silent peers, kept until a datagram is full or the next
        # housekeeping pass (``_flush_silent``): a send to a port where nobody listens costs
        # ~15 us of the loop's time (ICMP), and at 50x real time each tick had one per peer.
        # (A buffer, not a list: the burst kernel packs into it too, sim_io.fly_burst.)
        self._silent = np.zeros(max(0, MAX_DATAGRAM), np.uint8)
        self._silent_len = 0
        # the peers for the burst kernel (sim_io.PEER_*; heard first, as _send_out sends),
        # and whether every address is one it can send to (IPv4)
        self._peers = np.zeros((0, sim_io.PEER_N), np.int64)
        self._peer_sa = np.zeros((0, udp_io.SOCKADDR_BYTES), np.uint8)
        self._peers_ok = False
        self._retarget()
        self.sim_codec = MavCodec(core.config.sys_id, 1)
        self.running = True
        self.realtime = bool(args.realtime)
        self.params_path: Path | None = args.params
        self.last_reply = b""
        self.frames = 0
        self.duplicates = 0
        self.stale = 0
        self.send_errors = 0
        self.last_frame_wall: float | None = None
        self.last_wall_heartbeat = -math.inf
        self.lateness_s: list[float] = []
        self.overruns = 0
        self.ticks = 0
        self._gc_runs = 0
        self._t_sent = 0.0  # perf_counter after the latest send on the sim link
        # lockstep turnaround (frame received -> reply sent), 2 us bins up to 1 ms
        self.turnaround_hist = [0] * (TURNAROUND_BINS + 1)
        self._mode_armed = MAV_MODE_FLAG_SAFETY_ARMED
        self._flags = 0 if self.realtime else HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
        self._controls = [0.0] * 16  # HIL_ACTUATOR_CONTROLS.controls, rotors in [0:4]
        # Lockstep fast path (``_on_sim_fast``): the datagram is received into ``_rx``, decoded
        # by one kernel into ``_rx_f``, which the reused truth and sensor objects view, and the
        # reply is encoded into ``_tx``.
        self._rx_buf = bytearray(RECV_BYTES)
        self._rx = np.frombuffer(self._rx_buf, np.uint8)  # the same memory, for the kernel
        self._tx = np.zeros(128, np.uint8)
        self._f32 = np.zeros(1, np.float32)
        h = self.sim_codec.home
        self._home = np.array([h.lat_deg, h.lon_deg, h.alt_m, h.m_per_rad_lon])
        f = self._rx_f = np.zeros(LOCKSTEP_RX_FLOATS)
        self._truth = HilStateQuaternion(0, f[0:4], f[4:7], f[7:10], f[10:13], f[13:16])
        self._sensor = HilSensor(0, f[16:19], f[19:22], f[22:25], 0.0, 0.0, 0.0, 0)
        self.fast_frames = 0
        self.steady_frames = 0  # of those, frames flown in one kernel call (frame_path)
        # Lockstep: the wait, the steady frame and its reply in one kernel call (sim_io), where
        # the platform has the C calls (protocols.udp_io); False: the Python receive loop.
        path = getattr(args, "lockstep_path", "burst")
        self.fused_io = udp_io.AVAILABLE and path != "python"
        self._io = np.zeros(2, np.int64)
        self._times, self._ts = udp_io.new_scratch(sim_io.T_N)
        # ... and in steady flight several frames in a row while Python has nothing to do
        # (sim_io.fly_burst), up to this many (0: one frame per call)
        self.burst_max_frames = BURST_MAX_FRAMES if path == "burst" else 0
        self._bk = np.zeros(sim_io.BK_N, np.int64)
        self._pk = np.zeros(1, np.uint8)
        self._prev_ck = np.zeros(fp.CK_N, np.int64)
        self._prev_fb = np.zeros(fp.FB_N)
        self._chain_i = np.zeros(sim_io.CH_LEN, np.int64)  # queued setpoints after the next
        self._chain_f = np.zeros((sim_io.CHAIN_K, 8))
        self._burst_hist = np.zeros(TURNAROUND_BINS + 1, np.int64)  # the kernel's turnarounds
        self._gcs_waiting = False  # a burst stopped for a datagram on the GCS or API socket
        self.bursts = 0
        # (wall time, the clock in us) at each housekeeping pass (every 10 ms of wall time in
        # lockstep): how fast the clock ran when, for benchmarks (``stats()["clock_trace"]``)
        self._clock_trace: list[tuple[float, int]] = []
        self.burst_stops = [0] * len(sim_io.WHY_NAMES)  # why each burst ended
        self.burst_chained = 0  # queued setpoints activated inside bursts
        # the bursts send the ground links' telemetry themselves (sim_io.telemetry_tick_send)
        self.burst_telemetry = True
        self.burst_telemetry_ticks = 0  # telemetry ticks they took
        z3 = np.zeros(3)
        self._no_telemetry = (np.zeros(1, np.int64), np.zeros((1, 1), np.int64), (z3,) * 6, z3)
        self.spin_budget = SpinBudget(LOCKSTEP_SPIN_S if udp_io.MSG_DONTWAIT else 0.0)
        try:
            self.sim_sock.connect(self.sim_addr)
        except OSError as e:
            for sk in self.socks.values():
                sk.close()
            raise OptionError(f"cannot reach the simulator at {self.sim_addr}: {e}") from None

    # --- sending ----------------------------------------------------------------------------
    def _send(self, sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:  # nobody listening (ICMP unreachable), buffer full: telemetry is lossy
            self.send_errors += 1

    def _send_out(self, out: list[tuple[Any, bytes]]) -> None:
        """Send ``GcsLink`` output in order: replies to their peer; telemetry (destination
        None) to every peer, one message per datagram to the peers that talk to us, and packed
        into datagrams of up to ``MAX_DATAGRAM`` bytes for the peers that never did (the
        default addresses, where often nobody listens: one ``sendto`` a tick instead of one a
        message)."""
        if not out:
            return
        heard = self._heard_targets
        silent = self._silent_targets
        send = self._send
        buf = self._silent
        cap = buf.size
        for d, data in out:
            if d is None:
                for sock, addr in heard:
                    send(sock, data, addr)
                if not silent:
                    continue
                if cap == 0:
                    for sock, addr in silent:
                        send(sock, data, addr)
                    continue
                n = len(data)
                if self._silent_len and self._silent_len + n > cap:
                    self._flush_silent()
                buf[self._silent_len:self._silent_len + n] = np.frombuffer(data, np.uint8)
                self._silent_len += n
            else:
                link, addr = d
                send(self.socks[link], data, addr)

    def _flush_silent(self) -> None:
        """Send the telemetry kept for the silent peers (``_send_out``) in one datagram each."""
        if not self._silent_len:
            return
        data = self._silent[:self._silent_len].tobytes()
        for sock, addr in self._silent_targets:
            self._send(sock, data, addr)
        self._silent_len = 0

    def _forget_quiet_peers(self, now: float) -> None:
        """A peer not heard from for ``HEARD_TIMEOUT_S`` (a ground station sends a HEARTBEAT
        every second) counts as silent again: its telemetry is packed."""
        quiet = [k for k, t in self._heard.items() if now - t > HEARD_TIMEOUT_S]
        if quiet:
            for k in quiet:
                del self._heard[k]
            self._retarget()

    def _retarget(self) -> None:
        """(socket, address) of every peer, split into those heard from and the silent."""
        if self._silent_len:
            self._flush_silent()  # (to the peers it was kept for)
        self._heard_targets = []
        self._silent_targets = []
        for link in (GCS_LINK, API_LINK):
            for addr in self.peers[link]:
                t = (self.socks[link], addr)
                (self._heard_targets if (link, addr) in self._heard
                 else self._silent_targets).append(t)
        targets = self._heard_targets + self._silent_targets
        self._peers = np.zeros((len(targets), sim_io.PEER_N), np.int64)
        self._peer_sa = np.zeros((len(targets), udp_io.SOCKADDR_BYTES), np.uint8)
        self._peers_ok = True
        for i, (sock, addr) in enumerate(targets):
            n = udp_io.sockaddr_in(addr, self._peer_sa[i])
            self._peers_ok &= n > 0 and sock.family == socket.AF_INET
            self._peers[i] = (sock.fileno(), n, int(i < len(self._heard_targets)))

    def _learn(self, link: int, addr: tuple[str, int]) -> None:
        key = (link, addr)
        known = key in self._heard
        self._heard[key] = time.monotonic()
        if known:
            return
        peers = self.peers[link]
        if addr not in peers:
            peers.append(addr)
            log.info("new peer on link %d: %s:%d", link, *addr)
        self._retarget()

    def _save_params(self) -> None:
        self.gcs.params_dirty = False
        if self.params_path is None:
            return
        try:
            self.core.params.save(self.params_path)
        except OSError as e:
            log.warning("cannot save parameters to %s: %s", self.params_path, e)

    # --- receiving --------------------------------------------------------------------------
    def _reply(self, cmd: np.ndarray, armed: bool) -> bytes:
        c = self._controls
        c[0:4] = cmd.tolist()
        return self.sim_codec.hil_actuator_controls(
            self.core.t_us, c, self._mode_armed if armed else 0, self._flags)

    def _send_sim(self, data: bytes) -> None:
        try:
            self.sim_sock.send(data)  # connected to the simulator (no address per call)
        except OSError:  # simulator not (yet) listening: ICMP unreachable, refused
            self.send_errors += 1
        self._t_sent = time.perf_counter()

    def _on_sim(self, data: bytes) -> None:
        core = self.core
        for m in self.sim_codec.parse_si(data):
            tm = type(m)
            if tm is HilSensor:
                kind = core.classify(m.time_usec)
                if kind == 1:
                    self.duplicates += 1
                    if self.last_reply and not self.realtime:
                        self._send_sim(self.last_reply)
                    continue
                if kind == 2:
                    self.stale += 1
                    continue
                if kind == 3:
                    log.warning("simulator clock restarted at %d us", m.time_usec)
                    core.restart()
                self.frames += 1
                self.last_frame_wall = time.monotonic()
                if self.realtime:
                    core.on_sensor(m, control=False)
                else:
                    cmd, armed = core.on_sensor(m)
                    self.last_reply = reply = self._reply(cmd, armed)
                    self._send_sim(reply)
                    out = self.gcs.poll()
                    if out:
                        self._send_out(out)
            elif tm is HilStateQuaternion:
                core.on_truth(m)

    def _receive_frame(self, fd: int, spin_s: float) -> int:
        """Lockstep: one datagram from the sim link's socket ``fd`` into ``_rx``, polled for up
        to ``spin_s`` (``sim_io``). When the core is ready for a steady frame it is flown and
        answered in the same kernel call (``_io[IO_CODE]``: the steady kernel's code, or
        ``NOT_RUN``). Its length, or -1 (nothing received)."""
        core = self.core
        if core.steady_ready():
            codec = self.sim_codec
            args = core.steady_args(self._rx_f, self._home, self._f32, self._tx, codec.mav.seq,
                                    codec.system_id, codec.component_id, self._mode_armed,
                                    self._flags)
            n: int = sim_io.receive_and_fly(fd, udp_io.MSG_DONTWAIT, spin_s, udp_io.CLOCK_ID,
                                            self._times, self._ts, self._io, self._rx, *args)
            return n
        self._io[sim_io.IO_CODE] = sim_io.NOT_RUN
        n = udp_io.wait_datagram(fd, self._rx, udp_io.MSG_DONTWAIT, spin_s, udp_io.CLOCK_ID,
                                 self._times, self._ts)
        return n

    def _take_frames(self, fd: int, spin_s: float, deadline: float) -> int:
        """Lockstep with fused IO: the datagrams that arrive on the sim link's socket ``fd``
        now, each taken as ``_on_sim_fast`` / ``_on_sim`` take it. In steady flight, while
        Python has nothing to do (no telemetry due, nothing to report, no datagram waiting on
        the GCS or API socket, the wall clock before ``deadline``), several frames in one
        kernel call (``sim_io.fly_burst``): the same kernel, the same replies, each sent as it
        is ready, and the core's bookkeeping once, for the last frame. How many datagrams were
        taken (0: none came)."""
        core = self.core
        quiet = self.gcs.quiet_until_us()
        if (self.burst_max_frames < 1 or not core.steady_ready() or quiet <= core.t_us + 1
                or core.saturated_episode):
            n = self._receive_frame(fd, spin_s)
            if n < 0:
                return 0
            times = self._times
            t_rx = float(times[sim_io.T_RX])
            self.spin_budget.record(t_rx - float(times[sim_io.T_WAIT]))
            if not self._on_sim_fast(n, int(self._io[sim_io.IO_CODE])):
                self._on_sim(self._rx[:n].tobytes())
            self._add_turnaround(t_rx)
            return 1
        codec = self.sim_codec
        args = core.steady_args(self._rx_f, self._home, self._f32, self._tx, codec.mav.seq,
                                codec.system_id, codec.component_id, self._mode_armed,
                                self._flags)
        bk, times, io = self._bk, self._times, self._io
        bk[sim_io.BK_MAX_FRAMES] = self.burst_max_frames
        # (the first frame at which ``poll`` would find telemetry due)
        bk[sim_io.BK_STOP_US] = _NEVER_US if quiet >= _NEVER_US else math.ceil(quiet)
        bk[sim_io.BK_PERIOD_US] = core.period_us
        bk[sim_io.BK_FD_GCS] = self.gcs_sock.fileno()
        bk[sim_io.BK_FD_API] = self.api_sock.fileno()
        bk[sim_io.BK_PEEK_FLAGS] = socket.MSG_PEEK | udp_io.MSG_DONTWAIT
        times[sim_io.T_DEADLINE] = deadline
        times[sim_io.T_QUICK] = self.spin_budget.spin_s
        # the ground links' telemetry sent by the kernel itself (else the burst stops for it)
        tel = (self.gcs.telemetry.kernel_inputs()
               if self._peers_ok and self.burst_telemetry else None)
        if tel is None:
            bk[sim_io.BK_TEL_ON] = 0
            tws, sched, tin, tel_tm = self._no_telemetry
        else:
            tws, sched, tin, tel_tm = tel
            bk[sim_io.BK_TEL_ON] = 1
            bk[sim_io.BK_TEL_SEQ] = self.gcs.codec.mav.seq
            bk[sim_io.BK_SILENT_LEN] = self._silent_len
        if core.queue.next_stamp_us() < (bk[sim_io.BK_STOP_US] if tel is None else _NEVER_US):
            # the next setpoint may become active before the burst ends (with the kernel's
            # telemetry, telemetry no longer ends it): the ones after it may be wanted
            # (handing them over costs ~3 us each, so only then)
            core.queue.fill_upcoming(self._chain_f, self._chain_i, sim_io.CHAIN_K)
        else:
            self._chain_i[sim_io.CH_N] = 0
        frame_args = (*args, tws, sched, tin, tel_tm, self._peers, self._peer_sa, self._silent)
        n = sim_io.fly_burst(fd, udp_io.MSG_DONTWAIT, spin_s, udp_io.CLOCK_ID, times, self._ts,
                             io, bk, self._burst_hist, self._pk, self._prev_ck, self._prev_fb,
                             self._chain_i, self._chain_f, self._rx, *frame_args)
        self.bursts += 1
        flown = int(bk[sim_io.BK_FLOWN])
        why = int(bk[sim_io.BK_WHY])
        if tel is not None:  # (before the last frame's ``poll``: it must find nothing due)
            self._silent_len = int(bk[sim_io.BK_SILENT_LEN])
            self.send_errors += int(bk[sim_io.BK_TEL_ERRORS])
            ticks = int(bk[sim_io.BK_TEL_TICKS])
            if ticks:
                self.gcs.codec.mav.seq = int(bk[sim_io.BK_TEL_SEQ])
                self.gcs.telemetry.kernel_ticked(int(bk[sim_io.BK_TEL_EARLIEST]),
                                                 int(bk[sim_io.BK_TEL_NOT_LITE]))
                self.burst_telemetry_ticks += ticks
        self.burst_stops[why] += 1
        self.burst_chained += int(bk[sim_io.BK_CHAINED])
        self.spin_budget.record_counts(int(bk[sim_io.BK_WAITS]), int(bk[sim_io.BK_QUICK]))
        self._gcs_waiting = why == sim_io.WHY_GCS
        if why not in (sim_io.WHY_NO_DATAGRAM, sim_io.WHY_NOT_FLOWN, sim_io.WHY_SEND_FAILED):
            # the last datagram was flown and answered in the kernel (its turnaround counted
            # there): the frames before it, then its own bookkeeping
            self._burst_before(flown - 1, core.steady_ck)
            self._on_sim_fast(n, fp.FLOWN)
            return flown
        if why == sim_io.WHY_SEND_FAILED:  # flown, its reply not sent (or not encoded)
            self._burst_before(flown, core.steady_ck)
            self._on_sim_fast(n, fp.FLOWN)
            self._add_turnaround(float(times[sim_io.T_RX]))
            return flown + 1
        if flown > 0:
            # the kernel's record of the last frame it flew, committed as that frame; then the
            # frame after it (decoded, perhaps estimated) as it stands
            ck, fb = core.steady_ck, core.steady_fb
            cur_ck, cur_fb = ck.copy(), fb.copy()
            ck[:] = self._prev_ck
            fb[:] = self._prev_fb
            self._burst_before(flown - 1, ck)
            self._on_sim_fast(0, fp.FLOWN)
            ck[:] = cur_ck
            fb[:] = cur_fb
        if n < 0:
            return flown
        t_rx = float(times[sim_io.T_RX])
        if not self._on_sim_fast(n, int(io[sim_io.IO_CODE])):
            self._on_sim(self._rx[:n].tobytes())
        self._add_turnaround(t_rx)
        return flown + 1

    def _burst_before(self, frames: int, ck: Any) -> None:
        """The bookkeeping of ``frames`` flown in a burst before the one committed next (whose
        kernel state ``ck`` holds), and of the setpoints the burst activated."""
        self.core.steady_burst(int(ck[fp.CK_NEXT_CTRL]), frames, int(ck[fp.CK_T_US]),
                               int(self._bk[sim_io.BK_CHAINED]))
        self.sim_codec.mav.seq = int(ck[fp.CK_SEQ])
        self.sim_codec.stats.packets += 2 * frames
        self.frames += frames
        self.fast_frames += frames
        self.steady_frames += frames

    def _add_turnaround(self, t_rx: float) -> None:
        dt = self._t_sent - t_rx
        if dt >= 0.0:
            self.turnaround_hist[min(int(dt * 5e5), TURNAROUND_BINS)] += 1

    def _on_sim_fast(self, n: int, ran: int = sim_io.NOT_RUN) -> bool:
        """The lockstep frame in ``self._rx[:n]`` when it is the common one (HIL_STATE_QUATERNION
        + HIL_SENSOR, good CRCs, a new frame): the same calls, values and bytes as ``_on_sim``,
        in as few kernel calls as the core's state allows. False (nothing done) otherwise.

        In steady flight (``AutopilotCore.steady_ready``) the whole frame is one kernel call
        (``autopilot.frame_path``); otherwise, or when that kernel stops early, one decode
        kernel, the core, one encode kernel. ``ran``: the steady kernel already ran on this
        datagram in ``_receive_frame`` and returned this code (and sent the reply if it flew)."""
        core = self.core
        codec = self.sim_codec
        mav = codec.mav
        code = ran
        if code == sim_io.NOT_RUN and core.steady_ready():
            code = core.steady_frame(self._rx, n, self._rx_f, self._home, self._f32, self._tx,
                                     mav.seq, codec.system_id, codec.component_id,
                                     self._mode_armed, self._flags)
        if code != sim_io.NOT_RUN:
            if code == fp.NOT_DECODED:
                return False
            ck = core.steady_ck
            if code == fp.DECODED and core.activate_due(int(ck[fp.CK_T_US])):
                # a queued setpoint becomes active at this frame: activate it (what
                # control_tick would do) and take the frame again
                code = core.steady_frame(self._rx, n, self._rx_f, self._home, self._f32,
                                         self._tx, mav.seq, codec.system_id,
                                         codec.component_id, self._mode_armed, self._flags)
                ran = sim_io.NOT_RUN  # (its reply is sent from here)
            n_tx = int(ck[fp.CK_N_TX])
            if code == fp.FLOWN and n_tx > 0:
                # the reply is ready: send it now (or it has been, by _receive_frame), the
                # bookkeeping below is off the critical path (the simulator steps meanwhile)
                mav.seq = (mav.seq + 1) & 0xFF
                self.last_reply = reply = self._tx[:n_tx].tobytes()
                if ran == sim_io.NOT_RUN:
                    self._send_sim(reply)
                else:
                    if self._io[sim_io.IO_SENT] < 0:
                        self.send_errors += 1
                    self._t_sent = float(self._times[sim_io.T_SENT])
            fb = core.steady_fb
            t_truth, t_us, fu, sid = (int(ck[fp.CK_T_TRUTH]), int(ck[fp.CK_T_US]),
                                      int(ck[fp.CK_FU]), int(ck[fp.CK_SID]))
            abs_p, diff_p, palt, temp, ias, tas = fb[fp.FB_ABS_P:fp.FB_TAS + 1].tolist()
        else:
            (ok, t_truth, t_us, fu, sid, abs_p, diff_p, palt, temp, ias,
             tas) = lockstep_frame_kernel(self._rx, n, core.t_us, self._rx_f, self._home,
                                          self._f32)
            if not ok:
                return False
            code = fp.DECODED
        tr = self._truth
        tr.time_usec = t_truth
        tr.ind_airspeed_m_s = ias
        tr.true_airspeed_m_s = tas
        s = self._sensor
        s.time_usec = t_us
        s.abs_pressure_pa = abs_p
        s.pressure_alt_m = palt
        s.temperature_degc = temp
        s.fields_updated = fu
        s.diff_pressure_pa = diff_p
        s.sensor_id = sid
        codec.stats.packets += 2
        self.frames += 1
        self.fast_frames += 1
        self.last_frame_wall = time.monotonic()
        k = WIRE_BAD
        if code == fp.DECODED:
            core.on_truth(tr)
            cmd, armed = core.on_sensor(s)
        else:
            cmd, armed = core.steady_commit(code, tr, s)
            if code == fp.FLOWN:
                self.steady_frames += 1
                if n_tx > 0:  # sent above
                    out = self.gcs.poll()
                    if out:
                        self._send_out(out)
                    return True
        seq = mav.seq
        if k == WIRE_BAD:
            k = hil_actuator_controls_encode_kernel(
                self._tx, seq, codec.system_id, codec.component_id, core.t_us, cmd,
                self._mode_armed if armed else 0, self._flags, self._f32)
        if k == WIRE_BAD:
            reply = self._reply(cmd, armed)  # raises as it always did
        else:
            mav.seq = (seq + 1) & 0xFF
            reply = self._tx[:k].tobytes()
        self.last_reply = reply
        self._send_sim(reply)
        out = self.gcs.poll()
        if out:
            self._send_out(out)
        return True

    def _drain(self, link: int, until: float | None = None) -> None:
        """Take the datagrams queued on ``link`` (at most 256: the other links get their
        turn); with ``until`` (monotonic s) none is started after that time, the rest wait for
        the next pass (real time: a trajectory upload of thousands of setpoints is parsed
        between deadlines, not through them)."""
        sock = self.socks[link]
        for _ in range(256):
            if until is not None and time.monotonic() >= until:
                return
            try:
                data, addr = sock.recvfrom(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable from an earlier send, etc.
                continue
            if link == SIM_LINK:
                self._on_sim(data)
            else:
                self._learn(link, addr)
                self._send_out(self.gcs.handle(data, (link, addr)))
                if self.gcs.params_dirty:
                    self._save_params()

    # --- housekeeping on the wall clock -------------------------------------------------------
    def _wall(self, now: float) -> None:
        if self.core.t_us >= 0 and len(self._clock_trace) < MAX_CLOCK_TRACE:
            self._clock_trace.append((now, self.core.t_us))
        if self._heard:
            self._forget_quiet_peers(now)
        core = self.core
        lf = self.last_frame_wall
        if lf is not None and not core.sensor_lost and now - lf > core.sens_to_s:
            log.warning("no HIL_SENSOR for %.2f s: sensor timeout", now - lf)
            core.on_sensor_timeout()
            self._send_out(self.gcs.poll())
        if (lf is None or now - lf > WALL_HEARTBEAT_S) and \
                now - self.last_wall_heartbeat >= WALL_HEARTBEAT_S:
            self.last_wall_heartbeat = now
            hb = self.gcs.heartbeat()
            self._send_sim(hb)
            self._send_out([(None, hb)])
            if core.status_texts:
                self._send_out(self.gcs.poll())
        if self.gcs.param_list_pending and (lf is None or now - lf > 0.01):
            self._send_out(self.gcs.poll())  # keep a list going while frames are not
        self._flush_silent()

    # --- loops ------------------------------------------------------------------------------
    def run(self) -> None:
        if self.realtime:
            warm_up(self.core.config)
            self._warm_codec()
        else:
            self._warm_up_lockstep()
        # Everything allocated so far (numba, numpy, pymavlink: ~10^6 objects) is permanent:
        # moved out of the collector's reach, a full collection no longer walks it (one took
        # ~15 ms, a missed deadline at 500 Hz).
        gc.collect()
        gc.freeze()
        if self.realtime:
            why_not = request_fifo(self.args.rt_priority)
            if why_not:
                log.warning("--rt-priority %d: %s; running at normal priority",
                            self.args.rt_priority, why_not)
            # no automatic collection inside a tick: a burst of allocations (a trajectory
            # upload: thousands of queued setpoints) set off a full collection of ~4 ms; the
            # loop collects the youngest generations itself, in the slack before a deadline
            gc.disable()
            self._run_realtime()
            gc.enable()
        else:
            self._run_lockstep()
        self._on_exit()

    def _warm_up_lockstep(self) -> None:
        """``warm_up`` through this loop's own lockstep frame path (``_on_sim_fast``, the
        steady-flight kernel included), on a throwaway core and GCS link, sending nothing: a
        kernel then is not compiled or loaded in flight (a cold cache compiles the steady
        kernel for ~7 s, a stalled clock for the ground station). The loop is left as new."""
        core, gcs = self.core, self.gcs
        mav = self.sim_codec.mav
        seq, packets = mav.seq, self.sim_codec.stats.packets
        errors = self.send_errors
        self._send_sim = lambda data: None  # type: ignore[method-assign]
        self._send_out = lambda out: None  # type: ignore[method-assign]
        # with fused IO the frames go through a socket pair, as the sim link's would
        pair = (socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
                if self.fused_io and hasattr(socket, "AF_UNIX") else None)
        if pair is not None and not self._blocking_sim_recv(pair[0]):
            pair[0].close()
            pair[1].close()
            pair = None

        burst = self.burst_max_frames
        self.burst_max_frames = min(burst, 1)  # (a burst of one: the next frame comes later)
        peers, peer_sa = self._peers, self._peer_sa  # (the bursts' telemetry goes nowhere)
        self._peers = peers[:0]
        self._peer_sa = peer_sa[:0]

        def frame(c: AutopilotCore, link: GcsLink, raw: bytes) -> None:
            self.core, self.gcs = c, link
            if pair is not None:
                pair[1].send(raw)
                taken = self._take_frames(pair[0].fileno(), 0.0, math.inf)
                with contextlib.suppress(BlockingIOError):
                    pair[1].recv(RECV_BYTES, socket.MSG_DONTWAIT)  # the reply, if it flew
                if taken:
                    return
            self._rx[:len(raw)] = np.frombuffer(raw, np.uint8)
            if not self._on_sim_fast(len(raw)):
                self._on_sim(raw)

        try:
            warm_up(core.config, frame)
        finally:
            self.burst_max_frames = burst
            self.bursts = 0
            self.burst_stops = [0] * len(sim_io.WHY_NAMES)
            self.burst_chained = 0
            self.burst_telemetry_ticks = 0
            self._peers, self._peer_sa = peers, peer_sa
            self._burst_hist[:] = 0
            self.turnaround_hist = [0] * (TURNAROUND_BINS + 1)
            self.spin_budget = SpinBudget(self.spin_budget.spin_s)
            self._gcs_waiting = False
            if pair is not None:
                pair[0].close()
                pair[1].close()
            self.send_errors = errors
            del self._send_sim, self._send_out  # the methods again
            self.core, self.gcs = core, gcs
            mav.seq, self.sim_codec.stats.packets = seq, packets
            self.last_reply = b""
            self.frames = self.fast_frames = self.steady_frames = 0
            self.duplicates = self.stale = 0
            self.last_frame_wall = None

    def _warm_codec(self) -> None:
        """Call the frame decode and reply encode kernels once on a synthetic frame, with
        throwaway buffers of the loop's own types (their first call loads them: ~10 ms)."""
        codec = MavCodec(1, 25)
        raw = (codec.hil_state_quaternion(1000, [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                                          [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -9.81])
               + codec.hil_sensor(1000, [0.0, 0.0, -9.81], [0.0, 0.0, 0.0], [0.2, 0.0, 0.4],
                                  95598.3, 488.0, 15.0, 0x1FFF))
        rx = np.zeros_like(self._rx)
        rx[: len(raw)] = np.frombuffer(raw, np.uint8)
        lockstep_frame_kernel(rx, len(raw), -1, self._rx_f.copy(), self._home, self._f32.copy())
        hil_actuator_controls_encode_kernel(self._tx.copy(), 0, 1, 1, 1000, np.zeros(4), 0,
                                            self._flags, self._f32.copy())

    def _blocking_sim_recv(self, sim: socket.socket | None = None) -> bool:
        """Make the sim socket block in ``recv`` for at most ``SIM_WAIT_S``: one system call per
        frame (a Python socket timeout would poll() before every recv). False where the
        platform has no SO_RCVTIMEO (Python's timeout then; the socket is non-blocking)."""
        sim = sim or self.sim_sock
        try:
            sim.setblocking(True)
            usec = round(SIM_WAIT_S * 1e6)
            sim.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", 0, usec))
        except (OSError, AttributeError, struct.error):  # no SO_RCVTIMEO: Python's timeout
            sim.settimeout(SIM_WAIT_S)
            return False
        return True

    def _run_lockstep(self) -> None:
        """Frames drive the loop: a blocking receive on the sim link (no select per frame);
        the GCS and API sockets are drained every ``GCS_POLL_FRAMES`` frames or
        ``GCS_POLL_S`` of wall time, and whenever the sim link is quiet."""
        blocking = self._blocking_sim_recv()
        recv_into = self.sim_sock.recv_into
        dontwait = getattr(socket, "MSG_DONTWAIT", 0)
        budget = self.spin_budget = SpinBudget(LOCKSTEP_SPIN_S if dontwait else 0.0)
        record = budget.record
        perf = time.perf_counter
        rx_buf = self._rx_buf
        rx = self._rx
        on_sim = self._on_sim
        on_sim_fast = self._on_sim_fast
        drain = self._drain
        monotonic = time.monotonic
        hist = self.turnaround_hist
        next_wall = 0.0
        next_gcs = 0.0
        k = 0
        fused = self.fused_io and blocking and bool(dontwait)
        take = self._take_frames
        fd = self.sim_sock.fileno()
        ran = sim_io.NOT_RUN
        t_rx = 0.0
        while self.running:
            if fused:  # the wait, and in steady flight the frames and their replies, in one call
                got = take(fd, budget.current_s, next_wall)
                if got:
                    k += got
                    if k < GCS_POLL_FRAMES and not self._gcs_waiting:
                        continue
                n = got - 1
            else:
                n = -2
                t_wait = perf()
                spin_s = budget.current_s
                if spin_s:
                    spin_end = t_wait + spin_s
                    while True:
                        try:
                            n = recv_into(rx_buf, 0, dontwait)
                            break
                        except BlockingIOError:
                            if perf() >= spin_end:
                                break
                        except OSError:  # ICMP refused: as below
                            n = -1
                            break
                if n == -2:
                    try:
                        n = recv_into(rx_buf)
                    except OSError:  # SO_RCVTIMEO expired (EAGAIN), timeout, ICMP refused
                        n = -1
                if n >= 0:
                    t_rx = perf()
                    record(t_rx - t_wait)
            if n >= 0 and not fused:
                if not on_sim_fast(n, ran):  # anything unusual: the general path, as before
                    on_sim(rx[:n].tobytes())
                dt = self._t_sent - t_rx
                if dt >= 0.0:
                    hist[min(int(dt * 5e5), TURNAROUND_BINS)] += 1
                k += 1
                if k < GCS_POLL_FRAMES:
                    continue
            k = 0
            now = monotonic()
            if n < 0 or now >= next_gcs or self._gcs_waiting:
                self._gcs_waiting = False
                next_gcs = now + GCS_POLL_S
                drain(GCS_LINK, now + GCS_DRAIN_S)
                drain(API_LINK, now + GCS_DRAIN_S)
            if now >= next_wall:
                next_wall = now + 0.01
                self._wall(now)

    def _run_realtime(self) -> None:
        core = self.core
        period = 1.0 / self.args.rate
        rlist = [self.sim_sock, self.gcs_sock, self.api_sock]
        links = {self.sim_sock: SIM_LINK, self.gcs_sock: GCS_LINK, self.api_sock: API_LINK}
        lat = self.lateness_s
        # one pass of the housekeeping before the first deadline: its first call loads code
        # (the first HEARTBEAT, the first telemetry) and would make tick 0 late
        self._wall(time.monotonic())
        self._send_out(self.gcs.poll())
        next_t = time.monotonic() + period
        while self.running:
            now = time.monotonic()
            wait = next_t - now
            if wait > 0.0:
                # far from the deadline: block in select; within SPIN_S of it: poll and spin
                timeout = wait - SPIN_S if wait > SPIN_S else 0.0
                try:
                    ready, _, _ = select.select(rlist, [], [], min(timeout, MAX_WAIT_S))
                except InterruptedError:
                    ready = []
                for s in ready:
                    self._drain(links[s], next_t - SPIN_S - DRAIN_GUARD_S)
                now = time.monotonic()
                if now < next_t:
                    if next_t - now > SPIN_S:
                        self._wall(now)
                        self._collect(next_t - SPIN_S - time.monotonic())
                    continue
            late = now - next_t
            # deadlines count while there is something to control: from the first sensor
            # frame on, not while the loop waits for a simulator (or after losing it)
            flying = core.t_us >= 0 and not core.sensor_lost
            if flying:
                if len(lat) < MAX_LATENESS_SAMPLES:
                    lat.append(late)
                self.ticks += 1
                core.control_tick()
                self._send_sim(self._reply(core.rotor_cmd, core.armed))
                self._send_out(self.gcs.poll())
            next_t += period
            if late > period:  # missed at least one whole deadline: skip, do not burst
                self.overruns += int(flying)
                next_t = now + period
            self._wall(now)

    def _collect(self, slack_s: float) -> None:
        """Real time (automatic collection off): collect the youngest generation when it is
        due and there is ``slack_s`` before the spin, generation 1 every ``GC_GEN1_EVERY``
        of those; generation 2 (the long-lived objects; the startup heap is frozen) never,
        while flying."""
        if slack_s < GC_MIN_SLACK_S or gc.get_count()[0] < GC_GEN0_OBJECTS:
            return
        self._gc_runs += 1
        gc.collect(1 if self._gc_runs % GC_GEN1_EVERY == 0 else 0)

    # --- exit -------------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        lat = np.array(self.lateness_s) if self.lateness_s else np.zeros(0)

        def pct(q: float) -> float | None:
            return float(np.percentile(lat, q) * 1e6) if lat.size else None

        return {
            "mode": "realtime" if self.realtime else "lockstep",
            "rate_hz": self.args.rate,
            "frames": self.frames,
            "duplicates": self.duplicates,
            "stale_frames": self.stale,
            "restarts": self.core.restarts,
            "control_ticks": self.core.ctrl_ticks if not self.realtime else self.ticks,
            "flown_ticks": self.core.ctrl_ticks,  # ticks on which the controller ran
            "overruns": self.overruns,
            "lateness_us": {"p50": pct(50), "p99": pct(99),
                            "max": float(lat.max() * 1e6) if lat.size else None},
            # the five latest ticks: (seconds since the first sensor frame, lateness us)
            "worst_ticks": [(round(float(i) / self.args.rate, 3), round(float(lat[i]) * 1e6, 1))
                            for i in np.argsort(lat)[-5:][::-1]] if self.realtime else [],
            "fast_frames": self.fast_frames,
            "steady_frames": self.steady_frames,
            # lockstep: from a frame's arrival to its reply leaving (the autopilot's share of
            # the round trip; the rest is the simulator's step and the two UDP hops)
            "turnaround_us": _hist_percentiles(
                [a + int(b) for a, b in zip(self.turnaround_hist, self._burst_hist,
                                            strict=True)], 2.0),
            "bursts": self.bursts,
            "burst_stops": dict(zip(sim_io.WHY_NAMES, self.burst_stops, strict=True)),
            "burst_chained": self.burst_chained,
            "burst_telemetry_ticks": self.burst_telemetry_ticks,
            "send_errors": self.send_errors,
            # [wall s since the first, sim s] (evenly thinned to CLOCK_TRACE_OUT)
            "clock_trace": _thinned_trace(self._clock_trace),
            "gcs_errors": self.gcs.errors,
            "sim_parse": {"packets": self.sim_codec.stats.packets,
                          "bytes_dropped": self.sim_codec.stats.bytes_dropped},
        }

    def _on_exit(self) -> None:
        st = self.stats()
        if self.realtime:
            lu = st["lateness_us"]
            text = (f"RT: {self.overruns} overruns, late p99 {lu['p99'] or 0:.0f} us, "
                    f"max {lu['max'] or 0:.0f} us")
            self.core.status_texts.append(StatusText(text[:50], 6))
        self.core.status_texts.append(StatusText("Autopilot shutting down", 6))
        self._send_out(self.gcs.poll())
        self._flush_silent()
        if self.args.stats_out is not None:
            try:
                tmp = Path(str(self.args.stats_out) + ".tmp")
                tmp.write_text(json.dumps(st, indent=1) + "\n")
                os.replace(tmp, self.args.stats_out)
            except OSError as e:
                log.warning("cannot write %s: %s", self.args.stats_out, e)
        for s in self.socks.values():
            s.close()


def _thinned_trace(trace: list[tuple[float, int]]) -> list[list[float]]:
    if not trace:
        return []
    step = max(1, -(-len(trace) // CLOCK_TRACE_OUT))
    w0 = trace[0][0]
    picked = trace[::step]
    if picked[-1] is not trace[-1]:
        picked.append(trace[-1])
    return [[round(w - w0, 6), t * 1e-6] for w, t in picked]


def _hist_percentiles(hist: list[int], bin_us: float) -> dict[str, float | int | None]:
    """p50 / p99 (upper bin edges, us) and the count of a histogram of ``bin_us`` bins (the
    last bin: everything beyond)."""
    n = sum(hist)
    out: dict[str, float | int | None] = {"frames": n, "p50": None, "p99": None}
    if n == 0:
        return out
    acc = 0
    for i, c in enumerate(hist):
        acc += c
        if out["p50"] is None and acc >= 0.5 * n:
            out["p50"] = (i + 1) * bin_us
        if acc >= 0.99 * n:
            out["p99"] = (i + 1) * bin_us
            break
    return out


def _fail(msg: str) -> int:
    print(f"autopilot: error: {msg}", file=sys.stderr)
    return 2


def _general_frame(core: AutopilotCore, link: GcsLink, raw: bytes) -> None:
    """One synthetic frame the way the real-time loop takes it: decoded, estimated, then the
    control tick and the telemetry."""
    for msg in MavCodec(1, 25).parse_si(raw):
        # writable copies, like the loop's own buffers: numba compiles (and loads) one
        # specialisation for read-only arrays and another for writable ones
        if isinstance(msg, HilStateQuaternion):
            core.on_truth(HilStateQuaternion(
                msg.time_usec, np.array(msg.q_wxyz), np.array(msg.omega_frd_rad_s),
                np.array(msg.p_ned_m), np.array(msg.v_ned_m_s), np.array(msg.accel_frd_m_s2)))
        elif isinstance(msg, HilSensor):
            core.on_sensor(HilSensor(
                msg.time_usec, np.array(msg.accel_frd_m_s2), np.array(msg.gyro_frd_rad_s),
                np.array(msg.mag_frd_gauss), msg.abs_pressure_pa, msg.pressure_alt_m,
                msg.temperature_degc, msg.fields_updated), control=False)
    core.control_tick()
    link.poll()


def warm_up(config: AutopilotConfig,
            frame: Callable[[AutopilotCore, GcsLink, bytes], None] = _general_frame
            ) -> AutopilotCore:
    """Fly a throwaway core and GCS link on synthetic frames, so that every compiled kernel and
    first-call cost the real-time loop meets is paid before its first deadline (numba loads a
    cached kernel on its first call: 10-40 ms, a missed deadline at 500 Hz): the estimator at
    rest until it settles, then through MAVLink commands as a ground station sends them: arm,
    offboard on a position setpoint, an attitude setpoint, land; telemetry polled every frame.
    ``frame`` takes each synthetic frame (default: as the real-time loop does; the lockstep loop
    passes its own frame path, so its steady-flight kernel is loaded too).
    Measured before this flight existed: the first telemetry poll took 24 ms and the first
    armed control tick 38 ms. Returns the throwaway core (for tests)."""
    core = AutopilotCore(config)
    link = GcsLink(core)
    codec = MavCodec(1, 25)
    gcs = MavCodec(255, 190)
    src = (GCS_LINK, ("127.0.0.1", 0))
    dt_us = max(1, int(round(1e6 / config.rate_hz)))
    settle = int(math.ceil(3.5e6 / dt_us))  # the onboard estimator settles in 3 s

    def command(cmd: int, *params: float) -> bytes:
        p = [*params, *([0.0] * (7 - len(params)))]
        return gcs.pack(mav.MAVLink_command_long_message, 1, 1, cmd, 0, *p)

    script = {
        settle: [gcs.pack(mav.MAVLink_heartbeat_message, mav.MAV_TYPE_GCS,
                          mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3)],
        settle + 1: [command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)],
        settle + 20: [command(mav.MAV_CMD_DO_SET_MODE, float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                              float(px4_modes.MainMode.OFFBOARD))],
        settle + 60: [command(mav.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, math.nan, math.nan,
                              math.nan, math.nan)],
    }
    for k in range(1, settle + 80):
        t = k * dt_us
        t_ms = t // 1000
        if settle + 2 <= k < settle + 40:  # a position setpoint stream, then an attitude one
            script.setdefault(k, []).append(gcs.pack(
                mav.MAVLink_set_position_target_local_ned_message, t_ms + 1, 1, 1,
                mav.MAV_FRAME_LOCAL_NED, 0b0000_1100_0000, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0,
                0.0, 0.0, 0.0, 0.0, 0.0))
        elif settle + 40 <= k < settle + 60:
            script.setdefault(k, []).append(gcs.pack(
                mav.MAVLink_set_attitude_target_message, t_ms + 1, 1, 1, 0b0000_0111,
                [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5, [0.0, 0.0, 0.0]))
        for data in script.get(k, ()):
            link.handle(data, src)
        frame(core, link, codec.hil_state_quaternion(
            t, [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
            [0.0, 0.0, -9.81]) + codec.hil_sensor(
            t, [0.0, 0.0, -9.81], [0.0, 0.0, 0.0], [0.21, 0.016, 0.43], 95598.3, 488.0, 15.0,
            0x1FFF))
    link.heartbeat()
    return core


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except OptionError as e:
        return _fail(str(e))
    logging.basicConfig(level=getattr(logging, args.log_level),
                        format="autopilot %(levelname)s: %(message)s")
    if args.rt_priority and not args.realtime:
        return _fail("--rt-priority applies to --realtime only (lockstep runs as fast as it "
                     "can and needs no deadline)")
    try:
        vehicle = load_vehicle(args.vehicle)
        config = AutopilotConfig(vehicle, model_scale=args.model_scale,
                                 controller=args.controller, adaptive=args.adaptive,
                                 rate_hz=args.rate, estimator=args.estimator)
        core = AutopilotCore(config)
    except (VehicleConfigError, ValueError) as e:
        return _fail(str(e))
    if args.params is not None and args.params.exists():
        try:
            rep = core.params.load(args.params)
        except ParamError as e:
            return _fail(str(e))
        for msg in rep.rejected:
            log.warning("%s", msg)
    try:
        loop = Loop(args, core)
    except OptionError as e:
        return _fail(str(e))

    def stop(signum: int, frame: object) -> None:
        loop.running = False

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    log.info("instance %d: sim link -> %s:%d, GCS %d, API %d", args.instance, *loop.sim_addr,
             ports.gcs_local_port(args.instance), ports.api_local_port(args.instance))
    loop.run()
    return 0

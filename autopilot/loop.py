"""The autopilot process: sockets, clocks and signals around ``AutopilotCore`` and ``GcsLink``.

With ``autopilot.sim_link`` (the sim link's socket, and ``sim_io``'s IO kernel) this is the
autopilot's IO; everything else is pure. Links (docs/PROTOCOL.md):

- sim link (``sim_link.SimLink``): an ephemeral UDP socket sending to the simulator at
  4560+N; HIL_STATE_QUATERNION / HIL_GPS / HIL_SENSOR in, one HIL_ACTUATOR_CONTROLS out per
  consumed HIL_SENSOR (lockstep).
- GCS link bound on 18570+N (default peer 14550+N), API link bound on 14580+N (default peer
  14540+N); both answer whoever talks to them and stream telemetry to every known peer.

Lockstep (default): frames drive everything; a duplicate frame is answered with the last reply,
an older one ignored, a newer one after a gap runs with the true dt. The sim clock stops when
the simulator dies, so sensor loss is detected here on the wall clock, from the newest frame
or the simulator's HEARTBEAT (sent while a ground station holds its clock): after COM_SENS_TO
once the simulator's port refuses a probe (it died), or after ``SIM_GONE_S`` without that
proof. A simulator only starved of CPU stops the clock with its frames, so no vehicle time
passes and nothing fails safe (as PX4 in lockstep).
``--realtime``: the controller runs on time.monotonic at ``--rate`` with deadline scheduling;
lateness and overruns are counted and written to ``--stats-out``; sensor loss is COM_SENS_TO of
wall time without a frame (the vehicle flies on meanwhile).
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import os
import select
import signal
import socket
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from autopilot import sim_io
from autopilot.boot import (
    BootAnnouncer,
    CompileWatch,
    OptionError,
    add_link_options,
    bind_udp,
    signing_from_option,
)
from autopilot.control import CONTROLLER_NAMES
from autopilot.control.euler_fl import XY_LOOP_DEFAULT, XY_LOOPS
from autopilot.gcs_link import GcsLink
from autopilot.params import ParamError
from autopilot.peers import PeerTable
from autopilot.sim_link import SimLink, warm_up_link
from autopilot.state_machine import StatusText
from autopilot.vehicle import ESTIMATORS, AutopilotConfig, AutopilotCore
from protocols import ports, px4_modes, udp_io
from protocols.cli_args import HOME_HELP, home_option, number_in, rt_priority
from protocols.dialect import eulerfl as mav
from protocols.mavlink import HilSensor, HilStateQuaternion, MavCodec
from protocols.realtime import request_fifo
from protocols.signing import KEY_FILE_ENV, KeyFileError, Signing, write_key
from protocols.units import home_from
from protocols.vehicle import VehicleConfigError, load_vehicle

log = logging.getLogger("autopilot")
SIM_LINK, GCS_LINK, API_LINK = 0, 1, 2
WALL_HEARTBEAT_S = 1.0
SIM_GONE_S = 10.0  # lockstep: a simulator silent this long (wall s) is lost even if its host
# does not refuse the probe (``SimLink.port_closed``); the clock stands meanwhile, so the
# failsafe comes at the same vehicle time
MAX_WAIT_S = 0.05  # select timeout: bounds the reaction time to a signal
SPIN_S = 0.0004  # real time: sleep in select until this long before a deadline, then spin
# (a select wake-up is 50-300 us late on a loaded VM; spinning the last 0.4 ms makes the tick
# start within microseconds of its deadline, at the cost of 20 % of a core at 500 Hz)
GC_GEN0_OBJECTS = 700  # real time: collect generation 0 after this many allocations (as
GC_GEN1_EVERY = 10  # CPython's default threshold), generation 1 every tenth time,
GC_MIN_SLACK_S = 0.001  # and only with this much time before the spin
DRAIN_GUARD_S = 0.0006  # real time: no datagram is started this long before the spin (one
# datagram of setpoints takes up to ~0.5 ms to parse)
GCS_POLL_FRAMES = 8  # lockstep: the GCS and API sockets are read every this many frames ...
GCS_POLL_S = 0.002  # ... or after this much wall time, whichever comes first
RECV_BYTES = 65535
MAX_DATAGRAM = 1400  # telemetry shares datagrams up to this size (as PX4's mavlink module packs
# its buffer): one tick's messages for a peer that talks to us (nothing waits for a later
# tick, so a command's ACK never queues behind held telemetry), over ticks until the next
# housekeeping pass for a peer that is not talking to us.
GCS_DRAIN_S = 0.002  # lockstep: longest pass over the GCS and API sockets (a whole trajectory
# upload is parsed over several passes; one long pass stopped the frames for longer than the
# wall-clock sensor timeout, COM_SENS_TO, and the vehicle disarmed in a failsafe)
MAX_LATENESS_SAMPLES = 2_000_000
CLOCK_TRACE_OUT = 2000  # at most this many clock samples in the statistics (and the last)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise OptionError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m autopilot", description="EulerFL SITL autopilot (PX4-like).")
    add_link_options(p)
    p.add_argument("--vehicle", default="paper", help="vehicle preset name or .toml file")
    p.add_argument("--model-scale", type=number_in(0.01, 100.0), default=1.0,
                   help="controller model = preset with m, I, d scaled by K")
    p.add_argument("--controller", default="euler-fl", choices=CONTROLLER_NAMES)
    ad = p.add_mutually_exclusive_group()
    ad.add_argument("--adaptive", dest="adaptive", action="store_true", default=False)
    ad.add_argument("--no-adaptive", dest="adaptive", action="store_false")
    p.add_argument("--rate", type=number_in(1.0, 10_000.0), default=250.0,
                   help="control rate, Hz (1-10000)")
    p.add_argument("--estimator", choices=ESTIMATORS, default="onboard")
    p.add_argument("--xy-loop", choices=XY_LOOPS, default=None,
                   help="x/y: open (the paper: never fed back) or closed (outer loop on the "
                        "navigation estimate); default: "
                        + ", ".join(f"{v} with --estimator {k}" for k, v in
                                    XY_LOOP_DEFAULT.items()))
    p.add_argument("--realtime", action="store_true", help="run on the wall clock (no lockstep)")
    p.add_argument("--rt-priority", type=rt_priority, default=0, metavar="N",
                   help="with --realtime: run under SCHED_FIFO at priority N (1-99; Linux, "
                        "needs root or CAP_SYS_NICE; default 0: normal scheduling)")
    p.add_argument("--params", type=Path, default=None, help="parameter file (load/save)")
    p.add_argument("--stats-out", type=Path, default=None, help="write loop statistics (JSON)")
    p.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                   help="MAVLink 2 signing on the ground links with the 32-byte key in FILE "
                        f"(64 hex digits; default: the file ${KEY_FILE_ENV} names, if set)")
    p.add_argument("--home", type=home_option, default=None, metavar="LAT,LON,ALT",
                   help=HOME_HELP)
    p.add_argument("--log-level", default="WARNING",
                   choices=("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"))
    p.add_argument("--warm-cache", action="store_true",
                   help="compile every kernel the loop runs into numba's cache (a machine's "
                        "first run: minutes), then exit; binds no port (make's install step)")
    return p


class Loop:
    """Sockets and clocks around the pure cores."""

    def __init__(self, args: argparse.Namespace, core: AutopilotCore,
                 signing: Signing | None = None, boot: BootAnnouncer | None = None) -> None:
        self.args = args
        self.core = core
        key_path = getattr(args, "signing_key", None)
        self.gcs = GcsLink(core, signing=signing, save_key=None if key_path is None
                           else lambda key: _save_key(key_path, key))
        self.gcs.link_clock_s = time.monotonic  # (mission transfers: the ground's time base)
        host = args.bind
        n = args.instance
        self.sim_addr = (host, ports.simulator_port(n))
        if boot is None or (boot.host, boot.instance) != (host, n):
            if boot is not None:
                boot.close()
            boot = BootAnnouncer(host, n)  # bound, not started: nothing to announce
        # the ground sockets are the boot announcer's (bound before the kernels loaded); it
        # keeps announcing on them through the warm-up (``run``)
        self._boot = boot
        self.gcs_sock = boot.gcs_sock
        self.api_sock = boot.api_sock
        try:
            self.sim_sock = bind_udp(host, 0, "sim link")
        except OptionError:
            boot.close()
            raise
        self.socks = {SIM_LINK: self.sim_sock, GCS_LINK: self.gcs_sock, API_LINK: self.api_sock}
        # who receives telemetry: the default ports, and whoever sent a valid MAVLink message
        self.peers = PeerTable({GCS_LINK: [(host, ports.gcs_remote_port(n))],
                                API_LINK: [(host, ports.api_remote_port(n))]})
        self.gcs.hold_param_replies = True  # (acknowledged once saved: ``_save_params``)
        self._heard_targets: list[tuple[socket.socket, tuple[str, int]]] = []
        self._silent_targets: list[tuple[socket.socket, tuple[str, int]]] = []
        # telemetry for the silent peers, kept until a datagram is full or the next
        # housekeeping pass (``_flush_silent``): a send to a port where nobody listens costs
        # ~15 us of the loop's time (ICMP), and at 50x real time each tick had one per peer.
        # (A buffer, not a list: the IO kernel packs into it too, sim_io.fly_frames.)
        self._silent = np.zeros(max(0, MAX_DATAGRAM), np.uint8)
        self._silent_len = 0
        self._ground_send_errors = 0
        # the peers for the IO kernel (sim_io.PEER_*; heard first, as _send_out sends),
        # and whether every address is one it can send to (IPv4)
        self._peers = np.zeros((0, sim_io.PEER_N), np.int64)
        self._peer_sa = np.zeros((0, udp_io.SOCKADDR_BYTES), np.uint8)
        self._peers_ok = False
        self._retarget()
        self.running = True
        self.realtime = bool(args.realtime)
        self.params_path: Path | None = args.params
        self.last_wall_heartbeat = -math.inf
        self.lateness_s: list[float] = []
        self.overruns = 0
        self.ticks = 0
        self._gc_runs = 0
        # (wall time, the clock in us) at each housekeeping pass (every 10 ms of wall time in
        # lockstep): how fast the clock ran when, for benchmarks (``stats()["clock_trace"]``)
        self._clock_trace = ClockTrace(CLOCK_TRACE_OUT)
        self.sim = SimLink(core, self.gcs, self.sim_sock, self, self.realtime,
                           (self.gcs_sock.fileno(), self.api_sock.fileno()))
        try:
            self.sim_sock.connect(self.sim_addr)
        except OSError as e:
            for sk in self.socks.values():
                sk.close()
            raise OptionError(f"cannot reach the simulator at {self.sim_addr}: {e}") from None

    @property
    def last_frame_wall(self) -> float | None:
        return self.sim.last_frame_wall

    @property
    def send_errors(self) -> int:
        return self.sim.send_errors + self._ground_send_errors

    # --- sending ----------------------------------------------------------------------------
    def _send(self, sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:  # nobody listening (ICMP unreachable), buffer full: telemetry is lossy
            self._ground_send_errors += 1

    def _send_out(self, out: list[tuple[Any, bytes]]) -> None:
        """Send ``GcsLink`` output in order: replies to their peer; telemetry (destination
        None) to every peer, the messages of one call packed into datagrams of up to
        ``MAX_DATAGRAM`` bytes (a reply goes after the telemetry before it), and for the peers
        that never talked to us (the default addresses, where often nobody listens) packed
        over ticks until the next housekeeping pass."""
        if not out:
            return
        heard = self._heard_targets
        silent = self._silent_targets
        send = self._send
        buf = self._silent
        cap = buf.size
        run: list[bytes] = []  # telemetry for the heard peers, not sent yet
        size = 0
        for d, data in out:
            if d is None:
                n = len(data)
                if heard:
                    if run and (cap == 0 or size + n > cap):
                        self._send_heard(b"".join(run))
                        run, size = [], 0
                    run.append(data)
                    size += n
                if not silent:
                    continue
                if cap == 0:
                    for sock, addr in silent:
                        send(sock, data, addr)
                    continue
                if self._silent_len and self._silent_len + n > cap:
                    self._flush_silent()
                buf[self._silent_len:self._silent_len + n] = np.frombuffer(data, np.uint8)
                self._silent_len += n
            else:
                if run:
                    self._send_heard(b"".join(run))
                    run, size = [], 0
                link, addr = d
                send(self.socks[link], data, addr)
        if run:
            self._send_heard(b"".join(run))

    def _send_heard(self, data: bytes) -> None:
        """One datagram of telemetry to every peer that talks to us."""
        for sock, addr in self._heard_targets:
            self._send(sock, data, addr)

    def _flush_silent(self) -> None:
        """Send the telemetry kept for the silent peers (``_send_out``) in one datagram each."""
        if not self._silent_len:
            return
        data = self._silent[:self._silent_len].tobytes()
        for sock, addr in self._silent_targets:
            self._send(sock, data, addr)
        self._silent_len = 0

    def _forget_quiet_peers(self, now: float) -> None:
        """Peers not heard for a while count as silent again (their telemetry is packed), and
        joined ones not heard for longer leave the table (``autopilot.peers``)."""
        if self.peers.expire(now):
            self._retarget(now)

    def _retarget(self, now: float | None = None) -> None:
        """(socket, address) of every peer, split into those heard from and the silent (at
        ``now``, monotonic s; default: the clock)."""
        if self._silent_len:
            self._flush_silent()  # (to the peers it was kept for)
        heard, silent = self.peers.split(time.monotonic() if now is None else now)
        self._heard_targets = [(self.socks[link], addr) for link, addr in heard]
        self._silent_targets = [(self.socks[link], addr) for link, addr in silent]
        targets = self._heard_targets + self._silent_targets
        self._peers = np.zeros((len(targets), sim_io.PEER_N), np.int64)
        self._peer_sa = np.zeros((len(targets), udp_io.SOCKADDR_BYTES), np.uint8)
        self._peers_ok = True
        for i, (sock, addr) in enumerate(targets):
            n = udp_io.sockaddr_in(addr, self._peer_sa[i])
            self._peers_ok &= n > 0 and sock.family == socket.AF_INET
            self._peers[i] = (sock.fileno(), n, int(i < len(self._heard_targets)))

    def _learn(self, link: int, addr: tuple[str, int]) -> None:
        """``addr`` sent a valid MAVLink message on ``link``."""
        joined = addr not in self.peers.peers(link)
        now = time.monotonic()
        if self.peers.heard(link, addr, now):
            if joined:
                log.info("new peer on link %d: %s:%d", link, *addr)
            self._retarget(now)

    def _save_params(self) -> None:
        """Save the parameters (with ``--params``), then send the PARAM_VALUEs of the sets
        that waited for it; a failed save sets them back (``GcsLink.commit_params``)."""
        error = ""
        if self.params_path is not None:
            try:
                self.core.params.save(self.params_path)
            except OSError as e:
                error = e.strerror or str(e)
                log.warning("cannot save parameters to %s: %s", self.params_path, error)
        self._send_out(self.gcs.commit_params(error))

    # --- the sim link's side of the ground links ------------------------------------------
    def send_out(self, out: list[tuple[Any, bytes]]) -> None:
        """``GcsLink`` output to the ground links (``_send_out``)."""
        self._send_out(out)

    def burst_targets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
        """The peers for the IO kernel's own telemetry (``sim_io.PEER_*`` rows, their
        addresses, the silent peers' buffer and its length); None when it cannot send to
        them all (not IPv4)."""
        if not self._peers_ok or self.gcs.signing is not None:  # (signed in Python: GcsLink)
            return None
        return self._peers, self._peer_sa, self._silent, self._silent_len

    def burst_sent(self, silent_len: int, errors: int) -> None:
        """After the IO kernel sent telemetry: the silent peers' bytes kept, failed sends."""
        self._silent_len = silent_len
        self._ground_send_errors += errors

    def _send_sim(self, data: bytes) -> None:
        self.sim.send(data)

    def _on_sim(self, data: bytes) -> None:
        self.sim.on_datagram(data)


    def _drain(self, link: int, until: float | None = None) -> None:
        """Take the datagrams queued on ``link`` (at most 256: the other links get their
        turn); with ``until`` (monotonic s) none is started after that time, the rest wait for
        the next pass (real time: a trajectory upload of thousands of setpoints is parsed
        between deadlines, not through them)."""
        sock = self.socks[link]
        for _ in range(256):
            if until is not None and time.monotonic() >= until:
                break
            try:
                data, addr = sock.recvfrom(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable from an earlier send, etc.
                continue
            if link == SIM_LINK:
                self._on_sim(data)
            else:
                out = self.gcs.handle(data, (link, addr))
                if self.gcs.valid:  # only a sender of MAVLink joins the peers
                    self._learn(link, addr)
                self._send_out(out)
        if self.gcs.params_dirty:  # one save for the pass's PARAM_SETs, then their replies
            self._save_params()

    # --- housekeeping on the wall clock -------------------------------------------------------
    def _wall(self, now: float) -> None:
        if self.core.t_us >= 0:
            self._clock_trace.add(now, self.core.t_us)
        self._forget_quiet_peers(now)
        core = self.core
        lf = self.last_frame_wall
        held = self.sim.held_wall
        alive = lf if held is None or lf is None else max(lf, held)
        if alive is not None and not core.sensor_lost and now - alive > core.sens_to_s and (
                self.realtime or now - alive > SIM_GONE_S
                or self.sim.port_closed(self.gcs.heartbeat, now)):
            log.warning("no HIL_SENSOR for %.2f s: sensor timeout", now - alive)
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
        if (self.gcs.param_list_pending or self.gcs.mission_transfer_pending) and (
                lf is None or now - lf > 0.01):
            self._send_out(self.gcs.poll())  # keep a list going while frames are not
        self._flush_silent()

    # --- loops ------------------------------------------------------------------------------
    def _stop(self, signum: int, frame: object) -> None:
        self.running = False

    def run(self) -> None:
        if self.realtime:
            warm_up(self.core.config)
        else:
            self._warm_up_lockstep()
        self._boot.stop()
        # SIGINT/SIGTERM stop the loop at its next pass (parameters saved, statistics written);
        # during the warm-up above they end the process at once: nothing has flown yet
        signal.signal(signal.SIGINT, self._stop)
        signal.signal(signal.SIGTERM, self._stop)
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
        """``warm_up`` through a throwaway core's own sim link on a socket pair
        (``sim_link.warm_up_link``: the IO kernel where the platform has it), sending nothing
        anywhere: no kernel is then compiled or loaded in flight (a cold cache compiles the
        frame for seconds, a stalled clock for the ground station). Where the platform has
        no socket pair, the frames are parsed as the general path takes them."""
        if hasattr(socket, "AF_UNIX"):
            warm_up(self.core.config, linked_frames)
        else:
            warm_up(self.core.config)

    def _run_lockstep(self) -> None:
        """Frames drive the loop: the sim link takes them as they come (``SimLink.take``: a
        blocking receive, no select per frame); the GCS and API sockets are drained every
        ``GCS_POLL_FRAMES`` frames or ``GCS_POLL_S`` of wall time, and whenever the sim link
        is quiet."""
        sim = self.sim
        sim.start_lockstep()
        monotonic = time.monotonic
        next_wall = 0.0
        next_gcs = 0.0
        k = 0
        while self.running:
            got = sim.take(next_wall)
            if got:
                k += got
                if k < GCS_POLL_FRAMES and not sim.gcs_waiting:
                    continue
            k = 0
            now = monotonic()
            if not got or now >= next_gcs or sim.gcs_waiting:
                sim.gcs_waiting = False
                next_gcs = now + GCS_POLL_S
                self._drain(GCS_LINK, now + GCS_DRAIN_S)
                self._drain(API_LINK, now + GCS_DRAIN_S)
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
                self._send_sim(core.encode_reply())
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
            "frames": self.sim.frames,
            "duplicates": self.sim.duplicates,
            "stale_frames": self.sim.stale,
            "restarts": self.core.restarts,
            "control_ticks": self.core.ctrl_ticks if not self.realtime else self.ticks,
            "flown_ticks": self.core.ctrl_ticks,  # ticks on which the controller ran
            "overruns": self.overruns,
            "lateness_us": {"p50": pct(50), "p99": pct(99),
                            "max": float(lat.max() * 1e6) if lat.size else None},
            # the five latest ticks: (seconds since the first sensor frame, lateness us)
            "worst_ticks": [(round(float(i) / self.args.rate, 3), round(float(lat[i]) * 1e6, 1))
                            for i in np.argsort(lat)[-5:][::-1]] if self.realtime else [],
            # lockstep: from a frame's arrival to its reply leaving (the autopilot's share of
            # the round trip; the rest is the simulator's step and the two UDP hops)
            "turnaround_us": _hist_percentiles(self.sim.turnaround_hist.tolist(), 2.0),
            "bursts": self.sim.bursts,
            "burst_stops": dict(zip(sim_io.WHY_NAMES, self.sim.burst_stops, strict=True)),
            "burst_telemetry_ticks": self.sim.burst_telemetry_ticks,
            "send_errors": self.send_errors,
            # [wall s since the first, sim s] (evenly thinned to CLOCK_TRACE_OUT)
            "clock_trace": self._clock_trace.rows(),
            "gcs_errors": self.gcs.errors,
            # offboard setpoints the queue took and refused (by rule: autopilot.offboard)
            "setpoints": {"accepted": self.core.queue.accepted,
                          "refused": self.core.queue.rejected,
                          "refused_by_rule": dict(sorted(self.core.queue.refusals.items()))},
            # the ground links' peer table (autopilot.peers): newcomers refused by a full
            # link, joined peers pushed out by a newcomer, joined peers that left unheard
            "peers": {"joins_refused": self.peers.refused, "evicted": self.peers.evicted,
                      "expired": self.peers.expired},
            "signing": self.gcs.signing_stats(),  # (refusals by reason; None: signing off)
            "sim_parse": {"packets": self.sim.codec.stats.packets,
                          "bytes_dropped": self.sim.codec.stats.bytes_dropped},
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


class ClockTrace:
    """(wall s, clock us) samples of a whole run in bounded memory: every ``stride``-th sample
    is kept, at most ``2 n`` of them; when full, every other kept one is dropped and the
    stride doubles. So the kept samples are evenly spaced over the run (the first always
    among them), between ``n`` and ``2 n`` of them once the run is long, and the newest
    sample is kept beside them."""

    def __init__(self, n: int) -> None:
        self.n = max(1, n)
        self.wall_s = np.zeros(2 * self.n)
        self.t_us = np.zeros(2 * self.n, np.int64)
        self.kept = 0
        self.stride = 1
        self.seen = 0
        self.last: tuple[float, int] | None = None

    def add(self, wall_s: float, t_us: int) -> None:
        if self.seen % self.stride == 0:
            if self.kept == self.wall_s.size:
                self.wall_s[:self.n] = self.wall_s[::2]
                self.t_us[:self.n] = self.t_us[::2]
                self.kept = self.n
                self.stride *= 2
            if self.seen % self.stride == 0:
                self.wall_s[self.kept] = wall_s
                self.t_us[self.kept] = t_us
                self.kept += 1
        self.seen += 1
        self.last = (wall_s, t_us)

    def rows(self) -> list[list[float]]:
        """[wall s since the first sample, clock s]: at most ``n`` evenly thinned rows, and
        the newest sample."""
        if self.last is None:
            return []
        step = max(1, -(-self.kept // self.n))
        w0 = float(self.wall_s[0])
        out = [[round(float(w) - w0, 6), int(t) * 1e-6]
               for w, t in zip(self.wall_s[:self.kept:step], self.t_us[:self.kept:step],
                               strict=True)]
        last_picked = (self.kept - 1) // step * step * self.stride  # (its index in the run)
        if last_picked != self.seen - 1:
            w, t = self.last
            out.append([round(w - w0, 6), t * 1e-6])
        return out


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


def _save_key(path: Path, key: bytes) -> str:
    """Write a key set by SETUP_SIGNING to the key file: "" when saved, else why not."""
    try:
        write_key(path, key)
    except OSError as e:
        log.warning("cannot save the signing key to %s: %s", path, e.strerror or e)
        return e.strerror or str(e)
    return ""


def _fail(msg: str) -> int:
    print(f"autopilot: error: {msg}", file=sys.stderr)
    return 2


def general_frames(core: AutopilotCore, link: GcsLink) -> Callable[[bytes], None]:
    """Each synthetic frame the way the real-time loop takes it: decoded, estimated, then the
    control tick, the reply and the telemetry."""
    codec = MavCodec(1, 25)

    def fly(raw: bytes) -> None:
        for msg in codec.parse_si(raw):
            if isinstance(msg, HilStateQuaternion):
                core.on_truth(msg)
            elif isinstance(msg, HilSensor):
                core.on_sensor(msg, control=False)
        core.control_tick()
        core.encode_reply()
        link.poll()

    return fly


def linked_frames(core: AutopilotCore, link: GcsLink) -> Callable[[bytes], None]:
    """Each synthetic frame through a sim link of its own (``sim_link.warm_up_link``)."""
    return warm_up_link(core, link)


def warm_up(config: AutopilotConfig,
            frames: Callable[[AutopilotCore, GcsLink], Callable[[bytes], None]] = general_frames
            ) -> AutopilotCore:
    """Fly a throwaway core and GCS link on synthetic frames, so that every compiled kernel and
    first-call cost the real-time loop meets is paid before its first deadline (numba loads a
    cached kernel on its first call: 10-40 ms, a missed deadline at 500 Hz): the estimator at
    rest until it settles, then through MAVLink commands as a ground station sends them: arm,
    offboard on a position setpoint, an attitude setpoint, land; telemetry polled every frame.
    ``frames(core, link)`` returns what takes each synthetic frame (default: as the real-time
    loop does; the lockstep loop passes its own sim link, so its IO kernel is loaded too).
    Returns the throwaway core (for tests)."""
    core = AutopilotCore(config)
    link = GcsLink(core)
    fly = frames(core, link)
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
        fly(codec.hil_state_quaternion(
            t, [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
            [0.0, 0.0, -9.81]) + codec.hil_sensor(
            t, [0.0, 0.0, -9.81], [0.0, 0.0, 0.0], [0.21, 0.016, 0.43], 95598.3, 488.0, 15.0,
            0x1FFF))
    link.heartbeat()
    return core


def warm_cache(config: AutopilotConfig) -> int:
    """``--warm-cache``: ``warm_up`` as both loops run it (lockstep through its sim link,
    real time on the general path), the compiling's progress on stderr every 10 s."""
    t0 = time.monotonic()

    def say(text: str) -> None:
        print(f"autopilot: {text.removeprefix('Booting: ')}", file=sys.stderr, flush=True)

    watch = CompileWatch(say, every_s=10.0)
    try:
        if hasattr(socket, "AF_UNIX"):
            warm_up(config, linked_frames)
        warm_up(config)
    finally:
        watch.close()
    how = f"{len(watch.begun)} compiled" if watch.begun else "all in the cache already"
    print(f"autopilot: kernels ready in numba's cache ({how}) in {time.monotonic() - t0:.0f} s",
          file=sys.stderr, flush=True)
    return 0


def main(argv: Sequence[str] | None = None, boot: BootAnnouncer | None = None) -> int:
    """The autopilot process; ``boot``: the announcer ``python -m autopilot`` started before
    importing this module (``autopilot.boot``)."""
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
        args.signing_key, signing = signing_from_option(args.signing_key, boot)
    except KeyFileError as e:
        return _fail(str(e))
    try:
        vehicle = load_vehicle(args.vehicle)
        config = AutopilotConfig(vehicle, model_scale=args.model_scale,
                                 controller=args.controller, adaptive=args.adaptive,
                                 rate_hz=args.rate, estimator=args.estimator,
                                 xy_loop=args.xy_loop, home=home_from(args.home, os.environ))
        if args.warm_cache:
            return warm_cache(config)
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
        loop = Loop(args, core, signing, boot)
    except OptionError as e:
        return _fail(str(e))

    log.info("instance %d: sim link -> %s:%d, GCS %d, API %d", args.instance, *loop.sim_addr,
             ports.gcs_local_port(args.instance), ports.api_local_port(args.instance))
    if signing is not None:
        log.info("MAVLink 2 signing on the ground links, key from %s", args.signing_key)
    try:
        loop.run()
    except KeyboardInterrupt:  # Ctrl-C during the warm-up: nothing flew, nothing to save
        return 130
    return 0

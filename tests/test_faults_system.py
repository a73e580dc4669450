"""Faults (issue 10): a process killed or stopped mid-flight, setpoints that stop, and the
autopilot's memory over a long run. RELIABILITY.md, "Faults and lossy links", states each
behaviour; these tests hold it.

The system tests fly real processes on loopback and judge by what the processes said
(STATUSTEXT, HEARTBEAT, the clock in the telemetry, exit codes and summaries), bounded by the
vehicle's clock; the wall-clock waits only bound a failure (and the kill or stop itself).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import re
import select
import signal
import socket
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from procs import ROOT, start, stop
from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)
from relay import DOWN, RelayedPair

from autopilot.loop import CLOCK_TRACE_OUT, Loop, build_parser  # noqa: E402
from autopilot.params import FILE_FORMAT, FILE_VERSION  # noqa: E402
from autopilot.vehicle import AutopilotConfig, AutopilotCore  # noqa: E402
from protocols import ports, px4_modes  # noqa: E402
from protocols.mavlink import HilActuatorControls, MavCodec  # noqa: E402
from protocols.vehicle import load_vehicle  # noqa: E402
from simulator.core import SimulatorCore  # noqa: E402
from simulator.plant import PlantConfig  # noqa: E402
from simulator.sensors import SensorConfig  # noqa: E402

M = mavutil.mavlink
POS = 0b0000_1001_1111_1000  # position only
START_S = 300.0  # a fresh clone compiles the kernels before the first HEARTBEAT


def _params(tmp: Path, **values: float) -> Path:
    p = tmp / "params.json"
    p.write_text(json.dumps({"format": FILE_FORMAT, "version": FILE_VERSION, "params": values}))
    return p


class Station:
    """A ground station in the test: pymavlink on the autopilot's default GCS peer port. It
    keeps the autopilot's clock (the newest ``time_boot_ms`` seen), its STATUSTEXTs with the
    clock they came at, and the newest HEARTBEAT."""

    def __init__(self, n: int) -> None:
        mavutil.set_dialect("common")
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs_remote_port(n)}",
                                               source_system=255, source_component=190)
        self.clock_s = -1.0
        self.texts: list[tuple[float, str]] = []
        self.hb: Any = None
        self.states: list[tuple[int, int, int, bool]] = []  # (main, sub mode, status, armed)
        self.p_ned: tuple[float, float, float] | None = None

    def close(self) -> None:
        self.conn.close()

    def pump(self, timeout_s: float = 0.1) -> Any:
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is None:
            return None
        t = getattr(m, "time_boot_ms", None)
        if t is not None:
            self.clock_s = t * 1e-3
        kind = m.get_type()
        if kind == "STATUSTEXT":
            self.texts.append((self.clock_s, m.text))
        elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            self.hb = m
            state = (*self.main_mode(), int(m.system_status), self.armed)
            if not self.states or self.states[-1] != state:
                self.states.append(state)
        elif kind == "LOCAL_POSITION_NED":
            self.p_ned = (m.x, m.y, m.z)
        return m

    def wait(self, pred: Callable[[], bool], timeout_s: float = 60.0,
             resend: Callable[[], None] | None = None, every_s: float = 0.5) -> bool:
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline:
            if pred():
                return True
            if resend is not None and time.monotonic() >= next_send:
                resend()
                next_send = time.monotonic() + every_s
            self.pump()
        return pred()

    def text_at(self, part: str, after: int = 0) -> float | None:
        """The clock at which the first STATUSTEXT containing ``part`` (from index ``after``)
        came; None if none did."""
        return next((t for t, s in self.texts[after:] if part in s), None)

    def command(self, cmd: int, *p: float, until: Callable[[int], bool] | None = None,
                timeout_s: float = 60.0) -> int | None:
        """COMMAND_LONG resent until an ACK (or, with ``until``, an ACK it accepts)."""
        p7 = [*p, *([0.0] * (7 - len(p)))]
        result: list[int] = []

        def acked() -> bool:
            return bool(result) and (until is None or until(result[-1]))

        def send() -> None:
            self.conn.mav.command_long_send(1, 1, cmd, 0, *p7)

        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline and not acked():
            if time.monotonic() >= next_send:
                send()
                next_send = time.monotonic() + 0.5
            m = self.pump()
            if m is not None and m.get_type() == "COMMAND_ACK" and m.command == cmd:
                result.append(int(m.result))
        return result[-1] if result else None

    @property
    def armed(self) -> bool:
        return self.hb is not None and bool(self.hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def main_mode(self) -> tuple[int, int]:
        return (self.hb.custom_mode >> 16) & 0xFF, (self.hb.custom_mode >> 24) & 0xFF

    def arm_and_take_off(self, alt_m: float = 1.5) -> None:
        assert self.wait(lambda: self.hb is not None, START_S), "no HEARTBEAT"
        accepted = M.MAV_RESULT_ACCEPTED
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0,
                            until=lambda r: r == accepted) == accepted
        assert self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                            math.nan) == accepted
        assert self.wait(lambda: self.p_ned is not None and self.p_ned[2] < -alt_m, 120.0), \
            f"not airborne: {self.p_ned}"


def _kill(p: subprocess.Popen[bytes]) -> None:
    p.send_signal(signal.SIGKILL)
    p.wait()


def _close(*procs: subprocess.Popen[bytes]) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


class Truth:
    """The truth link's listener on 24560+N: the simulator's STATUSTEXTs, and the sim time of
    the newest HIL_STATE_QUATERNION / the truth position. It takes in every datagram queued
    at each ``pump`` and holds the simulator to what it has read (flow control,
    SIM_CLOCK_CONSUMED with a lead of ``LEAD_US``), so that a slow reader loses nothing;
    ``ask`` requests the simulator's state (its crash, a held clock) from its HIL port."""

    LEAD_US = 500_000
    PUMP_MAX = 1000  # datagrams taken per ``pump``, at most (then the report goes out)

    def __init__(self, n: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", ports.truth_port(n)))
        self.sock.setblocking(False)
        self.sim = ("127.0.0.1", ports.simulator_port(n))
        self.peer: tuple[str, int] | None = None  # the simulator's truth socket
        self.codec = MavCodec(255, 190)
        self.texts: list[tuple[float, str]] = []
        self.t_s = -1.0
        self.z_ned = math.nan

    def pump(self, timeout_s: float = 0.05) -> int:
        """Take what is queued (up to ``PUMP_MAX`` datagrams), then report; the datagrams."""
        if not select.select([self.sock], [], [], timeout_s)[0]:
            return 0
        taken = 0
        while taken < self.PUMP_MAX:
            try:
                data, self.peer = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            taken += 1
            for m in self.codec.parse(data):
                kind = m.get_type()
                if kind == "HIL_STATE_QUATERNION":
                    self.t_s = m.time_usec * 1e-6
                elif kind == "ODOMETRY":
                    self.z_ned = m.z
                elif kind == "STATUSTEXT":
                    self.texts.append((self.t_s, m.text))
        if self.peer is not None and self.t_s >= 0.0:
            with contextlib.suppress(OSError):
                self.sock.sendto(self.codec.encode(self.codec.mav.sim_clock_consumed_encode(
                    round(self.t_s * 1e6), self.LEAD_US)), self.peer)
        return taken

    def drain(self) -> int:
        """Pump until nothing is queued (bounded: 30 s of wall time); the index of the next
        text (what comes from now on)."""
        deadline = time.monotonic() + 30.0
        while self.pump(0.01) and time.monotonic() < deadline:
            pass
        return len(self.texts)

    def ask(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.sendto(self.codec.encode(self.codec.mav.command_long_encode(
                1, 25, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_STATUSTEXT, 0, 0, 0, 0, 0,
                0)), self.sim)

    def wait_text(self, part: str, timeout_s: float = 60.0,
                  also: Callable[[], None] | None = None,
                  ask: bool = False, after: int = 0) -> tuple[float, str] | None:
        """The first STATUSTEXT containing ``part`` (from index ``after``); with ``ask``, the
        state is requested every half second while waiting (a state, not an event: it is
        answered each time)."""
        deadline = time.monotonic() + timeout_s
        next_ask = 0.0
        while time.monotonic() < deadline:
            for t, s in self.texts[after:]:
                if part in s:
                    return t, s
            if ask and time.monotonic() >= next_ask:
                self.ask()
                next_ask = time.monotonic() + 0.5
            self.pump()
            if also is not None:
                also()
        return None

    def close(self) -> None:
        self.sock.close()


# ------------------------------------------------------------------------------ in process


def _loop(tmp: Path, realtime: bool = False, **params: float) -> Loop:
    n = ports.find_free_instance(random.randint(700, 900))
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
    if params:
        core.params.load(_params(tmp, **params))
    return Loop(build_parser().parse_args(
        ["--instance", str(n)] + (["--realtime"] if realtime else [])), core)


def test_clock_trace_is_bounded_over_a_long_run(tmp_path: Path) -> None:
    """Issue 10: the autopilot kept every housekeeping pass's (wall, clock) pair (16 kB/s).
    200,000 passes (33 minutes of a lockstep run's housekeeping) on the loop in this process:
    the trace's memory does not grow from the 20,000th pass on, and the statistics still span
    the whole run, evenly."""
    loop = _loop(tmp_path)
    try:
        r = loop.core._r
        tracemalloc.start()
        size0 = 0
        for k in range(200_000):
            r["t_us"] = k * 40_000  # the clock runs 4x the 10 ms passes
            loop._wall(k * 0.01)
            if k == 20_000:
                size0 = tracemalloc.get_traced_memory()[0]
        grown = tracemalloc.get_traced_memory()[0] - size0
        tracemalloc.stop()
        rows = loop.stats()["clock_trace"]
    finally:
        for s in loop.socks.values():
            s.close()
    assert grown < 50_000, grown  # (the list grew 200 x 180k tuples: ~20 MB)
    assert CLOCK_TRACE_OUT // 2 <= len(rows) <= CLOCK_TRACE_OUT + 1
    assert rows[0] == [0.0, 0.0] and rows[-1] == [1999.99, 199_999 * 0.04]
    steps = np.diff(np.array(rows[:-1])[:, 1])
    assert np.ptp(steps) < 1e-9  # evenly thinned


def test_clock_trace_pass_is_the_loops(tmp_path: Path) -> None:
    """``_wall`` records the clock once it runs, and not before the first frame."""
    loop = _loop(tmp_path)
    try:
        loop._wall(1.0)
        assert loop._clock_trace.seen == 0
        loop.core._r["t_us"] = 5000
        loop._wall(1.01)
        assert loop._clock_trace.seen == 1 and loop.stats()["clock_trace"] == [[0.0, 0.005]]
    finally:
        for s in loop.socks.values():
            s.close()


def _texts(sent: list[tuple[Any, bytes]]) -> list[str]:
    codec = MavCodec(255, 190)
    return [m.text for _, b in sent for m in codec.parse(b) if m.get_type() == "STATUSTEXT"]


@contextlib.contextmanager
def _silent_simulator(tmp: Path, realtime: bool = False, listening: bool = False,
                      **params: float) -> Any:
    """An autopilot loop in this process whose simulator sent its last frame at wall time
    100 s: yields ``(loop, sent, sim)``, ``sent`` collecting what the loop sends, ``sim`` a
    socket bound at the simulator's port when ``listening`` (else None: the probe is refused)."""
    loop = _loop(tmp, realtime, **params)
    sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if listening else None
    try:
        if sim is not None:
            sim.bind(loop.sim_addr)
        sent: list[tuple[Any, bytes]] = []
        loop._send_out = sent.extend  # type: ignore[method-assign, assignment]
        loop.sim.last_frame_wall = 100.0
        yield loop, sent, sim
    finally:
        if sim is not None:
            sim.close()
        for s in loop.socks.values():
            s.close()


def test_sensor_timeout_is_com_sens_to_of_wall_time(tmp_path: Path) -> None:
    """A simulator that stops sending frames is detected on the wall clock after COM_SENS_TO
    (here set to 2 s): not at 1.99 s, at 2.01 s, with its STATUSTEXT."""
    with _silent_simulator(tmp_path, COM_SENS_TO=2.0) as (loop, sent, _):
        assert loop.core.sens_to_s == 2.0
        loop._wall(101.99)
        assert not loop.core.sensor_lost
        loop._wall(102.01)
        assert loop.core.sensor_lost and "Sensor frames stopped" in _texts(sent)


def test_lockstep_simulator_alive_but_starved_is_no_sensor_loss(tmp_path: Path) -> None:
    """Lockstep: a simulator that holds its port but sends no frame (starved of CPU: the
    clock stands with it) is no sensor loss after COM_SENS_TO, nor at 9.9 s; only after
    ``SIM_GONE_S`` (10 s) of silence. Its port was probed (the HEARTBEATs reached it)."""
    with _silent_simulator(tmp_path, listening=True) as (loop, sent, sim):
        for k in range(1, 990):
            loop._wall(100.0 + 0.01 * k)
        assert not loop.core.sensor_lost
        sim.setblocking(False)
        assert sim.recv(65535)  # (probed)
        loop._wall(110.01)
        assert loop.core.sensor_lost and "Sensor frames stopped" in _texts(sent)


def test_lockstep_simulator_port_closed_is_sensor_loss_after_com_sens_to(
        tmp_path: Path) -> None:
    """Lockstep: once nothing listens at the simulator's port (it died: the probe is refused),
    the loss comes after COM_SENS_TO (2 s here): not at 1.99 s, at the first pass after."""
    with _silent_simulator(tmp_path, COM_SENS_TO=2.0) as (loop, sent, _):
        loop._wall(101.99)
        assert not loop.core.sensor_lost
        loop._wall(102.01)
        assert loop.core.sensor_lost and "Sensor frames stopped" in _texts(sent)


def test_real_time_sensor_loss_is_com_sens_to_even_with_the_simulator_listening(
        tmp_path: Path) -> None:
    """Real time (the vehicle flies on the wall clock): COM_SENS_TO (2 s) without a frame is
    sensor loss, whether or not the simulator still holds its port."""
    with _silent_simulator(tmp_path, realtime=True, listening=True,
                           COM_SENS_TO=2.0) as (loop, _, _):
        loop._wall(101.99)
        assert not loop.core.sensor_lost
        loop._wall(102.01)
        assert loop.core.sensor_lost


def _held(core: SimulatorCore) -> tuple[list[float], bool, int]:
    cmd, armed = core.controls
    return cmd.tolist(), armed, int(core.record[0]["lapses"])


@pytest.mark.parametrize("lapse_frames", [0, 5])
def test_real_time_controls_lapse_after_lapse_frames(lapse_frames: int) -> None:
    """The simulator's frame (real time: controls held, frames stepped): with
    ``lapse_frames`` = 5, controls held 5 frames ago are dropped before the sixth step
    (commands 0, disarmed, counted once); new controls are taken again. With 0 (lockstep's
    setting) they are never dropped."""
    core = SimulatorCore(load_vehicle("paper"), PlantConfig(), SensorConfig.ideal(),
                         rng=np.random.default_rng(1))
    core.record[0]["lapse_frames"] = lapse_frames
    armed = int(M.MAV_MODE_FLAG_SAFETY_ARMED)

    def hold(u: float) -> None:
        core.hold_actuators(HilActuatorControls(core.time_usec, np.full(16, u), armed, 0))

    hold(0.6)
    for _ in range(5):
        assert _held(core) == ([0.6] * 4, True, 0)
        core.advance()
    if lapse_frames == 0:
        for _ in range(100):
            core.advance()
        assert _held(core) == ([0.6] * 4, True, 0)
        return
    core.advance()
    assert _held(core) == ([0.0] * 4, False, 1)
    core.advance()
    assert _held(core) == ([0.0] * 4, False, 1)  # (counted once)
    hold(0.5)
    core.advance()
    assert _held(core) == ([0.5] * 4, True, 1)


# ------------------------------------------------------------------------------ processes


@pytest.fixture
def instance() -> int:
    return ports.find_free_instance(random.randint(100, 400))


@pytest.mark.system
def test_simulator_killed_mid_flight_failsafe_then_a_new_simulator_is_taken(
        instance: int, tmp_path: Path) -> None:
    """kill -9 of the simulator in the air: the autopilot's clock stops (lockstep), it
    detects the loss after COM_SENS_TO of wall time, goes to FAILSAFE (armed, CRITICAL, safe
    descent output) and says so. A new simulator (its clock from 0, the vehicle on the
    ground) is taken: its frames are flown, the failsafe ends in LANDING, landed, disarmed;
    it stays disarmed until commanded, and arms again on command."""
    n = instance
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal"])
    ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth"])
    st = Station(n)
    sim2 = None
    try:
        st.arm_and_take_off()
        t_kill = st.clock_s
        k = len(st.texts)
        _kill(sim)
        assert st.wait(lambda: st.text_at("Sensor frames stopped", k) is not None), st.texts
        assert st.wait(lambda: st.hb.system_status == M.MAV_STATE_CRITICAL and st.armed)
        assert st.text_at("Failsafe: sensor data lost", k) is not None, st.texts
        # the clock stopped with the frames: two more HEARTBEATs (sent on the wall clock
        # while no frame comes), no telemetry of a later time
        t_stopped = st.clock_s
        beats = 0

        def two_beats() -> bool:
            nonlocal beats
            m = st.pump()
            beats += m is not None and m.get_type() == "HEARTBEAT"
            return beats >= 2

        assert st.wait(two_beats) and st.clock_s == t_stopped >= t_kill
        k = len(st.texts)
        sim2 = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal"])
        assert st.wait(lambda: st.text_at("Landed: disarmed", k) is not None, START_S), \
            st.texts[k:]
        texts = [s for _, s in st.texts[k:]]
        assert any("Simulator restarted" in s for s in texts), texts
        assert any("Sensor data back: landing" in s for s in texts), texts
        # the new simulator's frames are flown (its clock from 0) and the vehicle stays
        # disarmed for 2 s of that clock
        t_back = st.clock_s
        assert t_back < t_kill
        assert st.wait(lambda: st.clock_s > t_back + 2.0)
        assert not st.armed
        assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0,
                          until=lambda r: r == M.MAV_RESULT_ACCEPTED) == M.MAV_RESULT_ACCEPTED
        assert st.wait(lambda: st.armed)
    finally:
        st.close()
        assert stop(ap) == 0
        _close(sim, *([sim2] if sim2 else []))


@pytest.mark.system
def test_autopilot_killed_mid_flight_lockstep_holds_the_clock_and_takes_a_new_one(
        instance: int, tmp_path: Path) -> None:
    """kill -9 of the autopilot in the air, lockstep: the simulator holds its clock (it
    resends the frame), says so on the truth link and in its summary; a restarted autopilot
    gets that frame and the clock runs on from there. The new autopilot is disarmed: the
    vehicle, frozen in the air while the clock was held, falls and crashes. The silence is
    a state the simulator answers when asked (the report itself comes after 2 s of wall
    time: a killed process is a wall-time fact), so the wait for it only bounds a failure."""
    n = instance
    truth = Truth(n)
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal"])
    ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth"])
    ap2 = None
    st = Station(n)
    try:
        st.arm_and_take_off()
        k = truth.drain()  # (an autopilot still loading may have been silent before)
        _kill(ap)
        silent = truth.wait_text("autopilot silent", START_S, also=st.pump, ask=True, after=k)
        assert silent is not None, truth.texts
        m = re.search(r"clock held at ([0-9.]+) s", silent[1])
        assert m is not None
        held_s = float(m[1])
        for _ in range(20):  # the frame is resent, the clock does not move
            truth.pump()
        assert truth.t_s <= held_s + 1e-9
        ap2 = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth"])
        back = truth.wait_text("autopilot back", START_S, after=k)
        assert back is not None, truth.texts
        assert f"clock runs from {held_s:.3f} s" in back[1]
        crash = truth.wait_text("crash", START_S, ask=True, after=k)
        assert crash is not None and crash[0] > held_s, truth.texts
    finally:
        st.close()
        truth.close()
        _close(*([ap2] if ap2 else []))
        stop(sim)
        _close(ap, sim)
    out = sim.stdout.read().decode() if sim.stdout else ""
    # (at least once: an autopilot starved of CPU for 2 s on a busy machine is silent too)
    assert re.search(r"autopilot silent [1-9][0-9]* times \(clock held\)", out), out
    assert "CRASHED" in out, out


@pytest.mark.system
def test_autopilot_killed_mid_flight_real_time_the_vehicle_falls(instance: int) -> None:
    """Real time: after kill -9 of the autopilot the simulator keeps integrating; its held
    controls time out after 0.5 s of sim time (motors off, said on the truth link) and the
    vehicle falls and crashes."""
    n = instance
    truth = Truth(n)
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal", "--realtime"])
    ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth", "--realtime"])
    st = Station(n)
    try:
        st.arm_and_take_off()
        truth.pump()
        _kill(ap)
        t_kill = truth.t_s
        lapse = truth.wait_text("no controls for 0.5 s: motors off")
        assert lapse is not None, truth.texts
        crash = truth.wait_text("crash", 60.0)
        assert crash is not None, truth.texts
        assert crash[0] > lapse[0] > t_kill  # the clock ran on
    finally:
        st.close()
        truth.close()
        stop(sim)
        _close(ap, sim)
    out = sim.stdout.read().decode() if sim.stdout else ""
    assert "controls timed out 1 times (motors off)" in out and "CRASHED" in out, out


def _fly(args: list[str], out: Path, timeout_s: float = 60.0) -> list[str]:
    return [sys.executable, "-m", "gcs", "fly", *args, "--duration", "3", "--trajectory",
            "hover", "--log-rate", "50", "--timeout", str(timeout_s), "--land-timeout", "60",
            "--no-figures", "--out", str(out)]


@pytest.mark.system
def test_fly_after_a_restarted_autopilot_of_a_crashed_vehicle_does_not_exit_0(
        instance: int, tmp_path: Path) -> None:
    """The autopilot restarted mid-flight (the vehicle fell and crashed), then ``gcs fly``:
    it must not exit 0 with ``crashed`` false."""
    n = instance
    truth = Truth(n)
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal"])
    ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth"])
    ap2 = None
    st = Station(n)
    try:
        st.arm_and_take_off()
        k = truth.drain()
        _kill(ap)
        assert truth.wait_text("autopilot silent", START_S, also=st.pump, ask=True,
                               after=k) is not None
        ap2 = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth"])
        assert truth.wait_text("crash", START_S, ask=True, after=k) is not None, truth.texts
        st.close()
        truth.close()
        r = subprocess.run(_fly(["--instance", str(n)], tmp_path), cwd=ROOT,
                           capture_output=True, text=True, timeout=600)
        summary_path = tmp_path / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        assert r.returncode != 0, r.stderr
        assert summary.get("crashed", True), summary.get("problems")
    finally:
        st.close()
        truth.close()
        _close(*([ap2] if ap2 else []), ap, sim)


@pytest.mark.system
def test_ground_station_stopped_5_s_mid_flight_reports_it_and_exits_1(tmp_path: Path) -> None:
    """SIGSTOP of ``gcs fly`` for 5 s of wall time once the flight runs (2 s of the vehicle's
    clock in offboard, seen through a relay that only watches), then SIGCONT: the summary is
    not short in silence: either every row is there and it exits 0, or it names what is
    missing (rows lost, offboard lost, a short record) on stderr and in ``problems`` and
    exits 1."""
    codec = MavCodec(255, 190)
    seen: dict[str, float] = {}

    def tap(direction: int, data: bytes) -> None:
        if direction != DOWN or "stop_at" in seen:
            return
        for m in codec.parse(data):
            t = getattr(m, "time_boot_ms", None)
            if t is not None:
                seen["clock"] = t * 1e-3
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and \
                    (m.custom_mode >> 16) & 0xFF == px4_modes.MainMode.OFFBOARD:
                seen.setdefault("offboard", seen.get("clock", 0.0))
            if "offboard" in seen and seen.get("clock", 0.0) > seen["offboard"] + 2.0:
                seen["stop_at"] = seen["clock"]

    rig = RelayedPair(tmp_path, 0.0, 0.0, seed=0)
    rig.ground_relay.tap = tap
    try:
        out = tmp_path / "fly"
        gcs = subprocess.Popen(_fly(rig.gcs_args(), out, START_S), cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 600.0
        while "stop_at" not in seen and gcs.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        if "stop_at" not in seen:
            _, err = gcs.communicate(timeout=600)
            raise AssertionError(f"offboard + 2 s never seen: {seen}, gcs fly exited "
                                 f"{gcs.returncode}: {err[-2000:]}; ground relay: "
                                 f"{rig.ground_relay.summary()}; sim relay: "
                                 f"{rig.sim_relay.summary()}")
        gcs.send_signal(signal.SIGSTOP)
        time.sleep(5.0)  # (the fault injected: 5 s of wall time)
        gcs.send_signal(signal.SIGCONT)
        _, err = gcs.communicate(timeout=600)
        summary = json.loads((out / "summary.json").read_text())
        problems = summary["problems"]
        print(problems, summary["rows"], summary["rows_expected"])
        if gcs.returncode == 0:
            assert not problems and summary["rows"] == summary["rows_expected"]
        else:
            assert gcs.returncode == 1 and problems, err
            for p in problems:
                assert f"error: {p}" in err
        _, ap_stats = rig.stop()
    finally:
        rig.close()


@pytest.mark.system
def test_setpoints_stopping_in_offboard_hold_then_land(instance: int, tmp_path: Path) -> None:
    """Setpoints stop in offboard: after COM_OF_LOSS_T (1 s of the vehicle's clock) without
    one, OFFBOARD_LOST (AUTO.LOITER, CRITICAL, holding), after COM_OBL_HOLD_T (here 3 s)
    LANDING, then landed and disarmed; each step a STATUSTEXT."""
    n = instance
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal"])
    ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth", "--params",
                str(_params(tmp_path, COM_OBL_HOLD_T=3.0))])
    st = Station(n)
    try:
        st.arm_and_take_off()
        assert st.p_ned is not None
        x, y, z = st.p_ned

        def setpoint() -> None:
            st.conn.mav.set_position_target_local_ned_send(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS, x, y, z, 0, 0, 0, 0, 0, 0, 0, 0)

        k = len(st.texts)
        offboard = float(px4_modes.MainMode.OFFBOARD)
        flag = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)

        def offboard_acked() -> bool:
            setpoint()
            return st.hb is not None and st.main_mode()[0] == px4_modes.MainMode.OFFBOARD

        assert st.wait(offboard_acked, 60.0,
                       resend=lambda: st.conn.mav.command_long_send(
                           1, 1, M.MAV_CMD_DO_SET_MODE, 0, flag, offboard, 0, 0, 0, 0, 0),
                       every_s=0.2)
        t_last = st.clock_s  # the last setpoint went out here (give or take a round trip)
        assert st.wait(lambda: st.text_at("Landed: disarmed", k) is not None, START_S), \
            (st.texts[k:], st.clock_s, st.p_ned, st.main_mode(), st.armed)
        t_lost = st.text_at("Offboard setpoints lost: holding, then land", k)
        t_land = st.text_at("Offboard lost: landing", k)
        assert t_lost is not None and t_land is not None, st.texts[k:]
        assert t_lost >= t_last + 1.0 - 0.05  # COM_OF_LOSS_T after the last setpoint
        assert abs((t_land - t_lost) - 3.0) < 0.1  # COM_OBL_HOLD_T, to the stream's grain
        assert st.wait(lambda: not st.armed)
        auto, loiter, land = (px4_modes.MainMode.AUTO, px4_modes.AutoSubMode.LOITER,
                              px4_modes.AutoSubMode.LAND)
        states = st.states[st.states.index((px4_modes.MainMode.OFFBOARD, 0,
                                            M.MAV_STATE_ACTIVE, True)):]
        assert [s for s in states if s[:2] != (px4_modes.MainMode.OFFBOARD, 0)][:2] == [
            (auto, loiter, M.MAV_STATE_CRITICAL, True), (auto, land, M.MAV_STATE_ACTIVE, True)
        ], states
    finally:
        st.close()
        stop(ap)
        stop(sim)
        _close(ap, sim)

"""Ground-station client and flight procedure against a fake autopilot on loopback.

The fake (a thread with its own sockets on the instance's ports) runs a clock of sim time
faster than real time, answers COMMAND_LONG with COMMAND_ACK, serves the parameter protocol
from ``autopilot.params.ParamStore``, streams EULERFL_CONTROL/ATTITUDE and, on the truth port,
HIL_STATE_QUATERNION of a vehicle that follows the active timestamped setpoint exactly. So the
flight procedure's numbers are known: zero tracking error, t0 on the grid, exact counts.
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from autopilot.params import ParamStore, ParamValue
from gcs import cli
from gcs.client import CommandRefusedError, GcsClient, GcsError, VehicleState
from gcs.flightlog import observer_vs_truth
from gcs.lab.flight import (
    MAX_LEAD_S,
    MAX_SPEED,
    FlightError,
    FlyOptions,
    SetpointStream,
    SpeedMeter,
    _Flight,
    fly,
)
from gcs.lab.scenarios import FLOWN_FIELDS, FlightSpec
from gcs.lab.trajectories import paper_helix
from gcs.telemetry_log import (
    RowLog,
    TelemetryCollector,
    collect_tlog,
    interp_angles,
    interp_linear,
    interp_previous,
)
from gcs.tlog import LINK_API, LINK_TRUTH, TlogWriter, read_tlog
from protocols import ports
from protocols.dialect import eulerfl as mav
from protocols.kinematics import quat_wxyz_from_ypr
from protocols.mavlink import MavCodec
from protocols.signing import Signing


class FakeAutopilot(threading.Thread):
    """A minimal PX4-like autopilot on instance ``n`` (see the module docstring)."""

    def __init__(self, n: int, *, reject_arms: int = 0, drop_commands: int = 0,
                 dt_s: float = 0.01, steps_per_wall_ms: float = 1.0,
                 deny_offboard: bool = False, wind: tuple[float, float, float] = (0, 0, 0),
                 start_s: float = 0.0, drop_param_lists: int = 0, drop_param_every: int = 0,
                 drop_control: tuple[float, float] | None = None,
                 drop_datagram: Callable[[list[Any]], bool] | None = None,
                 drop_ack: Callable[[FakeAutopilot, int], bool] | None = None):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((ports.LOCALHOST, ports.api_local_port(n)))
        self.sock.settimeout(0.0005)
        self.gcs = (ports.LOCALHOST, ports.api_remote_port(n))
        self.truth = (ports.LOCALHOST, ports.truth_port(n))
        # the simulator's HIL port: the ground station's state requests (answered on the truth
        # link from ``sock``, as the simulator answers from its truth socket)
        self.sim_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sim_sock.bind((ports.LOCALHOST, ports.simulator_port(n)))
        self.sim_sock.setblocking(False)
        self.codec = MavCodec(1, 1)
        self.tcodec = MavCodec(1, 25)
        self.params = ParamStore()
        self.params.set("EFL_ADAPTIVE", 0)  # as python -m autopilot without --adaptive
        self.reject_arms = reject_arms
        self.drop_commands = drop_commands
        self.deny_offboard = deny_offboard
        self.wind = wind
        self.dt_us = int(round(dt_s * 1e6))
        self.t_us = int(round(start_s * 1e6))  # a pair that ran before the ground station
        self.drop_param_lists = drop_param_lists  # PARAM_REQUEST_LISTs ignored
        self.drop_param_every = drop_param_every  # every n-th PARAM_VALUE lost (0: none)
        self.param_values_sent = 0
        # offboard, EULERFL_CONTROL lost in [a, b) of every second of sim time (rows lost)
        self.drop_control = drop_control
        self.drop_datagram = drop_datagram  # (the messages of a received datagram): lost
        self.drop_ack = drop_ack  # (self, command): the COMMAND_ACK about to be sent is lost
        self.armed = False
        self.offboard = False
        self.landing_at: int | None = None
        self.setpoints: list[tuple[int, tuple[float, ...]]] = []  # (stamp us, p3 v3 yaw yawrate)
        self.trajectory_setpoints: list[tuple[int, tuple[float, ...]]] = []  # without holds
        self.commands: list[tuple[int, int]] = []  # (command, confirmation) as received
        self.intervals: dict[int, float] = {}
        self.stop_flag = threading.Event()
        self.p = np.zeros(3)
        self.yaw = 0.0

    # -- helpers
    def send(self, msg: object, truth: bool = False) -> None:
        codec = self.tcodec if truth else self.codec
        frame = msg if isinstance(msg, bytes) else codec.encode(msg)
        self.sock.sendto(frame, self.truth if truth else self.gcs)

    def ack(self, command: int, result: int) -> None:
        if self.drop_ack is not None and self.drop_ack(self, command):
            return
        self.send(self.codec.mav.command_ack_encode(command, result))

    def custom_mode(self) -> int:
        return (6 << 16) if self.offboard else ((4 << 16) | (3 << 24))

    # -- protocol
    def handle(self, m: object) -> None:
        t = m.get_type()  # type: ignore[attr-defined]
        if (t == "COMMAND_LONG" and m.target_component == 25  # type: ignore[attr-defined]
                and m.command == mav.MAV_CMD_REQUEST_MESSAGE):  # type: ignore[attr-defined]
            # the simulator's state request: nothing crashed
            self.send(self.tcodec.mav.command_ack_encode(m.command,  # type: ignore
                                                         mav.MAV_RESULT_ACCEPTED), truth=True)
            return
        if t == "COMMAND_LONG":
            self.commands.append((m.command, m.confirmation))  # type: ignore[attr-defined]
            if self.drop_commands > 0:
                self.drop_commands -= 1
                return
            self.command(m)
        elif t == "PARAM_REQUEST_LIST":
            if self.drop_param_lists > 0:
                self.drop_param_lists -= 1
                return
            for pv in self.params.list_values():
                self.send_param_value(pv)
        elif t == "PARAM_REQUEST_READ":
            pv = self.params.request_read(m.param_id, m.param_index)  # type: ignore[attr-defined]
            if pv is not None:
                self.send_param_value(pv)
        elif t == "PARAM_SET":
            out = self.params.handle_param_set(m.param_id, m.param_value,  # type: ignore
                                               m.param_type)  # type: ignore[attr-defined]
            if out.reply is not None:
                pv = out.reply
                self.send(self.codec.mav.param_value_encode(
                    pv.param_id_bytes, pv.param_value, pv.param_type, pv.param_count,
                    pv.param_index))
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            stamp = m.time_boot_ms * 1000  # type: ignore[attr-defined]
            self.setpoints.append((stamp if stamp > self.t_us else self.t_us, (
                m.x, m.y, m.z, m.vx, m.vy, m.vz, m.yaw, m.yaw_rate)))  # type: ignore
            if not m.type_mask & mav.POSITION_TARGET_TYPEMASK_VX_IGNORE:  # type: ignore
                self.trajectory_setpoints.append(self.setpoints[-1])  # not a hold point

    def send_param_value(self, pv: ParamValue) -> None:
        self.param_values_sent += 1
        if self.drop_param_every and self.param_values_sent % self.drop_param_every == 0:
            return  # lost on the link
        self.send(self.codec.mav.param_value_encode(
            pv.param_id_bytes, pv.param_value, pv.param_type, pv.param_count, pv.param_index))

    def control_lost(self) -> bool:
        if self.drop_control is None or not self.offboard:
            return False
        a, b = self.drop_control
        return a <= (self.t_us % 1_000_000) * 1e-6 < b

    def command(self, m: object) -> None:
        c = m.command  # type: ignore[attr-defined]
        if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 == 1:  # type: ignore[attr-defined]
                if self.reject_arms > 0:
                    self.reject_arms -= 1
                    self.ack(c, mav.MAV_RESULT_TEMPORARILY_REJECTED)
                    return
                self.armed = True
            else:
                self.armed = False
            self.ack(c, mav.MAV_RESULT_ACCEPTED)
        elif c == mav.MAV_CMD_DO_SET_MODE:
            if self.deny_offboard or not self.setpoints:
                self.ack(c, mav.MAV_RESULT_DENIED if self.deny_offboard
                         else mav.MAV_RESULT_TEMPORARILY_REJECTED)
                return
            self.offboard = m.param2 == 6  # type: ignore[attr-defined]
            self.ack(c, mav.MAV_RESULT_ACCEPTED)
        elif c == mav.MAV_CMD_NAV_LAND:
            self.offboard = False
            self.landing_at = self.t_us + 500_000
            self.ack(c, mav.MAV_RESULT_ACCEPTED)
        elif c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.intervals[int(m.param1)] = m.param2  # type: ignore[attr-defined]
            self.ack(c, mav.MAV_RESULT_ACCEPTED)
        else:
            self.ack(c, mav.MAV_RESULT_UNSUPPORTED)

    def active_setpoint(self) -> tuple[int, tuple[float, ...]] | None:
        best = None
        for s in self.setpoints:
            if s[0] <= self.t_us and (best is None or s[0] >= best[0]):
                best = s
        return best

    def step(self) -> None:
        t_s = self.t_us * 1e-6
        if self.offboard:
            sp = self.active_setpoint()
            if sp is not None:
                h = (self.t_us - sp[0]) * 1e-6
                v = sp[1]
                self.p = np.array([v[0] + v[3] * h, v[1] + v[4] * h, v[2] + v[5] * h])
                self.yaw = v[6] + v[7] * h
        if self.landing_at is not None and self.t_us >= self.landing_at:
            self.armed = False
            self.landing_at = None
        ypr = np.array([self.yaw, 0.0, 0.0])
        ms = self.t_us // 1000
        if self.t_us % 1_000_000 == 0:
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            self.send(self.codec.mav.heartbeat_encode(
                mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, self.custom_mode(),
                mav.MAV_STATE_ACTIVE, 3))
            self.send(self.tcodec.mav.wind_moment_estimate_encode(
                self.t_us, [math.nan] * 3, list(self.wind)), truth=True)
        if self.t_us % 100_000 == 0:
            self.send(self.codec.mav.extended_sys_state_encode(
                0, mav.MAV_LANDED_STATE_IN_AIR if self.armed else mav.MAV_LANDED_STATE_ON_GROUND))
            self.send(self.codec.mav.wind_moment_estimate_encode(
                self.t_us, list(self.wind), [math.nan] * 3))
        if not self.control_lost():
            self.send(self.codec.mav.eulerfl_control_encode(
                self.t_us, list(self.p), self.yaw, list(ypr), [0.0] * 3, [19.6, 0, 0, 0],
                list(self.p + np.array([0.1 * t_s, -0.2 * t_s, 0.0]))))
        self.send(self.codec.mav.attitude_encode(ms, 0.0, 0.0, self.yaw, 0.0, 0.0, 0.0))
        self.send(self.codec.mav.local_position_ned_encode(ms, *self.p, 0.0, 0.0, 0.0))
        self.send(self.tcodec.hil_state_quaternion(
            self.t_us, quat_wxyz_from_ypr(ypr), np.zeros(3), self.p, np.zeros(3),
            np.zeros(3)), truth=True)

    def run(self) -> None:
        next_wall = time.monotonic()
        while not self.stop_flag.is_set():
            with contextlib.suppress(BlockingIOError, ConnectionRefusedError):
                for m in self.tcodec.parse(self.sim_sock.recv(65535)):
                    self.handle(m)
            try:
                msgs = self.codec.parse(self.sock.recv(65535))
                if self.drop_datagram is None or not self.drop_datagram(msgs):
                    for m in msgs:
                        self.handle(m)
                continue
            except (TimeoutError, BlockingIOError, ConnectionRefusedError):
                pass
            if time.monotonic() >= next_wall:
                self.step()
                self.t_us += self.dt_us
                next_wall += 0.001 / 1.0

    def stop(self) -> None:
        self.stop_flag.set()
        self.join(2.0)
        self.sock.close()
        self.sim_sock.close()


@pytest.fixture
def instance() -> int:
    return ports.find_free_instance(300)


@pytest.fixture
def fake(instance: int) -> Iterator[FakeAutopilot]:
    ap = FakeAutopilot(instance)
    ap.start()
    yield ap
    ap.stop()


def test_heartbeat_commands_and_ack(instance: int, fake: FakeAutopilot) -> None:
    with GcsClient(instance, truth=False) as c:
        c.wait_heartbeat(3.0)
        assert c.state.mode_name == "Hold" and not c.state.armed
        assert c.arm(True) == mav.MAV_RESULT_ACCEPTED
        assert c.wait_until(lambda: c.state.armed, 3.0)
        with pytest.raises(CommandRefusedError, match="UNSUPPORTED"):
            c.command(mav.MAV_CMD_DO_REPOSITION, timeout_s=0.3, retries=0)
        assert c.state.vehicle_time_s > 0.0


def test_command_retries_with_increasing_confirmation(instance: int) -> None:
    ap = FakeAutopilot(instance, drop_commands=2)
    ap.start()
    try:
        with GcsClient(instance, truth=False) as c:
            c.wait_heartbeat(3.0)
            assert c.arm(True, timeout_s=0.1, retries=3) == mav.MAV_RESULT_ACCEPTED
        arm = [conf for cmd, conf in ap.commands if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM]
        assert arm == [0, 1, 2]
    finally:
        ap.stop()


def test_no_ack_raises_after_retries(instance: int) -> None:
    ap = FakeAutopilot(instance, drop_commands=100)
    ap.start()
    try:
        with GcsClient(instance, truth=False) as c:
            c.wait_heartbeat(3.0)
            t = time.monotonic()
            with pytest.raises(GcsError, match="no COMMAND_ACK after 3 tries"):
                c.arm(True, timeout_s=0.05, retries=2)
            assert time.monotonic() - t >= 3 * 0.05  # each try waited for its ACK
    finally:
        ap.stop()


def test_no_autopilot_is_a_clear_error(instance: int) -> None:
    with GcsClient(instance, truth=False) as c, pytest.raises(GcsError, match="no HEARTBEAT"):
        c.wait_heartbeat(0.2)


def test_params_list_get_set(instance: int, fake: FakeAutopilot) -> None:
    with GcsClient(instance, truth=False) as c:
        c.wait_heartbeat(3.0)
        values = c.param_list()
        assert len(values) == fake.params.count
        assert values["EFL_LAMBDA_V"] == pytest.approx(16.0)
        assert values["MAV_SYS_ID"] == 1 and isinstance(values["MAV_SYS_ID"], int)
        assert c.param_get("EFL_KV") == (pytest.approx(8.0), 9)
        assert c.param_set("EFL_KV", 4.5) == pytest.approx(4.5)
        assert fake.params.get("EFL_KV") == pytest.approx(4.5)
        assert c.param_set("EFL_ADAPTIVE", 0) == 0  # INT32, bytewise on the wire
        assert fake.params.get("EFL_ADAPTIVE") == 0
        with pytest.raises(GcsError, match="refused"):
            c.param_set("EFL_KV", -1.0)  # out of range: the autopilot keeps 4.5
        with pytest.raises(GcsError, match="read-only|refused"):
            c.param_set("MAV_SYS_ID", 7)
        with pytest.raises(GcsError, match="unknown"):
            c.param_get("NO_SUCH_PARAM", timeout_s=0.05, retries=1)


@pytest.mark.parametrize("name,value,message", [
    ("EFL_KV", 1e308, "beyond float32"), ("EFL_KV", math.nan, "not finite"),
    ("EFL_ADAPTIVE", 2.0**40, "not an int32"), ("EFL_ADAPTIVE", 0.5, "not an int32"),
])
def test_param_set_of_a_value_its_type_cannot_hold_exits_2(
        instance: int, fake: FakeAutopilot, capsys: pytest.CaptureFixture[str], name: str,
        value: float, message: str) -> None:
    """Issue 10: ``gcs param set X 1e308`` raised OverflowError (a traceback); now one line,
    exit 2, nothing sent and nothing changed."""
    before = fake.params.to_dict()
    code = cli.main(["param", "set", name, repr(value), "--instance", str(instance),
                     "--timeout", "5"])
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1
    assert fake.params.to_dict() == before


def _spec(duration: float = 2.0) -> FlightSpec:
    return replace(FlightSpec(), duration_s=duration, trajectory="paper-helix",
                   control_rate_hz=100.0)


def test_fly_against_fake_autopilot(instance: int, tmp_path: object) -> None:
    ap = FakeAutopilot(instance, reject_arms=2, wind=(0.02, 0.03, 0.04))
    ap.start()
    try:
        from pathlib import Path

        tl = Path(str(tmp_path)) / "f.tlog"
        with TlogWriter(tl) as tlog, GcsClient(instance, tlog=tlog) as c:
            spec = _spec(2.0)
            out = fly(c, spec, FlyOptions(log_rate_hz=100.0, lead_s=0.5, min_margin_s=0.5,
                                          land_timeout_s=5.0))
        assert not out.crashed and not out.offboard_lost and out.landed
        assert out.late_start_s == 0.0
        assert round(out.t0_s * 1000) % 100 == 0  # on the 100 ms grid
        assert out.setpoints_sent == 101  # k = 0..100 at 50 Hz over 2 s
        # the fake received every setpoint, stamped t0 + k/50 exactly (and hold points before);
        # the first ones twice (again with the fence)
        stamps = sorted({s[0] for s in ap.trajectory_setpoints})
        assert stamps[0] == round(out.t0_s * 1e6)
        assert np.all(np.diff(stamps) == 20_000)
        log = out.collector.to_flightlog(out.t0_s, out.duration_s)
        t = log["t"]
        assert t[0] == pytest.approx(0.0) and t[-1] == pytest.approx(2.0)
        assert log.n == 201  # EULERFL_CONTROL every 10 ms of sim time
        # the fake flies the setpoint exactly: reference = helix (FOH of 50 Hz setpoints) and
        # truth = reference up to the wire's resolution (HIL_STATE_QUATERNION lat/lon are degE7:
        # 1.1 cm steps; alt is mm)
        helix = np.array([paper_helix(x).p_ned for x in t])
        assert np.max(np.abs(log["ref_p_ned"] - helix)) < 1e-4
        assert np.max(np.abs(log["ref_p_ned"][:, :2] - log["p_true_ned"][:, :2])) < 6e-3
        assert np.max(np.abs(log["ref_p_ned"][:, 2] - log["p_true_ned"][:, 2])) < 6e-4
        assert np.allclose(log["wind_true_frd"], [0.02, 0.03, 0.04], atol=1e-7)
        ovt = observer_vs_truth(log)
        # the fake's observer drifts at +0.1 m/s in x and -0.2 m/s in y (1 cm truth steps)
        assert ovt["x"]["drift_m_s"] == pytest.approx(0.1, abs=0.005)
        assert ovt["y"]["drift_m_s"] == pytest.approx(-0.2, abs=0.005)
        # message intervals requested: EULERFL_CONTROL at the log rate
        assert ap.intervals[mav.MAVLINK_MSG_ID_EULERFL_CONTROL] == pytest.approx(10_000.0)
        # the tlog holds both directions and the truth link
        links = {(r.link, r.msg.get_srcComponent()) for r in read_tlog(tl)}
        assert (LINK_API, 190) in links and (LINK_API, 1) in links and (LINK_TRUTH, 25) in links
        sent = [r for r in read_tlog(tl) if r.msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
                and not r.msg.type_mask & mav.POSITION_TARGET_TYPEMASK_VX_IGNORE]
        assert len({r.msg.time_boot_ms for r in sent}) == 101
        assert len(sent) == 101 + out.timing["fence_setpoints"] * out.timing["fence_tries"]
        # `report` rebuilds the same flight log from the tlog alone
        col = collect_tlog(tl)
        assert col.flight_window() == pytest.approx((out.t0_s, 2.0))
        log2 = col.to_flightlog(*col.flight_window())  # type: ignore[misc]
        assert log2.n == log.n
        for name in ("t", "p_true_ned", "ref_p_ned", "p_obs_ned", "wind_true_frd", "ypr_est"):
            assert np.array_equal(log2[name], log[name], equal_nan=True), name
    finally:
        ap.stop()


def _trajectory_stamps_ms(msgs: list[Any]) -> list[int]:
    return [m.time_boot_ms for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
            and not m.type_mask & mav.POSITION_TARGET_TYPEMASK_VX_IGNORE]


@pytest.mark.parametrize("lost", ["setpoints", "ack"])
def test_fly_resends_the_first_setpoints_with_the_fence_until_answered_before_t0(
        instance: int, lost: str) -> None:
    """A lossy link: the first trajectory setpoints lost twice (the upload and the fence's
    first datagram), or the fence's first ACK lost. The setpoints travel with the fence's
    command in one datagram, resent until an ACK comes, within the first half of the margin:
    the vehicle has them before t0 and the fence proves it (no late start). (Before, the
    setpoints were sent once and the fence alone retried, 0.5 s later: a lost setpoint
    datagram went unseen, a lost ACK reported a late start.)"""
    seen: dict[str, int] = {"t0_ms": -1, "dropped": 0, "together": 0}

    def drop_datagram(msgs: list[Any]) -> bool:
        stamps = _trajectory_stamps_ms(msgs)
        if not stamps:
            return False
        if seen["t0_ms"] < 0:
            seen["t0_ms"] = min(stamps)  # the first trajectory setpoint: t0
        if seen["t0_ms"] in stamps and msgs[-1].get_type() == "COMMAND_LONG":
            seen["together"] += 1  # the fence: its command after the setpoints it proves
        if lost != "setpoints":
            return False
        if seen["t0_ms"] in stamps and seen["dropped"] < 2:
            seen["dropped"] += 1
            return True
        return False

    def drop_ack(fake: FakeAutopilot, command: int) -> bool:
        if (lost != "ack" or command != mav.MAV_CMD_REQUEST_MESSAGE
                or not fake.trajectory_setpoints or seen["dropped"]):
            return False
        seen["dropped"] += 1
        return True

    ap = FakeAutopilot(instance, drop_datagram=drop_datagram, drop_ack=drop_ack)
    ap.start()
    try:
        with GcsClient(instance) as c:
            out = fly(c, _spec(1.0), FlyOptions(lead_s=0.5, min_margin_s=0.5,
                                                land_timeout_s=5.0))
        assert seen["dropped"] == (2 if lost == "setpoints" else 1)
        assert out.late_start_s == 0.0 and out.landed and not out.warnings, out.warnings
        assert out.timing["fence_tries"] >= 2 and seen["together"] == out.timing["fence_tries"]
        assert (mav.MAV_CMD_REQUEST_MESSAGE, 1) in ap.commands  # the second try, answered
        stamps = sorted({s[0] for s in ap.trajectory_setpoints})
        t0_us = round(out.t0_s * 1e6)
        first = [t0_us + 20_000 * k for k in range(int(out.timing["fence_setpoints"]))]
        assert stamps[:len(first)] == first  # t0 and the first ones after it arrived
    finally:
        ap.stop()


@pytest.mark.parametrize("signed", [False, True])
def test_fence_is_one_datagram_with_its_command_last(signed: bool) -> None:
    """The fence's setpoints and command fit one datagram as ``send_frames`` packs them,
    signed or not (a signature adds 13 bytes to every frame)."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind((ports.LOCALHOST, 0))
    sink.settimeout(5.0)
    signing = Signing(bytes(range(1, 33)), time.time) if signed else None
    with GcsClient(0, truth=False, api_port=0, autopilot_addr=sink.getsockname(),
                   signing=signing) as c:
        flight = _Flight(c, _spec(1.0), FlyOptions())
        flight.setpoints.t0_ms = 1000
        frames = flight._fence_frames()
        c.send_frames([*frames, flight._fence_command(0)])
        data = sink.recv(65535)
        sink.setblocking(False)
        with pytest.raises(BlockingIOError):
            sink.recv(65535)  # nothing in a second datagram
    msgs = MavCodec(1, 1).parse(data)
    assert [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED"] * len(frames) + [
        "COMMAND_LONG"]
    assert [m.time_boot_ms for m in msgs[:-1]] == [1000 + 20 * k for k in range(len(frames))]
    assert len(frames) == (17 if signed else 20)
    sink.close()


def test_fly_offboard_denied_is_a_flight_error(instance: int) -> None:
    ap = FakeAutopilot(instance, deny_offboard=True)
    ap.start()
    try:
        with GcsClient(instance) as c, pytest.raises(FlightError, match="offboard.*DENIED"):
            fly(c, _spec(1.0), FlyOptions(min_margin_s=0.5, land_timeout_s=1.0))
    finally:
        ap.stop()


def test_speed_meter_starts_at_the_first_clock_value_seen() -> None:
    """The clock before the first value seen is unknown, not 0: a pair at 6000 s is not 6000
    s flown in one window (issue 10, defect 4)."""
    st = VehicleState()
    meter = SpeedMeter(st, window_s=0.2)
    assert meter.update() == 1.0  # nothing seen: the floor
    st.vehicle_time_s, st.vehicle_time_wall_s = 6000.0, 100.0
    assert meter.update() == 1.0  # the first value starts the meter
    st.vehicle_time_s, st.vehicle_time_wall_s = 6002.5, 100.25
    assert meter.update() == pytest.approx(10.0)  # 2.5 sim s in 0.25 wall s
    st.vehicle_time_s, st.vehicle_time_wall_s = 1e9, 100.5
    assert meter.update() == MAX_SPEED  # not believed beyond any pair's speed


def test_fly_a_pair_that_ran_before_the_ground_station(instance: int) -> None:
    """Issue 10, defect 4: the pair had run for a while (its clock at 600 s) before ``fly``:
    the speed, the setpoint lead and the frames encoded stay those of a 10x pair."""
    ap = FakeAutopilot(instance, start_s=600.0)
    ap.start()
    try:
        with GcsClient(instance) as c:
            out = fly(c, _spec(1.0), FlyOptions(lead_s=0.5, min_margin_s=0.5,
                                                land_timeout_s=5.0))
        assert out.timing["speed_peak"] < 100.0  # the fake runs 10x real time at most
        assert out.timing["lead_s"] <= MAX_LEAD_S
        assert out.late_start_s == 0.0 and out.landed and not out.offboard_lost
        assert out.setpoints_sent == 51
        assert out.t0_s > 600.0
    finally:
        ap.stop()


@pytest.mark.parametrize("t0_ms", [300, 4700, 1000])
def test_setpoint_stream_sends_the_last_setpoint_on_a_short_lead(instance: int,
                                                                 t0_ms: int) -> None:
    """With a lead shorter than the flight (a loaded pair at ~1x), the trajectory's last
    setpoint was decided on (t0 + duration) - t0, which is 4.999... s for t0 = 4.7 s: it was
    never sent and the end-point hold never began (found by ``make test-loaded``)."""
    sent: list[bytes] = []
    with GcsClient(instance, truth=False) as c:
        c.send_frames = sent.extend  # type: ignore[method-assign]
        spec = replace(FlightSpec(), duration_s=5.0, trajectory="hover")
        stream = SetpointStream(c, spec, TelemetryCollector(), lambda: 0.5)
        stream.start_hold((0.0, 0.0, -1.0), 0.0)
        stream.start_trajectory(t0_ms)
        codec = MavCodec(255, 190)
        for k in range(120):  # the clock runs to past the end, 50 ms a pass
            c.state.vehicle_time_s = t0_ms * 1e-3 + 0.05 * k
            stream.pump_flight()
        stamps = {m.time_boot_ms for f in sent for m in codec.parse(f)
                  if not m.type_mask & mav.POSITION_TARGET_TYPEMASK_VX_IGNORE}
        holds = {m.time_boot_ms for f in sent for m in codec.parse(f)
                 if m.type_mask & mav.POSITION_TARGET_TYPEMASK_VX_IGNORE}
    assert stamps == {t0_ms + 20 * k for k in range(251)}  # the last one too
    assert stream.k == 251
    assert max(holds) > t0_ms + 5000  # the end-point hold followed


def test_forged_future_truth_is_dropped_and_counted(instance: int, fake: FakeAutopilot) -> None:
    """Issue 10, defect 4: truth datagrams with a future time_usec from anyone must not move
    the ground station's view of the clock (its lead, its pumps). Sent from the simulator's
    own address (the truth link's lock: from any other they are dropped before their clock
    is read, ``tests/test_truth_lock.py``)."""
    with GcsClient(instance) as c:
        assert c.wait_until(lambda: c.state.vehicle_time_s > 0.1, 5.0)
        codec = MavCodec(1, 25)
        frame = codec.hil_state_quaternion(10**13, np.array([1.0, 0, 0, 0]), np.zeros(3),
                                           np.zeros(3), np.zeros(3), np.zeros(3))
        for _ in range(3):
            fake.sock.sendto(frame, (ports.LOCALHOST, ports.truth_port(instance)))
        c.wait_until(lambda: False, 0.3)
        assert c.state.vehicle_time_s < 1000.0
        assert c.state.truth_time_s < 1000.0
        assert c.times_rejected == 3


@pytest.mark.parametrize("drop_lists,drop_every", [(1, 0), (2, 5)])
def test_param_list_resends_until_complete(instance: int, drop_lists: int,
                                           drop_every: int) -> None:
    """Issue 10: PARAM_REQUEST_LIST lost (and every 5th PARAM_VALUE): the client resends it,
    then fetches the missing indices with PARAM_REQUEST_READ."""
    ap = FakeAutopilot(instance, drop_param_lists=drop_lists, drop_param_every=drop_every)
    ap.start()
    try:
        with GcsClient(instance, truth=False) as c:
            c.wait_heartbeat(3.0)
            values = c.param_list(timeout_s=10.0)
        assert list(values) == [s.name for s in ap.params.specs]
    finally:
        ap.stop()


def _fly_cli(instance: int, out: Path, *extra: str) -> int:
    return cli.main(["fly", "--instance", str(instance), "--duration", "2", "--rate", "100",
                     "--log-rate", "100", "--setpoint-lead", "0.5", "--margin", "0.5",
                     "--land-timeout", "5", "--no-figures", "--out", str(out), *extra])


@pytest.mark.parametrize("drop", [None, (0.3, 0.6)])
def test_fly_that_lost_rows_says_so_and_exits_1(instance: int, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str],
                                                drop: tuple[float, float] | None) -> None:
    """Issue 10: rows lost (telemetry dropped, a ground station stopped) make ``gcs fly``
    say so and exit 1; a whole record exits 0. summary.json lists only what fly applied."""
    ap = FakeAutopilot(instance, drop_control=drop)
    ap.start()
    try:
        code = _fly_cli(instance, tmp_path)
    finally:
        ap.stop()
    assert code == (0 if drop is None else 1)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["rows_expected"] == 201
    assert set(summary["spec"]) == set(FLOWN_FIELDS)
    if drop is None:
        assert summary["problems"] == [] and summary["rows"] == 201
    else:
        assert summary["rows"] < 201
        assert any("rows lost" in p for p in summary["problems"])
        assert "rows lost" in capsys.readouterr().err


def test_fly_refuses_options_it_cannot_apply(instance: int,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 10/12: the running processes set the wind, model and sensors: ``fly`` refuses
    those options instead of recording them as flown."""
    for option, value in (("--wind-moment", "0.1,0,0"), ("--model-scale", "0.8"),
                          ("--sensors", "ideal")):
        with pytest.raises(SystemExit) as exc:
            cli.main(["fly", "--instance", str(instance), option, value])
        assert exc.value.code == 2
        assert option in capsys.readouterr().err


# ---------------------------------------------------------------- resampling (pure)


def test_interp_linear_and_outside_is_nan() -> None:
    ts = np.array([0.0, 1.0, 2.0])
    v = np.array([[0.0, 10.0], [1.0, 20.0], [4.0, 30.0]])
    out = interp_linear(np.array([0.5, 1.5, 2.04, 3.0]), ts, v)
    assert out[0] == pytest.approx([0.5, 15.0])
    assert out[1] == pytest.approx([2.5, 25.0])
    assert out[2] == pytest.approx([4.0, 30.0])  # within the 50 ms slack: held
    assert np.all(np.isnan(out[3]))


def test_interp_angles_short_way_across_pi() -> None:
    ts = np.array([0.0, 1.0])
    a = np.array([[math.pi - 0.1], [-math.pi + 0.1]])
    out = interp_angles(np.array([0.5]), ts, a)
    assert abs(abs(out[0, 0]) - math.pi) < 1e-12  # through +-pi, not through 0


def test_interp_previous_holds() -> None:
    ts = np.array([0.0, 1.0])
    v = np.array([[1.0], [2.0]])
    assert interp_previous(np.array([-1.0, 0.0, 0.99, 1.0, 5.0]), ts, v)[:, 0].tolist() == [
        1.0, 1.0, 1.0, 2.0, 2.0]


def test_collector_resamples_truth_onto_control_stamps() -> None:
    """Truth at 100 Hz offset by 5 ms from the control stamps: linear interpolation in sim
    time recovers a linear motion exactly; repeated control stamps count once."""
    ap = MavCodec(1, 1)
    sim = MavCodec(1, 25)
    col = TelemetryCollector()
    for k in range(0, 300):
        t_us = 5_000 + k * 10_000
        z = -1.0 - 1.0 * t_us * 1e-6  # climbing 1 m/s; alt travels in mm
        m = sim.parse(sim.hil_state_quaternion(t_us, [1, 0, 0, 0], [0, 0, 0], [0, 0, z],
                                               [0, 0, -1.0], [0, 0, 0]))[0]
        col.add(m, LINK_TRUTH)
    for k in range(0, 290):
        t_us = 10_000 * k
        m = ap.parse(ap.encode(ap.mav.eulerfl_control_encode(
            t_us, [0, 0, -1], 0.0, [0, 0, 0], [0, 0, 0], [1, 2, 3, 4], [0, 0, -1])))[0]
        col.add(m, LINK_API)
        if k == 100:
            col.add(m, LINK_API)  # a duplicate
    log = col.to_flightlog(0.5, 2.0)
    assert log.n == 201
    assert log["t"][0] == pytest.approx(0.0)
    z = log["p_true_ned"][:, 2]
    assert np.allclose(z, -1.0 - (log["t"] + 0.5), atol=5.1e-4)  # mm on the wire
    assert np.allclose(log["v_true_ned"][:, 2], -1.0)
    assert np.all(np.isnan(log["ypr_est"]))  # no ATTITUDE stream: NaN, not zeros
    assert log["u"][0].tolist() == [1.0, 2.0, 3.0, 4.0]


def test_collector_prefers_odometry_floats_over_quantized_hil_state() -> None:
    sim = MavCodec(1, 25)
    col = TelemetryCollector()
    ap = MavCodec(1, 1)
    for k in range(3):
        t_us = k * 10_000
        x = 1e-4 * k  # 0.1 mm steps: invisible in degE7 latitude (1.1 cm)
        col.add(sim.parse(sim.hil_state_quaternion(t_us, [1, 0, 0, 0], [0, 0, 0], [x, 0, -1],
                                                   [0, 0, 0], [0, 0, 0]))[0], LINK_TRUTH)
        col.add(sim.parse(sim.encode(sim.mav.odometry_encode(
            t_us, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_NED, x, 0.0, -1.0,
            [1, 0, 0, 0], 0.01, 0, 0, 0, 0, 0, [math.nan] * 21, [math.nan] * 21)))[0],
            LINK_TRUTH)
        col.add(ap.parse(ap.encode(ap.mav.eulerfl_control_encode(
            t_us, [0, 0, -1], 0.0, [0, 0, 0], [0, 0, 0], [1, 2, 3, 4], [0, 0, -1])))[0],
            LINK_API)
    log = col.to_flightlog(0.0, 0.02)
    assert log["p_true_ned"][:, 0] == pytest.approx([0.0, 1e-4, 2e-4], abs=1e-9)
    assert log["v_true_ned"][:, 0] == pytest.approx([0.01] * 3)
    col.odometry = RowLog(11)
    assert np.all(_table_x(col) == 0.0)  # the quantized stream alone cannot see the motion


def _table_x(col: TelemetryCollector) -> np.ndarray:
    return col.to_flightlog(0.0, 0.02)["p_true_ned"][:, 0]


def test_collector_fills_rotor_commands_from_actuator_output_status() -> None:
    """Rotor commands are a zero-order hold: the sample at or before each control stamp."""
    ap = MavCodec(1, 1)
    col = TelemetryCollector()
    for k in range(5):
        t_us = 4_000 * k
        col.add(ap.parse(ap.encode(ap.mav.eulerfl_control_encode(
            t_us, [0, 0, -1], 0.0, [0, 0, 0], [0, 0, 0], [1, 2, 3, 4], [0, 0, -1])))[0],
            LINK_API)
        if k % 2 == 0:  # every other tick
            act = [0.1 * k, 0.2, 0.3, 0.4] + [0.0] * 28
            col.add(ap.parse(ap.encode(ap.mav.actuator_output_status_encode(t_us, 15, act)))[0],
                    LINK_API)
    rot = col.to_flightlog(0.0, 0.016)["rotor_cmd"]
    assert rot[:, 0] == pytest.approx([0.0, 0.0, 0.2, 0.2, 0.4])
    assert rot[:, 3] == pytest.approx([0.4] * 5)


def test_row_log_spills_to_disk_and_reads_back_every_row() -> None:
    """Issue 10: a flight of hours must not keep every message in RAM: past its chunk the
    rows wait in a temporary file, and come back whole and in order."""
    rows = RowLog(3, chunk_rows=4)
    assert not rows and len(rows) == 0 and rows.table().shape == (0, 3)
    for i in range(10):
        rows.append((float(i), 2.0 * i, -1.5 * i))
        assert len(rows._buf) < 4 * 3  # never more than a chunk in memory
    assert len(rows) == 10 and rows.last() == (9.0, 18.0, -13.5)
    tab = rows.table()
    assert np.array_equal(tab, [[i, 2.0 * i, -1.5 * i] for i in range(10)])
    rows.append((10.0, 20.0, -15.0))  # appending after a read goes on at the end
    assert np.array_equal(rows.table()[-2:, 0], [9.0, 10.0])
    with pytest.raises(ValueError, match="2 values, this log has 3"):
        rows.append((1.0, 2.0))
    rows.close()


def test_collector_of_a_long_flight_holds_a_chunk_per_stream() -> None:
    """Rows beyond a chunk are on disk, and resample to the same log as rows kept in RAM."""
    codec = MavCodec(1, 1)
    tcodec = MavCodec(1, 25)
    msgs = []
    for k in range(3000):
        t_us = k * 10_000
        msgs.append((codec.parse(codec.encode(codec.mav.eulerfl_control_encode(
            t_us, [0.01 * k, 0.0, -1.0], 0.0, [0.0] * 3, [0.0] * 3, [19.6, 0, 0, 0],
            [0.0] * 3)))[0], LINK_API))
        msgs.append((tcodec.parse(tcodec.hil_state_quaternion(
            t_us, np.array([1.0, 0, 0, 0]), np.zeros(3), np.array([0.01 * k, 0.0, -1.0]),
            np.zeros(3), np.zeros(3)))[0], LINK_TRUTH))
    small, big = TelemetryCollector(), TelemetryCollector()
    for name in ("control", "truth_wire"):
        setattr(small, name, RowLog(getattr(big, name).width, chunk_rows=100))
    for m, link in msgs:
        small.add(m, link)
        big.add(m, link)
    assert len(small.control._buf) < 100 * 17 and small.control._rows_on_disk >= 2900
    a, b = small.to_flightlog(1.0, 20.0), big.to_flightlog(1.0, 20.0)
    assert a.n == b.n == 2001
    for name in ("t", "ref_p_ned", "p_true_ned"):
        assert np.array_equal(a[name], b[name], equal_nan=True)
    small.close()

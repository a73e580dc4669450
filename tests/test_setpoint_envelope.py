"""Setpoints beyond the envelope (EFL_SP_MAX_*) are refused with a reason and change nothing;
telemetry never raises on a float beyond float32; a handler exception is caught and reported.

Regression for the hostile-input probe (issue 10, defect 1): a SET_POSITION_TARGET_LOCAL_NED
with x = 3e38 was accepted and its EULERFL_CONTROL telemetry raised OverflowError, ending the
process; x = 1e9 was accepted and flown.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from procs import Gcs
from pymavlink.dialects.v20 import common as mav

from autopilot.gcs_link import GcsLink
from autopilot.offboard import (
    IGNORE_AX,
    IGNORE_AY,
    IGNORE_AZ,
    IGNORE_VX,
    IGNORE_VY,
    IGNORE_VZ,
    IGNORE_YAW_RATE,
    SetpointEnvelope,
    SetpointQueue,
    attitude_refusal,
    local_ned_refusal,
)
from autopilot.params import REAL32
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols import px4_modes
from protocols.dialect import eulerfl
from protocols.mavlink import HilSensor, HilStateQuaternion
from protocols.vehicle import load_vehicle

SRC = ("gcs", 14550)
NO_ACC = IGNORE_AX | IGNORE_AY | IGNORE_AZ
POS = IGNORE_VX | IGNORE_VY | IGNORE_VZ | IGNORE_YAW_RATE | NO_ACC
ENV = SetpointEnvelope()


def refusal(p: tuple[float, float, float], v: tuple[float, float, float] = (0, 0, 0),
            mask: int = POS, yaw: float = 0.0, yaw_rate: float = 0.0,
            a: tuple[float, float, float] = (0, 0, 0)) -> str:
    return local_ned_refusal(ENV, 1, mask, 0, p, v, a, yaw, yaw_rate)[0]


@pytest.mark.parametrize(("p", "kind"), [
    ((1e9, 0, -1), "EFL_SP_MAX_HOR"),
    ((3e38, 0, -1), "EFL_SP_MAX_HOR"),
    ((800, 800, -1), "EFL_SP_MAX_HOR"),  # 1131 m from home, each axis within 1000
    ((0, 0, -1001), "EFL_SP_MAX_UP"),
    ((0, 0, 10.5), "EFL_SP_MAX_DOWN"),
    ((math.inf, 0, 0), "not finite"),
])
def test_position_beyond_the_envelope_is_refused_by_its_rule(
        p: tuple[float, float, float], kind: str) -> None:
    assert refusal(p) == kind


def test_inside_the_envelope_and_ignored_fields_are_accepted() -> None:
    assert refusal((999.0, 0.0, -999.0)) == ""
    assert refusal((0, 0, 10.0)) == ""
    # ignored components are not checked (MAVSDK sends NaN there)
    assert refusal((3e38, 3e38, -1), mask=POS | 1 | 2) == ""
    assert refusal((0, 0, -1), v=(1e9, 0, 0)) == ""  # velocity ignored by POS


def test_velocity_acceleration_yaw_and_rate_limits() -> None:
    vel = NO_ACC | IGNORE_YAW_RATE
    assert refusal((0, 0, -1), v=(15, 15, 0), mask=vel) == "EFL_SP_MAX_VEL"  # |v| 21.2 m/s
    assert refusal((0, 0, -1), v=(10, 10, 0), mask=vel) == ""
    assert refusal((0, 0, -1), a=(0, 0, 60), mask=POS & ~IGNORE_AZ) == "EFL_SP_MAX_ACC"
    assert refusal((0, 0, -1), a=(0, 0, math.nan), mask=POS & ~IGNORE_AZ) == "not finite"
    assert refusal((0, 0, -1), yaw=30.0) == "yaw"
    assert refusal((0, 0, -1), yaw_rate=11.0, mask=POS & ~IGNORE_YAW_RATE) == "EFL_SP_MAX_YAWR"


def test_attitude_tilt_thrust_and_norm() -> None:
    level = (1.0, 0.0, 0.0, 0.0)
    assert attitude_refusal(ENV, 0, 0, level, 0.5) == ("", "")
    t = 1.3  # roll of 1.3 rad > EFL_SP_MAX_TILT 1.2
    assert attitude_refusal(ENV, 0, 0, (math.cos(t / 2), math.sin(t / 2), 0, 0),
                            0.5)[0] == "EFL_SP_MAX_TILT"
    t = 1.1
    assert attitude_refusal(ENV, 0, 0, (math.cos(t / 2), 0, math.sin(t / 2), 0),
                            0.5)[0] == ""
    yaw = (math.cos(1.5), 0.0, 0.0, math.sin(1.5))  # a pure yaw has no tilt
    assert attitude_refusal(ENV, 0, 0, yaw, 0.5)[0] == ""
    assert attitude_refusal(ENV, 0, 0, level, 1.01)[0] == "thrust"
    assert attitude_refusal(ENV, 0, 0, (3e38, 0, 0, 0), 0.5)[0] == "quaternion"


def _queue_bytes(q: SetpointQueue) -> bytes:
    """The queue's whole state: its record, stamps and rows."""
    return q.state.tobytes() + q.stamps.tobytes() + q.rows.tobytes()


def test_queue_refusal_changes_nothing_and_is_counted() -> None:
    q = SetpointQueue()
    assert q.submit_local_ned(0, 0, 1, POS, (1.0, 2.0, -3.0), (0, 0, 0), 0.0, 0.0)
    before = _queue_bytes(q)
    assert not q.submit_local_ned(0, 0, 1, POS, (1e9, 0.0, -3.0), (0, 0, 0), 0.0, 0.0)
    assert not q.submit_local_ned(0, 5, 1, POS, (1e9, 0.0, -3.0), (0, 0, 0), 0.0, 0.0)
    assert _queue_bytes(q) == before and q.queued == 0 and q.accepted == 1
    assert q.rejected == 2 and q.refusals == {"EFL_SP_MAX_HOR": 2}
    assert "EFL_SP_MAX_HOR" in q.last_refusal


# --- through the ground link ----------------------------------------------------------------




def _frames(core: AutopilotCore, link: GcsLink, n: int, gcs: Gcs) -> list[Any]:
    z = np.zeros(3)
    msgs: list[Any] = []
    for _ in range(n):
        t = core.t_us + 4000 if core.t_us >= 0 else 0
        core.on_truth(HilStateQuaternion(t, np.array([1.0, 0, 0, 0]), z, z, z, z))
        core.on_sensor(HilSensor(t, np.array([0, 0, -9.81]), z, z, 95000.0, 488.0, 15.0,
                                 0x1FFF))
        msgs += gcs.parse(link.poll())
    return msgs


def _setpoint(g: Gcs, x: float) -> bytes:
    return g.enc(mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, POS, x, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0))


def _flying_offboard() -> tuple[AutopilotCore, GcsLink, Gcs]:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
    link, g = GcsLink(core), Gcs()
    _frames(core, link, 10, g)
    cmd = mav.MAVLink_command_long_message
    link.handle(g.enc(cmd(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)), SRC)
    link.handle(_setpoint(g, 0.5), SRC)
    link.handle(g.enc(cmd(1, 1, mav.MAV_CMD_DO_SET_MODE, 0,
                          float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                          float(px4_modes.MainMode.OFFBOARD), 0, 0, 0, 0, 0)), SRC)
    _frames(core, link, 50, g)
    assert core.queue.active is not None and core.queue.active.p_ned[0] == 0.5
    return core, link, g


@pytest.mark.parametrize("x", [3e38, 1e9])
def test_far_setpoint_refused_with_statustext_and_flight_unchanged(x: float) -> None:
    core, link, g = _flying_offboard()
    before = _queue_bytes(core.queue)
    assert link.handle(_setpoint(g, x), SRC) == []
    assert _queue_bytes(core.queue) == before
    assert core.queue.refusals == {"EFL_SP_MAX_HOR": 1}
    msgs = _frames(core, link, 300, g)  # every stream, EULERFL_CONTROL included, encodes
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("SP refused (1): ") and "EFL_SP_MAX_HOR" in t for t in texts)
    active = core.queue.active
    assert active is not None and active.p_ned[0] == 0.5 and link.errors == 0
    assert any(m.get_type() == "EULERFL_CONTROL" for m in msgs)


def test_refusal_statustexts_are_rate_limited_but_all_counted() -> None:
    core, link, g = _flying_offboard()
    for _ in range(500):
        link.handle(_setpoint(g, 1e9), SRC)
    msgs = _frames(core, link, 10, g)  # 40 ms of the autopilot's clock
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT" and "SP refused" in m.text]
    assert len(texts) == 1 and core.queue.rejected == 500


def test_envelope_follows_its_parameters() -> None:
    core, link, g = _flying_offboard()
    link.handle(g.enc(mav.MAVLink_param_set_message(1, 1, b"EFL_SP_MAX_HOR", 5.0, REAL32)), SRC)
    link.commit_params()
    link.handle(_setpoint(g, 6.0), SRC)
    assert core.queue.refusals == {"EFL_SP_MAX_HOR": 1}
    link.handle(_setpoint(g, 4.0), SRC)
    assert core.queue.active is not None and core.queue.active.p_ned[0] == 4.0


def test_telemetry_carries_inf_instead_of_raising() -> None:
    """The telemetry encoders on a reference beyond float32 (whatever put it there)."""
    core, link, g = _flying_offboard()
    ctrl = core.flight.controller
    tel = ctrl.kernel_arrays()[4]  # the controller's telemetry array, which the views show
    ref = ctrl.telemetry_views()["ref_p_ned"]
    i, stride = (ref.ctypes.data - tel.ctypes.data) // 8, ref.strides[0] // 8
    tel[i], tel[i + stride] = 1e39, -1e39
    assert ref[0] == 1e39 and ref[1] == -1e39
    for msg_id in (eulerfl.MAVLINK_MSG_ID_EULERFL_CONTROL,
                   mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED):
        b = link.telemetry.message(msg_id)
        assert b is not None
        m = g.rx.parse(b)[0]
        x = m.ref_p_ned if hasattr(m, "ref_p_ned") else [m.x, m.y]
        assert x[0] == math.inf and x[1] == -math.inf


def test_handler_exception_is_caught_counted_and_reported() -> None:
    core, link, g = _flying_offboard()

    def boom(*a: Any, **k: Any) -> bool:
        raise RuntimeError("injected")

    core.queue.submit_local_ned = boom  # type: ignore[method-assign]
    out = link.handle(_setpoint(g, 1.0) + _setpoint(g, 2.0), SRC)
    assert out == [] and link.errors == 2 and "injected" in link.last_error
    texts = [m.text for m in _frames(core, link, 2, g) if m.get_type() == "STATUSTEXT"]
    assert any("SET_POSITION_TARGET_LOCAL_NED" in t or "error" in t for t in texts)

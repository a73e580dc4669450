"""The truth link's messages (``simulator.frame``'s truth step: ``reframe_kernel``,
``odometry_truth_encode_kernel``, ``wind_moment_estimate_encode_kernel``): byte for byte what
the codec's and pymavlink's encoders give for the plant's state, with the truth link's own
sequence numbers (wrapping past 255)."""

from __future__ import annotations

import math

import numpy as np

from protocols.dialect import eulerfl as dialect
from protocols.mavlink import (
    WIRE_BAD,
    MavCodec,
    odometry_truth_encode_kernel,
    reframe_kernel,
)
from protocols.vehicle import load_vehicle
from simulator.core import COMPONENT_ID, SYSTEM_ID, SimulatorCore
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig

_NAN21 = [math.nan] * 21


def _reference(core: SimulatorCore, ref: MavCodec, wind: bool) -> bytes:
    """HIL_STATE_QUATERNION + ODOMETRY [+ WIND_MOMENT_ESTIMATE] of the plant's state, encoded
    by the codec (pymavlink's packing for ODOMETRY)."""
    t = core.time_usec
    x = core.plant.state.tolist()
    ned = dialect.MAV_FRAME_LOCAL_NED
    out = ref.hil_state_quaternion(t, x[6:10], x[10:13], x[0:3], x[3:6],
                                   core.plant.specific_force_frd.tolist(), core.home)
    out += ref.pack(dialect.MAVLink_odometry_message, t, ned, ned, x[0], x[1], x[2], x[6:10],
                    x[3], x[4], x[5], x[10], x[11], x[12], _NAN21, _NAN21, 0,
                    dialect.MAV_ESTIMATOR_TYPE_UNKNOWN, 100)
    if wind:
        out += ref.wind_moment_estimate(t, [math.nan] * 3, [0.01, -0.02, 0.03])
    return out


def test_truth_messages_are_the_reference_encoders_byte_for_byte() -> None:
    """300 frames of a flight with changing commands at a truth rate of every frame (the
    sequence numbers wrap at 256): each frame's truth messages after the events at t = 0 are
    the reference encoding of the plant's state at that frame."""
    core = SimulatorCore(load_vehicle("paper"),
                         PlantConfig(ground=False, disturbance_moment_frd_nm=(0.01, -0.02, 0.03)),
                         SensorConfig(), rng=np.random.default_rng(3), truth_rate_hz=1e6,
                         hold_until_armed=False)
    ref = MavCodec(SYSTEM_ID, COMPONENT_ID)
    apc = MavCodec(1, 1)
    seqs: set[int] = set()
    for k in range(300):
        core.datagram()
        msgs = core.truth_messages(core.time_usec)
        if k == 0:
            ref.mav.seq = msgs[-1][4]  # after the STATUSTEXTs at t = 0
        assert msgs[-1] == _reference(core, ref, wind=k % 250 == 0), k
        seqs.add(msgs[-1][4])
        ctl = [0.4 + 0.1 * math.sin(0.1 * k + j) for j in range(4)] + [0.0] * 12
        reply = apc.hil_actuator_controls(core.time_usec, ctl, 129, 1)
        core.rx_buffer[:len(reply)] = reply
        assert core.lockstep_reply(len(reply)) == 1
    assert min(seqs) < 2 and max(seqs) > 253  # wrapped
    assert core.plant.state[2] != 0.0  # it moved


def test_reframe_of_any_hsq_is_the_codecs() -> None:
    src_codec, truth = MavCodec(7, 9), MavCodec(1, 25)
    truth.mav.seq = 254
    for i in range(4):
        frame = src_codec.hil_state_quaternion(123 + i, [1.0, 0.0, 0.0, 0.0], [0.1 * i, 0, 0],
                                               [0.0, 0.0, -1.0 * i], [0.0, 0.0, 0.0],
                                               [0.0, 0.0, -9.8])
        b = np.zeros(200, np.uint8)
        src = np.frombuffer(frame, np.uint8).copy()
        seq = truth.mav.seq
        n = reframe_kernel(b, 5, src, 0, seq, 1, 25)
        assert b[5:5 + n].tobytes() == truth.reframe(frame)
    hb = np.frombuffer(src_codec.heartbeat(), np.uint8).copy()
    assert reframe_kernel(np.zeros(200, np.uint8), 0, hb, 0, 0, 1, 25) == WIRE_BAD


def test_odometry_out_of_float32_range_is_wire_bad() -> None:
    x = np.zeros(17)
    x[6] = 1.0
    b = np.zeros(300, np.uint8)
    assert odometry_truth_encode_kernel(b, 0, 0, 1, 25, 0, x) > 0
    x[4] = 1e300
    assert odometry_truth_encode_kernel(b, 0, 0, 1, 25, 0, x) == WIRE_BAD
    assert odometry_truth_encode_kernel(b, 0, 0, 1, 25, -1, np.zeros(17)) == WIRE_BAD

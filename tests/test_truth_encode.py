"""The truth link's per-frame pair in numba (``protocols.mavlink.reframe_kernel``,
``odometry_truth_encode_kernel``): byte for byte what the Python encoders give
(``MavCodec.reframe`` of the frame's HIL_STATE_QUATERNION, ``SimulatorCore._odometry``), with
the truth codec's sequence numbers (wrapping past 255)."""

from __future__ import annotations

import math

import numpy as np

from protocols.mavlink import (
    MSG_ID_HIL_STATE_QUATERNION,
    MSG_ID_ODOMETRY,
    WIRE_BAD,
    MavCodec,
    odometry_truth_encode_kernel,
    reframe_kernel,
)
from protocols.vehicle import load_vehicle
from simulator.core import _I_ARMED, SYSTEM_ID, TX_BYTES, SimulatorCore
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig


def _kernel_pair(core: SimulatorCore, seq: int) -> bytes:
    u8 = core.kernel_arrays()[0]
    out = np.zeros(TX_BYTES, np.uint8)
    n1 = reframe_kernel(out, 0, u8, 0, seq, SYSTEM_ID, core.truth_codec.component_id)
    assert n1 > 0
    x = core.kernel_arrays()[1]
    n2 = odometry_truth_encode_kernel(out, n1, (seq + 1) & 0xFF, SYSTEM_ID,
                                      core.truth_codec.component_id, core.time_usec, x)
    assert n2 > 0
    return out[:n1 + n2].tobytes()


def test_truth_pair_is_the_python_encoders_byte_for_byte() -> None:
    """300 frames of a flight with changing commands (the truth codec's sequence numbers wrap
    at 256): the kernels' pair equals ``truth_messages``' HIL_STATE_QUATERNION + ODOMETRY."""
    core = SimulatorCore(load_vehicle("paper"), PlantConfig(ground=False), SensorConfig(),
                         rng=np.random.default_rng(3), truth_rate_hz=1e6,
                         hold_until_armed=False)
    core.truth_codec.mav.seq = 200
    seqs: set[int] = set()
    for k in range(300):
        core.datagram()
        msgs = core.truth_messages(core.time_usec)
        ids = [m[7] | (m[8] << 8) | (m[9] << 16) for m in msgs]
        i = ids.index(MSG_ID_HIL_STATE_QUATERNION)  # after the events at t = 0; the 1 Hz wind
        assert ids[i + 1] == MSG_ID_ODOMETRY  # after the pair
        pair = msgs[i] + msgs[i + 1]
        assert _kernel_pair(core, msgs[i][4]) == pair, k
        seqs.add(msgs[i][4])
        core._cmd[:] = [0.4 + 0.1 * math.sin(0.1 * k + j) for j in range(4)]
        core._ist[_I_ARMED] = 1
        core.advance()
    assert {s & 1 for s in seqs} == {0, 1} and min(seqs) < 2 and max(seqs) > 253  # wrapped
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

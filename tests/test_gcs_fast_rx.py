"""The ground station's fast receive path gives what pymavlink's decode gives, field by field."""

from __future__ import annotations

import math

from gcs.client import _GCS_RX_TABLE, fast_parse
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec


def _frames(codec: MavCodec) -> list[bytes]:
    m = codec.mav
    return [
        codec.pack(mav.MAVLink_eulerfl_control_message, 123_456_789, [0.1, -0.2, -1.5], 1.0472,
                   [1.0, 0.01, -0.02], [1e-3, -2e-3, 3e-3], [19.62, 0.1, -0.2, 0.003],
                   [0.5, 0.25, -1.0]),
        codec.pack(mav.MAVLink_attitude_message, 4321, 0.01, -0.02, 1.04, 0.1, 0.2, 0.3),
        codec.pack(mav.MAVLink_local_position_ned_message, 4321, 0.5, 0.0, -1.0, 0.0, 0.1, 0.0),
        m.wind_moment_estimate_encode(99_000, [0.02, 0.03, 0.04],
                                      [math.nan] * 3).pack(m),
        m.command_ack_encode(176, 0).pack(m),
        m.heartbeat_encode(2, 12, 217, 6 << 16, 4, 3).pack(m),
        m.extended_sys_state_encode(0, 1).pack(m),
        m.odometry_encode(5_000_000, 1, 1, 0.1, 0.2, -1.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.1, 0.0,
                          0.0, 0.0, 0.0, [math.nan] * 21, [math.nan] * 21).pack(m),
    ]


def test_fast_decoders_equal_pymavlink() -> None:
    codec = MavCodec(1, 1)
    frames = _frames(codec)
    assert sum(1 for _, f in _GCS_RX_TABLE.values() if f is not None) > 100
    fast = fast_parse(MavCodec(255, 190), b"".join(frames))
    ref = MavCodec(255, 190)
    assert len(fast) == len(frames)
    for frame, got in zip(frames, fast, strict=True):
        want = ref.mav.decode(bytearray(frame))
        assert type(got) is type(want)
        assert got.get_msgId() == want.get_msgId()
        assert got.get_srcSystem() == 1 and got.get_srcComponent() == 1
        assert bytes(got.get_msgbuf()) == frame
        for name in want.fieldnames:
            a, b = getattr(got, name), getattr(want, name)
            assert repr(a) == repr(b), (want.get_type(), name, a, b)  # NaN-safe, list vs tuple

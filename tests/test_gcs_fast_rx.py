"""``MavCodec.parse``'s fast decoders (``protocols.mavlink.FastDecoder``, every message class
without char fields: the ground station's receive path and the autopilot's ground links) give
what pymavlink's decode gives, field by field."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from protocols.dialect import eulerfl as mav
from protocols.mavlink import _RX_TABLE, FastDecoder, MavCodec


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


def _same(got: Any, want: Any) -> None:
    assert type(got) is type(want)
    assert got.get_msgId() == want.get_msgId()
    assert got.get_srcSystem() == want.get_srcSystem()
    assert got.get_srcComponent() == want.get_srcComponent() and got.get_seq() == want.get_seq()
    assert bytes(got.get_msgbuf()) == bytes(want.get_msgbuf())
    for name in want.fieldnames:
        a, b = getattr(got, name), getattr(want, name)
        assert repr(a) == repr(b), (want.get_type(), name, a, b)  # NaN-safe, list vs tuple
    da, db = dict(vars(got)), dict(vars(want))  # every other attribute too
    assert vars(da.pop("_header")) == vars(db.pop("_header"))
    # (pymavlink slices _payload with MAVLink 1's header length: 4 bytes early for MAVLink 2)
    assert bytes(db.pop("_payload")).endswith(da.pop("_payload"))
    for name in want.fieldnames:
        da.pop(name)
        db.pop(name)
    assert repr(da) == repr(db), want.get_type()


def test_fast_decoders_equal_pymavlink() -> None:
    codec = MavCodec(1, 1)
    frames = _frames(codec)
    assert sum(1 for _, f in _RX_TABLE.values() if isinstance(f, FastDecoder)) > 100
    fast = MavCodec(255, 190).parse(b"".join(frames))
    ref = MavCodec(255, 190)
    assert len(fast) == len(frames)
    for frame, got in zip(frames, fast, strict=True):
        want = ref.mav.decode(bytearray(frame))
        assert got.get_srcSystem() == 1 and got.get_srcComponent() == 1
        _same(got, want)


_INT_RANGE = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767),
              "uint16_t": (0, 65535), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
              "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}
_FAST_CLASSES = sorted((mav.mavlink_map[mid] for mid, (_, f) in _RX_TABLE.items()
                        if isinstance(f, FastDecoder)), key=lambda c: c.id)


def _random_values(cls: Any, rng: np.random.Generator) -> list[Any]:
    vals: list[Any] = []
    for typ, n in zip(cls.fieldtypes, [cls.array_lengths[cls.ordered_fieldnames.index(f)]
                                       for f in cls.fieldnames], strict=True):
        def one(t: str = typ) -> Any:
            if t in ("float", "double"):
                return float(np.float32(rng.normal() * 100.0)) if rng.random() < 0.9 else 0.0
            lo, hi = _INT_RANGE[t]
            if rng.random() < 0.2:
                return 0
            return lo + int(rng.integers(0, 2**62)) * (hi - lo) // (2**62 - 1)
        vals.append([one() for _ in range(n)] if n else one())
    return vals


@pytest.mark.parametrize("cls", _FAST_CLASSES, ids=[c.msgname for c in _FAST_CLASSES])
def test_every_fast_decoded_class_equals_pymavlink(cls: Any) -> None:
    """Random values (a tail of zeros now and then: MAVLink 2's truncation), MAVLink 2 and 1
    framing: the fast decoder's message is pymavlink's."""
    rng = np.random.default_rng(cls.id)
    for k in range(20):
        sender = mav.MAVLink(None, srcSystem=int(rng.integers(1, 255)),
                             srcComponent=int(rng.integers(0, 255)))
        sender.seq = k
        if k % 5 == 4:
            sender.WIRE_PROTOCOL_VERSION = "1.0"
            if cls.id > 255:
                continue
        vals = _random_values(cls, rng)
        if k % 3 == 0:  # zeros at the end: the payload truncated
            vals = [([0] * len(v) if isinstance(v, list) else type(v)(0))
                    if i >= len(vals) // 2 else v for i, v in enumerate(vals)]
        frame = cls(*vals).pack(sender, force_mavlink1=k % 5 == 4)
        (got,) = MavCodec(255, 190).parse(frame)
        want = mav.MAVLink(None).decode(bytearray(frame))
        _same(got, want)

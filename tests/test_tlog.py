"""The .tlog writer against pymavlink's own reader (mavutil.mavlink_connection on a file)."""

from __future__ import annotations

import struct
import sys
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects import v20 as pymavlink_v20

from gcs.tlog import LINK_API, LINK_TRUTH, TlogWriter, read_tlog
from protocols.dialect import eulerfl
from protocols.mavlink import MavCodec

T0 = 1_700_000_000.0  # a wall time, s since the epoch


@pytest.fixture
def eulerfl_dialect(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """pymavlink reading our dialect: MAVLINK20=1, MAVLINK_DIALECT=eulerfl, with the generated
    module registered where ``mavutil.set_dialect`` imports it from."""
    monkeypatch.setenv("MAVLINK20", "1")
    monkeypatch.setenv("MAVLINK_DIALECT", "eulerfl")
    monkeypatch.setitem(sys.modules, "pymavlink.dialects.v20.eulerfl", eulerfl)
    monkeypatch.setattr(pymavlink_v20, "eulerfl", eulerfl, raising=False)
    old = mavutil.mavlink
    mavutil.set_dialect("eulerfl")
    yield
    mavutil.mavlink = old


def _write_sample(path: Path) -> dict[str, int]:
    gcs = MavCodec(255, 190)
    ap = MavCodec(1, 1)
    sim = MavCodec(1, 25)
    with TlogWriter(path) as w:
        for i in range(3):
            w.write_frame(gcs.heartbeat(type=6, autopilot=8), LINK_API, T0 + i)
        for k in range(5):
            w.write_frame(ap.encode(ap.mav.eulerfl_control_encode(
                k * 4000, [0, 0, -1], 0.5, [0.5, 0, 0], [0, 0, 0], [19.6, 0, 0, 0],
                [0, 0, -1])), LINK_API, T0 + 3 + k * 0.01)
        for k in range(7):
            w.write_frame(sim.hil_state_quaternion(k * 10000, [1, 0, 0, 0], [0, 0, 0],
                                                   [0, 0, -1], [0, 0, 0], [0, 0, -9.8]),
                          LINK_TRUTH, T0 + 4 + k * 0.01)
        # one datagram holding two frames and garbage in between: two records
        dgram = (sim.wind_moment_estimate(0, [float("nan")] * 3, [0.02, 0.03, 0.04]) + b"\x00\x11"
                 + sim.encode(sim.mav.statustext_encode(6, b"touchdown")))
        assert w.write_datagram(dgram, LINK_TRUTH, T0 + 5) == 2
        assert w.records == 17
    return {"HEARTBEAT": 3, "EULERFL_CONTROL": 5, "HIL_STATE_QUATERNION": 7,
            "WIND_MOMENT_ESTIMATE": 1, "STATUSTEXT": 1}


def test_record_layout_is_big_endian_usec_then_frame(tmp_path: Path) -> None:
    path = tmp_path / "a.tlog"
    gcs = MavCodec(255, 190)
    frame = gcs.heartbeat()
    with TlogWriter(path) as w:
        w.write_frame(frame, LINK_TRUTH, 1.5)
    raw = path.read_bytes()
    assert len(raw) == 8 + len(frame)
    assert struct.unpack(">Q", raw[:8])[0] == 1_500_001  # 1.5 s in us, low 2 bits = link 1
    assert raw[8] == 0xFD and raw[8:] == frame


def test_pymavlink_reads_our_tlog_with_exact_counts(tmp_path: Path,
                                                    eulerfl_dialect: None) -> None:
    path = tmp_path / "flight.tlog"
    expected = _write_sample(path)
    conn = mavutil.mavlink_connection(str(path))
    counts: Counter[str] = Counter()
    links: dict[str, set[int]] = {}
    stamps = []
    while True:
        m = conn.recv_match()
        if m is None:
            break
        counts[m.get_type()] += 1
        links.setdefault(m.get_type(), set()).add(m._link)
        stamps.append(m._timestamp)
    assert dict(counts) == expected
    assert links["HEARTBEAT"] == {LINK_API} and links["HIL_STATE_QUATERNION"] == {LINK_TRUTH}
    assert stamps[0] == pytest.approx(T0, abs=4e-6)
    assert stamps == sorted(stamps)


def test_our_reader_agrees(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    expected = _write_sample(path)
    recs = list(read_tlog(path))
    assert Counter(r.msg.get_type() for r in recs) == Counter(expected)
    assert {r.msg.get_srcComponent() for r in recs if r.link == LINK_TRUTH} == {25}
    assert recs[0].t_wall_s == pytest.approx(T0, abs=4e-6)
    wind = next(r.msg for r in recs if r.msg.get_type() == "WIND_MOMENT_ESTIMATE")
    assert list(wind.truth) == pytest.approx([0.02, 0.03, 0.04])


def test_reader_skips_a_corrupt_record(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    _write_sample(path)
    raw = bytearray(path.read_bytes())
    raw[8 + 5] ^= 0xFF  # first frame's payload: CRC fails, that record is dropped
    path.write_bytes(bytes(raw))
    assert sum(1 for _ in read_tlog(path)) == 16

"""The batch receive path (gcs.rxbatch): its columns equal pymavlink's decode field by field,
its clock check and tlog records equal the message-by-message path's, and anything it does not
take whole goes to the general parser in its place."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from gcs import rxbatch as rx
from gcs.telemetry_log import collect_tlog
from gcs.tlog import LINK_API, LINK_TRUTH, TlogWriter
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec


def _stream_frames() -> dict[str, tuple[bytes, int]]:
    ap, sim, gcs = MavCodec(1, 1), MavCodec(1, 25), MavCodec(255, 190)
    m, s = ap.mav, sim.mav
    return {
        "control": (ap.pack(mav.MAVLink_eulerfl_control_message, 123_456_789,
                            [0.1, -0.2, -1.5], 1.0472, [1.0, 0.01, -0.02], [1e-3, -2e-3, 3e-3],
                            [19.62, 0.1, -0.2, 0.003], [0.5, 0.25, -1.0]), LINK_API),
        "attitude": (ap.pack(mav.MAVLink_attitude_message, 4321, 0.01, -0.02, 1.04, 0.1, 0.2,
                             0.3), LINK_API),
        "wind_est": (m.wind_moment_estimate_encode(99_000, [0.02, 0.03, 0.04],
                                                   [math.nan] * 3).pack(m), LINK_API),
        "rotors": (ap.encode(m.actuator_output_status_encode(
            7_000, 15, [0.1, 0.0, 0.3, 0.4] + [0.0] * 28)), LINK_API),  # a zero: truncation
        "setpoints": (gcs.pack(mav.MAVLink_set_position_target_local_ned_message, 2_000, 1, 1,
                               mav.MAV_FRAME_LOCAL_NED, 0x1C0, 1.0, -2.0, -3.0, 0.1, 0.0, 0.0,
                               0.0, 0.0, 0.0, 0.5, 0.0), LINK_API),
        "odometry": (sim.encode(s.odometry_encode(
            5_000_000, 1, 1, 0.1, 0.2, -1.0, [0.5, 0.5, -0.5, 0.5], 0.0, 0.1, 0.0, 0.0, 0.0,
            0.0, [math.nan] * 21, [math.nan] * 21)), LINK_TRUTH),
        "nav_odometry": (ap.encode(m.odometry_encode(  # the autopilot's EKF, covariances
            5_000_000, 1, 8, 0.3, -0.4, -1.2, [1.0, 0.0, 0.0, 0.0], 0.5, -0.25, 0.1, 0.0, 0.0,
            0.0, [0.04] + [0.0] * 5 + [0.09] + [0.0] * 4 + [0.25] + [0.0] * 9,
            [math.nan] * 21)), LINK_API),
        "truth_wire": (sim.hil_state_quaternion(
            6_000_000, [1.0, 0.0, 0.0, 0.0], [0.1, -0.2, 0.3], [1.0, -2.0, -3.0],
            [0.5, -0.5, 1.0], [0.0, 0.0, -9.8]), LINK_TRUTH),
        "wind_true": (s.wind_moment_estimate_encode(1_000_000, [math.nan] * 3,
                                                    [0.02, 0.03, 0.04]).pack(s), LINK_TRUTH),
    }


def _expected(name: str, frame: bytes) -> list[float]:
    """The stream's columns from pymavlink's own decode of ``frame``."""
    msg = MavCodec(0, 0).mav.decode(bytearray(frame))
    stream = rx.STREAMS[rx.STREAM_INDEX[name]]
    out: list[float] = []
    for field, scale, first, count in stream.columns:
        v = getattr(msg, field)
        values = list(v) if isinstance(v, (list, tuple)) else [v]
        values = values[first:first + count] if count else values[first:]
        out += [float(x) * scale for x in values]
    return out


def test_every_stream_decodes_as_pymavlink_does() -> None:
    frames = _stream_frames()
    assert set(frames) == {s.name for s in rx.STREAMS}
    for name, (frame, link) in frames.items():
        got = rx.decode_frames(frame, link)
        assert list(got) == [name]
        want = _expected(name, frame)
        assert got[name].shape == (1, rx.STREAM_WIDTH[name])
        assert repr(got[name][0].tolist()) == repr(want), name  # bit for bit, NaN too


def _run(sc: rx.BatchScanner, datagrams: list[tuple[bytes, int]], wall_us: int = 0
         ) -> tuple[int, int, bytes]:
    buf = np.frombuffer(b"".join(d for d, _ in datagrams), dtype=np.uint8)
    rows, off = [], 0
    for d, link in datagrams:
        rows.append((off, len(d), link))
        off += len(d)
    dg = np.array(rows, dtype=np.int64).reshape(-1, 3)
    code, nxt = sc.scan(buf, dg, 0, wall_us)
    return code, nxt, bytes(sc.tlog_bytes())


def test_tlog_records_are_timestamp_link_frame() -> None:
    frames = _stream_frames()
    hb = MavCodec(1, 1).heartbeat(type=2, autopilot=12)
    sc = rx.BatchScanner(check_clock=False)
    wall_us = 1_700_000_000_123_457
    dgrams = [(frames["control"][0] + hb, LINK_API), (frames["odometry"][0], LINK_TRUTH)]
    code, nxt, tlog = _run(sc, dgrams, wall_us)
    assert (code, nxt) == (rx.DONE, 2)
    want = b""
    for frame, link in ((frames["control"][0], LINK_API), (hb, LINK_API),
                        (frames["odometry"][0], LINK_TRUTH)):
        want += struct.pack(">Q", (wall_us & ~3) | link) + frame
    assert tlog == want
    listed, clocks = sc.listed()
    assert listed[:, rx.FRAME_MSGID].tolist() == [mav.MAVLINK_MSG_ID_HEARTBEAT]
    assert clocks[0, 1] == pytest.approx(123.456789)  # the autopilot's clock after it


def test_anything_but_plain_mavlink2_goes_to_the_general_parser_in_its_place() -> None:
    frames = _stream_frames()
    good = frames["attitude"][0]
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    for odd in (bytes(bad_crc), b"\x00garbage" + good, good[:-3]):
        sc = rx.BatchScanner(check_clock=False)
        code, nxt, tlog = _run(sc, [(good, LINK_API), (odd, LINK_API), (good, LINK_API)])
        assert (code, nxt) == (rx.GENERAL, 1)  # the first taken, the second left
        assert sc.streams()["attitude"].shape[0] == 1
        assert len(tlog) == 8 + len(good)


def test_clock_check_drops_a_jump_beyond_the_slack_and_counts_it() -> None:
    ap = MavCodec(1, 1)

    def att(t_ms: int) -> bytes:
        return ap.pack(mav.MAVLink_attitude_message, t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    sc = rx.BatchScanner()
    sc.clock[rx.C_VEHICLE_S] = 100.0
    sc.clock[rx.C_SINCE_WALL_S] = 0.001  # 1 ms of wall since: 10 s + 2 s ahead at most
    code, _, _ = _run(sc, [(att(101_000), LINK_API), (att(200_000), LINK_API),
                           (att(102_000), LINK_API)])
    assert code == rx.DONE
    assert sc.clock[rx.C_REJECTED] == 1.0
    assert sc.streams()["attitude"][:, 0].tolist() == [101.0, 102.0]
    assert sc.clock[rx.C_VEHICLE_S] == 102.0 and sc.clock[rx.C_AUTOPILOT_S] == 102.0


def test_a_full_output_stops_before_the_datagram_and_resumes() -> None:
    frame = _stream_frames()["control"][0]
    sc = rx.BatchScanner(capacity_frames=3, check_clock=False)
    code, nxt, _ = _run(sc, [(frame, LINK_API)] * 5)
    assert (code, nxt) == (rx.FULL, 3)
    assert sc.streams()["control"].shape[0] == 3


def test_tlog_records_kernel_finds_records_and_skips_a_corrupt_one() -> None:
    frames = _stream_frames()
    good = frames["control"][0]
    data = (struct.pack(">Q", 8 | LINK_API) + good + b"\x01\x02"
            + struct.pack(">Q", 12 | LINK_TRUTH) + frames["odometry"][0])
    arr = np.frombuffer(data, dtype=np.uint8)
    dg = np.zeros((8, 3), dtype=np.int64)
    k, used = rx.tlog_records_kernel(arr, len(arr), True, rx.MSG_TABLE, dg)
    assert k == 2 and used == len(arr)
    assert dg[0].tolist() == [8, len(good), LINK_API]
    assert dg[1, 2] == LINK_TRUTH
    k, used = rx.tlog_records_kernel(arr, len(arr) - 5, False, rx.MSG_TABLE, dg)
    assert k == 1 and used == 8 + len(good) + 2  # the incomplete record waits


def test_tlog_replay_a_few_bytes_at_a_time_equals_the_whole_file(tmp_path: Path) -> None:
    ap, sim = MavCodec(1, 1), MavCodec(1, 25)
    path = tmp_path / "f.tlog"
    with TlogWriter(path) as w:
        for k in range(50):
            w.write_frame(ap.pack(mav.MAVLink_eulerfl_control_message, k * 4000, [k, 0, -1],
                                  0.0, [0, 0, 0], [0, 0, 0], [19.6, 0, 0, 0], [0, 0, -1]),
                          LINK_API, 1.0)
            w.write_frame(sim.hil_state_quaternion(k * 4000, [1, 0, 0, 0], [0, 0, 0],
                                                   [0, 0, -1], [0, 0, 0], [0, 0, -9.8]),
                          LINK_TRUTH, 1.0)
            if k == 20:
                w.write_frame(sim.encode(sim.mav.statustext_encode(6, b"takeoff")),
                              LINK_TRUTH, 1.0)
    whole = collect_tlog(path)
    bits = collect_tlog(path, chunk_bytes=37)
    assert len(whole.control) == len(bits.control) == 50
    assert np.array_equal(whole.control.table(), bits.control.table())
    assert np.array_equal(whole.truth_wire.table(), bits.truth_wire.table())
    assert whole.events == bits.events == [(0.08, "sim: takeoff", "INFO")]

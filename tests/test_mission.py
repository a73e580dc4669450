"""The mission protocol core (``autopilot.mission``) on hand-built message sequences: a ground
station's messages encoded and parsed as the link does, no sockets, time as an argument."""

from __future__ import annotations

import math
from typing import Any

import pytest

from autopilot.mission import (
    RETRY_US,
    TIMEOUT_US,
    MissionProtocol,
    item_target_ned,
)
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec
from protocols.units import DEFAULT_HOME, ned_to_geodetic

GCS = MavCodec(255, 190)
RX = MavCodec(1, 1)
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def _msg(cls: Any, *args: Any) -> Any:
    """``cls(*args)`` as the autopilot receives it (source ids 255/190)."""
    (m,) = RX.parse(GCS.pack(cls, *args))
    return m


def _item(seq: int, cmd: int = mav.MAV_CMD_NAV_WAYPOINT, north_m: float = 0.0,
          east_m: float = 0.0, alt_m: float = 5.0, p1: float = 0.0, p2: float = 0.0,
          frame: int = REL) -> Any:
    lat, lon, _ = ned_to_geodetic(north_m, east_m, 0.0)
    return _msg(mav.MAVLink_mission_item_int_message, 1, 1, seq, frame, cmd, 0, 1, p1, p2, 0.0,
                math.nan, round(lat * 1e7), round(lon * 1e7), alt_m, 0)


def _types(out: list[Any]) -> list[str]:
    return [m.get_type() for m in out]


def _upload(mp: MissionProtocol, items: list[Any], t_us: int = 0) -> list[Any]:
    """The whole exchange; returns the last replies (the ACK)."""
    out = mp.handle(_msg(mav.MAVLink_mission_count_message, 1, 1, len(items), 0), t_us)
    for it in items:
        assert _types(out) == ["MISSION_REQUEST_INT"] and out[0].seq == it.seq
        t_us += 1000
        out = mp.handle(it, t_us)
    return out


SIX = [_item(0, mav.MAV_CMD_NAV_TAKEOFF, alt_m=3.0),
       _item(1, north_m=5.0, alt_m=3.0, p2=0.5),
       _item(2, mav.MAV_CMD_DO_CHANGE_SPEED, p1=1.0, p2=2.0, frame=mav.MAV_FRAME_MISSION),
       _item(3, north_m=5.0, east_m=5.0, alt_m=4.0, p1=1.0),
       _item(4, mav.MAV_CMD_NAV_LOITER_TIME, east_m=5.0, alt_m=4.0, p1=2.0),
       _item(5, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=mav.MAV_FRAME_MISSION)]


def test_six_item_upload_is_requested_item_by_item_and_stored() -> None:
    mp = MissionProtocol()
    out = _upload(mp, SIX)
    assert _types(out) == ["MISSION_ACK"] and out[0].type == mav.MAV_MISSION_ACCEPTED
    assert (out[0].target_system, out[0].target_component) == (255, 190)
    assert mp.count == 6 and mp.current == 0
    assert [i.command for i in mp.items] == [m.command for m in SIX]
    assert mp.state == mav.MISSION_STATE_NOT_STARTED


def test_lost_request_is_sent_again_after_the_retry_timeout() -> None:
    mp = MissionProtocol()
    out = mp.handle(_msg(mav.MAVLink_mission_count_message, 1, 1, 2, 0), 0)
    assert out[0].seq == 0
    assert mp.poll(RETRY_US - 1) == []  # (the request was "lost": no item came)
    again = mp.poll(RETRY_US)
    assert _types(again) == ["MISSION_REQUEST_INT"] and again[0].seq == 0
    out = mp.handle(SIX[0], RETRY_US + 10)
    assert out[0].seq == 1
    assert mp.handle(SIX[0], RETRY_US + 20) == []  # a duplicate of item 0: ignored
    out = mp.handle(SIX[1], RETRY_US + 30)
    assert out[0].type == mav.MAV_MISSION_ACCEPTED and mp.count == 2


def test_upload_without_progress_is_abandoned_and_the_old_mission_kept() -> None:
    mp = MissionProtocol()
    _upload(mp, SIX[:2])
    mp.handle(_msg(mav.MAVLink_mission_count_message, 1, 1, 3, 0), 10_000)
    assert mp.poll(10_000 + TIMEOUT_US) == [] and mp.upload is None
    assert mp.count == 2
    # an item after the abandonment is refused
    out = mp.handle(SIX[0], 10_000 + TIMEOUT_US + 1)
    assert out[0].type == mav.MAV_MISSION_DENIED and mp.count == 2


@pytest.mark.parametrize(("bad", "error"), [
    (_item(1, mav.MAV_CMD_DO_SET_SERVO), mav.MAV_MISSION_UNSUPPORTED),
    (_item(1, frame=mav.MAV_FRAME_BODY_FRD), mav.MAV_MISSION_UNSUPPORTED_FRAME),
    (_item(1, alt_m=math.nan), mav.MAV_MISSION_INVALID_PARAM7),
    (_item(1, p2=-1.0), mav.MAV_MISSION_INVALID_PARAM2),
    (_item(1, p1=math.inf), mav.MAV_MISSION_INVALID_PARAM1),
    (_msg(mav.MAVLink_mission_item_int_message, 1, 1, 1, REL, mav.MAV_CMD_NAV_WAYPOINT, 0, 1,
          0, 0, 0, 0, 91 * 10**7, 0, 5.0, 0), mav.MAV_MISSION_INVALID_PARAM5_X),
    (_msg(mav.MAVLink_mission_item_message, 1, 1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
          mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 47.0, math.nan, 5.0, 0),
     mav.MAV_MISSION_INVALID_PARAM6_Y),
])
def test_bad_item_is_refused_and_the_previous_mission_kept(bad: Any, error: int) -> None:
    mp = MissionProtocol()
    _upload(mp, SIX)
    before = mp.items
    mp.handle(_msg(mav.MAVLink_mission_count_message, 1, 1, 3, 0), 0)
    mp.handle(_item(0, alt_m=2.0), 1)
    out = mp.handle(bad, 2)
    assert _types(out) == ["MISSION_ACK"] and out[0].type == error
    assert mp.items == before and mp.upload is None


def test_other_mission_types_are_unsupported() -> None:
    mp = MissionProtocol()
    for m in (_msg(mav.MAVLink_mission_count_message, 1, 1, 2, mav.MAV_MISSION_TYPE_FENCE),
              _msg(mav.MAVLink_mission_request_list_message, 1, 1, mav.MAV_MISSION_TYPE_RALLY),
              _msg(mav.MAVLink_mission_clear_all_message, 1, 1, mav.MAV_MISSION_TYPE_FENCE)):
        out = mp.handle(m, 0)
        assert _types(out) == ["MISSION_ACK"] and out[0].type == mav.MAV_MISSION_UNSUPPORTED
    assert mp.upload is None and mp.count == 0


def test_float_items_are_accepted_and_answered_with_float_requests() -> None:
    mp = MissionProtocol()
    mp.handle(_msg(mav.MAVLink_mission_count_message, 1, 1, 2, 0), 0)
    lat, lon, _ = ned_to_geodetic(3.0, -2.0, 0.0)
    f0 = _msg(mav.MAVLink_mission_item_message, 1, 1, 0, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
              mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, lat, lon, 4.0, 0)
    out = mp.handle(f0, 1)
    assert _types(out) == ["MISSION_REQUEST"] and out[0].seq == 1
    f1 = _msg(mav.MAVLink_mission_item_message, 1, 1, 1, mav.MAV_FRAME_LOCAL_NED,
              mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 1.5, 2.5, -3.0, 0)
    assert mp.handle(f1, 2)[0].type == mav.MAV_MISSION_ACCEPTED
    home = (0.0, 0.0, 0.0)
    n, e, d = item_target_ned(mp.items[0], DEFAULT_HOME, home, home)
    # (MISSION_ITEM's float32 latitude resolves ~4e-6 deg, ~0.4 m: why MISSION_ITEM_INT exists)
    assert n == pytest.approx(3.0, abs=0.5) and e == pytest.approx(-2.0, abs=0.5)
    assert d == -4.0
    assert item_target_ned(mp.items[1], DEFAULT_HOME, home, home) == (1.5, 2.5, -3.0)


def test_download_round_trip_returns_the_uploaded_items() -> None:
    mp = MissionProtocol()
    _upload(mp, SIX)
    out = mp.handle(_msg(mav.MAVLink_mission_request_list_message, 1, 1, 0), 0)
    assert _types(out) == ["MISSION_COUNT"] and out[0].count == 6
    fields = ("seq", "frame", "command", "param1", "param2", "param3", "x", "y", "z")
    for sent in SIX:
        (got,) = mp.handle(_msg(mav.MAVLink_mission_request_int_message, 1, 1, sent.seq, 0), 0)
        assert got.get_type() == "MISSION_ITEM_INT" and got.target_system == 255
        assert [getattr(got, f) for f in fields] == [getattr(sent, f) for f in fields]
    (bad,) = mp.handle(_msg(mav.MAVLink_mission_request_int_message, 1, 1, 6, 0), 0)
    assert bad.get_type() == "MISSION_ACK" and bad.type == mav.MAV_MISSION_INVALID_SEQUENCE
    (flt,) = mp.handle(_msg(mav.MAVLink_mission_request_message, 1, 1, 1, 0), 0)
    assert flt.get_type() == "MISSION_ITEM" and flt.x == pytest.approx(SIX[1].x * 1e-7)


def test_clear_and_set_current() -> None:
    mp = MissionProtocol()
    _upload(mp, SIX)
    (cur,) = mp.handle(_msg(mav.MAVLink_mission_set_current_message, 1, 1, 3), 0)
    assert cur.get_type() == "MISSION_CURRENT" and cur.seq == 3 and cur.total == 6
    assert mp.current == 3
    assert mp.handle(_msg(mav.MAVLink_mission_set_current_message, 1, 1, 6), 0) == []
    assert mp.current == 3
    (ack,) = mp.handle(_msg(mav.MAVLink_mission_clear_all_message, 1, 1, 0), 0)
    assert ack.type == mav.MAV_MISSION_ACCEPTED and mp.count == 0
    assert mp.state == mav.MISSION_STATE_NO_MISSION
    (cnt,) = mp.handle(_msg(mav.MAVLink_mission_request_list_message, 1, 1, 0), 0)
    assert cnt.count == 0


def test_reached_is_sent_once_per_item_and_pass() -> None:
    mp = MissionProtocol()
    _upload(mp, SIX[:2])
    assert [m.seq for m in mp.reached(0)] == [0]
    assert mp.reached(0) == []
    assert mp.advance() and mp.current == 1
    assert not mp.advance() and mp.state == mav.MISSION_STATE_COMPLETE
    mp.restart_pass()
    assert [m.seq for m in mp.reached(0)] == [0]


def test_count_from_another_peer_during_an_upload_is_denied() -> None:
    mp = MissionProtocol()
    mp.handle(_msg(mav.MAVLink_mission_count_message, 1, 1, 2, 0), 0)
    other = MavCodec(254, 1)
    (m,) = RX.parse(other.pack(mav.MAVLink_mission_count_message, 1, 1, 1, 0))
    (ack,) = mp.handle(m, 1)
    assert ack.type == mav.MAV_MISSION_DENIED and mp.upload is not None

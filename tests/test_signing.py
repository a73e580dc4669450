"""MAVLink 2 signing: the verifier and signer (``protocols.signing``), the autopilot's ground link
with a key (``GcsLink``), the key file, and a real autopilot with ``--signing-key`` (system).

Frames are built by hand or by pymavlink's own signing code (``MAVLink.signing``), so the two
implementations check each other."""

from __future__ import annotations

import json
import math
import os
import random
import socket
import stat
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from procs import start, stop, wait_autopilot
from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)

from autopilot.gcs_link import GcsLink  # noqa: E402
from autopilot.loop import main as autopilot_main  # noqa: E402
from autopilot.state_machine import State  # noqa: E402
from autopilot.vehicle import AutopilotConfig, AutopilotCore  # noqa: E402
from protocols import ports  # noqa: E402
from protocols import signing as sg  # noqa: E402
from protocols.dialect import eulerfl as mav  # noqa: E402
from protocols.mavlink import HilSensor, HilStateQuaternion, MavCodec  # noqa: E402
from protocols.vehicle import load_vehicle  # noqa: E402

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
KEY_HEX = KEY.hex()
SRC = (1, ("127.0.0.1", 14550))
T0_UNIX = 1_800_000_000.0  # a fixed wall clock for the unit ring (2027)


class Clock:
    """A wall clock the test moves (s since the Unix epoch)."""

    def __init__(self, t: float = T0_UNIX) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def ts_of(unix_s: float) -> int:
    return sg.timestamp_from_unix(unix_s)


class Sender:
    """A ground station in memory built on pymavlink's own signing (sys 255 / comp 190)."""

    def __init__(self, key: bytes | None = KEY, link_id: int = 7, t_unix: float = T0_UNIX
                 ) -> None:
        self.mav = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = ts_of(t_unix)

    def enc(self, msg: Any) -> bytes:
        b: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return b


def heartbeat(s: Sender) -> bytes:
    return s.enc(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                               mav.MAV_STATE_ACTIVE, 3))


def arm(s: Sender) -> bytes:
    return s.enc(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                                                  0, 0, 0, 0, 0, 0))


# --- the verifier and the signer ------------------------------------------------------------

def test_pymavlink_signed_frame_accepted_and_counted() -> None:
    v = sg.Signing(KEY, Clock())
    frame = heartbeat(Sender())
    assert sg.signature_fields(frame) == (7, ts_of(T0_UNIX))
    assert v.check(frame, mav.MAVLINK_MSG_ID_HEARTBEAT) == sg.OK
    assert v.accepted == 1 and v.refused_total == 0
    assert v.streams == {(7, 255, 190): ts_of(T0_UNIX)}


def test_our_signed_frames_decode_in_pymavlink_with_the_key_and_not_with_another() -> None:
    s = sg.Signing(KEY, Clock(), link_id=3)
    codec = MavCodec(1, 1)
    frames = s.sign(codec.heartbeat() + codec.pack(mav.MAVLink_statustext_message, 4, b"hi", 0,
                                                   0))
    rx = mav.MAVLink(None)
    rx.signing.secret_key = KEY
    rx.signing.timestamp = ts_of(T0_UNIX)
    msgs = []
    for _ in range(2):
        n = 12 + frames[1] + 13
        msgs.append(rx.decode(bytearray(frames[:n])))
        frames = frames[n:]
    assert not frames
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "STATUSTEXT"]
    assert all(m.get_signed() and m.get_link_id() == 3 for m in msgs)
    wrong = mav.MAVLink(None)
    wrong.signing.secret_key = OTHER_KEY
    with pytest.raises(mav.MAVError, match="signature"):
        wrong.decode(bytearray(s.sign(codec.heartbeat())))


def test_each_flipped_byte_is_refused_and_changes_nothing() -> None:
    frame = arm(Sender())
    for i in range(len(frame)):
        for bit in (0x01, 0x80):
            bad = bytearray(frame)
            bad[i] ^= bit
            v = sg.Signing(KEY, Clock())
            assert v.check(bytes(bad), mav.MAVLINK_MSG_ID_COMMAND_LONG) != sg.OK, (i, bit)
            assert v.streams == {} and v.timestamp <= ts_of(T0_UNIX)
    v = sg.Signing(KEY, Clock())
    assert v.check(frame, mav.MAVLINK_MSG_ID_COMMAND_LONG) == sg.OK  # (the good one passes)


def test_wrong_key_is_bad_signature() -> None:
    v = sg.Signing(KEY, Clock())
    assert v.check(arm(Sender(OTHER_KEY)), mav.MAVLINK_MSG_ID_COMMAND_LONG) == sg.BAD_SIGNATURE
    assert v.refused[sg.BAD_SIGNATURE] == 1


def test_replay_and_older_timestamps_are_refused() -> None:
    v = sg.Signing(KEY, Clock())
    s = Sender()
    first, second = arm(s), arm(s)
    assert v.check(second, 76) == sg.OK
    assert v.check(second, 76) == sg.REPLAY  # the same frame again
    assert v.check(first, 76) == sg.REPLAY  # an older one of the same stream
    assert v.refused[sg.REPLAY] == 2
    # the same timestamp on another link id is another stream
    assert v.check(arm(Sender(link_id=8)), 76) == sg.OK


def test_new_stream_older_than_a_minute_is_refused() -> None:
    clock = Clock()
    v = sg.Signing(KEY, clock)
    old = arm(Sender(t_unix=T0_UNIX - 61.0))
    recent = arm(Sender(t_unix=T0_UNIX - 59.0, link_id=9))
    assert v.check(old, 76) == sg.TOO_OLD and v.refused[sg.TOO_OLD] == 1
    assert v.check(recent, 76) == sg.OK


def test_forged_future_timestamp_does_not_lock_out_the_sender() -> None:
    """pymavlink records a stream's timestamp before it compares the signature; here a forged
    frame (wrong key, far-future timestamp, the real sender's stream) changes nothing."""
    v = sg.Signing(KEY, Clock())
    forged = arm(Sender(OTHER_KEY, t_unix=T0_UNIX + 1e6))
    assert v.check(forged, 76) == sg.BAD_SIGNATURE
    assert v.check(arm(Sender()), 76) == sg.OK


def test_unsigned_refused_except_radio_status() -> None:
    v = sg.Signing(KEY, Clock())
    plain = Sender(key=None)
    assert v.check(arm(plain), 76) == sg.UNSIGNED
    radio = plain.enc(mav.MAVLink_radio_status_message(200, 180, 100, 90, 80, 0, 0))
    assert v.check(radio, mav.MAVLINK_MSG_ID_RADIO_STATUS) == sg.OK
    assert v.unsigned_accepted == 1 and v.refused == {**dict.fromkeys(sg.REASONS, 0),
                                                      sg.UNSIGNED: 1}
    v1 = mav.MAVLink(None, 255, 190)  # a MAVLink 1 frame cannot be signed
    v1_frame = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(v1, force_mavlink1=True)
    assert v.check(v1_frame, 0) == sg.UNSIGNED


def test_outgoing_timestamps_strictly_increase_and_follow_the_wall_clock() -> None:
    clock = Clock()
    s = sg.Signing(KEY, clock)
    codec = MavCodec(1, 1)
    stamps = [sg.signature_fields(s.sign(codec.heartbeat())) for _ in range(5)]
    ts = [x[1] for x in stamps if x is not None]
    assert ts == [ts_of(T0_UNIX) + k for k in range(5)]  # one tick apart in one instant
    clock.t += 10.0
    later = sg.signature_fields(s.sign(codec.heartbeat()))
    assert later is not None and later[1] == ts_of(T0_UNIX + 10.0)
    clock.t -= 100.0  # the wall clock steps back: still strictly increasing
    back = sg.signature_fields(s.sign(codec.heartbeat()))
    assert back is not None and back[1] == later[1] + 1
    signed = s.sign(codec.heartbeat())
    assert s.sign(signed) == signed  # already signed: unchanged


def test_key_file_good_missing_and_malformed(tmp_path: Path) -> None:
    good = tmp_path / "key"
    good.write_text(f"  {KEY_HEX.upper()}\n")
    assert sg.load_key(good) == KEY
    for name, content in (("short", KEY_HEX[:-1]), ("long", KEY_HEX + "00"),
                          ("nothex", "zz" + KEY_HEX[2:]), ("binary", None)):
        p = tmp_path / name
        if content is None:
            p.write_bytes(b"\xff" * 64)
        else:
            p.write_text(content)
        with pytest.raises(sg.KeyFileError) as e:
            sg.load_key(p)
        assert str(p) in str(e.value) and "\n" not in str(e.value)
        assert (content or "zz") not in str(e.value).replace(str(p), "")
    with pytest.raises(sg.KeyFileError, match="cannot read"):
        sg.load_key(tmp_path / "missing")


def test_write_key_replaces_atomically_owner_only(tmp_path: Path) -> None:
    p = tmp_path / "key"
    p.write_text(KEY_HEX)
    sg.write_key(p, OTHER_KEY)
    assert sg.load_key(p) == OTHER_KEY
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    assert sorted(x.name for x in tmp_path.iterdir()) == ["key"]  # no temporary left


@pytest.mark.parametrize("content", [None, "abc", "g" * 64])
def test_autopilot_bad_key_file_is_one_line_and_exit_2(tmp_path: Path, content: str | None,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    p = tmp_path / "key"
    if content is not None:
        p.write_text(content)
    assert autopilot_main(["--signing-key", str(p), "--instance", "97"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("autopilot: error:") and str(p) in err


def test_key_file_from_the_environment_when_no_option(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    from autopilot.loop import signing_from_option

    p = tmp_path / "key"
    p.write_text(KEY_HEX)
    monkeypatch.delenv(sg.KEY_FILE_ENV, raising=False)
    assert signing_from_option(None) == (None, None)
    monkeypatch.setenv(sg.KEY_FILE_ENV, str(p))
    path, signing = signing_from_option(None)
    assert path == p and signing is not None and signing.key == KEY
    assert KEY_HEX not in repr(signing)
    other = tmp_path / "other"
    other.write_text(OTHER_KEY.hex())
    path, signing = signing_from_option(other)  # the option wins
    assert path == other and signing is not None and signing.key == OTHER_KEY
    monkeypatch.setenv(sg.KEY_FILE_ENV, str(tmp_path / "missing"))
    with pytest.raises(sg.KeyFileError):
        signing_from_option(None)


def test_gcs_bad_key_file_is_one_line_and_exit_2(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    from gcs import cli

    p = tmp_path / "key"
    p.write_text("0" * 63)
    for argv in (["arm", "--signing-key", str(p)], ["param", "list", "--signing-key", str(p)],
                 ["fly", "--signing-key", str(p)], ["watch", "--signing-key", str(p)]):
        assert cli.main([*argv, "--instance", "97", "--timeout", "0.1"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(p) in err, argv


# --- the autopilot's ground link with a key -------------------------------------------------

def make(save_key: Callable[[bytes], str] | None = None
         ) -> tuple[AutopilotCore, GcsLink, Clock]:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
    clock = Clock()
    return core, GcsLink(core, signing=sg.Signing(KEY, clock), save_key=save_key), clock


def feed(core: AutopilotCore, link: GcsLink, n: int, t0_us: int = 0) -> list[bytes]:
    """n frames of a vehicle resting at the origin (truth estimator); telemetry returned."""
    out: list[bytes] = []
    z = np.zeros(3)
    for k in range(n):
        t = t0_us + k * 4000
        core.on_truth(HilStateQuaternion(t, np.array([1.0, 0, 0, 0]), z, z, z, z))
        core.on_sensor(HilSensor(t, np.array([0, 0, -9.81]), z, z, 95000.0, 488.0, 15.0, 0x1FFF))
        out.extend(b for _, b in link.poll())
    return out


def decode_signed(frames: list[bytes], key: bytes = KEY, t_unix: float = T0_UNIX) -> list[Any]:
    """pymavlink's decode with the key (its local clock at ``t_unix``): raises on anything not
    signed with it."""
    rx = mav.MAVLink(None)
    rx.signing.secret_key = key
    rx.signing.timestamp = ts_of(t_unix)
    out = []
    for f in frames:
        while f:
            n = 12 + f[1] + 13
            m = rx.decode(bytearray(f[:n]))
            assert m.get_signed()
            out.append(m)
            f = f[n:]
    return out


STATE_CHANGING: dict[str, Callable[[Sender], bytes]] = {
    "arm": arm,
    "command_int": lambda s: s.enc(mav.MAVLink_command_int_message(
        1, 1, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_DO_SET_MODE, 0, 0,
        float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 6.0, 0, 0, 0, 0, 0)),
    "mode": lambda s: s.enc(mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_DO_SET_MODE, 0, float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 6.0, 0,
        0, 0, 0, 0)),
    "set_mode": lambda s: s.enc(mav.MAVLink_set_mode_message(
        1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16)),
    "param_set": lambda s: s.enc(mav.MAVLink_param_set_message(
        1, 1, b"EFL_KV", 4.5, mav.MAV_PARAM_TYPE_REAL32)),
    "position_setpoint": lambda s: s.enc(mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b0000_1001_1111_1000, 1.0, 0, -2.0, 0, 0, 0, 0, 0, 0,
        0, 0)),
    "attitude_setpoint": lambda s: s.enc(mav.MAVLink_set_attitude_target_message(
        0, 1, 1, 0b0000_0111, [1.0, 0, 0, 0], 0, 0, 0, 0.5)),
    "mission_count": lambda s: s.enc(mav.MAVLink_mission_count_message(1, 1, 3)),
    "mission_clear": lambda s: s.enc(mav.MAVLink_mission_clear_all_message(1, 1)),
    "land": lambda s: s.enc(mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)),
    "setup_signing": lambda s: s.enc(mav.MAVLink_setup_signing_message(
        1, 1, list(OTHER_KEY), ts_of(T0_UNIX))),
}


def _snapshot(core: AutopilotCore, link: GcsLink) -> tuple[Any, ...]:
    q = core.queue
    return (core.state, core.supervisor.ground_mode, dict(core.params.values), q.rejected,
            q.accepted, q.state.tobytes(), link.params_dirty, link.param_list_pending,
            link.signing and link.signing.key, link.key_changes)


@pytest.mark.parametrize("kind", sorted(STATE_CHANGING))
@pytest.mark.parametrize("sender", ["unsigned", "wrong_key", "replayed"])
def test_state_changing_message_refused_without_a_good_signature(kind: str, sender: str) -> None:
    core, link, _ = make()
    feed(core, link, 300)
    build = STATE_CHANGING[kind]
    if sender == "replayed":  # a good frame, once accepted (with its effect undone), then again
        frame = build(Sender())
        link.handle(frame, SRC)
        core, link2, _ = make()
        feed(core, link2, 300)
        assert link.signing is not None and link2.signing is not None
        link2.signing.streams = dict(link.signing.streams)
        link = link2
    else:
        frame = build(Sender(None if sender == "unsigned" else OTHER_KEY))
    before = _snapshot(core, link)
    out = link.handle(frame, SRC)
    assert out == [] and link.valid == 0
    assert _snapshot(core, link) == before
    assert link.signing is not None and link.signing.refused_total == 1
    assert core.state is State.DISARMED


def test_signed_arm_and_param_set_accepted_and_every_reply_signed() -> None:
    saved: list[bytes] = []
    core, link, _ = make(lambda k: saved.append(k) or "")
    feed(core, link, 300)
    s = Sender()
    out = link.handle(heartbeat(s) + arm(s), SRC)
    assert link.valid == 2 and core.state is State.ARMED_IDLE
    acks = [m for m in decode_signed([b for _, b in out]) if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [mav.MAV_RESULT_ACCEPTED]
    out = link.handle(STATE_CHANGING["param_set"](s), SRC)
    assert core.params.get("EFL_KV") == pytest.approx(4.5)
    pv = decode_signed([b for _, b in out])
    assert [(m.get_type(), m.param_value) for m in pv] == [("PARAM_VALUE", 4.5)]
    tel = decode_signed(feed(core, link, 300, 300 * 4000) + [link.heartbeat()])
    assert {"HEARTBEAT", "SYS_STATUS", "ATTITUDE"} <= {m.get_type() for m in tel}
    stamps = [sg.signature_fields(m.get_msgbuf()) for m in tel]
    assert all(a is not None and b is not None and a[1] < b[1]
               for a, b in zip(stamps, stamps[1:], strict=False))
    assert saved == []


def test_radio_status_accepted_unsigned_without_joining_the_peers() -> None:
    core, link, _ = make()
    radio = Sender(None).enc(mav.MAVLink_radio_status_message(200, 180, 100, 90, 80, 0, 0))
    assert link.handle(radio, SRC) == []
    assert link.valid == 0
    assert link.signing is not None
    assert link.signing.refused_total == 0 and link.signing.unsigned_accepted == 1


def test_read_only_requests_and_heartbeats_need_a_signature_too() -> None:
    core, link, _ = make()
    plain = Sender(None)
    for frame in (heartbeat(plain),
                  plain.enc(mav.MAVLink_param_request_list_message(1, 1)),
                  plain.enc(mav.MAVLink_param_request_read_message(1, 1, b"EFL_KV", -1)),
                  plain.enc(mav.MAVLink_mission_request_list_message(1, 1))):
        assert link.handle(frame, SRC) == [] and link.valid == 0
    assert not link.param_list_pending
    assert link.signing is not None and link.signing.refused[sg.UNSIGNED] == 4
    s = Sender()
    out = link.handle(s.enc(mav.MAVLink_param_request_read_message(1, 1, b"EFL_KV", -1)), SRC)
    assert [m.get_type() for m in decode_signed([b for _, b in out])] == ["PARAM_VALUE"]


def test_refusals_one_statustext_and_the_sys_status_counter() -> None:
    core, link, _ = make()
    feed(core, link, 10)
    plain = Sender(None)
    for _ in range(50):
        link.handle(arm(plain) + STATE_CHANGING["param_set"](plain), SRC)
    tel = decode_signed(feed(core, link, 300, 40_000))
    texts = [m.text for m in tel if m.get_type() == "STATUSTEXT"]
    assert texts == ["Signing: 1 refused (unsigned)"]
    counts = [m.errors_count1 for m in tel if m.get_type() == "SYS_STATUS"]
    assert counts and counts[-1] == 100
    assert link.signing_stats() == {
        "refused": {**dict.fromkeys(sg.REASONS, 0), sg.UNSIGNED: 100}, "refused_total": 100,
        "accepted_signed": 0, "accepted_unsigned": 0, "streams": 0, "key_changes": 0}


def test_setup_signing_from_a_signed_link_changes_and_saves_the_key() -> None:
    saved: list[bytes] = []
    core, link, _ = make(lambda k: saved.append(k) or "")
    feed(core, link, 10)
    link.handle(STATE_CHANGING["setup_signing"](Sender()), SRC)
    assert saved == [OTHER_KEY] and link.key_changes == 1
    assert link.signing is not None and link.signing.key == OTHER_KEY
    texts = [m.text for m in decode_signed(feed(core, link, 5, 40_000), OTHER_KEY)
             if m.get_type() == "STATUSTEXT"]
    assert texts == ["Signing key changed (saved)"]
    assert link.handle(arm(Sender(KEY, link_id=11)), SRC) == []  # the old key: refused
    assert link.signing.refused[sg.BAD_SIGNATURE] == 1 and core.state is State.DISARMED
    link.handle(arm(Sender(OTHER_KEY, link_id=11)), SRC)
    assert core.state is State.ARMED_IDLE


def test_setup_signing_that_cannot_be_saved_keeps_the_old_key() -> None:
    core, link, _ = make(lambda k: "Permission denied")
    feed(core, link, 10)
    link.handle(STATE_CHANGING["setup_signing"](Sender()), SRC)
    assert link.signing is not None and link.signing.key == KEY and link.key_changes == 0
    texts = [m.text for m in decode_signed(feed(core, link, 5, 40_000))
             if m.get_type() == "STATUSTEXT"]
    assert texts == ["Signing key not saved, kept old: Permission denied"]


def test_setup_signing_with_a_zero_key_and_without_signing_is_refused() -> None:
    core, link, _ = make()
    link.handle(Sender().enc(mav.MAVLink_setup_signing_message(1, 1, [0] * 32, 0)), SRC)
    assert link.signing is not None and link.signing.key == KEY
    plain_core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
    plain = GcsLink(plain_core)
    plain.handle(STATE_CHANGING["setup_signing"](Sender(None)), SRC)
    assert plain.signing is None
    assert [st.text for st in plain_core.status_texts] == ["SETUP_SIGNING ignored: signing is off"]


def test_without_a_key_nothing_is_checked_or_signed() -> None:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
    link = GcsLink(core)
    feed(core, link, 10)
    out = link.handle(arm(Sender(None)) + arm(Sender(OTHER_KEY)), SRC)
    assert link.valid == 2 and core.state is State.ARMED_IDLE
    assert all(not sg.is_signed(b) for _, b in out)


# --- the ground station's client with a key (its own sockets on loopback, no processes) ------

def test_gcs_client_signs_what_it_sends_and_drops_what_is_not_signed_with_the_key() -> None:
    from gcs.client import GcsClient
    from gcs.tlog import LINK_API

    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind(("127.0.0.1", 0))
    ap.settimeout(5.0)
    n = ports.find_free_instance(random.randint(400, 600))
    with GcsClient(n, autopilot_addr=ap.getsockname(), truth=False,
                   signing=sg.Signing(KEY, time.time)) as c:
        c.send_heartbeat()
        c.send_frames([c.codec.pack(mav.MAVLink_command_long_message, 1, 1, 400, 0, 1, 0, 0, 0,
                                    0, 0, 0)] * 3)
        got = [ap.recv(65535) for _ in range(2)]
        msgs = decode_signed(got, t_unix=time.time())
        assert [m.get_type() for m in msgs] == ["HEARTBEAT"] + ["COMMAND_LONG"] * 3
        codec = MavCodec(1, 1)
        good = sg.Signing(KEY, time.time, link_id=1)
        assert c._handle_datagram(good.sign(codec.heartbeat(autopilot=mav.MAV_AUTOPILOT_PX4)),
                                  LINK_API) == 1
        assert c.state.heartbeat_wall_s is not None
        forged = sg.Signing(OTHER_KEY, time.time, link_id=1)
        texts = [codec.pack(mav.MAVLink_statustext_message, 4, b"x", 0, 0) for _ in range(3)]
        assert c._handle_datagram(texts[0] + forged.sign(texts[1]), LINK_API) == 0
        assert c.signing_refused == 2 and c.state.statustexts == []
    ap.close()


# --- a real autopilot with a key (system) ----------------------------------------------------

class Pair:
    """Simulator and autopilot (with ``--signing-key``) on a free instance, a pymavlink client
    on the GCS link's default peer port (14550+N)."""

    def __init__(self, tmp: Path) -> None:
        mavutil.set_dialect("common")
        self.tmp = tmp
        self.key_file = tmp / "signing.key"
        self.key_file.write_text(KEY_HEX + "\n")
        self.stats = tmp / "stats.json"
        self.log_file = tmp / "autopilot.log"
        self.n = n = ports.find_free_instance(random.randint(100, 400))
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs_remote_port(n)}",
                                               source_system=255, source_component=190)
        self.sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal"])
        self.ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth",
                         "--signing-key", str(self.key_file), "--stats-out", str(self.stats),
                         "--params", str(tmp / "params.json"), "--log-level", "INFO"])
        self.out = b""

    def close(self) -> None:
        self.conn.close()
        stop(self.ap)
        stop(self.sim)

    def wait(self, pred: Callable[[Any], bool], timeout_s: float = 120.0,
             resend: Callable[[], None] | None = None) -> Any:
        """The first message that ``pred`` accepts (None after ``timeout_s``: generous, it
        bounds only a dead process), ``resend`` called every second meanwhile."""
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline:
            if resend is not None and time.monotonic() >= next_send:
                resend()
                next_send = time.monotonic() + 1.0
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is not None and pred(m):
                return m
        return None


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Pair]:
    p = Pair(tmp_path_factory.mktemp("signing"))
    try:
        # the loop's HEARTBEAT, ready to arm (the boot announcer's come from the first
        # second; a fresh clone compiles the kernels for minutes before the loop runs)
        if wait_autopilot(p.conn, 600.0, ready=True) is None:
            stop(p.ap)
            err = p.ap.stderr.read().decode() if p.ap.stderr else ""
            pytest.fail(f"no HEARTBEAT; autopilot stderr: {err[-2000:]}")
        yield p
    finally:
        p.close()


M = mavutil.mavlink


@pytest.mark.system
def test_unsigned_client_cannot_arm_or_set_a_parameter_and_is_counted(pair: Pair) -> None:
    conn = pair.conn
    hb = pair.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
    assert hb is not None and sg.is_signed(hb.get_msgbuf())  # signed, readable without a key

    def probe() -> None:
        conn.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        conn.mav.param_set_send(1, 1, b"EFL_KV", 4.5, M.MAV_PARAM_TYPE_REAL32)

    st = pair.wait(lambda m: m.get_type() == "SYS_STATUS" and m.errors_count1 >= 4,
                   resend=probe)
    assert st is not None, "the refusals were not counted in SYS_STATUS errors_count1"
    text = pair.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text.startswith("Signing:"),
                     resend=probe)
    assert text is not None and "refused (unsigned)" in text.text
    # nothing answered, nothing changed: everything from the next SYS_STATUS until one that
    # counts a probe more (its answers would have come before) and a HEARTBEAT
    seen: list[Any] = []
    counts: list[int] = []  # errors_count1 of the window's SYS_STATUS messages

    def handled(m: Any) -> bool:
        seen.append(m)
        if m.get_type() == "SYS_STATUS":
            counts.append(m.errors_count1)
        beat = m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
        return bool(counts) and counts[-1] >= counts[0] + 2 and (beat or any(
            b.get_type() == "HEARTBEAT" and b.get_srcComponent() == 1 for b in seen))

    assert pair.wait(handled, resend=probe) is not None, "the probes were not counted"
    assert not any(m.get_type() in ("COMMAND_ACK", "PARAM_VALUE") for m in seen)
    beats = [m for m in seen if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    assert beats and not any(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED for m in beats)


@pytest.mark.system
def test_signed_client_arms_sets_a_parameter_and_reads_signed_telemetry(pair: Pair) -> None:
    conn = pair.conn
    conn.setup_signing(KEY, sign_outgoing=True)
    pv = pair.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "EFL_KV",
                   resend=lambda: conn.mav.param_set_send(1, 1, b"EFL_KV", 5.5,
                                                          M.MAV_PARAM_TYPE_REAL32))
    assert pv is not None and pv.param_value == pytest.approx(5.5)
    ack = pair.wait(lambda m: m.get_type() == "COMMAND_ACK"
                    and m.command == M.MAV_CMD_COMPONENT_ARM_DISARM,
                    resend=lambda: conn.mav.command_long_send(
                        1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    att = pair.wait(lambda m: m.get_type() == "ATTITUDE")
    assert att is not None and att.get_signed()  # pymavlink checked it with the key
    assert conn.mav.signing.goodsig_count > 0 and conn.mav.signing.badsig_count == 0
    ack = pair.wait(lambda m: m.get_type() == "COMMAND_ACK"
                    and m.command == M.MAV_CMD_COMPONENT_ARM_DISARM,
                    resend=lambda: conn.mav.command_long_send(
                        1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED


@pytest.mark.system
def test_gcs_param_set_with_the_key_end_to_end(pair: Pair) -> None:
    def gcs(*argv: str, timeout: str = "30") -> tuple[int, str, str]:
        p = start(["-m", "gcs", *argv, "--instance", str(pair.n), "--timeout", timeout])
        out, err = p.communicate(timeout=120)
        return p.returncode, out.decode(), err.decode()

    code, out, err = gcs("param", "set", "EFL_KV", "6.5", "--signing-key", str(pair.key_file))
    assert code == 0, err
    assert out.strip() == "EFL_KV = 6.5"
    bad = pair.tmp / "bad.key"
    bad.write_text("not a key")
    code, out, err = gcs("param", "set", "EFL_KV", "7.5", "--signing-key", str(bad))
    assert code == 2 and err.count("\n") == 1 and "signing key" in err
    other = pair.tmp / "other.key"
    other.write_text(OTHER_KEY.hex())
    code, out, err = gcs("param", "get", "EFL_KV", "--signing-key", str(other), timeout="3")
    assert code != 0 and "not signed with this key" in err  # it hears nothing it accepts


@pytest.mark.system
def test_key_never_in_the_output_logs_or_statistics(pair: Pair) -> None:
    pair.conn.close()
    assert stop(pair.ap) == 0
    out = pair.ap.stdout.read() if pair.ap.stdout else b""
    err = pair.ap.stderr.read() if pair.ap.stderr else b""
    assert b"autopilot INFO" in err  # (it logged at INFO: the key file was named, not its key)
    stats = json.loads(pair.stats.read_text())
    assert stats["signing"]["refused"]["unsigned"] >= 4
    assert stats["signing"]["accepted_signed"] > 0
    files = [out, err, pair.stats.read_bytes()]
    files += [p.read_bytes() for p in pair.tmp.rglob("*") if p.is_file()
              and p.name not in ("signing.key", "other.key", "bad.key")]
    for blob in files:
        low = blob.lower()
        assert KEY_HEX.encode() not in low and KEY not in blob
        assert OTHER_KEY.hex().encode() not in low

"""The signing timestamp across a restart (protocols.signing, rule 6): the bound stored before
a timestamp is sent or accepted, the file beside the key, and a real autopilot that refuses,
after a restart, a frame captured before it."""

from __future__ import annotations

import os
import random
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")
from procs import start, stop  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from protocols import ports  # noqa: E402
from protocols import signing as sg  # noqa: E402
from protocols.dialect import eulerfl as mav  # noqa: E402
from protocols.mavlink import MavCodec  # noqa: E402

KEY = bytes(range(1, 33))
T0_UNIX = 1_800_000_000.0


class Clock:
    def __init__(self, t: float = T0_UNIX) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def signed_arm(t_unix: float, link_id: int = 7) -> bytes:
    m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    m.signing.secret_key = KEY
    m.signing.sign_outgoing = True
    m.signing.link_id = link_id
    m.signing.timestamp = sg.timestamp_from_unix(t_unix)
    b: bytes = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0,
                                                0, 0, 0, 0, 0).pack(m)
    return b


class Store:
    """A store in memory that records, at each call, whether the frame being judged was
    already recorded (it must not be: the bound is stored first)."""

    def __init__(self) -> None:
        self.bounds: list[int] = []
        self.signing: sg.Signing | None = None
        self.streams_at_store: list[int] = []

    def __call__(self, bound: int) -> None:
        self.bounds.append(bound)
        assert self.signing is not None
        self.streams_at_store.append(len(self.signing.streams))


def test_bound_is_stored_before_a_timestamp_is_accepted_and_a_restart_refuses_the_replay(
        ) -> None:
    clock = Clock()
    store = Store()
    v = sg.Signing(KEY, clock, store=store)
    store.signing = v
    frame = signed_arm(T0_UNIX)
    assert v.check(frame, 76) == sg.OK
    ts = sg.signature_fields(frame)[1]  # type: ignore[index]
    assert store.bounds == [ts + sg.STORE_AHEAD] and store.streams_at_store == [0]
    # restarted 5 s later, within the spec's minute: the replay is refused ...
    clock.t += 5.0
    after = sg.Signing(KEY, clock, restored=store.bounds[-1])
    assert after.check(frame, 76) == sg.REPLAY
    assert after.refused[sg.REPLAY] == 1 and after.streams == {}
    # ... where a restart that kept nothing takes it (the window the bound closes)
    assert sg.Signing(KEY, clock).check(frame, 76) == sg.OK
    # a frame signed after the restart passes, on that stream and on a new one
    assert after.check(signed_arm(clock.t), 76) == sg.OK
    assert after.check(signed_arm(clock.t, link_id=9), 76) == sg.OK


def test_outgoing_timestamps_stay_under_the_bound_and_go_on_above_it_after_a_restart() -> None:
    clock = Clock()
    bounds: list[int] = []
    s = sg.Signing(KEY, clock, store=bounds.append)
    codec = MavCodec(1, 1)
    sent = []
    for _ in range(100):  # 10 s of wall clock, 10 frames a second
        f = sg.signature_fields(s.sign(codec.heartbeat()))
        assert f is not None and f[1] <= bounds[-1]
        sent.append(f[1])
        clock.t += 0.1
    assert 9 <= len(bounds) <= 11  # one store per STORE_AHEAD of timestamps, not per frame
    clock.t -= 3600.0  # restarted with a clock an hour behind: still above every one sent
    again = sg.Signing(KEY, clock, restored=bounds[-1])
    f = sg.signature_fields(again.sign(codec.heartbeat()))
    assert f is not None and f[1] > max(sent)


def test_setup_signing_initial_timestamp_is_stored_first() -> None:
    bounds: list[int] = []
    s = sg.Signing(KEY, Clock(), store=bounds.append)
    far = sg.timestamp_from_unix(T0_UNIX + 1000.0)
    s.raise_timestamp(far)
    assert s.timestamp == far and bounds == [far + sg.STORE_AHEAD]
    s.raise_timestamp(far - 5)  # never back
    assert s.timestamp == far and len(bounds) == 1


def test_timestamp_file_round_trip_missing_corrupt_and_unwritable(tmp_path: Path) -> None:
    key_file = tmp_path / "signing.key"
    key_file.write_text(KEY.hex())
    warnings: list[str] = []
    clock = Clock()
    s = sg.open_signing(key_file, clock, warnings.append)
    ts_file = tmp_path / "signing.key.timestamp"
    assert not ts_file.exists() and s.restored == sg.timestamp_from_unix(T0_UNIX)
    frame = s.sign(MavCodec(1, 1).heartbeat())
    stored = sg.load_timestamp(ts_file)
    ts = sg.signature_fields(frame)[1]  # type: ignore[index]
    assert stored is not None and stored >= ts and warnings == []
    assert (ts_file.stat().st_mode & 0o777) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["signing.key",
                                                          "signing.key.timestamp"]
    assert sg.open_signing(key_file, clock, warnings.append).restored == stored
    # a corrupt file: one clear warning, and the clock now as the bound (refuse the past)
    for junk in (b"", b"twelve\n", b"-5\n", b"1.5\n", str(1 << 48).encode(), b"\xff\xfe",
                 b"9" * 100):
        ts_file.write_bytes(junk)
        warnings.clear()
        clock.t += 1.0
        again = sg.open_signing(key_file, clock, warnings.append)
        assert again.restored == sg.timestamp_from_unix(clock.t), junk
        assert len(warnings) == 1 and "not a timestamp" in warnings[0] and str(ts_file) in \
            warnings[0], junk
        assert again.check(frame, 0) == sg.REPLAY
    # a directory that cannot be written: said once, signing goes on
    ts_file.unlink()
    store = sg.TimestampFile(tmp_path / "no" / "such" / "dir" / "k", warnings.append)
    warnings.clear()
    s = sg.Signing(KEY, clock, restored=store.restore(clock), store=store)
    clock.t += 10.0
    for _ in range(3):
        assert sg.is_signed(s.sign(MavCodec(1, 1).heartbeat()))
        clock.t += 2.0
    assert store.failed_writes == 3 and len(warnings) == 1
    assert "cannot store the signing timestamp" in warnings[0]


def test_signing_is_light_to_import_and_its_constants_are_the_dialects() -> None:
    """The boot announcer signs before the dialect is loaded (autopilot.boot)."""
    import subprocess
    import sys

    code = ("import sys, protocols.signing, autopilot.boot; "
            "sys.exit('protocols.dialect.eulerfl' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0
    assert sg.RADIO_STATUS_ID == mav.MAVLINK_MSG_ID_RADIO_STATUS


# --- a real autopilot restarted (system) ---------------------------------------------------

M = mavutil.mavlink


class Ground:
    """A signed pymavlink ground station on the GCS link's default peer port (it answers
    the autopilot's address, learnt from the first datagram heard)."""

    def __init__(self, n: int, link_id: int) -> None:
        mavutil.set_dialect("common")
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs_remote_port(n)}",
                                               source_system=255, source_component=190)
        self.conn.setup_signing(KEY, sign_outgoing=True, link_id=link_id)

    def packed(self, msg: Any) -> bytes:
        b: bytes = msg.pack(self.conn.mav)
        self.conn.mav.seq = (self.conn.mav.seq + 1) % 256
        return b

    def wait(self, pred: Callable[[Any], bool], timeout_s: float,
             resend: bytes | Callable[[], bytes] | None = None) -> Any:
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline:
            if resend is not None and time.monotonic() >= next_send:
                self.conn.write(resend if isinstance(resend, bytes) else resend())
                next_send = time.monotonic() + 1.0
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is not None and pred(m):
                return m
        return None

    def close(self) -> None:
        self.conn.close()


def _param_set(g: Ground, value: float) -> bytes:
    return g.packed(mav.MAVLink_param_set_message(1, 1, b"EFL_KV", value,
                                                  mav.MAV_PARAM_TYPE_REAL32))


def _read(g: Ground) -> bytes:
    return g.packed(mav.MAVLink_param_request_read_message(1, 1, b"EFL_KV", -1))


def _kv(value: float) -> Callable[[Any], bool]:
    return lambda m: (m.get_type() == "PARAM_VALUE" and m.param_id == "EFL_KV"
                      and abs(m.param_value - value) < 1e-6)


@pytest.mark.system
def test_a_frame_captured_before_a_restart_is_refused_after_it(tmp_path: Path) -> None:
    """A signed PARAM_SET captured while the autopilot runs, the autopilot killed (SIGKILL)
    and restarted within the minute, the capture replayed on a stream that is new to the
    restarted process: refused (said in a STATUSTEXT), the parameter unchanged. The first
    thing the restarted process sends is its boot announcer's heartbeat, signed."""
    key_file = tmp_path / "signing.key"
    key_file.write_text(KEY.hex() + "\n")
    n = ports.find_free_instance(random.randint(100, 400))
    argv = ["-m", "autopilot", "--instance", str(n), "--signing-key", str(key_file),
            "--params", str(tmp_path / "params.json")]
    ground = Ground(n, link_id=7)
    thief = mav.MAVLink(None, srcSystem=255, srcComponent=190)  # another stream: link id 9
    thief.signing.secret_key, thief.signing.sign_outgoing, thief.signing.link_id = KEY, True, 9
    ap = start(argv)
    try:
        assert ground.wait(lambda m: m.get_type() == "HEARTBEAT", 60.0)  # (the announcer's)
        # (generous: a fresh clone compiles the kernels first)
        assert ground.wait(lambda m: m.get_type() == "PARAM_VALUE", 300.0,
                           resend=lambda: _read(ground))
        thief.signing.timestamp = sg.timestamp_from_unix(time.time())  # (after the start)
        captured = mav.MAVLink_param_set_message(1, 1, b"EFL_KV", 4.25,
                                                 mav.MAV_PARAM_TYPE_REAL32).pack(thief)
        assert ground.wait(_kv(4.25), 30.0, resend=captured)  # taken once, then replays
        assert ground.wait(_kv(5.75), 30.0, resend=lambda: _param_set(ground, 5.75))
        ap.kill()
        ap.wait(timeout=30)
        while ground.conn.recv_match(blocking=False) is not None:
            pass  # (what the killed process sent)
        ap = start(argv)
        first = ground.wait(lambda m: m.get_type() == "HEARTBEAT", 300.0)
        assert first is not None and first.get_signed()  # checked with the key by pymavlink
        assert first.system_status == M.MAV_STATE_BOOT and first.base_mode == 0  # announcer
        assert ground.wait(_kv(5.75), 300.0, resend=lambda: _read(ground))
        ground.conn.write(captured)
        text = ground.wait(lambda m: m.get_type() == "STATUSTEXT"
                           and m.text.startswith("Signing:"), 30.0)
        assert text is not None and "refused (replay)" in text.text
        assert ground.wait(_kv(5.75), 30.0, resend=lambda: _read(ground))
    finally:
        stop(ap)
        ground.close()

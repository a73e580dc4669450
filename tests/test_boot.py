"""The autopilot talks while it loads (autopilot.boot): the two messages it packs itself, the
announcer on its sockets, and the process: BOOT heartbeats first, a ground station that waits
through the loading, STANDBY only once the vehicle can arm."""

from __future__ import annotations

import contextlib
import itertools
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from procs import ROOT, start, stop

from autopilot import boot
from protocols import ports
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec


def _parse(data: bytes) -> list[object]:
    return list(MavCodec(255, 190).parse(data))


def test_boot_messages_are_the_codecs_bytes() -> None:
    # the constants are the dialect's ...
    assert boot.HEARTBEAT_ID == mav.MAVLINK_MSG_ID_HEARTBEAT
    assert mav.MAVLink_heartbeat_message.crc_extra == boot.HEARTBEAT_CRC_EXTRA
    assert boot.STATUSTEXT_ID == mav.MAVLINK_MSG_ID_STATUSTEXT
    assert mav.MAVLink_statustext_message.crc_extra == boot.STATUSTEXT_CRC_EXTRA
    assert (boot.MAV_TYPE_QUADROTOR, boot.MAV_AUTOPILOT_PX4, boot.MAV_STATE_BOOT,
            boot.MAV_SEVERITY_INFO) == (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
                                         mav.MAV_STATE_BOOT, mav.MAV_SEVERITY_INFO)
    # ... and the frames are byte for byte what the project codec packs
    codec = MavCodec(1, 1)
    codec.mav.seq = 7
    want = codec.pack(mav.MAVLink_heartbeat_message, mav.MAV_TYPE_QUADROTOR,
                      mav.MAV_AUTOPILOT_PX4, 0, 0, mav.MAV_STATE_BOOT, 3)
    assert boot.boot_heartbeat(7) == want
    codec.mav.seq = 200
    want = codec.pack(mav.MAVLink_statustext_message, mav.MAV_SEVERITY_INFO,
                      b"Booting: loading compiled kernels", 0, 0)
    assert boot.boot_statustext("Booting: loading compiled kernels", 200) == want
    long = boot.boot_statustext("x" * 80, 0)  # cut to the field's 50 characters
    (msg,) = _parse(long)
    assert msg.text == "x" * 50  # type: ignore[attr-defined]


def test_kernel_cache_cold(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert boot.kernel_cache_cold(tmp_path)
    (tmp_path / "__pycache__").mkdir()
    (tmp_path / "__pycache__" / "frame.frame-417.py311.nbi").write_bytes(b"")
    assert not boot.kernel_cache_cold(tmp_path)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "elsewhere"))
    assert boot.kernel_cache_cold(tmp_path)


def _listener(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((ports.LOCALHOST, port))
    s.settimeout(30.0)
    return s


def test_announcer_sends_boot_heartbeats_and_hands_over_its_sockets() -> None:
    n = ports.find_free_instance(300)
    rx = _listener(ports.api_remote_port(n))
    ann = boot.BootAnnouncer(ports.LOCALHOST, n, text="Booting: test").start()
    try:
        got: list[object] = []
        while not any(m.get_type() == "STATUSTEXT" for m in got):  # type: ignore[attr-defined]
            got += _parse(rx.recv(2048))
        hb = next(m for m in got if m.get_type() == "HEARTBEAT")  # type: ignore[attr-defined]
        assert hb.system_status == mav.MAV_STATE_BOOT and hb.base_mode == 0  # type: ignore[attr-defined]
        assert hb.custom_mode == 0  # type: ignore[attr-defined]
        ann.stop()
        # the sockets stay bound to the autopilot's ports for the loop
        assert ann.gcs_sock.getsockname()[1] == ports.gcs_local_port(n)
        assert ann.api_sock.getsockname()[1] == ports.api_local_port(n)
        # a datagram sent meanwhile waits in the socket for the loop
        rx.sendto(b"hello", (ports.LOCALHOST, ports.api_local_port(n)))
        ann.api_sock.settimeout(5.0)
        assert ann.api_sock.recv(64) == b"hello"
    finally:
        ann.close()
        rx.close()


KEY = bytes(range(1, 33))


def test_announcer_with_a_key_signs_what_it_sends_and_the_loop_takes_its_state_over(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from protocols.signing import KEY_FILE_ENV, Signing

    monkeypatch.delenv(KEY_FILE_ENV, raising=False)
    key_file = tmp_path / "k.key"
    key_file.write_text(KEY.hex())
    n = ports.find_free_instance(330)
    rx = _listener(ports.gcs_remote_port(n))
    ann = boot.start_announcer(["--instance", str(n), "--signing-key", str(key_file)])
    assert ann is not None and ann.signing is not None
    try:
        ground = mav.MAVLink(None, 255, 190)  # pymavlink, checking signatures with the key
        ground.signing.secret_key = KEY
        got: list[object] = []
        stamps: list[int] = []
        # the first heartbeat comes from this process, the next ones from the announcing
        # child: one stream of timestamps
        while sum(m.get_type() == "HEARTBEAT" for m in got) < 3:  # type: ignore[attr-defined]
            data = rx.recv(2048)
            assert Signing(KEY, time.time).check(data, data[7]) == ""
            stamps.append(int.from_bytes(data[-12:-6], "little"))
            got += ground.parse_buffer(data) or []
        assert stamps == sorted(set(stamps))
        assert any(m.get_type() == "STATUSTEXT" for m in got)  # type: ignore[attr-defined]
        hb = next(m for m in got if m.get_type() == "HEARTBEAT")  # type: ignore[attr-defined]
        assert hb.get_signed() and hb.system_status == mav.MAV_STATE_BOOT  # type: ignore[attr-defined]
        assert hb.base_mode == 0  # type: ignore[attr-defined]
        assert ground.signing.goodsig_count == len(got) and ground.signing.badsig_count == 0
        ann.stop()  # (the child has exited: whatever it sent is in rx's buffer)
        rx.setblocking(False)
        with contextlib.suppress(BlockingIOError):
            while data := rx.recv(2048):
                stamps.append(int.from_bytes(data[-12:-6], "little"))
                got += ground.parse_buffer(data) or []
        # the loop signs on with the announcer's state: one stream, increasing timestamps
        path, signing = boot.signing_from_option(key_file, ann)
        assert path == key_file and signing is ann.signing
        assert signing.timestamp >= stamps[-1]  # (the child's last one, handed back)
        assert ann.next_seq == (got[-1].get_seq() + 1) & 0xFF  # type: ignore[attr-defined]
        other = tmp_path / "other.key"
        other.write_text(KEY.hex())
        assert boot.signing_from_option(other, ann)[1] is not ann.signing
    finally:
        ann.close()
        rx.close()
    # with a key that cannot be read, nothing is announced (main says why, exit 2)
    assert boot.start_announcer(["--instance", str(n), "--signing-key",
                                 str(tmp_path / "missing.key")]) is None


def test_start_announcer_gives_up_quietly_on_what_main_reports(
        monkeypatch: pytest.MonkeyPatch) -> None:
    assert boot.start_announcer(["--instance", "-3"]) is None  # main says why, exit 2
    from protocols.signing import KEY_FILE_ENV

    n0 = ports.find_free_instance(305)
    assert boot.start_announcer(["--instance", str(n0), "--signing-key", "k.key"]) is None
    monkeypatch.setenv(KEY_FILE_ENV, "k.key")
    assert boot.start_announcer(["--instance", str(n0)]) is None
    monkeypatch.delenv(KEY_FILE_ENV)
    n = ports.find_free_instance(310)
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind((ports.LOCALHOST, ports.gcs_local_port(n)))
    try:
        assert boot.start_announcer(["--instance", str(n)]) is None
    finally:
        taken.close()
    with pytest.raises(boot.OptionError, match="already in use"):
        s = boot.bind_udp(ports.LOCALHOST, 0, "x")
        try:
            boot.bind_udp(ports.LOCALHOST, s.getsockname()[1], "x")
        finally:
            s.close()


@pytest.mark.system
def test_process_talks_first_and_a_ground_station_waits_through_loading(tmp_path: Path) -> None:
    """The first datagram from a starting autopilot is a BOOT heartbeat without a mode; `gcs
    param get` started at the same moment waits through the loading and gets its answer; the
    loop's heartbeat says BOOT while no sensor data came (it cannot arm), never STANDBY."""
    n = ports.find_free_instance(320)
    rx = _listener(ports.gcs_remote_port(n))
    rx.settimeout(300.0)  # generous: a first run compiles the kernels on a loaded machine
    ap = start(["-m", "autopilot", "--instance", str(n)])
    try:
        first = _parse(rx.recv(2048))[0]
        assert first.get_type() == "HEARTBEAT"  # type: ignore[attr-defined]
        assert first.system_status == mav.MAV_STATE_BOOT  # type: ignore[attr-defined]
        assert not first.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # type: ignore[attr-defined]
        got = subprocess.run(
            [sys.executable, "-m", "gcs", "param", "get", "MAV_SYS_ID", "--instance", str(n)],
            cwd=ROOT, capture_output=True, text=True, timeout=900)
        assert got.returncode == 0, got.stderr
        assert got.stdout.split() == ["MAV_SYS_ID", "=", "1"]
        # the loop is up now (it answered): its heartbeats carry a mode, and say BOOT while
        # the vehicle cannot arm (no simulator: no sensor data)
        deadline = time.monotonic() + 300.0
        loop_hbs: list[object] = []
        while len(loop_hbs) < 2 and time.monotonic() < deadline:
            for m in _parse(rx.recv(2048)):
                if m.get_type() == "HEARTBEAT" and m.base_mode & 1:  # type: ignore[attr-defined]
                    loop_hbs.append(m)
        assert len(loop_hbs) == 2
        assert all(m.system_status == mav.MAV_STATE_BOOT for m in loop_hbs)  # type: ignore[attr-defined]
    finally:
        assert stop(ap) in (0, 130)
        rx.close()


def test_compile_text_fits_a_statustext() -> None:
    assert boot.compile_text(37, 152, "ekf", 64.4) == "Booting: compiling 37/152 (ekf), 64 s"
    longest = boot.compile_text(999, 999, "x" * 40, 9999.0)
    assert len(longest) <= 50 and "(xxxxxxxxxxxx)" in longest
    assert boot.compile_text(5, 3, "frame", 1.0).startswith("Booting: compiling 5/5 ")


def test_compile_watch_says_each_kernel_compiled_until_closed(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import numba

    said: list[str] = []
    monkeypatch.setattr(boot, "KERNEL_PACKAGES", (*boot.KERNEL_PACKAGES, "test_boot"))
    clock = itertools.chain([10.0, 11.0], itertools.repeat(11.2))
    watch = boot.CompileWatch(said.append, clock=lambda: next(clock), every_s=0.5)
    try:
        @numba.njit(cache=False)
        def twice(x: float) -> float:
            return 2.0 * x

        @numba.njit(cache=False)
        def thrice(x: float) -> float:
            return twice(x) + x

        assert thrice(1.0) == 3.0  # compiles thrice, and twice inside it
        assert len(watch.begun) == 2
        # the first at once; the second 1 s later; its group is this module
        assert said[0].startswith("Booting: compiling 1/") and said[0].endswith("0 s")
        assert said[1].startswith("Booting: compiling 2/")
        assert "(test_boot), 1 s" in said[1]  # (this module's kernels counted as the loop's)
        n = int(said[1].split("/")[1].split()[0])
        assert n == watch.kernels() > 0  # the loaded autopilot and protocols kernels
        assert thrice(2.0) == 6.0  # (compiled already: no event)
        assert len(said) == 2
    finally:
        watch.close()

    @numba.njit(cache=False)
    def later(x: float) -> float:
        return x

    assert later(1.0) == 1.0
    assert len(said) == 2 and len(watch.begun) == 2  # closed: not heard


@pytest.mark.system
def test_warm_cache_compiles_the_kernels_and_exits_without_binding_a_port() -> None:
    n = ports.find_free_instance(340)
    taken = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for s, port in zip(taken, (ports.gcs_local_port(n), ports.simulator_port(n)), strict=True):
        s.bind((ports.LOCALHOST, port))  # a flying instance's ports
    try:
        for proc in ("autopilot", "simulator"):
            got = subprocess.run([sys.executable, "-m", proc, "--warm-cache", "--instance",
                                  str(n)], cwd=ROOT, capture_output=True, text=True,
                                 timeout=1800)
            assert got.returncode == 0, got.stderr
            assert f"{proc}: kernels ready in numba's cache" in got.stderr
    finally:
        for s in taken:
            s.close()


def test_ground_station_hears_the_boot_text_that_came_with_the_first_heartbeat() -> None:
    from gcs.client import GcsClient, GcsError

    n = ports.find_free_instance(350)
    with GcsClient(n, truth=False) as client:
        ann = boot.BootAnnouncer(ports.LOCALHOST, n, text="Booting: compiling 3/9 (ekf), 4 s")
        ann.start()
        try:
            said: list[str] = []
            with pytest.raises(GcsError, match="still loading"):  # (it loads for ever)
                client.wait_heartbeat(5.0, load_limit_s=0.5, on_text=said.append)
            assert said[:1] == ["Booting: compiling 3/9 (ekf), 4 s"]  # (then its repeats)
        finally:
            ann.close()


def test_announcement_keeps_its_period_says_a_new_text_at_once_and_travels_as_json() -> None:
    import json

    ann = boot.Announcement(text="Booting: a")

    def kinds(now_s: float) -> list[str]:
        return [m.get_type() for m in _parse(b"".join(ann.due(now_s)))]  # type: ignore[attr-defined]

    assert kinds(100.0) == ["HEARTBEAT", "STATUSTEXT"]
    assert kinds(100.5) == []
    assert kinds(101.2) == ["HEARTBEAT"]  # (due at 101: the next at 102, not 102.2)
    assert ann.next_s == 102.0
    ann.say("Booting: b")
    assert kinds(101.3) == ["STATUSTEXT"]  # a new text at once, between heartbeats
    assert kinds(104.5) == ["HEARTBEAT"]  # late by more than a period: from now on
    assert ann.next_s == 105.5
    assert kinds(111.4) == ["HEARTBEAT", "STATUSTEXT"]  # the text again after 10 s
    twin = boot.Announcement.from_state(json.loads(json.dumps(ann.state())), None)
    twin.say("Booting: c")
    ann.say("Booting: c")
    assert twin.due(112.0) == ann.due(112.0) != []  # (the same bytes: sequence, text)
    assert twin.due(112.5) == ann.due(112.5) != []  # (the same schedule)
    (msg,) = _parse(ann.ended())
    assert msg.severity == mav.MAV_SEVERITY_CRITICAL  # type: ignore[attr-defined]
    assert msg.text == boot.ENDED_TEXT  # type: ignore[attr-defined]

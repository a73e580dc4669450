"""The autopilot's first second: it talks before its kernels are loaded.

Loading the compiled kernels takes about 3 s with a warm cache and a minute or two on a
machine's first run (numba compiles them). PX4 announces itself while it starts; so does this
autopilot. ``python -m autopilot`` starts a ``BootAnnouncer`` before it imports anything heavy
(the generated dialect alone takes ~1 s to import): it binds the two ground ports, sends a
HEARTBEAT every second (MAV_STATE_BOOT, base_mode 0: no mode yet) to the ground stations'
default ports and a STATUSTEXT that says what it is waiting for, until the loop takes the
sockets over after its warm-up. With signing (``--signing-key`` or the environment's key file)
it opens the signing state first (``signing_from_option``: the key and its stored timestamp)
and signs what it sends with it; the loop then takes that same state over, so the timestamps
of the one stream go on increasing. Datagrams that arrive meanwhile stay queued in the
sockets and are answered then. After that the loop's own heartbeat says MAV_STATE_BOOT (with
its mode) until the vehicle can arm, then STANDBY (``state_machine.system_status``).

This module imports only the standard library, fastcrc and the light ``protocols`` modules
(``protocols.signing`` loads the dialect only to sign its messages, never these two).
The two messages it sends are packed here with their wire layout from common.xml;
tests/test_boot.py checks them byte for byte against the project codec.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import socket
import struct
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from protocols import ports
from protocols.cli_args import instance_number
from protocols.mavframe import frame_v2
from protocols.signing import KEY_FILE_ENV, KeyFileError, Signing, open_signing

log = logging.getLogger("autopilot.boot")


class OptionError(Exception):
    """A command-line option the autopilot cannot run with (one line, exit code 2)."""


def add_link_options(p: argparse.ArgumentParser) -> None:
    """``--instance`` and ``--bind``: the options that choose the autopilot's ports."""
    p.add_argument("--instance", type=instance_number, default=0, help="SITL instance N (ports +N)")
    p.add_argument("--bind", default=ports.LOCALHOST, help="address to bind and talk on")


RCVBUF_BYTES = 4 * 1024 * 1024  # receive buffer of each link: a ground station sends a whole
# trajectory at once (thousands of setpoints); with the default ~200 kB a loaded autopilot that
# drained it too slowly dropped setpoints, and the commands sent behind them


def bind_udp(host: str, port: int, what: str) -> socket.socket:
    """A non-blocking UDP socket bound to ``host:port`` with a large receive buffer;
    ``OptionError`` saying why when it cannot be bound."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError as e:
        s.close()
        if e.errno in (98, 48):  # EADDRINUSE (Linux, BSD)
            raise OptionError(f"UDP port {port} on {host} ({what}) is already in use; "
                              "another instance? choose --instance N") from None
        raise OptionError(f"cannot bind {what} to {host}:{port}: {e.strerror}") from None
    s.setblocking(False)
    with contextlib.suppress(OSError):  # capped by net.core.rmem_max; the default if refused
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
    return s


# common.xml: HEARTBEAT (id 0) and STATUSTEXT (id 253), their CRC_EXTRA and wire layouts.
HEARTBEAT_ID, HEARTBEAT_CRC_EXTRA = 0, 50
STATUSTEXT_ID, STATUSTEXT_CRC_EXTRA = 253, 83
_HEARTBEAT = struct.Struct("<IBBBBB")  # custom_mode, type, autopilot, base_mode, status, version
_STATUSTEXT = struct.Struct("<B50sHB")  # severity, text, id, chunk_seq
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MAV_STATE_BOOT = 1
MAV_SEVERITY_INFO = 6
MAVLINK_VERSION = 3

PERIOD_S = 1.0  # a HEARTBEAT every second, as the loop sends them
TEXT_PERIOD_S = 10.0  # the STATUSTEXT again every this many seconds while loading


def boot_heartbeat(seq: int, system_id: int = 1, component_id: int = 1) -> bytes:
    """HEARTBEAT of an autopilot that is loading: MAV_STATE_BOOT, no mode (base_mode 0)."""
    payload = _HEARTBEAT.pack(0, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, 0, MAV_STATE_BOOT,
                              MAVLINK_VERSION)
    return frame_v2(HEARTBEAT_ID, HEARTBEAT_CRC_EXTRA, payload, seq, system_id, component_id)


def boot_statustext(text: str, seq: int, system_id: int = 1, component_id: int = 1) -> bytes:
    """STATUSTEXT (INFO) of ``text`` (ASCII, cut to 50 characters)."""
    raw = text.encode("ascii", errors="replace")[:50]
    payload = _STATUSTEXT.pack(MAV_SEVERITY_INFO, raw, 0, 0)
    return frame_v2(STATUSTEXT_ID, STATUSTEXT_CRC_EXTRA, payload, seq, system_id, component_id)


def kernel_cache_cold(package_dir: Path | None = None) -> bool:
    """True when the frame kernel has no numba cache yet (this machine's first run compiles
    every kernel: a minute or two). Looks where numba puts it: ``NUMBA_CACHE_DIR`` if set,
    else the package's ``__pycache__``."""
    root = package_dir if package_dir is not None else Path(__file__).resolve().parent
    cache_dir = os.environ.get("NUMBA_CACHE_DIR")
    where = Path(cache_dir) if cache_dir else root / "__pycache__"
    try:
        return next(where.rglob("frame.frame-*.nbi"), None) is None
    except OSError:
        return True


def loading_text(cold: bool) -> str:
    return ("Booting: compiling kernels, first run (minutes)" if cold
            else "Booting: loading compiled kernels")


class BootAnnouncer:
    """The ground sockets, bound, and a thread that announces the boot on them until
    ``stop``. The loop then owns the sockets (``gcs_sock``, ``api_sock``)."""

    def __init__(self, host: str, instance: int, *, system_id: int = 1,
                 component_id: int = 1, text: str = "", signing: Signing | None = None,
                 key_path: Path | None = None) -> None:
        self.host = host
        self.instance = instance
        self.signing = signing  # (what it sends is signed with it; the loop takes it over)
        self.key_path = key_path
        self.gcs_sock = bind_udp(host, ports.gcs_local_port(instance), "GCS link")
        try:
            self.api_sock = bind_udp(host, ports.api_local_port(instance), "API link")
        except OptionError:
            self.gcs_sock.close()
            raise
        self._targets = [(self.gcs_sock, (host, ports.gcs_remote_port(instance))),
                         (self.api_sock, (host, ports.api_remote_port(instance)))]
        self._ids = (system_id, component_id)
        self._seq = 0
        self._text = text
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="boot-announcer", daemon=True)
        self.sent = 0  # datagrams sent (for tests)

    def start(self) -> BootAnnouncer:
        self._thread.start()
        return self

    def say(self, text: str) -> None:
        """The STATUSTEXT to send from now on (sent at once, then every TEXT_PERIOD_S)."""
        with self._lock:
            self._text = text

    def stop(self) -> None:
        """Stop announcing (the sockets stay open: the loop owns them now)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()

    def close(self) -> None:
        self.stop()
        self.gcs_sock.close()
        self.api_sock.close()

    def _send(self, data: bytes, crc_extra: int) -> None:
        if self.signing is not None:
            data = self.signing.sign_frame(data, crc_extra)
        for sock, addr in self._targets:
            with contextlib.suppress(OSError):  # nobody listening yet: ICMP, ignored
                sock.sendto(data, addr)
                self.sent += 1

    def _run(self) -> None:
        said = ""
        said_at = -TEXT_PERIOD_S
        while True:
            now = time.monotonic()
            self._send(boot_heartbeat(self._seq, *self._ids), HEARTBEAT_CRC_EXTRA)
            self._seq = (self._seq + 1) & 0xFF
            with self._lock:
                text = self._text
            if text and (text != said or now - said_at >= TEXT_PERIOD_S):
                self._send(boot_statustext(text, self._seq, *self._ids), STATUSTEXT_CRC_EXTRA)
                self._seq = (self._seq + 1) & 0xFF
                said, said_at = text, now
            if self._stop.wait(PERIOD_S):
                return


def start_announcer(argv: Sequence[str]) -> BootAnnouncer | None:
    """The announcer for the ports ``argv`` chooses, started and with its first STATUSTEXT
    (also on stderr); None when the options or the ports are not usable (``main`` then says
    why, with the full parser)."""
    p = argparse.ArgumentParser(add_help=False, exit_on_error=False)
    add_link_options(p)
    p.add_argument("--signing-key", default=None)
    try:
        args, _ = p.parse_known_args(list(argv))
    except (argparse.ArgumentError, SystemExit, ValueError):
        return None
    try:
        key_path, signing = signing_from_option(
            None if args.signing_key is None else Path(args.signing_key))
    except KeyFileError:
        return None
    cold = kernel_cache_cold()
    text = loading_text(cold)
    try:
        ann = BootAnnouncer(args.bind, args.instance, text=text, signing=signing,
                            key_path=key_path)
    except (OptionError, OSError, ValueError):
        return None
    if cold and sys.stderr.isatty():  # (a person at a terminal; a pipe gets the STATUSTEXT)
        print(f"autopilot: {text[len('Booting: '):]}; heartbeats say MAV_STATE_BOOT meanwhile",
              file=sys.stderr, flush=True)
    return ann.start()


def signing_from_option(path: Path | None, boot: BootAnnouncer | None = None
                        ) -> tuple[Path | None, Signing | None]:
    """The key file (``--signing-key``, else ``$EULERFL_SIGNING_KEY_FILE``) and the signing
    state of its key, its timestamp kept beside it across restarts
    (``protocols.signing.open_signing``); (None, None): signing off. The state ``boot`` opened
    for the same file is taken over, not opened again. Raises ``KeyFileError``."""
    if path is None and os.environ.get(KEY_FILE_ENV):
        path = Path(os.environ[KEY_FILE_ENV])
    if path is None:
        return None, None
    if boot is not None and boot.signing is not None and boot.key_path == path:
        return path, boot.signing
    return path, open_signing(path, time.time, log.warning)

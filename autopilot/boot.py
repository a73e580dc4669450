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

While numba compiles (a cold cache), ``CompileWatch`` turns its compile events into the text
``Booting: compiling k/n (group), t s``, sent as the STATUSTEXT (and every 10 s on a
terminal's stderr). ``--warm-cache`` announces nothing: it compiles the kernels into numba's
cache and exits (``autopilot.loop.warm_cache``; make's install step runs it).

This module imports only the standard library, fastcrc and the light ``protocols`` modules
(``protocols.signing`` loads the dialect only to sign its messages, never these two).
The two messages it sends are packed here with their wire layout from common.xml;
tests/test_boot.py checks them byte for byte against the project codec.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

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
ECHO_PERIOD_S = 10.0  # the compiling's progress on a terminal's stderr: a line this often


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


KERNEL_PACKAGES = ("autopilot", "protocols")  # the packages whose numba kernels the loop loads
GROUP_CHARS = 12  # a kernel group's name, cut to this (the text fits STATUSTEXT's 50)


def compile_text(k: int, n: int, group: str, elapsed_s: float) -> str:
    """``Booting: compiling 37/152 (ekf), 64 s``: the ``k``-th of ``n`` kernels is being
    compiled, of the module ``group``, ``elapsed_s`` seconds since the compiling began."""
    return f"Booting: compiling {k}/{max(k, n)} ({group[:GROUP_CHARS]}), {elapsed_s:.0f} s"


class CompileWatch:
    """numba's compile events (``numba:compile``: a kernel compiled, not loaded from the
    cache) said through ``say`` as ``compile_text``: k the ``KERNEL_PACKAGES`` kernels whose
    compiling has begun, n the kernels (numba dispatchers) of the loaded ``KERNEL_PACKAGES``
    modules (not all of which the loop calls), the group the module of the one begun last;
    numba's own overloads compiled meanwhile only advance the seconds. A warm cache fires no
    event: nothing said.
    Said at most every ``every_s`` seconds (the announcer sends a text once a second)."""

    def __init__(self, say: Callable[[str], None], clock: Callable[[], float] = time.monotonic,
                 every_s: float = 0.5) -> None:
        from numba.core import event  # (numba: only once the announcer runs)
        from numba.core.dispatcher import Dispatcher

        self._event = event
        self._dispatcher_type = Dispatcher
        self.say = say
        self.clock = clock
        self.every_s = every_s
        self.begun: set[int] = set()  # (ids of the KERNEL_PACKAGES kernels compiled)
        self.group = ""
        self.t0: float | None = None
        self._said_at = -math.inf
        self._n_modules = -1
        self._n = 0
        outer = self

        class _Listener(event.Listener):
            def on_start(self, ev: Any) -> None:
                outer.on_compile(ev.data["dispatcher"])

            def on_end(self, ev: Any) -> None:
                pass

        self._listener = _Listener()
        event.register("numba:compile", self._listener)

    def kernels(self) -> int:
        """The number of kernels in the loaded ``KERNEL_PACKAGES`` modules (recounted when
        modules were imported since)."""
        mods = [m for name, m in list(sys.modules.items())
                if m is not None and name.split(".", 1)[0] in KERNEL_PACKAGES]
        if len(mods) != self._n_modules:
            self._n_modules = len(mods)
            self._n = sum(isinstance(v, self._dispatcher_type)
                          for m in mods for v in list(vars(m).values()))
        return self._n

    def on_compile(self, dispatcher: Any) -> None:
        now = self.clock()
        if self.t0 is None:
            self.t0 = now
        module = getattr(dispatcher.py_func, "__module__", None) or ""
        if module.split(".", 1)[0] in KERNEL_PACKAGES:  # (not numba's own overloads)
            self.begun.add(id(dispatcher))
            self.group = module.rsplit(".", 1)[-1]
        if now - self._said_at < self.every_s or not self.begun:
            return
        self._said_at = now
        self.say(compile_text(len(self.begun), self.kernels(), self.group, now - self.t0))

    def close(self) -> None:
        self._event.unregister("numba:compile", self._listener)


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
        self._watch: CompileWatch | None = None
        self.sent = 0  # datagrams sent (for tests)

    def start(self) -> BootAnnouncer:
        self._thread.start()
        return self

    def say(self, text: str) -> None:
        """The STATUSTEXT to send from now on (sent at once, then every TEXT_PERIOD_S)."""
        with self._lock:
            self._text = text

    def watch_compiles(self, echo: TextIO | None = None) -> None:
        """Say the kernels' compiling as it goes (``CompileWatch``), also on ``echo`` (every
        ``ECHO_PERIOD_S``), until ``stop``."""
        echoed_at = -math.inf

        def say(text: str) -> None:
            nonlocal echoed_at
            self.say(text)
            now = time.monotonic()
            if echo is not None and now - echoed_at >= ECHO_PERIOD_S:
                echoed_at = now
                print(f"autopilot: {text[len('Booting: '):]}", file=echo, flush=True)

        self._watch = CompileWatch(say)

    def stop(self) -> None:
        """Stop announcing (the sockets stay open: the loop owns them now)."""
        if self._watch is not None:
            self._watch.close()
            self._watch = None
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
    (also on stderr), watching the kernels compile; None with ``--warm-cache`` and when the
    options or the ports are not usable (``main`` then says why, with the full parser)."""
    p = argparse.ArgumentParser(add_help=False, exit_on_error=False)
    add_link_options(p)
    p.add_argument("--signing-key", default=None)
    p.add_argument("--warm-cache", action="store_true")
    try:
        args, _ = p.parse_known_args(list(argv))
    except (argparse.ArgumentError, SystemExit, ValueError):
        return None
    if args.warm_cache:  # (it binds no port and flies nothing: no one to announce to)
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
    tty = sys.stderr.isatty()  # (a person at a terminal; a pipe gets the STATUSTEXTs)
    if cold and tty:
        print(f"autopilot: {text[len('Booting: '):]}; heartbeats say MAV_STATE_BOOT meanwhile",
              file=sys.stderr, flush=True)
    ann.start()
    ann.watch_compiles(sys.stderr if tty else None)
    return ann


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

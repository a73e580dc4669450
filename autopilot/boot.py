"""The autopilot's first second: it talks before its kernels are loaded.

Loading the compiled kernels takes about 3 s with a warm cache and a minute or two on a
machine's first run (numba compiles them). PX4 announces itself while it starts; so does this
autopilot. ``python -m autopilot`` starts a ``BootAnnouncer`` before it imports anything heavy
(the generated dialect alone takes ~1 s to import): it binds the two ground ports, sends a
HEARTBEAT every second (MAV_STATE_BOOT, base_mode 0: no mode yet) to the ground stations'
default ports and a STATUSTEXT that says what it is waiting for, until the loop takes the
sockets over after its warm-up. The sending is done by a small child process that shares the
two sockets (``BootAnnouncer``: numba's compiler holds the GIL for seconds, a thread could
not send meanwhile); it exits when the loop takes over, and when this process dies it says so
(``ENDED_TEXT``) and exits. With signing (``--signing-key`` or the environment's key file)
the signing state is opened first (``signing_from_option``: the key and its stored timestamp)
and what is sent is signed with it, in the child with the same key and link id; the loop then
takes that state over with the child's last timestamp, so the timestamps of the one stream go
on increasing. Datagrams that arrive meanwhile stay queued in the sockets and are answered
then. After that the loop's own heartbeat says MAV_STATE_BOOT (with its mode) until the
vehicle can arm, then STANDBY (``state_machine.system_status``).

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
import json
import logging
import math
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from protocols import ports
from protocols.cli_args import instance_number
from protocols.mavframe import frame_v2
from protocols.signing import (
    KEY_FILE_ENV,
    KeyFileError,
    Signing,
    TimestampFile,
    open_signing,
)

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
MAV_SEVERITY_CRITICAL = 2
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


def boot_statustext(text: str, seq: int, system_id: int = 1, component_id: int = 1,
                    severity: int = MAV_SEVERITY_INFO) -> bytes:
    """STATUSTEXT of ``text`` (ASCII, cut to 50 characters)."""
    raw = text.encode("ascii", errors="replace")[:50]
    payload = _STATUSTEXT.pack(severity, raw, 0, 0)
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


class Announcement:
    """What a booting autopilot sends and when, no IO: a HEARTBEAT every ``PERIOD_S`` (each
    one ``PERIOD_S`` after the last, or at once when that time has passed by a whole period),
    the STATUSTEXT at once when it changes and again with a heartbeat every
    ``TEXT_PERIOD_S``; each frame signed with ``signing`` if given. ``state`` and
    ``from_state`` carry it from one process to the other (``BootAnnouncer``)."""

    def __init__(self, system_id: int = 1, component_id: int = 1, text: str = "",
                 signing: Signing | None = None) -> None:
        self.ids = (system_id, component_id)
        self.signing = signing
        self.seq = 0
        self.next_s = -math.inf  # (monotonic s of the next heartbeat; a shared clock)
        self.text = text
        self.said = ""
        self.said_at_s = -math.inf

    def say(self, text: str) -> None:
        self.text = text.replace("\n", " ")

    def due(self, now_s: float) -> list[bytes]:
        """The frames to send at ``now_s`` (monotonic s)."""
        out: list[bytes] = []
        beat = now_s >= self.next_s
        if beat:
            out.append(self._frame(boot_heartbeat(self.seq, *self.ids), HEARTBEAT_CRC_EXTRA))
            late = now_s - self.next_s >= PERIOD_S
            self.next_s = now_s + PERIOD_S if late else self.next_s + PERIOD_S
        if self.text and (self.text != self.said or
                          (beat and now_s - self.said_at_s >= TEXT_PERIOD_S)):
            out.append(self._frame(boot_statustext(self.text, self.seq, *self.ids),
                                   STATUSTEXT_CRC_EXTRA))
            self.said, self.said_at_s = self.text, now_s
        return out

    def ended(self) -> bytes:
        """The last frame: the process it announced has ended while it booted."""
        return self._frame(boot_statustext(ENDED_TEXT, self.seq, *self.ids,
                                           severity=MAV_SEVERITY_CRITICAL),
                           STATUSTEXT_CRC_EXTRA)

    def _frame(self, frame: bytes, crc_extra: int) -> bytes:
        self.seq = (self.seq + 1) & 0xFF
        return frame if self.signing is None else self.signing.sign_frame(frame, crc_extra)

    def state(self) -> dict[str, Any]:
        """What another process needs to go on with it (JSON): the schedule, the text, the
        sequence number, and the signing key (hex), link id and timestamp (not its store)."""
        sig = self.signing
        return {"ids": list(self.ids), "seq": self.seq, "next_s": self.next_s,
                "text": self.text, "said": self.said, "said_at_s": self.said_at_s,
                "key": None if sig is None else sig.key.hex(),
                "link_id": 0 if sig is None else sig.link_id,
                "timestamp": 0 if sig is None else sig.timestamp}

    @classmethod
    def from_state(cls, state: dict[str, Any], store: Callable[[int], None] | None
                   ) -> Announcement:
        """The announcement ``state`` describes, its signing (if any) continuing the same
        stream: the same key and link id, timestamps above the last one sent, the bound kept
        by ``store`` (``protocols.signing`` rule 6)."""
        signing = None
        if state["key"] is not None:
            signing = Signing(bytes.fromhex(state["key"]), time.time, int(state["link_id"]),
                              restored=int(state["timestamp"]), store=store)
        system_id, component_id = (int(i) for i in state["ids"])
        ann = cls(system_id, component_id, str(state["text"]), signing)
        ann.seq = int(state["seq"])
        ann.next_s = float(state["next_s"])
        ann.said = str(state["said"])
        ann.said_at_s = float(state["said_at_s"])
        return ann


ENDED_TEXT = "Autopilot process ended while booting"
CHILD_START_LIMIT_S = 120.0  # the announcing child's Python starts within this (else: none)
STOP_LIMIT_S = 10.0  # the child answers "stop" within this (else it is killed)


class _Lines:
    """Lines from a pipe's read end, each waited for at most a given time."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buf = b""

    def read(self, timeout_s: float | None) -> str | None:
        """The next line; "" when none came within ``timeout_s``; None at the end (the
        writer closed the pipe, or died)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while b"\n" not in self.buf:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not select.select([self.fd], [], [], left)[0]:
                return ""
            try:
                data = os.read(self.fd, 4096)
            except OSError:
                data = b""
            if not data:
                return None
            self.buf += data
        line, _, self.buf = self.buf.partition(b"\n")
        return line.decode("utf-8", errors="replace")


def _send_all(targets: Sequence[tuple[socket.socket, tuple[str, int]]],
              frames: Sequence[bytes]) -> None:
    for data in frames:
        for sock, addr in targets:
            with contextlib.suppress(OSError):  # nobody listening yet: ICMP, ignored
                sock.sendto(data, addr)


_CHILD = ("import sys; sys.path.insert(0, {root!r}); "
          "from autopilot.boot import announcer_main; announcer_main(sys.argv[1:])")


class BootAnnouncer:
    """The ground sockets, bound, and a child process that announces the boot on them
    (``Announcement``) until ``stop``; the loop then owns the sockets (``gcs_sock``,
    ``api_sock``).

    A child, not a thread: numba's compiler holds the GIL for seconds at a time, and a thread
    of the compiling process cannot send meanwhile. ``start`` sends the first heartbeat at
    once, then starts ``python -c ... announcer_main`` (stdlib, fastcrc and
    ``protocols.signing`` only: about 0.3 s), the two sockets and two pipes passed to it, and
    keeps announcing itself until the child says it is ready; the announcement's state
    (sequence number, the next heartbeat's time, the text, the signing key and timestamp)
    then goes to the child over the pipe. The child sleeps in ``select`` on that pipe between
    heartbeats: a text to say, ``stop`` (it answers with its last sequence number and
    signing timestamp, which the signing state here takes over, and exits), or the pipe's end
    when this process dies however it dies (SIGKILL included: the kernel closes the pipe),
    on which it sends ``ENDED_TEXT`` (CRITICAL) once and exits. It ignores SIGINT (a
    terminal's Ctrl-C reaches the whole process group; this process's exit ends it) and stays
    in this process's group, so a group kill reaches it too."""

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
        self._ann = Announcement(system_id, component_id, text, signing)
        self._child: subprocess.Popen[bytes] | None = None
        self._ctrl = -1  # (the write end of the pipe to the child)
        self._reply = _Lines(-1)  # (the read end of the child's answers)
        self._watch: CompileWatch | None = None
        self.next_seq = 0  # the sequence number after the announcer's last frame

    @property
    def child_pid(self) -> int | None:
        return None if self._child is None else self._child.pid

    def start(self) -> BootAnnouncer:
        """The first heartbeat (and text) now; then the child, announcing from then on."""
        self._send_due()
        ctrl_r, ctrl_w = os.pipe()
        reply_r, reply_w = os.pipe()
        sock_fds = [s.fileno() for s, _ in self._targets]
        cfg = {"ctrl_fd": ctrl_r, "reply_fd": reply_w, "socket_fds": sock_fds,
               "targets": [list(a) for _, a in self._targets],
               "key_path": None if self.key_path is None else str(self.key_path)}
        root = str(Path(__file__).resolve().parents[1])
        try:
            child = subprocess.Popen(
                [sys.executable, "-c", _CHILD.format(root=root), json.dumps(cfg)],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                pass_fds=(ctrl_r, reply_w, *sock_fds))
        except OSError as e:
            log.warning("no boot announcer: %s", e)
            for fd in (ctrl_r, ctrl_w, reply_r, reply_w):
                os.close(fd)
            return self
        os.close(ctrl_r)
        os.close(reply_w)
        self._reply = _Lines(reply_r)
        deadline = time.monotonic() + CHILD_START_LIMIT_S
        while True:  # (announcing here until the child can)
            line = self._reply.read(max(0.0, min(self._ann.next_s, deadline)
                                        - time.monotonic()))
            if line == "ready":
                break
            self._send_due()
            if line is None or time.monotonic() >= deadline:
                log.warning("the boot announcer did not start; heartbeats come with the loop")
                child.kill()
                child.wait()
                os.close(ctrl_w)
                os.close(reply_r)
                return self
        self._child, self._ctrl = child, ctrl_w
        self._tell("go " + json.dumps(self._ann.state()))
        return self

    def _send_due(self) -> None:
        _send_all(self._targets, self._ann.due(time.monotonic()))
        self.next_seq = self._ann.seq

    def _tell(self, line: str) -> None:
        with contextlib.suppress(OSError):  # (the child has ended: nothing announces now)
            os.write(self._ctrl, (line + "\n").encode("utf-8", errors="replace"))

    def say(self, text: str) -> None:
        """The STATUSTEXT to send from now on (sent at once, then every TEXT_PERIOD_S)."""
        self._ann.say(text)
        if self._child is not None:
            self._tell("text " + self._ann.text)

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
        """Stop announcing: the child answers with its last sequence number and signing
        timestamp (taken over here) and exits. The sockets stay open: the loop owns them."""
        if self._watch is not None:
            self._watch.close()
            self._watch = None
        child, self._child = self._child, None
        if child is None:
            return
        self._tell("stop")
        line = self._reply.read(STOP_LIMIT_S)
        if line:
            got = json.loads(line)
            self.next_seq = int(got["seq"])
            if self.signing is not None:
                self.signing.raise_timestamp(int(got["timestamp"]))
        os.close(self._ctrl)
        os.close(self._reply.fd)
        try:
            child.wait(STOP_LIMIT_S)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()

    def close(self) -> None:
        self.stop()
        self.gcs_sock.close()
        self.api_sock.close()


def announcer_main(argv: Sequence[str]) -> None:
    """The announcing child (``BootAnnouncer``): ``argv[0]`` is its JSON configuration (the
    pipes' and sockets' descriptors, the targets, the key file whose timestamp bound it
    keeps)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    cfg = json.loads(argv[0])
    socks = [socket.socket(fileno=fd) for fd in cfg["socket_fds"]]
    targets = [(s, (str(a[0]), int(a[1]))) for s, a in zip(socks, cfg["targets"], strict=True)]
    os.write(cfg["reply_fd"], b"ready\n")
    ctrl = _Lines(cfg["ctrl_fd"])
    first = ctrl.read(None)
    if not first or not first.startswith("go "):
        return  # (the parent ended before handing over: it was announcing itself)
    key_path = cfg["key_path"]
    store = None
    if key_path is not None:
        store = TimestampFile(key_path, lambda text: print(f"autopilot: {text}",
                                                           file=sys.stderr, flush=True))
    ann = Announcement.from_state(json.loads(first[3:]), store)
    while True:
        _send_all(targets, ann.due(time.monotonic()))
        line = ctrl.read(max(0.0, ann.next_s - time.monotonic()))
        if line is None:
            _send_all(targets, [ann.ended()])
            return
        if line == "stop":
            done = {"seq": ann.seq, "timestamp": 0 if ann.signing is None
                    else ann.signing.timestamp}
            os.write(cfg["reply_fd"], (json.dumps(done) + "\n").encode())
            return
        if line.startswith("text "):
            ann.say(line[len("text "):])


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

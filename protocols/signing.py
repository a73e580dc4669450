"""MAVLink 2 message signing (https://mavlink.io/en/guide/message_signing.html). No sockets.

Bytes in, verdicts out (``Signing.check``); unsigned frames in, signed frames out
(``Signing.sign``). Time is an argument: the owner injects the wall clock (``wall_clock``,
seconds since the Unix epoch), the only clock the spec's timestamps can follow, and the store
of the timestamp bound (``store``). The file helpers (``load_key``, ``write_key``,
``load_timestamp``, ``write_timestamp``) are the one place that reads or writes a key or its
timestamp. Nothing heavier than hashlib and fastcrc is imported until a frame of the generated
dialect is signed, so a process can sign before its codec has loaded (``autopilot.boot``).

Rules this module keeps:

1. A signed frame is a MAVLink 2 frame with incompat flag 0x01 and 13 more bytes: link id (1),
   timestamp (6, little-endian, 10 us units since 2015-01-01 00:00:00 UTC), signature (6) =
   the first 6 bytes of SHA-256(key + header + payload + CRC + link id + timestamp). The key
   is 32 bytes; a key file holds it as 64 hex digits (surrounding whitespace allowed).
2. ``check`` accepts a frame only if (in this order) it is signed, its signature is the key's,
   and its timestamp is newer than the last accepted one of its stream (link id, system,
   component); the first frame of a stream must be newer than the bound restored at start
   (rule 6) and at most ``NEW_STREAM_WINDOW`` (one minute, the spec's) older than the local
   timestamp. A refusal records nothing of the frame: a
   forged frame never moves a stream's timestamp (pymavlink's ``check_signature`` records the
   timestamp before comparing the signature, so one forged frame with a far-future timestamp
   locks out the real sender; this verifier compares first).
3. The only message accepted unsigned is RADIO_STATUS (``UNSIGNED_OK``), the spec's example
   of a message a radio injects without the key; the verdict says it was not authenticated.
4. The local timestamp is never behind the wall clock, advances to every accepted timestamp
   that is newer, and every signed frame takes ``max(local + 1, wall clock)``: strictly
   increasing, so no two frames ever carry the same timestamp.
5. Refusals are counted by reason (``refused``); the key itself is never part of a repr, a
   message or a count.
6. Across a restart (the spec's "Timestamp Handling": stored at least every so often, and at
   start the larger of the stored one and the clock): before any timestamp above the stored
   bound is sent or accepted, the bound ``timestamp + STORE_AHEAD`` is stored (``store``), so
   the stored bound is never below a timestamp sent or accepted, even when the process is
   killed. A ``Signing`` built with ``restored`` (the bound stored before this start) starts
   its local timestamp there and refuses, as replays, the first frame of a stream that is not
   newer than it: a frame captured before a restart cannot be replayed after it, also within
   the one-minute window. A missing or unreadable bound restores the wall clock at start
   (``timestamp_from_unix``): every frame signed before the start is then refused.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import TypeVar

from fastcrc.crc16 import mcrf4xx as _mcrf4xx

KEY_BYTES = 32
SIGNATURE_BYTES = 13
IFLAG_SIGNED = 0x01
EPOCH_2015_UNIX_S = 1_420_070_400
"""2015-01-01 00:00:00 UTC in seconds since the Unix epoch: the origin of signing timestamps."""
TICKS_PER_S = 100_000
"""Signing timestamps count 10 us ticks."""
NEW_STREAM_WINDOW = 60 * TICKS_PER_S
"""A new stream's first timestamp may lie this far behind the local timestamp (one minute)."""
MAX_TIMESTAMP = (1 << 48) - 1
STORE_AHEAD = 1 * TICKS_PER_S
"""The stored bound runs this far ahead of the local timestamp (rule 6): one store per second
of timestamps at most."""
RADIO_STATUS_ID = 109
UNSIGNED_OK = frozenset({RADIO_STATUS_ID})
"""Message ids accepted without a signature when a key is set (common.xml's RADIO_STATUS)."""
KEY_FILE_ENV = "EULERFL_SIGNING_KEY_FILE"
"""Environment variable naming a key file, used when no ``--signing-key`` option is given."""
TIMESTAMP_SUFFIX = ".timestamp"
"""The stored timestamp bound of a key file lives beside it: ``<key file>.timestamp``."""

OK = ""
UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad_signature"
REPLAY = "replay"
TOO_OLD = "too_old"
REASONS = (UNSIGNED, BAD_SIGNATURE, REPLAY, TOO_OLD)

_STX_V2 = 0xFD
T = TypeVar("T")
_TS = struct.Struct("<Q")


@cache
def _crc_extras() -> Mapping[int, int]:
    """CRC_EXTRA of every message of the generated dialect (imported on first use: ~1 s)."""
    from protocols.dialect import eulerfl as dialect

    return {mid: cls.crc_extra for mid, cls in dialect.mavlink_map.items()}


class KeyFileError(ValueError):
    """A key file that is missing, unreadable or not 64 hex digits (the text says which)."""


class TimestampFileError(ValueError):
    """A timestamp file that is unreadable or holds no timestamp (the text says which)."""


def key_from_hex(text: str) -> bytes:
    """The 32-byte key written as 64 hex digits (whitespace around them allowed)."""
    s = text.strip()
    if len(s) != 2 * KEY_BYTES:
        raise KeyFileError(f"a signing key is {2 * KEY_BYTES} hex digits, got {len(s)} "
                           "characters")
    try:
        return bytes.fromhex(s)
    except ValueError:
        raise KeyFileError(f"a signing key is {2 * KEY_BYTES} hex digits; "
                           "found other characters") from None


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The key held by the file at ``path`` (``KeyFileError`` saying why it cannot be read;
    the message names the file, never its content)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise KeyFileError(f"cannot read signing key file {p}: {e.strerror or e}") from None
    if len(raw) > 4096:
        raise KeyFileError(f"signing key file {p}: not a key (over 4 kB)")
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise KeyFileError(f"signing key file {p}: not 64 hex digits (non-ASCII bytes)") from None
    try:
        return key_from_hex(text)
    except KeyFileError as e:
        raise KeyFileError(f"signing key file {p}: {e}") from None


def write_key(path: str | os.PathLike[str], key: bytes) -> None:
    """Replace the key file at ``path`` atomically (a temporary file beside it, flushed to
    disk, renamed over it; owner read/write only): a crash leaves the old key or the new one,
    never half of one. Raises ``OSError``."""
    if len(key) != KEY_BYTES:
        raise ValueError(f"a signing key is {KEY_BYTES} bytes")
    _write_atomic(Path(path), key.hex() + "\n")


def timestamp_path(key_path: str | os.PathLike[str]) -> Path:
    """The file beside a key file that holds its stored timestamp bound (rule 6)."""
    p = Path(key_path)
    return p.with_name(p.name + TIMESTAMP_SUFFIX)


def load_timestamp(path: str | os.PathLike[str]) -> int | None:
    """The timestamp bound stored in the file at ``path`` (10 us ticks since 2015), None when
    there is no such file; ``TimestampFileError`` saying why when it cannot be read or holds
    anything but one integer 0 .. 2^48 - 1."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as e:
        raise TimestampFileError(f"cannot read signing timestamp file {p}: "
                                 f"{e.strerror or e}") from None
    text = raw[:64].decode("ascii", errors="replace").strip()
    if len(raw) > 64 or not text.isdigit() or int(text) > MAX_TIMESTAMP:
        raise TimestampFileError(f"signing timestamp file {p}: not a timestamp (one integer "
                                 f"0 .. {MAX_TIMESTAMP} expected)")
    return int(text)


def write_timestamp(path: str | os.PathLike[str], timestamp: int) -> None:
    """Replace the timestamp file at ``path`` atomically (as ``write_key``). Raises
    ``OSError``."""
    if not 0 <= timestamp <= MAX_TIMESTAMP:
        raise ValueError(f"a signing timestamp is 0 .. {MAX_TIMESTAMP}")
    _write_atomic(Path(path), f"{timestamp}\n")


class TimestampFile:
    """The stored timestamp bound of a key file (``timestamp_path``), as a ``Signing`` keeps
    it (rule 6): ``restore`` at start, then called with each new bound. A write that fails is
    said once through ``warn`` (again after one succeeded); signing goes on, the stored bound
    then stays behind."""

    def __init__(self, key_path: str | os.PathLike[str], warn: Callable[[str], None]) -> None:
        self.path = timestamp_path(key_path)
        self.warn = warn
        self.failed_writes = 0
        self._failing = False

    def restore(self, wall_clock: Callable[[], float]) -> int:
        """The bound stored before this start; without one (no file yet) or with a file that
        cannot be read (said through ``warn``), the wall clock now: every frame signed before
        this start is then refused (rule 6)."""
        try:
            stored = load_timestamp(self.path)
        except TimestampFileError as e:
            self.warn(f"{e}; refusing every frame signed before now")
            stored = None
        return stored if stored is not None else timestamp_from_unix(wall_clock())

    def __call__(self, bound: int) -> None:
        try:
            write_timestamp(self.path, bound)
        except OSError as e:
            self.failed_writes += 1
            if not self._failing:
                self.warn(f"cannot store the signing timestamp in {self.path}: "
                          f"{e.strerror or e}; after a restart, frames signed since the last "
                          "stored one could be replayed")
            self._failing = True
            return
        self._failing = False


def open_signing(key_path: str | os.PathLike[str], wall_clock: Callable[[], float],
                 warn: Callable[[str], None], link_id: int = 0) -> Signing:
    """The signing state of the key in the file at ``key_path``, its timestamp kept beside it
    across restarts (``TimestampFile``). Raises ``KeyFileError``."""
    key = load_key(key_path)
    ts_file = TimestampFile(key_path, warn)
    return Signing(key, wall_clock, link_id, restored=ts_file.restore(wall_clock),
                   store=ts_file)


def _write_atomic(p: Path, text: str) -> None:
    tmp = p.with_name(f"{p.name}.{os.getpid()}.tmp")  # (one per process: two never share it)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # the rename itself on disk (POSIX directories)
        dfd = os.open(p.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def timestamp_from_unix(unix_s: float) -> int:
    """A wall-clock time (s since the Unix epoch) as a signing timestamp (10 us since 2015)."""
    return max(0, int((unix_s - EPOCH_2015_UNIX_S) * TICKS_PER_S))


def is_signed(frame: bytes | bytearray) -> bool:
    """``frame`` is a MAVLink 2 frame with the signed flag (its signature not checked)."""
    return len(frame) > 2 and frame[0] == _STX_V2 and bool(frame[2] & IFLAG_SIGNED)


def signature_fields(frame: bytes | bytearray) -> tuple[int, int] | None:
    """(link id, timestamp) of a signed MAVLink 2 frame, None for any other frame."""
    if len(frame) < 12 + SIGNATURE_BYTES or frame[0] != _STX_V2 or not frame[2] & IFLAG_SIGNED:
        return None
    if len(frame) != 12 + frame[1] + SIGNATURE_BYTES:
        return None
    ts = _TS.unpack(bytes(frame[-12:-6]) + b"\0\0")[0]
    return frame[-13], ts


@dataclass
class Signing:
    """Signing state of one endpoint: the key, the local timestamp, the streams heard, and the
    refusals by reason. ``wall_clock()`` is seconds since the Unix epoch; ``restored`` is the
    timestamp bound stored before this start (rule 6; 0: none) and ``store(bound)`` keeps a new
    one (None: nothing is kept across a restart)."""

    key: bytes = field(repr=False)
    wall_clock: Callable[[], float] = field(repr=False)
    link_id: int = 0
    """Link id of the frames this endpoint signs."""
    restored: int = 0
    """The timestamp bound stored before this start: the local timestamp starts there, and a
    stream's first frame must be newer (rule 6)."""
    store: Callable[[int], None] | None = field(default=None, repr=False)
    timestamp: int = field(init=False, default=0)
    """The local timestamp (10 us ticks since 2015): the latest one sent or accepted."""
    streams: dict[tuple[int, int, int], int] = field(init=False, default_factory=dict)
    """(link id, system, component) -> the newest timestamp accepted from it."""
    refused: dict[str, int] = field(init=False)
    accepted: int = field(init=False, default=0)
    unsigned_accepted: int = field(init=False, default=0)  # UNSIGNED_OK messages let through

    def __post_init__(self) -> None:
        if len(self.key) != KEY_BYTES:
            raise ValueError(f"a signing key is {KEY_BYTES} bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError("a link id is 0-255")
        if not 0 <= self.restored <= MAX_TIMESTAMP:
            raise ValueError(f"a signing timestamp is 0 .. {MAX_TIMESTAMP}")
        self.refused = dict.fromkeys(REASONS, 0)
        self._keyed = hashlib.sha256(self.key)  # (SHA-256 state after the key: copied per frame)
        self.timestamp = self.restored
        # the bound stored (rule 6); with nothing to store, no timestamp ever passes it
        self._stored = self.restored if self.store is not None else MAX_TIMESTAMP + 1

    def change_key(self, key: bytes) -> None:
        """Sign and check with ``key`` from now on (streams and the local timestamp are kept:
        a timestamp accepted under the old key is never accepted again)."""
        if len(key) != KEY_BYTES:
            raise ValueError(f"a signing key is {KEY_BYTES} bytes")
        self.key = key
        self._keyed = hashlib.sha256(key)

    @property
    def refused_total(self) -> int:
        return sum(self.refused.values())

    def now(self) -> int:
        """The local timestamp brought up to the wall clock (rule 4)."""
        t = timestamp_from_unix(self.wall_clock())
        if t > self.timestamp:
            self.timestamp = t
        return self.timestamp

    def raise_timestamp(self, t: int) -> None:
        """The local timestamp brought up to ``t`` (SETUP_SIGNING's initial timestamp), its
        bound stored first (rule 6)."""
        t = min(max(0, t), MAX_TIMESTAMP)
        if t > self.timestamp:
            self._reach(t)
            self.timestamp = t

    def _reach(self, t: int) -> None:
        """Before timestamp ``t`` is sent or accepted: the bound above it stored (rule 6)."""
        if t > self._stored and self.store is not None:
            self._stored = min(t + STORE_AHEAD, MAX_TIMESTAMP)
            self.store(self._stored)

    # --- receiving --------------------------------------------------------------------------
    def verdict(self, frame: bytes | bytearray, msg_id: int) -> str:
        """Why ``frame`` (one whole MAVLink frame with a good CRC, message ``msg_id``) is
        refused (a ``REASONS`` entry), or ``OK``; a refused frame records nothing (rule 2)."""
        sig = signature_fields(frame)
        if sig is None:
            return OK if msg_id in UNSIGNED_OK else UNSIGNED
        link_id, ts = sig
        digest = self._keyed.copy()
        digest.update(memoryview(frame)[:-6])
        if digest.digest()[:6] != bytes(frame[-6:]):
            return BAD_SIGNATURE
        stream = (link_id, frame[5], frame[6])
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return REPLAY
        elif ts <= self.restored:  # (signed before this start: rule 6)
            return REPLAY
        elif ts + NEW_STREAM_WINDOW < self.now():
            return TOO_OLD
        if ts > self._stored:
            self._reach(ts)
        self.streams[stream] = ts
        if ts > self.timestamp:
            self.timestamp = ts
        return OK

    def check(self, frame: bytes | bytearray, msg_id: int) -> str:
        """``verdict``, counted: a refusal by its reason, an acceptance as signed or as one of
        the unsigned exceptions."""
        why = self.verdict(frame, msg_id)
        if why:
            self.refused[why] += 1
        elif is_signed(frame):
            self.accepted += 1
        else:
            self.unsigned_accepted += 1
        return why

    # --- sending ----------------------------------------------------------------------------
    def sign(self, frames: bytes) -> bytes:
        """Every unsigned MAVLink 2 frame in ``frames`` (one or several, back to back) signed
        with the next timestamps (rule 4): the incompat flag set, the CRC recomputed, the 13
        signature bytes appended. Frames already signed, MAVLink 1 frames, messages of another
        dialect and trailing bytes that are no whole frame pass unchanged."""
        return self._sign(frames, timestamp_from_unix(self.wall_clock()))

    def sign_each(self, datagrams: Sequence[bytes]) -> list[bytes]:
        """``sign`` of each, the wall clock read once."""
        wall = timestamp_from_unix(self.wall_clock())
        return [self._sign(d, wall) for d in datagrams]

    def sign_pairs(self, pairs: Sequence[tuple[T, bytes]]) -> list[tuple[T, bytes]]:
        """``sign`` of the bytes of each ``(destination, bytes)`` pair, the clock read once."""
        wall = timestamp_from_unix(self.wall_clock())
        return [(d, self._sign(b, wall)) for d, b in pairs]

    def _sign(self, frames: bytes, wall: int) -> bytes:
        n = len(frames)
        if n >= 12 and frames[0] == _STX_V2 and 12 + frames[1] == n and not frames[2] & 1:
            return self._sign_one(frames, wall)  # (the common case: one frame)
        out: list[bytes] = []
        i = 0
        while i < n:
            if frames[i] != _STX_V2 or i + 12 > n or i + 12 + frames[i + 1] > n:
                out.append(frames[i:])
                break
            end = i + 12 + frames[i + 1]
            if frames[i + 2] & IFLAG_SIGNED:
                end = min(n, end + SIGNATURE_BYTES)
                out.append(frames[i:end])
            else:
                out.append(self._sign_one(frames[i:end], wall))
            i = end
        return b"".join(out)

    def sign_frame(self, frame: bytes, crc_extra: int) -> bytes:
        """One unsigned MAVLink 2 frame of a message whose CRC_EXTRA is ``crc_extra``, signed
        with the next timestamp (rule 4): for a sender that packs its few messages itself
        before the dialect is loaded (``autopilot.boot``); ``sign`` for everything else."""
        n = len(frame)
        if n < 12 or frame[0] != _STX_V2 or 12 + frame[1] != n or frame[2] & IFLAG_SIGNED:
            raise ValueError("not one unsigned MAVLink 2 frame")
        return self._sign_extra(frame, crc_extra, timestamp_from_unix(self.wall_clock()))

    def _sign_one(self, frame: bytes, wall: int) -> bytes:
        extra = _crc_extras().get(frame[7] | (frame[8] << 8) | (frame[9] << 16))
        if extra is None:  # (not of our dialect: its CRC cannot be recomputed)
            return frame
        return self._sign_extra(frame, extra, wall)

    def _sign_extra(self, frame: bytes, extra: int, wall: int) -> bytes:
        t = self.timestamp + 1
        if wall > t:
            t = wall
        if t > MAX_TIMESTAMP:
            return frame
        if t > self._stored:
            self._reach(t)
        self.timestamp = t
        plen = frame[1]
        head = bytes((_STX_V2, plen, frame[2] | IFLAG_SIGNED)) + frame[3:10 + plen]
        crc = _mcrf4xx(bytes((extra,)), _mcrf4xx(head[1:]))
        body = head + bytes((crc & 0xFF, crc >> 8, self.link_id)) + _TS.pack(t)[:6]
        digest = self._keyed.copy()
        digest.update(body)
        return body + digest.digest()[:6]

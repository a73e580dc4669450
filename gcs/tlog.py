"""Telemetry logs (``.tlog``) as MAVProxy and pymavlink write them, and a reader.

Format (pymavlink ``mavutil.mavfile.recv_msg`` / ``mavlogfile``, QGroundControl's "MAVLink log"):
a sequence of records, each an 8-byte **big-endian** uint64 wall-clock timestamp in microseconds
since the Unix epoch (``struct.pack('>Q', usec)``) followed by one complete MAVLink frame
(``msg.get_msgbuf()``). pymavlink masks the low two bits of the timestamp (``& ~3``) and its
reader returns them as ``msg._link``; we use them the same way:

- link 0 (``LINK_API``): the ground station's API link with the autopilot, *both directions*
  (what we sent has source 255/190, what we received 1/1);
- link 1 (``LINK_TRUTH``): the simulator's truth stream (port 24560+N, source 1/25), so that
  ``python -m gcs report flight.tlog`` can rebuild the whole flight log without flying again.

Any tlog reader (``mavutil.mavlink_connection("flight.tlog")`` with ``MAVLINK20=1`` and
``MAVLINK_DIALECT=eulerfl`` on the dialect path, MAVExplorer, QGC) reads the file; the truth
frames are ordinary messages from component 25.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO

from protocols.mavlink import MavCodec, MavMessage

LINK_API = 0
LINK_TRUTH = 1
_TS = struct.Struct(">Q")
_LINK_MASK = 0x3


def _frame_length(buf: bytes, i: int) -> int | None:
    """Length of the MAVLink frame starting at ``buf[i]`` from its header, or None."""
    if i >= len(buf):
        return None
    stx = buf[i]
    if stx == 0xFD and i + 3 <= len(buf):
        return 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
    if stx == 0xFE and i + 2 <= len(buf):
        return 8 + buf[i + 1]
    return None


class TlogWriter:
    """Append-only ``.tlog`` writer. ``write_frame`` takes one encoded frame (bytes)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] | None = self.path.open("wb")
        self.records = 0

    def write_frame(self, frame: bytes, link: int = LINK_API,
                    t_wall_s: float | None = None) -> None:
        """One record: timestamp (now unless ``t_wall_s``, low 2 bits = ``link``) + ``frame``."""
        if self._f is None:
            raise ValueError("TlogWriter is closed")
        t = time.time() if t_wall_s is None else t_wall_s
        usec = (int(t * 1.0e6) & ~_LINK_MASK) | (link & _LINK_MASK)
        self._f.write(_TS.pack(usec) + frame)
        self.records += 1

    def write_records(self, records: bytes | memoryview, count: int) -> None:
        """``count`` whole records already laid out (timestamp and link, frame), in one write
        (``gcs.rxbatch`` builds them)."""
        if self._f is None:
            raise ValueError("TlogWriter is closed")
        self._f.write(records)
        self.records += count

    def write_datagram(self, data: bytes, link: int = LINK_API,
                       t_wall_s: float | None = None) -> int:
        """Every complete frame in one UDP datagram, each as its own record (one timestamp).

        Frames are split by their headers, not checked: the reader drops bad ones, as pymavlink
        does. Returns the number of records written.
        """
        t = time.time() if t_wall_s is None else t_wall_s
        n = 0
        i = 0
        while i < len(data):
            length = _frame_length(data, i)
            if length is None:  # not a start byte: skip to the next one
                j2, j1 = data.find(b"\xfd", i + 1), data.find(b"\xfe", i + 1)
                cands = [j for j in (j1, j2) if j >= 0]
                if not cands:
                    break
                i = min(cands)
                continue
            if i + length > len(data):
                break
            self.write_frame(data[i:i + length], link, t)
            n += 1
            i += length
        return n

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


@dataclass(frozen=True)
class TlogRecord:
    t_wall_s: float
    link: int
    msg: MavMessage


def read_tlog(path: str | Path) -> Iterator[TlogRecord]:
    """Records of a ``.tlog`` decoded with our dialect (bad frames skipped, as pymavlink does)."""
    data = Path(path).read_bytes()
    codec = MavCodec(0, 0)
    i = 0
    n = len(data)
    while i + 8 < n:
        (usec,) = _TS.unpack_from(data, i)
        length = _frame_length(data, i + 8)
        if length is None or i + 8 + length > n:
            i += 1  # out of step: resynchronise byte by byte (pymavlink scans the same way)
            continue
        msgs = codec.parse(data[i + 8:i + 8 + length])
        if not msgs:
            i += 1
            continue
        yield TlogRecord((usec & ~_LINK_MASK) * 1.0e-6, usec & _LINK_MASK, msgs[0])
        i += 8 + length

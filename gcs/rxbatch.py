"""The ground station's receive path in batches: datagrams in, checked frames, decoded columns of
the recorded streams and ``.tlog`` records out. Pure: no sockets, no clocks, no files.

Rules this module keeps:

1. A run of datagrams (one buffer, an offset, length and link per datagram) goes through one
   compiled kernel, ``scan_kernel``. A datagram it takes whole is a sequence of good MAVLink 2
   frames: unsigned, of a message of the dialect, CRC good. Anything else (garbage, MAVLink 1,
   a signed frame, an unknown id) stops the kernel before that datagram, which the caller then
   parses the general way (``MavCodec.parse``) and resumes after it, so every datagram is
   handled in arrival order.
2. The clock check of ``gcs.client`` (a message whose clock lies further ahead of the newest
   clock seen than ``CLOCK_SLACK_S + MAX_SPEED`` x the wall time since is dropped and counted)
   runs in the kernel on every timed frame, and the clocks it tracks (the autopilot's, the
   truth's, the newest of both) are those of ``GcsClient.state``: float seconds computed as
   ``time_boot_ms * 1e-3`` or ``time_usec * 1e-6``, as pymavlink's objects would give them.
3. Every accepted frame becomes one ``.tlog`` record (8-byte big-endian wall time in us with
   the link in its two low bits, then the frame: ``gcs.tlog``), written into one buffer.
4. Frames of a recorded stream (``STREAMS``: a message on a link) are decoded in the kernel
   into float64 rows of that stream's columns (``Stream.columns``: wire fields, each value
   times a scale), the payload read with the zeros MAVLink 2 truncated put back: columns, no
   message objects. Every other accepted frame is listed (``FRAME_*`` columns) for the
   caller to build a message object of, with the clocks as they stood right after it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from gcs.tlog import LINK_API, LINK_TRUTH
from protocols.dialect import eulerfl as mav
from protocols.mavlink import frame_crc_kernel, payload_uint
from protocols.types import F64Array

CLOCK_SLACK_S = 10.0  # sim s a clock may jump ahead beyond MAX_SPEED (bursts, startup)
MAX_SPEED = 2000.0  # sim s per wall s no pair reaches: a clock that jumps faster is not believed


Column = tuple[str, float, int, int]
"""(wire field, scale, first element, elements; 0: the whole field): the values of one field
of a stream's rows, each times the scale (1.0 keeps the wire value)."""


def col(field: str, scale: float = 1.0, first: int = 0, count: int = 0) -> Column:
    return (field, scale, first, count)


@dataclass(frozen=True)
class Stream:
    """A recorded stream: ``msg_id`` received on ``link``, decoded into float64 rows of
    ``columns`` (in order; array fields give one column per element)."""

    name: str
    link: int
    msg_id: int
    columns: tuple[Column, ...]


_HSQ_FIELDS = ("time_usec", "attitude_quaternion", "rollspeed", "pitchspeed", "yawspeed", "lat",
               "lon", "alt", "vx", "vy", "vz", "ind_airspeed", "true_airspeed", "xacc", "yacc",
               "zacc")

STREAMS: tuple[Stream, ...] = (
    # t s, ref_p_ned 3, ypr_desired 3, s 3, u 4, p_obs_ned 3
    Stream("control", LINK_API, mav.MAVLINK_MSG_ID_EULERFL_CONTROL,
           (col("time_usec", 1e-6), col("ref_p_ned"), col("ypr_desired"), col("s"), col("u"),
            col("p_obs_ned"))),
    # t s, yaw, pitch, roll
    Stream("attitude", LINK_API, mav.MAVLINK_MSG_ID_ATTITUDE,
           (col("time_boot_ms", 1e-3), col("yaw"), col("pitch"), col("roll"))),
    # t s, the adaptive estimate 3
    Stream("wind_est", LINK_API, mav.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE,
           (col("time_usec", 1e-6), col("estimate"))),
    # t s, rotor commands 0..3
    Stream("rotors", LINK_API, mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
           (col("time_usec", 1e-6), col("actuator", 1.0, 0, 4))),
    # what the ground station sent (a .tlog holds both directions of the API link):
    # stamp s, x, y, z, type_mask
    Stream("setpoints", LINK_API, mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
           (col("time_boot_ms", 1e-3), col("x"), col("y"), col("z"), col("type_mask"))),
    # t s, p_ned 3, v_ned 3, q_wxyz 4
    Stream("odometry", LINK_TRUTH, mav.MAVLINK_MSG_ID_ODOMETRY,
           (col("time_usec", 1e-6), col("x"), col("y"), col("z"), col("vx"), col("vy"),
            col("vz"), col("q"))),
    # the HIL_STATE_QUATERNION wire values (time_usec in us, lat/lon degE7, alt mm, ...)
    Stream("truth_wire", LINK_TRUTH, mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
           tuple(col(f) for f in _HSQ_FIELDS)),
    # t s, the true moment 3
    Stream("wind_true", LINK_TRUTH, mav.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE,
           (col("time_usec", 1e-6), col("truth"))),
    # the autopilot's navigation estimate: t s, p_ned 3, v_ned 3, the position variances
    # (pose_covariance: the row-major upper triangle of 6x6, xx, yy, zz at 0, 6, 11)
    Stream("nav_odometry", LINK_API, mav.MAVLINK_MSG_ID_ODOMETRY,
           (col("time_usec", 1e-6), col("x"), col("y"), col("z"), col("vx"), col("vy"),
            col("vz"), col("pose_covariance", 1.0, 0, 1), col("pose_covariance", 1.0, 6, 1),
            col("pose_covariance", 1.0, 11, 1))),
)
STREAM_INDEX = {s.name: k for k, s in enumerate(STREAMS)}

# Messages whose field carries the autopilot's clock (gcs.client.vehicle_time_s) and the truth
# stream's clock messages (their time_usec is the simulator's time).
TIME_BOOT_MS = frozenset({
    mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    mav.MAVLINK_MSG_ID_ATTITUDE_TARGET, mav.MAVLINK_MSG_ID_SYSTEM_TIME,
})
TIME_USEC = frozenset({
    mav.MAVLINK_MSG_ID_EULERFL_CONTROL, mav.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE,
    mav.MAVLINK_MSG_ID_HIGHRES_IMU, mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
})
TRUTH_CLOCK = frozenset({mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mav.MAVLINK_MSG_ID_ODOMETRY})

_NP_CODES = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1",
             "b": "i1", "f": "<f4", "d": "<f8", "c": "S1"}


def _field(dt: np.dtype, name: str) -> tuple[np.dtype, int]:
    """(dtype, payload offset) of field ``name`` of a record dtype."""
    assert dt.fields is not None
    spec = dt.fields[name]
    return spec[0], int(spec[1])


def wire_dtype(cls: Any) -> np.dtype:
    """The payload of ``cls`` (a pymavlink message class) as a packed numpy record, fields in
    wire order under their names (arrays as sub-arrays)."""
    tokens = re.findall(r"(\d*)([A-Za-z])", cls.unpacker.format[1:])
    if len(tokens) != len(cls.ordered_fieldnames):
        raise ValueError(f"{cls.msgname}: a char field; no columnar layout")
    fields: list[Any] = []
    for name, (count, code) in zip(cls.ordered_fieldnames, tokens, strict=True):
        if code == "s":
            raise ValueError(f"{cls.msgname}: a char field; no columnar layout")
        fields.append((name, _NP_CODES[code], (int(count),)) if count else
                      (name, _NP_CODES[code]))
    dt = np.dtype(fields)
    if dt.itemsize != cls.unpacker.size:
        raise ValueError(f"{cls.msgname}: layout of {dt.itemsize} bytes, wire {cls.unpacker.size}")
    return dt


# value codes of the column table: unsigned/signed integers of 1, 2, 4, 8 bytes, floats
_V_CODES = {"u": 0, "i": 10, "f": 20}


def _column_table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(spec int64 (streams, width, 2): payload offset and value code of each column; scale
    float64 (streams, width); widths int64 (streams))."""
    width = max(_stream_width(s) for s in STREAMS)
    spec = np.zeros((len(STREAMS), width, 2), dtype=np.int64)
    scale = np.ones((len(STREAMS), width))
    widths = np.zeros(len(STREAMS), dtype=np.int64)
    for k, s in enumerate(STREAMS):
        dt = wire_dtype(mav.mavlink_map[s.msg_id])
        c = 0
        for field, sc, first, count in s.columns:
            fdt, off = _field(dt, field)
            base = fdt.base
            n = int(np.prod(fdt.shape)) if fdt.shape else 1
            for e in range(first, first + (count or n - first)):
                spec[k, c] = (off + e * base.itemsize, _V_CODES[base.kind] + base.itemsize)
                scale[k, c] = sc
                c += 1
        widths[k] = c
    return spec, scale, widths


def _stream_width(s: Stream) -> int:
    dt = wire_dtype(mav.mavlink_map[s.msg_id])
    n = 0
    for field, _, first, count in s.columns:
        fdt = _field(dt, field)[0]
        n += count or (int(np.prod(fdt.shape)) if fdt.shape else 1) - first
    return n


COLUMN_SPEC, COLUMN_SCALE, STREAM_WIDTHS = _column_table()
STREAM_WIDTH = {s.name: int(w) for s, w in zip(STREAMS, STREAM_WIDTHS, strict=True)}

# per message id: the columns of ``MSG_TABLE``
T_CRC = 0  # crc_extra, -1: not a message of the dialect
T_TIME_API = 1  # 1: a clock field on the API link
T_TIME_TRUTH = 2  # 1: a clock field checked on the truth link
T_CLOCK_TRUTH = 3  # 1: the truth stream's clock (sets the truth time)
T_TIME_OFF = 4  # payload offset of the clock field
T_TIME_SIZE = 5  # its size, bytes
T_TIME_MS = 6  # 1: milliseconds, 0: microseconds
T_STREAM_API = 7  # index into STREAMS on the API link, -1: none
T_STREAM_TRUTH = 8  # ... on the truth link
_T_WIDTH = 9


def _msg_table() -> np.ndarray:
    n = max(mav.mavlink_map) + 1
    tab = np.full((n, _T_WIDTH), -1, dtype=np.int64)
    tab[:, T_TIME_API:T_TIME_MS + 1] = 0
    for mid, cls in mav.mavlink_map.items():
        tab[mid, T_CRC] = cls.crc_extra
        timed = mid in TIME_BOOT_MS or mid in TIME_USEC or mid in TRUTH_CLOCK
        if timed:
            field = "time_boot_ms" if mid in TIME_BOOT_MS else "time_usec"
            dt = wire_dtype(cls)
            fdt, off = _field(dt, field)
            tab[mid, T_TIME_OFF] = off
            tab[mid, T_TIME_SIZE] = fdt.itemsize
            tab[mid, T_TIME_MS] = 1 if field == "time_boot_ms" else 0
            tab[mid, T_TIME_API] = 0 if mid in TRUTH_CLOCK else 1
            tab[mid, T_TIME_TRUTH] = 1
            tab[mid, T_CLOCK_TRUTH] = 1 if mid in TRUTH_CLOCK else 0
    for k, s in enumerate(STREAMS):
        tab[s.msg_id, T_STREAM_API if s.link == LINK_API else T_STREAM_TRUTH] = k
    return tab


MSG_TABLE = _msg_table()

# the clock state: a float64 vector
C_VEHICLE_S = 0  # newest clock on either link, s (GcsClient.state.vehicle_time_s)
C_AUTOPILOT_S = 1  # newest clock on the autopilot's streams, s
C_TRUTH_S = 2  # newest truth clock, s
C_SINCE_WALL_S = 3  # wall s since C_VEHICLE_S last moved (0 once it moves in a run); < 0: none
C_REJECTED = 4  # frames dropped by the clock check (counted up)
C_MOVED = 5  # 1 when C_VEHICLE_S moved in the last run
C_CHECK = 6  # 1: the clock check is on (live); 0: off (a recorded log, checked when recorded)
C_FIRST_API_S = 7  # clock of the run's first timed frame on the API link, -1: none
CLOCK_WIDTH = 8

# per listed (non-stream) frame: int64 columns ...
FRAME_START = 0
FRAME_TOTAL = 1
FRAME_MSGID = 2
FRAME_LINK = 3
FRAME_SEQ = 4  # index among the run's accepted frames (timed frames are counted too)
FRAME_WIDTH = 5
# ... and float64 clocks: right after it the vehicle's, the autopilot's and the truth's (the
# C_* order), then the clock of the first timed API frame after it in the run (-1: none yet)
CLOCKS_WIDTH = 4

# kernel exits
DONE = 0
GENERAL = 1  # the datagram at the returned index is for the general parser
FULL = 2  # an output is full: take the outputs and call again from the returned index


@njit(cache=True)
def _value(b: Any, p: int, plen: int, off: int, code: int, scratch: Any) -> float:
    """The payload value at ``off`` (zeros past ``plen``) of value code ``code``
    (``_V_CODES`` + size) as a float64."""
    size = code % 10
    v = payload_uint(b, p, plen, off, size)
    if code < 10:
        return float(v)
    if code < 20:
        half = 1 << (8 * size - 1)
        return float(v - 2 * half if v >= half else v)
    for k in range(size):
        scratch[k] = (v >> (8 * k)) & 0xFF
    if size == 4:
        return float(scratch[:4].view(np.float32)[0])
    return float(scratch.view(np.float64)[0])


@njit(cache=True)
def _datagram_frames(b: Any, o: int, end: int, table: Any) -> int:
    """Number of frames when ``b[o:end]`` is whole good unsigned MAVLink 2 frames of the
    dialect, else -1."""
    n = 0
    ntab = table.shape[0]
    while o < end:
        if end - o < 12 or b[o] != 0xFD or b[o + 2] != 0:
            return -1
        plen = int(b[o + 1])
        total = 12 + plen
        if end - o < total:
            return -1
        msgid = int(b[o + 7]) | (int(b[o + 8]) << 8) | (int(b[o + 9]) << 16)
        if msgid >= ntab or table[msgid, T_CRC] < 0:
            return -1
        crc = int(b[o + 10 + plen]) | (int(b[o + 11 + plen]) << 8)
        if frame_crc_kernel(b, o, plen, table[msgid, T_CRC]) != crc:
            return -1
        n += 1
        o += total
    return n


@njit(cache=True)
def scan_kernel(b: Any, dgrams: Any, d: int, table: Any, clock: Any, wall_us: int,
                out: Any, counts: Any) -> tuple[int, int]:
    """Datagrams ``d, d + 1, ...`` of ``dgrams`` (rows: offset into ``b``, length, link) through
    the rules of the module doc. ``clock`` (CLOCK_WIDTH) is updated in place; ``wall_us`` stamps
    the tlog records. Outputs, filled from ``counts`` on (``counts``: listed frames, tlog
    bytes, accepted frames, then the rows of each stream; updated): ``out`` is the tuple
    (rows float64 (streams, n, width), frames int64 (m, FRAME_WIDTH), frame_clocks float64
    (m, CLOCKS_WIDTH), tlog uint8). Returns (exit, datagram index): DONE with the count of
    datagrams, GENERAL or FULL with the datagram to go on from."""
    rows, frames, frame_clocks, tlog = out
    spec, scale, widths = COLUMN_SPEC, COLUMN_SCALE, STREAM_WIDTHS
    scratch = np.zeros(8, dtype=np.uint8)
    clock[C_MOVED] = 0.0
    clock[C_FIRST_API_S] = -1.0
    waiting = counts[0]  # listed frames from here on wait for a timed API frame after them
    nd = dgrams.shape[0]
    while d < nd:
        o = dgrams[d, 0]
        end = o + dgrams[d, 1]
        link = dgrams[d, 2]
        nf = _datagram_frames(b, o, end, table)
        if nf < 0:
            return GENERAL, d
        full = counts[0] + nf > frames.shape[0] or counts[1] + (end - o) + 8 * nf > tlog.shape[0]
        for k in range(rows.shape[0]):
            full = full or counts[3 + k] + nf > rows.shape[1]
        if full:
            return FULL, d
        while o < end:
            plen = int(b[o + 1])
            total = 12 + plen
            msgid = int(b[o + 7]) | (int(b[o + 8]) << 8) | (int(b[o + 9]) << 16)
            p = o + 10
            timed = table[msgid, T_TIME_API if link == LINK_API else T_TIME_TRUTH] == 1
            if timed:
                raw = payload_uint(b, p, plen, table[msgid, T_TIME_OFF], table[msgid, T_TIME_SIZE])
                t = float(raw) * (1e-3 if table[msgid, T_TIME_MS] == 1 else 1e-6)
                if (clock[C_CHECK] == 1.0 and clock[C_SINCE_WALL_S] >= 0.0
                        and t - clock[C_VEHICLE_S]
                        > CLOCK_SLACK_S + MAX_SPEED * clock[C_SINCE_WALL_S]):
                    clock[C_REJECTED] += 1.0
                    o += total
                    continue
                if link == LINK_API:
                    if clock[C_FIRST_API_S] < 0.0:
                        clock[C_FIRST_API_S] = t
                    for f in range(waiting, counts[0]):
                        frame_clocks[f, 3] = t
                    waiting = counts[0]
                    if t > clock[C_AUTOPILOT_S]:
                        clock[C_AUTOPILOT_S] = t
                        if t > clock[C_VEHICLE_S]:
                            clock[C_VEHICLE_S] = t
                            clock[C_SINCE_WALL_S] = 0.0
                            clock[C_MOVED] = 1.0
                elif table[msgid, T_CLOCK_TRUTH] == 1:
                    clock[C_TRUTH_S] = t
                    if t > clock[C_VEHICLE_S]:
                        clock[C_VEHICLE_S] = t
                        clock[C_SINCE_WALL_S] = 0.0
                        clock[C_MOVED] = 1.0
            # the tlog record
            q = counts[1]
            stamp = (wall_us & ~3) | (link & 3)
            for k in range(8):
                tlog[q + k] = (stamp >> (8 * (7 - k))) & 0xFF
            tlog[q + 8:q + 8 + total] = b[o:o + total]
            counts[1] = q + 8 + total
            stream = table[msgid, T_STREAM_API if link == LINK_API else T_STREAM_TRUTH]
            if stream >= 0:
                r = counts[3 + stream]
                for c in range(widths[stream]):
                    rows[stream, r, c] = scale[stream, c] * _value(
                        b, p, plen, spec[stream, c, 0], spec[stream, c, 1], scratch)
                counts[3 + stream] = r + 1
            else:
                f = counts[0]
                frames[f, FRAME_START] = o
                frames[f, FRAME_TOTAL] = total
                frames[f, FRAME_MSGID] = msgid
                frames[f, FRAME_LINK] = link
                frames[f, FRAME_SEQ] = counts[2]
                frame_clocks[f, 0] = clock[C_VEHICLE_S]
                frame_clocks[f, 1] = clock[C_AUTOPILOT_S]
                frame_clocks[f, 2] = clock[C_TRUTH_S]
                frame_clocks[f, 3] = -1.0
                counts[0] = f + 1
            counts[2] += 1
            o += total
        d += 1
    return DONE, d


@njit(cache=True)
def tlog_records_kernel(data: Any, n: int, final: bool, table: Any, dgrams: Any
                        ) -> tuple[int, int]:
    """The records of ``.tlog`` bytes ``data[:n]`` (``gcs.tlog``): each record's frame as a
    datagram row (offset, length, link) of ``dgrams``. A record whose frame is not a good
    MAVLink 2 frame of the dialect is skipped by resynchronising a byte at a time, as
    ``gcs.tlog.read_tlog`` does (MAVLink 1 frames, which the ground station never writes, are
    skipped too). Returns (records found, bytes consumed); unless ``final``, an incomplete
    record at the end is left for the next call."""
    i = 0
    k = 0
    ntab = table.shape[0]
    while k < dgrams.shape[0]:
        j = i + 8
        if j + 12 > n:
            if final:
                i = n
            break
        if data[j] != 0xFD:
            i += 1
            continue
        plen = int(data[j + 1])
        flags = int(data[j + 2])
        total = 12 + plen + (13 if flags & 1 else 0)
        if j + total > n:
            if not final:
                break
            i += 1
            continue
        msgid = int(data[j + 7]) | (int(data[j + 8]) << 8) | (int(data[j + 9]) << 16)
        ok = (flags & ~1) == 0 and msgid < ntab and table[msgid, T_CRC] >= 0
        if ok:
            crc = int(data[j + 10 + plen]) | (int(data[j + 11 + plen]) << 8)
            ok = frame_crc_kernel(data, j, plen, table[msgid, T_CRC]) == crc
        if not ok:
            i += 1
            continue
        dgrams[k, 0] = j
        dgrams[k, 1] = total
        dgrams[k, 2] = int(data[i + 7]) & 3
        k += 1
        i = j + total
    return k, i


class BatchScanner:
    """The outputs of ``scan_kernel`` with their capacity, and the calls around it.

    ``scan(buf, dgrams, d, wall_us)`` runs the kernel from datagram ``d``; after it,
    ``streams()`` gives each recorded stream's new rows, ``listed()`` the other frames,
    ``tlog_bytes()`` the records; ``reset()`` empties them."""

    def __init__(self, capacity_frames: int = 4096, tlog_bytes: int = 1 << 21,
                 check_clock: bool = True) -> None:
        self.rows = np.zeros((len(STREAMS), capacity_frames, COLUMN_SPEC.shape[1]))
        self.frames = np.zeros((capacity_frames, FRAME_WIDTH), dtype=np.int64)
        self.frame_clocks = np.zeros((capacity_frames, CLOCKS_WIDTH))
        self.tlog = np.zeros(tlog_bytes, dtype=np.uint8)
        self.counts = np.zeros(3 + len(STREAMS), dtype=np.int64)
        self.clock = np.zeros(CLOCK_WIDTH)
        self.clock[C_SINCE_WALL_S] = -1.0
        self.clock[C_CHECK] = 1.0 if check_clock else 0.0
        self._out = (self.rows, self.frames, self.frame_clocks, self.tlog)

    def scan(self, buf: np.ndarray, dgrams: np.ndarray, d: int, wall_us: int) -> tuple[int, int]:
        code, nxt = scan_kernel(buf, dgrams, d, MSG_TABLE, self.clock, wall_us, self._out,
                                self.counts)
        return int(code), int(nxt)

    def reset(self) -> None:
        self.counts[:] = 0

    def accepted(self) -> int:
        return int(self.counts[2])

    def streams(self) -> dict[str, F64Array]:
        """Stream name -> its new rows (k, width) float64 (``Stream.columns``), in arrival
        order: views into the scanner's buffer, valid until the next ``reset``; only streams
        with rows."""
        out: dict[str, F64Array] = {}
        for k, n in enumerate(self.counts[3:].tolist()):
            if n:
                out[STREAMS[k].name] = self.rows[k, :n, :STREAM_WIDTHS[k]]
        return out

    def listed(self) -> tuple[np.ndarray, F64Array]:
        """(frames (m, FRAME_WIDTH), clocks (m, CLOCKS_WIDTH)) of the frames not in a stream."""
        m = int(self.counts[0])
        return self.frames[:m], self.frame_clocks[:m]

    def tlog_bytes(self) -> memoryview:
        return memoryview(self.tlog[:int(self.counts[1])])  # type: ignore[arg-type]


def decode_frames(data: bytes, link: int) -> dict[str, F64Array]:
    """The recorded streams' rows of the good frames in ``data`` (one datagram), no clock check
    (for messages already taken in one at a time and for tests)."""
    sc = BatchScanner(capacity_frames=max(1, len(data) // 12 + 1),
                      tlog_bytes=2 * len(data) + 64, check_clock=False)
    buf = np.frombuffer(data, dtype=np.uint8)
    code, _ = sc.scan(buf, np.array([[0, len(data), link]], dtype=np.int64), 0, 0)
    if code != DONE:
        return {}
    return {k: v.copy() for k, v in sc.streams().items()}

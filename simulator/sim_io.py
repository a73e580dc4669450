"""The simulator's lockstep turnaround in one kernel call: wait for the autopilot's reply, step
the plant and send the next frame. IO (sockets and the clock, through ``protocols.udp_io``):
``simulator.loop``'s lockstep loop only.

``receive_step_send`` receives one datagram with ``recvfrom`` (polled for the loop's spin
budget, then blocking for as long as the socket's SO_RCVTIMEO allows). When it comes from the
autopilot's address (the sender's ``sockaddr`` bytes equal the ones the loop stored) it runs
the core's frame kernel on it (``simulator.core._frame_kernel(OP_REPLY | OP_PRODUCE, ...)``,
what ``SimulatorCore.lockstep_reply`` calls), and when that advanced the plant and produced the
next frame without needing the Python encoders, and the new frame is not past the run's end,
the frame goes to the autopilot with ``sendto`` before the call returns. The loop then does the
bookkeeping (``SimulatorCore.lockstep_replied``: counters, events, sensor refills; truth link;
statistics) while the autopilot flies the frame. Anything else returns to the loop's Python
path with nothing changed (a datagram from another address: the frame kernel did not run) or
with what ``lockstep_reply`` would have left (stale, not a lone HIL_ACTUATOR_CONTROLS, a value
the kernels do not encode). Same kernel, same bytes: only where the frame is sent from changes.

``receive_step_burst`` runs it frame after frame while the frames need nothing of Python,
sending the truth link's per-frame pair (HIL_STATE_QUATERNION re-framed + ODOMETRY, the bytes
``SimulatorCore.truth_messages`` gives) from the kernel too; the loop does the bookkeeping of
the frames it flew once (``SimulatorCore.lockstep_burst_done``) and takes the frame that
stopped it as after ``receive_step_send``.

The kernels release the GIL (``nogil``) for their waits, as a Python ``recv`` does.
"""

from __future__ import annotations

import math
import socket
import struct
from typing import Any

import numpy as np
from numba import njit

from protocols import udp_io
from protocols.mavlink import MavCodec, odometry_truth_encode_kernel, reframe_kernel
from protocols.types import F64Array
from protocols.udp_io import c_recv, c_recvfrom, c_sendto, clock_s, sockaddr_in
from simulator.core import (
    _I_COMP,
    _I_DT_USEC,
    _I_HSQ_LEN,
    _I_K,
    _I_PRODUCED,
    _I_SENSOR_LEN,
    _I_SEQ,
    _I_SYS,
    OP_PRODUCE,
    OP_REPLY,
    R_ADVANCED,
    R_NOT_FAST,
    R_PRODUCED,
    R_STALE,
    R_WIRE_BAD,
    TX_BYTES,
    SimulatorCore,
    _frame_kernel,
)

NOT_RUN = -1  # io[IO_CODE] when the frame kernel did not run (nothing received, another sender)
IO_CODE, IO_SENT = 0, 1  # io: the frame kernel's result bits; sendto's result (0: not sent)
T_WAIT, T_RX, T_SENT = 0, 1, 2  # times: the wait began, the datagram arrived, the frame left
NO_END = 1 << 62  # end_usec of a run without --duration
_PLAIN = R_ADVANCED | R_PRODUCED
_NOT_PLAIN = R_NOT_FAST | R_STALE | R_WIRE_BAD


@njit(cache=True, nogil=True)
def wait_datagram_from(fd: int, buf: Any, offset: int, dontwait: int, spin_s: float,
                       clock_id: int, times: F64Array, ts: Any, sa: Any, sa_len: Any) -> int:
    """``udp_io.wait_datagram`` with ``recvfrom``: one datagram into ``buf[offset:]``, polled
    for up to ``spin_s``, then a blocking receive; the sender's address in ``sa[:sa_len[0]]``.
    Its length, or -1 (nothing). ``times[T_WAIT]``, ``times[T_RX]``: the wait began, ended."""
    t0 = clock_s(clock_id, ts)
    times[T_WAIT] = t0
    size = buf.size - offset
    n = -1
    if spin_s > 0.0:
        end = t0 + spin_s
        while True:
            sa_len[0] = sa.size
            n = c_recvfrom(fd, buf, offset, size, dontwait, sa, sa_len)
            if n >= 0 or clock_s(clock_id, ts) >= end:
                break
    if n < 0:
        sa_len[0] = sa.size
        n = c_recvfrom(fd, buf, offset, size, 0, sa, sa_len)
    times[T_RX] = clock_s(clock_id, ts)
    return n


@njit(cache=True, nogil=True)
def receive_step_send(
    fd: int, dontwait: int, spin_s: float, clock_id: int, times: F64Array, ts: Any, io: Any,
    sa: Any, sa_len: Any, peer: Any, peer_len: int, seq: int, send: bool, end_usec: int,
    u8: Any, buf: F64Array, prm: F64Array, sw: F64Array, ist: Any, fst: F64Array, f32: Any,
) -> int:
    """One lockstep reply in, the next frame out. ``wait_datagram_from`` on ``fd`` into the
    core's receive buffer; when the sender is ``peer[:peer_len]`` (byte for byte), the frame
    kernel (``OP_REPLY | OP_PRODUCE``, the codec's next sequence number ``seq``) on it, its
    result bits in ``io[IO_CODE]`` (else ``NOT_RUN``: nothing changed). When ``send`` and the
    result is plain (advanced and produced; not stale, not a fallback, no value the kernels do
    not encode) and the new frame's time is before ``end_usec``: ``sendto(peer)`` of it (the
    result in ``io[IO_SENT]``, 0 when not sent; the time it left in ``times[T_SENT]``). The
    datagram's length, or -1 (nothing received; nothing else done)."""
    io[IO_CODE] = NOT_RUN
    io[IO_SENT] = 0
    n = wait_datagram_from(fd, u8, TX_BYTES, dontwait, spin_s, clock_id, times, ts, sa,
                           sa_len)
    if n < 0 or sa_len[0] != peer_len:
        return n
    for i in range(peer_len):
        if sa[i] != peer[i]:
            return n
    ist[_I_SEQ] = seq
    r = _frame_kernel(OP_REPLY | OP_PRODUCE, n, u8, buf, prm, sw, ist, fst, f32)
    io[IO_CODE] = r
    if (send and r & _PLAIN == _PLAIN and r & _NOT_PLAIN == 0
            and ist[_I_K] * ist[_I_DT_USEC] < end_usec):
        io[IO_SENT] = c_sendto(fd, u8, 0, ist[_I_HSQ_LEN] + ist[_I_SENSOR_LEN], 0, peer,
                               peer_len)
        times[T_SENT] = clock_s(clock_id, ts)
    return n


def address_of(sa: np.ndarray, n: int) -> tuple[str, int] | None:
    """The ``(host, port)`` of the ``sockaddr_in`` in ``sa[:n]``, as Python's ``recvfrom``
    gives it; None for anything else."""
    if n < 8 or struct.unpack("=H", sa[0:2].tobytes())[0] != socket.AF_INET:
        return None
    return socket.inet_ntoa(sa[4:8].tobytes()), int.from_bytes(sa[2:4].tobytes(), "big")


def new_io() -> tuple[F64Array, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``receive_step_send``'s scratch: ``times``, ``ts``, ``io``, ``sa``, ``sa_len`` and a
    ``peer`` array for ``sockaddr_in``."""
    times, ts = udp_io.new_scratch(3)
    return (times, ts, np.zeros(2, np.int64), np.zeros(udp_io.SOCKADDR_BYTES, np.uint8),
            np.zeros(1, np.uint32), np.zeros(udp_io.SOCKADDR_BYTES, np.uint8))


def warm_up(core: SimulatorCore) -> bool:
    """Call ``receive_step_send`` once, the whole way (a reply received, the plant stepped,
    the frame sent), on copies of ``core``'s kernel arrays through a pair of loopback sockets,
    so that its first call in flight does not load it (a cached kernel: ~10 ms) or compile it
    (a cold cache: seconds, while the autopilot's sensor timeout runs). Nothing of ``core``
    changes. True when the frame came back through the pair."""
    arrays = [a.copy() for a in core.kernel_arrays()]
    ist = arrays[4]
    ist[_I_PRODUCED] = 1
    t_usec = int(ist[_I_K] * ist[_I_DT_USEC])
    reply = MavCodec(1, 1).hil_actuator_controls(t_usec, [0.0] * 16, 0, 0)
    times, ts, io, sa, sa_len, peer = new_io()
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        a.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", 0, 200_000))
        b.settimeout(0.2)
        peer_len = sockaddr_in(b.getsockname(), peer)
        b.sendto(reply, a.getsockname())
        receive_step_send(a.fileno(), udp_io.MSG_DONTWAIT, 1e-4, udp_io.CLOCK_ID, times, ts,
                          io, sa, sa_len, peer, peer_len, 0, True, NO_END, *arrays)
        if io[IO_SENT] <= 0:
            return False
        return len(b.recv(65535)) == io[IO_SENT]
    except OSError:
        return False
    finally:
        a.close()
        b.close()


# --- bursts: frame after frame in one kernel call ------------------------------------------------

# ``receive_step_burst``'s int64 parameters and results (``bk``).
(BK_MAX_FRAMES, BK_FD_TRUTH, BK_TRUTH_LEN, BK_PEEK_FLAGS, BK_FLOW_CALLS, BK_FLOW_EVERY,
 BK_TRUTH_LO, BK_TRUTH_HI, BK_TRUTH_PERIOD, BK_WIND_LO, BK_WIND_HI, BK_TRUTH_SEQ,
 BK_FLOWN, BK_WAITS, BK_QUICK, BK_WHY) = range(16)
BK_N = 16
T_DEADLINE, T_LAST_SENT = 3, 4  # times: (in) when the loop wants control back; (out) when the
# last frame the burst flew left
T_QUICK = 5  # times: (in) a wait at most this long counts as quick (the spin budget's nominal
# spin: measured against ``spin_s``, a budget at 0 would never count one, nor come back)
T_N = 6
# Why a burst ended (``bk[BK_WHY]``), after the frames it flew:
(WHY_NO_DATAGRAM, WHY_NOT_PLAIN, WHY_WIND, WHY_FLOW_READ, WHY_MAX_FRAMES,
 WHY_DEADLINE) = range(6)
WHY_NAMES = ("no_datagram", "not_plain", "wind", "flow_read", "max_frames", "deadline")
NOTHING = -2  # receive_step_burst's return when it stopped after a frame (nothing received)
TRUTH_BYTES = 384  # the truth pair's buffer: HIL_STATE_QUATERNION (<= 76 B) + ODOMETRY (<= 245 B)


@njit(cache=True, nogil=True)
def receive_step_burst(
    fd: int, dontwait: int, spin_s: float, clock_id: int, times: F64Array, ts: Any, io: Any,
    sa: Any, sa_len: Any, peer: Any, peer_len: int, seq: int, end_usec: int, bk: Any,
    hist: Any, truth_sa: Any, pk: Any, tb: Any,
    u8: Any, buf: F64Array, prm: F64Array, sw: F64Array, ist: Any, fst: F64Array, f32: Any,
) -> int:
    """``receive_step_send`` (with ``send``) frame after frame, for as long as the frames need
    nothing of Python, with each flown frame's bookkeeping done here or left for the loop to
    add up (``SimulatorCore.lockstep_burst_done``).

    A frame is flown here when the reply came from ``peer``, its result is exactly advanced and
    produced (no stale reply, no event, no sensor refill, no bad controls, nothing the kernels
    do not encode), the next frame went out (before ``end_usec``), and what the truth link
    (``SimulatorCore.truth_messages``) has due at its time is nothing or the HIL_STATE_QUATERNION
    + ODOMETRY pair: that pair is encoded (the frame's own HIL_STATE_QUATERNION re-framed, with
    the truth codec's sequence numbers from ``bk[BK_TRUTH_SEQ]``, the schedule's cell moved in
    ``bk[BK_TRUTH_LO]``/``bk[BK_TRUTH_HI]``) and sent to ``truth_sa[:bk[BK_TRUTH_LEN]]`` from
    ``bk[BK_FD_TRUTH]`` (encoded in ``tb``, ``TRUTH_BYTES``). The loop's flow-control read of
    the truth socket (every ``bk[BK_FLOW_EVERY]``-th frame, counting from ``bk[BK_FLOW_CALLS]``)
    is a peek here: a datagram waiting there stops the burst. Its step time is added to
    ``hist`` (2 us bins, the last one everything beyond).

    It stops at the first frame that is not flown here (the 1 Hz wind due, a flow report waiting,
    a result that needs Python, a datagram from another address, a frame not sent): ``io`` and
    ``times`` are then ``receive_step_send``'s for that datagram, and the loop takes it as the
    one-frame path would; or with nothing received (-1); or after ``bk[BK_MAX_FRAMES]`` frames
    or when a frame left after ``times[T_DEADLINE]`` (``NOTHING``: no datagram pending). Returns
    the last datagram's length, -1 or ``NOTHING``; ``bk[BK_FLOWN]`` frames were flown here before
    (the last one sent at ``times[T_LAST_SENT]``), ``bk[BK_WHY]`` says why it stopped,
    ``bk[BK_WAITS]``/``bk[BK_QUICK]`` count their waits and those within ``times[T_QUICK]``."""
    flown = 0
    waits = 0
    quick = 0
    nbins = hist.size - 1
    why = WHY_NO_DATAGRAM
    while True:
        n = receive_step_send(fd, dontwait, spin_s, clock_id, times, ts, io, sa, sa_len, peer,
                              peer_len, seq, True, end_usec, u8, buf, prm, sw, ist, fst, f32)
        if n < 0:
            break
        if io[IO_CODE] != _PLAIN or io[IO_SENT] == 0:
            why = WHY_NOT_PLAIN
            break
        t_usec = ist[_I_K] * ist[_I_DT_USEC]
        if not bk[BK_WIND_LO] <= t_usec < bk[BK_WIND_HI]:
            why = WHY_WIND
            break
        if ((bk[BK_FLOW_CALLS] + flown + 1) % bk[BK_FLOW_EVERY] == 0
                and c_recv(bk[BK_FD_TRUTH], pk, 0, 1, bk[BK_PEEK_FLAGS]) >= 0):
            why = WHY_FLOW_READ
            break
        # flown here: the frame's bookkeeping
        if not bk[BK_TRUTH_LO] <= t_usec < bk[BK_TRUTH_HI]:
            period = bk[BK_TRUTH_PERIOD]
            lo = t_usec // period * period
            tseq = bk[BK_TRUTH_SEQ]
            n1 = reframe_kernel(tb, 0, u8, 0, tseq, ist[_I_SYS], ist[_I_COMP])
            if n1 < 0:
                why = WHY_NOT_PLAIN
                break
            n2 = odometry_truth_encode_kernel(tb, n1, (tseq + 1) & 0xFF, ist[_I_SYS],
                                              ist[_I_COMP], t_usec, buf)
            if n2 < 0:
                why = WHY_NOT_PLAIN
                break
            bk[BK_TRUTH_LO] = lo
            bk[BK_TRUTH_HI] = lo + period
            bk[BK_TRUTH_SEQ] = (tseq + 2) & 0xFF
            c_sendto(bk[BK_FD_TRUTH], tb, 0, n1 + n2, 0, truth_sa, bk[BK_TRUTH_LEN])
        flown += 1
        waits += 1
        if times[T_RX] - times[T_WAIT] <= times[T_QUICK]:
            quick += 1
        b = int((times[T_SENT] - times[T_RX]) * 5e5)
        hist[b if b < nbins else nbins] += 1
        times[T_LAST_SENT] = times[T_SENT]
        seq = ist[_I_SEQ]
        if flown >= bk[BK_MAX_FRAMES]:
            why = WHY_MAX_FRAMES
            n = NOTHING
            break
        if times[T_SENT] >= times[T_DEADLINE]:
            why = WHY_DEADLINE
            n = NOTHING
            break
    bk[BK_FLOWN] = flown
    bk[BK_WAITS] = waits
    bk[BK_QUICK] = quick
    bk[BK_WHY] = why
    return n


def new_burst_io(step_bins: int) -> tuple[F64Array, np.ndarray, np.ndarray, np.ndarray,
                                          np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          np.ndarray, np.ndarray, np.ndarray]:
    """``receive_step_burst``'s scratch: ``times`` (T_N), ``ts``, ``io``, ``sa``, ``sa_len``,
    ``peer``, ``bk``, ``hist`` (``step_bins + 1``), ``truth_sa``, ``pk`` (one byte, peeks),
    ``tb`` (the truth pair)."""
    times, ts = udp_io.new_scratch(T_N)
    return (times, ts, np.zeros(2, np.int64), np.zeros(udp_io.SOCKADDR_BYTES, np.uint8),
            np.zeros(1, np.uint32), np.zeros(udp_io.SOCKADDR_BYTES, np.uint8),
            np.zeros(BK_N, np.int64), np.zeros(step_bins + 1, np.int64),
            np.zeros(udp_io.SOCKADDR_BYTES, np.uint8), np.zeros(1, np.uint8),
            np.zeros(TRUTH_BYTES, np.uint8))


def warm_up_burst(core: SimulatorCore) -> bool:
    """``warm_up`` for ``receive_step_burst``: one frame flown the whole way (a reply received,
    the plant stepped, the frame sent, the truth pair encoded and sent) on copies of ``core``'s
    kernel arrays through loopback sockets. Nothing of ``core`` changes. True when the frame
    and the truth pair came back."""
    arrays = [a.copy() for a in core.kernel_arrays()]
    ist = arrays[4]
    ist[_I_PRODUCED] = 1
    t_usec = int(ist[_I_K] * ist[_I_DT_USEC])
    reply = MavCodec(1, 1).hil_actuator_controls(t_usec, [0.0] * 16, 0, 0)
    times, ts, io, sa, sa_len, peer, bk, hist, truth_sa, pk, tb = new_burst_io(1)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    a, b, c = socks
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        a.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", 0, 200_000))
        b.settimeout(0.2)
        c.settimeout(0.2)
        peer_len = sockaddr_in(b.getsockname(), peer)
        bk[BK_FD_TRUTH] = c.fileno()
        bk[BK_TRUTH_LEN] = sockaddr_in(c.getsockname(), truth_sa)
        bk[BK_PEEK_FLAGS] = socket.MSG_PEEK | udp_io.MSG_DONTWAIT
        bk[BK_FLOW_CALLS], bk[BK_FLOW_EVERY] = 0, 1  # a peek (of c: nothing waits there)
        bk[BK_MAX_FRAMES] = 1
        bk[BK_TRUTH_LO], bk[BK_TRUTH_HI], bk[BK_TRUTH_PERIOD] = -1, 0, 1  # the pair due
        bk[BK_WIND_LO], bk[BK_WIND_HI] = -1, NO_END
        times[T_DEADLINE] = math.inf
        b.sendto(reply, a.getsockname())
        n = receive_step_burst(a.fileno(), udp_io.MSG_DONTWAIT, 1e-4, udp_io.CLOCK_ID, times,
                               ts, io, sa, sa_len, peer, peer_len, 0, NO_END, bk, hist,
                               truth_sa, pk, tb, *arrays)
        if n != NOTHING or bk[BK_FLOWN] != 1:
            return False
        return len(b.recv(65535)) == io[IO_SENT] and len(c.recv(65535)) > 0
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()

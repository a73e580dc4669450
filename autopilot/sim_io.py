"""The lockstep sim link's IO kernel: wait for a datagram, fly it (``autopilot.frame.frame``),
send the reply, frame after frame, for as long as the frames need nothing of Python. IO
(sockets and the clock, through ``protocols.udp_io``): the lockstep loop's only.

The frames flown here are the frames ``AutopilotCore.lockstep_frame`` flies (the same kernel,
the same record): only where the reply is sent from changes. Telemetry due at a frame is
encoded by ``telemetry_tick_kernel`` and sent to the ground links' peers here too, when the
loop hands the peers over; a stream only Python encodes (a builder's) ends the run.

Telemetry is packed over ticks into datagrams of up to ``MAX_DATAGRAM`` bytes (the size of the
``silent`` buffer), as ``Loop._send_out`` packs one call's messages: for the silent peers until
the loop's housekeeping pass, for the heard ones (a ground station) until the datagram is
full, and always before the run hands back to Python (whose replies then go after the
telemetry before them) and before it blocks for the simulator's next frame (a clock the
ground station holds still sees the held frame's telemetry). At 250 Hz, with every tick's
control telemetry asked for (``gcs demo``: about 230 bytes a tick), that is by the frames'
sizes one datagram every five or six ticks instead of one a tick.
"""

from __future__ import annotations

from typing import Any

from numba import njit

from autopilot.frame import DONE, frame
from autopilot.telemetry import (
    builder_due_us,
    telemetry_tick_kernel,
    tick_buffer,
    tick_frame_end,
)
from protocols.types import F64Array
from protocols.udp_io import c_recv, c_send, c_sendto, clock_s, wait_datagram

T_WAIT, T_RX, T_SENT = 0, 1, 2  # times: the wait began, the datagram arrived, the reply left
T_DEADLINE = 3  # times: (in) the wall clock (``clock_id``) at which the loop wants control back
T_QUICK = 4  # times: (in) a wait at most this long counts as quick (the spin budget's nominal
# spin: measured against ``spin_s``, a budget at 0 would never count one, nor come back)
T_N = 5

# ``fly_frames``'s int64 parameters and results (``bk``): in, the most frames to fly, the
# frame time from which the ground link has something to send, the GCS and API sockets to
# peek and the peek flags; out, frames flown and answered, waits and quick waits, why it
# stopped, the last frame's stage code (``autopilot.frame``), failed sends on the sim link.
(BK_MAX_FRAMES, BK_STOP_US, BK_FD_GCS, BK_FD_API, BK_PEEK_FLAGS, BK_FLOWN, BK_WAITS,
 BK_QUICK, BK_WHY, BK_CODE, BK_SEND_ERRORS) = range(11)
# ... and of its telemetry (``telemetry_tick_send``): in, 1 when the kernel sends the ground
# links' telemetry itself (0: the run stops when telemetry is due), the next sequence
# number on those links; in and out, the bytes kept for the silent peers (``silent``); out,
# the ticks taken and frames encoded, failed sends, and after the last tick the schedule's
# earliest next due and that of the streams ``telemetry_lite_kernel`` cannot encode.
(BK_TEL_ON, BK_TEL_SEQ, BK_SILENT_LEN, BK_TEL_TICKS, BK_TEL_FRAMES, BK_TEL_ERRORS,
 BK_TEL_EARLIEST, BK_TEL_NOT_LITE) = range(11, 19)
BK_HEARD_LEN = 19  # (within a run: the bytes kept for the heard peers, ``heard``)
BK_N = 20
# ``peers`` (int64, one row per ground-link peer, those heard from first, as the loop sends):
PEER_FD, PEER_SA_LEN, PEER_HEARD = 0, 1, 2  # its socket, its sockaddr's length (``peer_sa``)
PEER_N = 3
# Why a run ended (``bk[BK_WHY]``), after the frames it flew:
(WHY_NO_DATAGRAM, WHY_FRAME, WHY_TELEMETRY, WHY_MAX_FRAMES, WHY_DEADLINE, WHY_GCS) = range(6)
WHY_NAMES = ("no_datagram", "frame", "telemetry", "max_frames", "deadline", "gcs")


@njit(cache=True, nogil=True)
def _flush(bk: Any, k: int, kept: Any, peers: Any, peer_sa: Any, heard: int) -> None:
    """The ``bk[k]`` bytes kept in ``kept`` in one datagram to each heard (``heard`` 1) or
    silent (0) peer."""
    n = bk[k]
    for p in range(peers.shape[0]):
        if ((peers[p, PEER_HEARD] != 0) == (heard != 0)
                and c_sendto(peers[p, PEER_FD], kept, 0, n, 0, peer_sa[p],
                             peers[p, PEER_SA_LEN]) < 0):
            bk[BK_TEL_ERRORS] += 1
    bk[k] = 0


@njit(cache=True, nogil=True)
def _keep(bk: Any, k: int, kept: Any, buf: Any, o: int, n: int, peers: Any, peer_sa: Any,
          heard: int) -> None:
    """``buf[o:o + n]`` (whole frames) after the ``bk[k]`` bytes kept in ``kept`` for the heard
    (``heard`` 1) or silent (0) peers; those first, in one datagram, when both would not fit."""
    m = bk[k]
    if m > 0 and m + n > kept.size:
        _flush(bk, k, kept, peers, peer_sa, heard)
        m = 0
    kept[m:m + n] = buf[o:o + n]
    bk[k] = m + n


@njit(cache=True, nogil=True)
def _send_each(bk: Any, peers: Any, peer_sa: Any, buf: Any, o: int, n: int) -> None:
    """``buf[o:o + n]`` in one datagram to every peer (no packing buffer)."""
    for p in range(peers.shape[0]):
        if c_sendto(peers[p, PEER_FD], buf, o, n, 0, peer_sa[p], peers[p, PEER_SA_LEN]) < 0:
            bk[BK_TEL_ERRORS] += 1


@njit(cache=True, nogil=True)
def telemetry_tick_send(bk: Any, fs: Any, tws: Any, sched: Any, tin: Any, tel_tm: F64Array,
                        obs_x: F64Array, peers: Any, peer_sa: Any, silent: Any,
                        heard: Any) -> bool:
    """What ``GcsLink.poll`` and ``Loop._send_out`` do with the telemetry of the frame just
    flown (no STATUSTEXT, no parameter list, no builder's stream due), in the kernel:
    ``telemetry_tick_kernel`` on the core's values (``Telemetry.kernel_inputs``: the
    workspace ``tws``, the schedule ``sched``, ``tin`` = (q, ypr, omega, acc, gyro, mag, the
    EKF's array) and ``tel_tm``; the frame's scalars from the record ``fs``), then the tick's
    frames into ``heard`` for the peers heard from and into ``silent`` for the silent ones
    (``_keep``: the bytes kept go out in one datagram when the next frame would not fit in
    ``silent.size``; the caller flushes ``heard``). ``silent`` of size 0: one datagram per
    frame to every peer. False, with
    nothing sent and the schedule as it was, when a stream only a Python builder encodes is
    due (HEARTBEAT, ...: Python then takes the tick)."""
    r = fs[0]
    t_us = r.t_us
    saved = sched.copy()
    seq = bk[BK_TEL_SEQ]
    _, m, nb, e, e2, _ = telemetry_tick_kernel(
        tws, sched, t_us, seq, t_us, tin[0], tin[1], tin[2], tin[3], tin[4], tin[5],
        r.abs_p, r.palt, r.temp, r.fu & 0xFFFF, obs_x, r.z, r.vz, tel_tm, r.rotor_cmd, True,
        tin[6])
    if nb > 0:
        sched[:, :] = saved
        return False
    bk[BK_TEL_SEQ] = (seq + m) & 0xFF
    bk[BK_TEL_TICKS] += 1
    bk[BK_TEL_FRAMES] += m
    bk[BK_TEL_EARLIEST] = e
    bk[BK_TEL_NOT_LITE] = e2
    buf = tick_buffer(tws)
    any_heard = False
    any_silent = False
    for p in range(peers.shape[0]):
        any_heard |= peers[p, PEER_HEARD] != 0
        any_silent |= peers[p, PEER_HEARD] == 0
    o = 0
    for i in range(m):
        end = tick_frame_end(tws, i)
        if silent.size == 0:
            _send_each(bk, peers, peer_sa, buf, o, end - o)
        else:
            if any_heard:
                _keep(bk, BK_HEARD_LEN, heard, buf, o, end - o, peers, peer_sa, 1)
            if any_silent:
                _keep(bk, BK_SILENT_LEN, silent, buf, o, end - o, peers, peer_sa, 0)
        o = end
    return True


@njit(cache=True, nogil=True)
def _peek(bk: Any, pk: Any) -> bool:
    """A datagram waits on the GCS or the API socket."""
    return ((bk[BK_FD_GCS] >= 0 and c_recv(bk[BK_FD_GCS], pk, 0, 1, bk[BK_PEEK_FLAGS]) >= 0)
            or (bk[BK_FD_API] >= 0 and c_recv(bk[BK_FD_API], pk, 0, 1, bk[BK_PEEK_FLAGS]) >= 0))


@njit(cache=True, nogil=True)
def fly_frames(
    fd: int, dontwait: int, spin_s: float, clock_id: int, times: F64Array, ts: Any, bk: Any,
    hist: Any, pk: Any, fs: Any, rx: Any, fargs: Any, tel: Any, ground: Any,
) -> int:
    """Wait for a datagram on ``fd`` (``wait_datagram``: poll for ``spin_s``, then block),
    fly it (``frame(fs, rx, n, *fargs)``), send its reply on ``fd`` (connected to the
    simulator) and add its turnaround to ``hist`` (2 us bins, the last one everything
    beyond), frame after frame. It stops after a datagram Python must see: not the plain one
    or a frame that stopped at an event (``bk[BK_CODE]``: the frame's code, its reply not
    sent), or when the ground link has something to send (``t_us`` reached
    ``bk[BK_STOP_US]``: with ``bk[BK_TEL_ON]`` the kernel sends the telemetry itself,
    ``telemetry_tick_send`` on ``tel`` = (tws, sched, tin, tel_tm) and ``ground`` = (obs_x,
    peers, peer_sa, silent, heard: the heard peers' packing buffer, as large as ``silent``,
    flushed before a blocking wait and at the end), and stops only for a stream a builder
    encodes), after
    ``bk[BK_MAX_FRAMES]`` frames, at ``times[T_DEADLINE]``, or when a datagram waits on the
    GCS or API socket. Returns the last datagram's length, or -1 when the wait ended with
    nothing (``bk[BK_FLOWN]`` frames were flown and answered before; ``bk[BK_WHY]``: why)."""
    flown = 0
    waits = 0
    quick = 0
    nbins = hist.size - 1
    why = WHY_NO_DATAGRAM
    tel_on = bk[BK_TEL_ON] != 0
    tws, sched, tin, tel_tm = tel
    obs_x, peers, peer_sa, silent, heard = ground
    builder_us = builder_due_us(tws, sched) if tel_on else 0
    bk[BK_TEL_TICKS] = 0
    bk[BK_TEL_FRAMES] = 0
    bk[BK_TEL_ERRORS] = 0
    bk[BK_HEARD_LEN] = 0
    bk[BK_CODE] = DONE
    r = fs[0]
    n = -1
    while True:
        if bk[BK_HEARD_LEN] == 0:
            n = wait_datagram(fd, rx, dontwait, spin_s, clock_id, times, ts, True)
        else:  # (the telemetry kept goes out before the wait blocks)
            n = wait_datagram(fd, rx, dontwait, spin_s, clock_id, times, ts, False)
            if n < 0:
                t_wait = times[T_WAIT]
                _flush(bk, BK_HEARD_LEN, heard, peers, peer_sa, 1)
                n = wait_datagram(fd, rx, dontwait, 0.0, clock_id, times, ts, True)
                times[T_WAIT] = t_wait
        if n < 0:
            break
        waits += 1
        if times[T_RX] - times[T_WAIT] <= times[T_QUICK]:
            quick += 1
        code = frame(fs, rx, n, *fargs)
        if code != DONE:
            bk[BK_CODE] = code
            why = WHY_FRAME
            break
        if c_send(fd, fargs[1], 0, r.n_tx, 0) < 0:
            bk[BK_SEND_ERRORS] += 1
        times[T_SENT] = clock_s(clock_id, ts)
        flown += 1
        b = int((times[T_SENT] - times[T_RX]) * 5e5)
        hist[b if b < nbins else nbins] += 1
        if r.t_us >= bk[BK_STOP_US]:
            if not tel_on or r.t_us >= builder_us or not telemetry_tick_send(
                    bk, fs, tws, sched, tin, tel_tm, obs_x, peers, peer_sa, silent, heard):
                why = WHY_TELEMETRY
                break
            bk[BK_STOP_US] = bk[BK_TEL_EARLIEST]
        if flown >= bk[BK_MAX_FRAMES]:
            why = WHY_MAX_FRAMES
            break
        if times[T_SENT] >= times[T_DEADLINE]:
            why = WHY_DEADLINE
            break
        if _peek(bk, pk):
            why = WHY_GCS
            break
    if bk[BK_HEARD_LEN] > 0:  # (before Python sends anything)
        _flush(bk, BK_HEARD_LEN, heard, peers, peer_sa, 1)
    bk[BK_FLOWN] = flown
    bk[BK_WAITS] = waits
    bk[BK_QUICK] = quick
    bk[BK_WHY] = why
    return n

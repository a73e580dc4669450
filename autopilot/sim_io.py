"""The lockstep sim link's frame in one kernel call: wait for the datagram, fly it, send the
reply. IO (sockets and the clock, through ``protocols.udp_io``): the lockstep loop's only.

When the core is ready for a steady frame (``AutopilotCore.steady_ready``) the loop prepares
``steady_frame_kernel``'s arguments (``AutopilotCore.steady_args``) while it waits, and
``receive_and_fly`` turns the datagram around without returning to Python: the reply is on
its way to the simulator before the loop does the frame's bookkeeping (which then runs while
the simulator steps). Otherwise ``protocols.udp_io.wait_datagram`` only receives, and the loop
takes the frame as before. Same kernel, same bytes: only where the reply is sent from changes.
"""

from __future__ import annotations

from typing import Any

from numba import njit

from autopilot.frame_path import (
    CK_ACTIVATED,
    CK_EST_ST,
    CK_FU,
    CK_LAST_CTRL,
    CK_LAST_T,
    CK_MIX_FLAGS,
    CK_N_TX,
    CK_NEXT2_STAMP,
    CK_NEXT_CTRL,
    CK_NEXT_STAMP,
    CK_NXT_OK,
    CK_SEQ,
    CK_T_US,
    FB_ABS_P,
    FB_NXT_P,
    FB_PALT,
    FB_ROTOR_CMD,
    FB_TEMP,
    FB_VZ,
    FB_Z,
    FLOWN,
    steady_frame_kernel,
)
from autopilot.telemetry import (
    builder_due_us,
    telemetry_tick_kernel,
    tick_buffer,
    tick_frame_end,
)
from protocols.types import F64Array
from protocols.udp_io import c_recv, c_send, c_sendto, clock_s, wait_datagram

NOT_RUN = -1  # io[IO_CODE] when the steady kernel did not run (no datagram)
IO_CODE, IO_SENT = 0, 1  # io: the kernel's code; send's result (0 when not sent)
T_WAIT, T_RX, T_SENT = 0, 1, 2  # times: the wait began, the datagram arrived, the reply left


@njit(cache=True, nogil=True)
def receive_and_fly(
    fd: int, dontwait: int, spin_s: float, clock_id: int, times: F64Array, ts: Any, io: Any,
    rx: Any, rx_f: F64Array, home: F64Array, f32: Any, tx: Any, onboard: bool, S: F64Array,
    prm: F64Array, ck: Any, fb: F64Array, meas: F64Array, foh: F64Array, par: F64Array,
    st: F64Array, tel: F64Array, u: F64Array, mix_ws: F64Array, obs_x: F64Array,
) -> int:
    """``wait_datagram`` on ``fd`` into ``rx``, then ``steady_frame_kernel`` on it (its code in
    ``io[IO_CODE]``); when that flew the frame, ``send`` of the reply ``tx[:ck[CK_N_TX]]`` on
    ``fd`` (connected to the simulator; the result in ``io[IO_SENT]``, the time it left in
    ``times[T_SENT]``). The datagram's length, or -1 (nothing received; nothing else done)."""
    io[IO_CODE] = NOT_RUN
    io[IO_SENT] = 0
    n = wait_datagram(fd, rx, dontwait, spin_s, clock_id, times, ts)
    if n < 0:
        return n
    code = steady_frame_kernel(rx, n, rx_f, home, f32, tx, onboard, S, prm, ck, fb, meas, foh,
                               par, st, tel, u, mix_ws, obs_x)
    io[IO_CODE] = code
    if code == FLOWN and ck[CK_N_TX] > 0:
        io[IO_SENT] = c_send(fd, tx, 0, ck[CK_N_TX], 0)
        times[T_SENT] = clock_s(clock_id, ts)
    return n


# ``fly_burst``'s int64 parameters and results (``bk``).
(BK_MAX_FRAMES, BK_STOP_US, BK_PERIOD_US, BK_FD_GCS, BK_FD_API, BK_PEEK_FLAGS,
 BK_FLOWN, BK_WAITS, BK_QUICK, BK_WHY, BK_CHAINED) = range(11)
# ... and of its telemetry (``telemetry_tick_send``): in, 1 when the kernel sends the ground
# links' telemetry itself (0: the burst stops when telemetry is due), the next sequence
# number on those links; in and out, the bytes kept for the silent peers (``silent``); out,
# the ticks taken and frames encoded, failed sends, and after the last tick the schedule's
# earliest next due and that of the streams ``telemetry_lite_kernel`` cannot encode.
(BK_TEL_ON, BK_TEL_SEQ, BK_SILENT_LEN, BK_TEL_TICKS, BK_TEL_FRAMES, BK_TEL_ERRORS,
 BK_TEL_EARLIEST, BK_TEL_NOT_LITE) = range(11, 19)
BK_N = 19
# ``peers`` (int64, one row per ground-link peer, those heard from first, as the loop sends):
PEER_FD, PEER_SA_LEN, PEER_HEARD = 0, 1, 2  # its socket, its sockaddr's length (``peer_sa``)
PEER_N = 3
CHAIN_K = 32  # queued setpoints after the next one that a burst may activate in turn
# ``chain_i`` (int64): [count, the stamp after them, stamps (CHAIN_K), plain (CHAIN_K)];
# ``chain_f`` (CHAIN_K, 8): p (3), v (3), yaw, yaw rate (``SetpointQueue.fill_upcoming``)
CH_N, CH_AFTER, CH_STAMP, CH_PLAIN = 0, 1, 2, 2 + CHAIN_K
CH_LEN = 2 + 2 * CHAIN_K
T_DEADLINE = 3  # times: (in) the wall clock (``clock_id``) at which the loop wants control back
T_QUICK = 4  # times: (in) a wait at most this long counts as quick (the spin budget's nominal
# spin: measured against ``spin_s``, a budget at 0 would never count one, nor come back)
T_N = 5
# Why a burst ended (``bk[BK_WHY]``), after the frames it flew:
(WHY_NO_DATAGRAM, WHY_NOT_FLOWN, WHY_SEND_FAILED, WHY_SETPOINT, WHY_REPORT, WHY_TELEMETRY,
 WHY_MAX_FRAMES, WHY_DEADLINE, WHY_GCS) = range(9)
WHY_NAMES = ("no_datagram", "not_flown", "send_failed", "setpoint", "report", "telemetry",
             "max_frames", "deadline", "gcs")
_REJECTS = 7  # the estimator's REJECT_IMU | REJECT_MAG | REJECT_BARO bits


@njit(cache=True, nogil=True)
def _flush_silent(bk: Any, peers: Any, peer_sa: Any, silent: Any) -> None:
    """``Loop._flush_silent``: the bytes kept in ``silent`` to each silent peer, in one
    datagram."""
    n = bk[BK_SILENT_LEN]
    for p in range(peers.shape[0]):
        if peers[p, PEER_HEARD] == 0 and c_sendto(peers[p, PEER_FD], silent, 0, n, 0,
                                                  peer_sa[p], peers[p, PEER_SA_LEN]) < 0:
            bk[BK_TEL_ERRORS] += 1
    bk[BK_SILENT_LEN] = 0


@njit(cache=True, nogil=True)
def telemetry_tick_send(bk: Any, t_us: int, tws: Any, sched: Any, tin: Any, tel_tm: F64Array,
                        ck: Any, fb: F64Array, obs_x: F64Array, peers: Any, peer_sa: Any,
                        silent: Any) -> bool:
    """What ``GcsLink.poll`` and ``Loop._send_out`` do with the telemetry of the steady frame
    just flown at ``t_us`` (no STATUSTEXT, no parameter list, no builder's stream due: the
    loop's and ``fly_burst``'s conditions), in the kernel: ``telemetry_tick_kernel`` on the
    same values (``Telemetry.kernel_inputs``: the workspace ``tws``, the schedule ``sched``,
    ``tin`` = (q, ypr, omega, acc, gyro, mag) and ``tel_tm``; the frame's scalars from ``ck`` /
    ``fb``), then each frame to every peer heard from, one datagram each, and into ``silent``
    for the silent ones (a datagram each when it is full; ``silent`` of size 0: one datagram
    per frame to them too). False, with nothing sent and the schedule as it was, when an
    encoder refused a value (the builders then take the tick, in Python)."""
    saved = sched.copy()
    seq = bk[BK_TEL_SEQ]
    _, m, nb, e, e2, _ = telemetry_tick_kernel(
        tws, sched, t_us, seq, t_us, tin[0], tin[1], tin[2], tin[3], tin[4], tin[5],
        fb[FB_ABS_P], fb[FB_PALT], fb[FB_TEMP], ck[CK_FU] & 0xFFFF, obs_x, fb[FB_Z], fb[FB_VZ],
        tel_tm, fb[FB_ROTOR_CMD:FB_ROTOR_CMD + 4], True)
    if nb > 0:
        sched[:, :] = saved
        return False
    bk[BK_TEL_SEQ] = (seq + m) & 0xFF
    bk[BK_TEL_TICKS] += 1
    bk[BK_TEL_FRAMES] += m
    bk[BK_TEL_EARLIEST] = e
    bk[BK_TEL_NOT_LITE] = e2
    buf = tick_buffer(tws)
    cap = silent.size
    packed = False  # some peer is silent and its telemetry is packed
    for p in range(peers.shape[0]):
        packed |= peers[p, PEER_HEARD] == 0 and cap > 0
    o = 0
    for i in range(m):
        end = tick_frame_end(tws, i)
        ln = end - o
        for p in range(peers.shape[0]):
            if ((peers[p, PEER_HEARD] != 0 or cap == 0)
                    and c_sendto(peers[p, PEER_FD], buf, o, ln, 0, peer_sa[p],
                                 peers[p, PEER_SA_LEN]) < 0):
                bk[BK_TEL_ERRORS] += 1
        if packed:
            sl = bk[BK_SILENT_LEN]
            if sl > 0 and sl + ln > cap:
                _flush_silent(bk, peers, peer_sa, silent)
                sl = 0
            silent[sl:sl + ln] = buf[o:end]
            bk[BK_SILENT_LEN] = sl + ln
        o = end
    return True


@njit(cache=True, nogil=True)
def fly_burst(
    fd: int, dontwait: int, spin_s: float, clock_id: int, times: F64Array, ts: Any, io: Any,
    bk: Any, hist: Any, pk: Any, prev_ck: Any, prev_fb: F64Array, chain_i: Any,
    chain_f: F64Array, rx: Any, rx_f: F64Array, home: F64Array, f32: Any, tx: Any,
    onboard: bool, S: F64Array, prm: F64Array, ck: Any, fb: F64Array, meas: F64Array,
    foh: F64Array, par: F64Array, st: F64Array, tel: F64Array, u: F64Array, mix_ws: F64Array,
    obs_x: F64Array, tws: Any, sched: Any, tin: Any, tel_tm: F64Array, peers: Any,
    peer_sa: Any, silent: Any,
) -> int:
    """``receive_and_fly`` frame after frame, for as long as the frames need nothing of Python.

    After each flown frame (its reply sent, its turnaround added to ``hist``: 2 us bins, the
    last one everything beyond), the kernel's state of that frame is kept in ``prev_ck`` /
    ``prev_fb`` and the inputs of ``ck`` advance as the core's bookkeeping would advance them
    (the core's clock and control deadlines, ``AutopilotCore.steady_commit``; the reply's
    sequence number). A queued setpoint that became active is followed, as the next one, by the
    first of ``chain_i`` / ``chain_f`` not yet taken (``bk[BK_CHAINED]`` counts them; the caller
    then activates the same in its queue). It stops after a frame that Python must see: the
    steady kernel did not fly it (``io[IO_CODE]`` says how far it got; ``prev_*`` hold the last
    flown frame), a queued setpoint became active with none left in the chain, the mixer
    saturated or the estimator rejected a measurement (the core reports those), ``t_us``
    reached ``bk[BK_STOP_US]`` (telemetry due; with ``bk[BK_TEL_ON]`` the kernel sends it
    itself, ``telemetry_tick_send`` on ``tws`` ... ``silent``, and stops only for a stream a
    builder encodes or a value an encoder refuses), ``bk[BK_MAX_FRAMES]`` frames, the clock
    reached ``times[T_DEADLINE]``, or a datagram waits on the GCS or API socket (peeked with
    ``bk[BK_PEEK_FLAGS]``). Returns the last datagram's length, or -1 when the wait for one
    ended with nothing (``bk[BK_FLOWN]`` frames were flown before; ``bk[BK_WHY]``: why it
    stopped; ``bk[BK_WAITS]``/``bk[BK_QUICK]``: waits, and those within ``times[T_QUICK]``)."""
    flown = 0
    waits = 0
    quick = 0
    chained = 0
    nbins = hist.size - 1
    period = bk[BK_PERIOD_US]
    n = -1
    why = WHY_NO_DATAGRAM
    tel_on = bk[BK_TEL_ON] != 0
    builder_us = builder_due_us(tws, sched) if tel_on else 0
    bk[BK_TEL_TICKS] = 0
    bk[BK_TEL_FRAMES] = 0
    bk[BK_TEL_ERRORS] = 0
    while True:
        n = receive_and_fly(fd, dontwait, spin_s, clock_id, times, ts, io, rx, rx_f, home, f32,
                            tx, onboard, S, prm, ck, fb, meas, foh, par, st, tel, u, mix_ws,
                            obs_x)
        if n < 0:
            break
        waits += 1
        if times[T_RX] - times[T_WAIT] <= times[T_QUICK]:
            quick += 1
        if io[IO_CODE] != FLOWN:
            why = WHY_NOT_FLOWN
            break
        t_us = ck[CK_T_US]
        if ck[CK_N_TX] <= 0 or io[IO_SENT] < 0:
            why = WHY_SEND_FAILED  # (or not encoded): not counted in BK_FLOWN
            break
        flown += 1
        b = int((times[T_SENT] - times[T_RX]) * 5e5)
        hist[b if b < nbins else nbins] += 1
        if ck[CK_ACTIVATED] != 0 and chained >= chain_i[CH_N]:
            why = WHY_SETPOINT
            break
        if ck[CK_MIX_FLAGS] != 0 or (ck[CK_EST_ST] & _REJECTS) != 0:
            why = WHY_REPORT
            break
        if t_us >= bk[BK_STOP_US]:
            if not tel_on or t_us >= builder_us or not telemetry_tick_send(
                    bk, t_us, tws, sched, tin, tel_tm, ck, fb, obs_x, peers, peer_sa, silent):
                why = WHY_TELEMETRY
                break
            bk[BK_STOP_US] = bk[BK_TEL_EARLIEST]
        if flown >= bk[BK_MAX_FRAMES]:
            why = WHY_MAX_FRAMES
            break
        if times[T_SENT] >= times[T_DEADLINE]:
            why = WHY_DEADLINE
            break
        if ((bk[BK_FD_GCS] >= 0 and c_recv(bk[BK_FD_GCS], pk, 0, 1, bk[BK_PEEK_FLAGS]) >= 0)
                or (bk[BK_FD_API] >= 0
                    and c_recv(bk[BK_FD_API], pk, 0, 1, bk[BK_PEEK_FLAGS]) >= 0)):
            why = WHY_GCS
            break
        # the next frame's inputs, as the core's bookkeeping sets them after this one
        prev_ck[:] = ck
        prev_fb[:] = fb
        if ck[CK_ACTIVATED] != 0:  # the next queued setpoint: the chain's next
            i = chained
            chained += 1
            for j in range(8):
                fb[FB_NXT_P + j] = chain_f[i, j]  # p, v, yaw, yaw rate (FB_NXT_* in order)
            ck[CK_NEXT_STAMP] = chain_i[CH_STAMP + i]
            ck[CK_NXT_OK] = chain_i[CH_PLAIN + i]
            ck[CK_NEXT2_STAMP] = (chain_i[CH_STAMP + i + 1] if i + 1 < chain_i[CH_N]
                                  else chain_i[CH_AFTER])
        ck[CK_LAST_T] = t_us
        ck[CK_LAST_CTRL] = t_us
        nxt = ck[CK_NEXT_CTRL] + period
        ck[CK_NEXT_CTRL] = nxt if nxt > t_us else t_us + period
        ck[CK_SEQ] = (ck[CK_SEQ] + 1) & 0xFF
    bk[BK_FLOWN] = flown
    bk[BK_CHAINED] = chained
    bk[BK_WAITS] = waits
    bk[BK_QUICK] = quick
    bk[BK_WHY] = why
    return n

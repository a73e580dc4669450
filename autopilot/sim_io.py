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

from autopilot.frame_path import CK_N_TX, FLOWN, steady_frame_kernel
from protocols.types import F64Array
from protocols.udp_io import c_send, clock_s, wait_datagram

NOT_RUN = -1  # io[IO_CODE] when the steady kernel did not run (no datagram)
IO_CODE, IO_SENT = 0, 1  # io: the kernel's code; send's result (0 when not sent)
T_WAIT, T_RX, T_SENT = 0, 1, 2  # times: the wait began, the datagram arrived, the reply left


@njit(cache=True)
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

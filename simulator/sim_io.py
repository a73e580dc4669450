"""The simulator's lockstep turnaround in one kernel call: wait for the autopilot's reply, run
the frame (``simulator.frame.run_frame``), send the next frame and the truth link's messages,
and go on with the next reply for as long as nothing needs Python. IO (sockets and the clock,
through ``protocols.udp_io``, Linux): ``simulator.loop``'s lockstep loop only.

``serve`` receives one datagram (``udp_io.wait_datagram_from``: polled for the loop's spin
budget, then blocking for as long as the socket's SO_RCVTIMEO allows). From another address
than the autopilot's (``peer``, its ``sockaddr`` bytes) nothing runs and the call returns. From
the autopilot, ``run_frame(OP_REPLY | OP_PRODUCE)``; when that advanced the plant, the new frame
goes out with ``sendto`` unless the loop keeps the sends (``send`` 0: pacing, a stop), or it is
at or past the run's end or past what the ground station allows (``limit_usec``); then, unless
the frame raised an event that puts a STATUSTEXT first on the truth link (or ``truth_ok`` is 0),
``run_frame(OP_TRUTH)`` and its messages are sent from the truth socket (connected: ``send``).
It returns at the first frame that needs Python (not advanced, not sent, an event, a sensor
refill), when nothing came, when a datagram waits on the truth socket (peeked every
``flow_every`` frames: flow control is Python's), after ``max_frames`` frames or once a frame
left after ``deadline``. The state of the call is one record (``IO``).

The kernel releases the GIL (``nogil``) for its waits, as a Python ``recv`` does.
"""

from __future__ import annotations

import math
import socket
import struct
from typing import Any

import numpy as np
from numba import njit

from protocols import udp_io
from protocols.mavlink import MavCodec
from protocols.udp_io import c_recv, c_send, c_sendto, clock_s, sockaddr_in, wait_datagram_from
from simulator.core import SimulatorCore
from simulator.frame import (
    OP_PRODUCE,
    OP_REPLY,
    OP_TRUTH,
    R_ADVANCED,
    R_GROUND_CHANGED,
    R_PRODUCED,
    R_REFILL,
    R_RELEASED,
    R_TRUTH,
    R_WIRE_BAD,
    RX_AT,
    TRUTH_AT,
    run_frame,
)

NO_END = 1 << 62  # end_usec / limit_usec of a run without an end or flow control
NOT_RUN = -1  # IO.r when the frame did not run (nothing received, another sender)
# Why ``serve`` returned (``IO.why``).
(WHY_NOTHING, WHY_OTHER_SENDER, WHY_NOT_ADVANCED, WHY_NOT_SENT, WHY_EVENT, WHY_FLOW_READ,
 WHY_MAX_FRAMES, WHY_DEADLINE) = range(8)

IO = np.dtype([
    # in
    ("fd", np.int64),  # the HIL socket
    ("dontwait", np.int64),  # MSG_DONTWAIT
    ("clock_id", np.int64),  # the clock of time.perf_counter / time.monotonic
    ("peer_len", np.int64),  # bytes of the autopilot's sockaddr in ``peer``
    ("truth_fd", np.int64),  # the truth socket, connected to its ground station's port
    ("peek_flags", np.int64),  # MSG_PEEK | MSG_DONTWAIT
    ("flow_every", np.int64),  # peek at the truth socket every this many frames ...
    ("flow_calls", np.int64),  # ... counted from this (the loop's count of flow reads)
    ("max_frames", np.int64),
    ("end_usec", np.int64),  # frames at or past this are not sent (the run's end)
    ("limit_usec", np.int64),  # nor frames past this (the ground station's flow control)
    ("send", np.int64),  # 1: the kernel may send frames (0: paced, or a stop asked for)
    ("truth_ok", np.int64),  # 1: the kernel may send the truth (no STATUSTEXT waits)
    ("spin_s", np.float64),  # poll this long before blocking
    ("quick_s", np.float64),  # a wait at most this long counts as quick (spin budget)
    ("deadline", np.float64),  # clock time after which the call gives control back
    # out
    ("n", np.int64),  # length of the last datagram, -1: nothing received
    ("r", np.int64),  # run_frame's result on the last frame advanced (OR of both calls), or
    # with none advanced on the last datagram; NOT_RUN: no datagram of the autopilot's ran
    ("frames", np.int64),  # frames advanced in this call (only the last may have events)
    ("sent", np.int64),  # 1: the last frame advanced went out
    ("truth_sent", np.int64),  # 1: and its truth messages
    ("other", np.int64),  # 1: the last datagram came from another address (nothing ran)
    ("waits", np.int64),  # waits that ended with the autopilot's datagram, and quick ones
    ("quick", np.int64),
    ("why", np.int64),
    ("t_wait", np.float64),  # the last wait began, ended; the last frame left
    ("t_rx", np.float64),
    ("t_sent", np.float64),
])
_STOP_EVENTS = R_GROUND_CHANGED | R_RELEASED  # a STATUSTEXT goes before the truth messages


@njit(cache=True, nogil=True)
def serve(io: Any, sa: Any, sa_len: Any, peer: Any, pk: Any, times: Any, ts: Any, hist: Any,
          fs: Any, u8: Any, buf: Any, prm: Any, sw: Any) -> int:
    """Lockstep frames until one needs Python (module docstring); ``io[0]`` (``IO``) holds
    the call's parameters and results, ``hist`` the step times (reply in -> frame out, 2 us
    bins, the last everything beyond). Returns ``io[0].frames``."""
    q = io[0]
    s = fs[0]
    q.frames = 0
    q.waits = 0
    q.quick = 0
    q.r = NOT_RUN
    q.sent = 0
    q.truth_sent = 0
    q.other = 0
    nbins = hist.size - 1
    while True:
        n = wait_datagram_from(q.fd, u8, RX_AT, q.dontwait, q.spin_s, q.clock_id, times, ts, sa,
                               sa_len, True)
        q.t_wait, q.t_rx = times[0], times[1]
        q.n = n
        if n < 0:
            q.why = WHY_NOTHING
            break
        same = sa_len[0] == q.peer_len
        for i in range(q.peer_len if same else 0):
            if sa[i] != peer[i]:
                same = False
                break
        if not same:
            q.other = 1
            q.why = WHY_OTHER_SENDER
            break
        q.waits += 1
        if q.t_rx - q.t_wait <= q.quick_s:
            q.quick += 1
        r = run_frame(fs, OP_REPLY | OP_PRODUCE, n, u8, buf, prm, sw)
        if r & R_ADVANCED == 0:
            if q.frames == 0:
                q.r = r
            q.why = WHY_NOT_ADVANCED
            break
        q.r = r
        q.sent = 0
        q.truth_sent = 0
        q.frames += 1
        t_usec = s.k * s.dt_usec
        if (q.send == 0 or r & R_PRODUCED == 0 or t_usec >= q.end_usec
                or t_usec > q.limit_usec):
            q.why = WHY_NOT_SENT
            break
        c_sendto(q.fd, u8, 0, s.frame_len, 0, peer, q.peer_len)
        q.t_sent = clock_s(q.clock_id, ts)
        q.sent = 1
        b = int((q.t_sent - q.t_rx) * 5e5)
        hist[b if b < nbins else nbins] += 1
        if r & _STOP_EVENTS or q.truth_ok == 0:
            q.why = WHY_EVENT
            break
        tr = run_frame(fs, OP_TRUTH, 0, u8, buf, prm, sw)
        q.r = r | tr
        if tr & R_WIRE_BAD:
            q.why = WHY_EVENT
            break
        if tr & R_TRUTH:
            c_send(q.truth_fd, u8, TRUTH_AT, s.truth_len, 0)
        q.truth_sent = 1
        if r & R_REFILL:
            q.why = WHY_EVENT
            break
        if ((q.flow_calls + q.frames) % q.flow_every == 0
                and c_recv(q.truth_fd, pk, 0, 1, q.peek_flags) >= 0):
            q.why = WHY_FLOW_READ
            break
        if q.frames >= q.max_frames:
            q.why = WHY_MAX_FRAMES
            break
        if q.t_sent >= q.deadline:
            q.why = WHY_DEADLINE
            break
    return q.frames


class Turnaround:
    """``serve``'s record and scratch arrays for one loop (``simulator.loop``)."""

    def __init__(self, step_bins: int) -> None:
        self.io = np.zeros(1, IO)
        self.q = self.io[0]
        self.sa = np.zeros(udp_io.SOCKADDR_BYTES, np.uint8)
        self.sa_len = np.zeros(1, np.uint32)
        self.peer = np.zeros(udp_io.SOCKADDR_BYTES, np.uint8)
        self.pk = np.zeros(1, np.uint8)
        self.times, self.ts = udp_io.new_scratch(2)
        self.hist = np.zeros(step_bins + 1, np.int64)
        q = self.q
        q["dontwait"], q["clock_id"] = udp_io.MSG_DONTWAIT, udp_io.CLOCK_ID
        q["peek_flags"] = int(getattr(socket, "MSG_PEEK", 2)) | udp_io.MSG_DONTWAIT
        q["end_usec"] = q["limit_usec"] = NO_END
        q["max_frames"] = 1
        q["flow_every"] = 1

    def set_peer(self, addr: tuple[str, int] | None) -> None:
        """The autopilot's address (None: nobody yet)."""
        self.q["peer_len"] = -1 if addr is None else sockaddr_in(addr, self.peer)

    def set_truth(self, fd: int) -> None:
        """The truth socket (connected)."""
        self.q["truth_fd"] = fd

    def sender(self) -> tuple[str, int] | None:
        """The ``(host, port)`` of the last datagram's sender, as Python's ``recvfrom`` gives
        it; None for anything but IPv4."""
        sa, n = self.sa, int(self.sa_len[0])
        if n < 8 or struct.unpack("=H", sa[0:2].tobytes())[0] != socket.AF_INET:
            return None
        return socket.inet_ntoa(sa[4:8].tobytes()), int.from_bytes(sa[2:4].tobytes(), "big")

    def serve(self, core: SimulatorCore) -> int:
        return int(serve(self.io, self.sa, self.sa_len, self.peer, self.pk, self.times, self.ts,
                         self.hist, *core.kernel_state()))


def warm_up(core: SimulatorCore) -> bool:
    """Call ``serve`` once the whole way (a reply received, the frame run, the frame and the
    truth messages sent) on copies of ``core``'s state through loopback sockets, so that its
    first call in flight does not load it (a cached kernel: ~10 ms) or compile it (a cold
    cache: seconds, while the autopilot's sensor timeout runs). Nothing of ``core`` changes.
    True when the frame and the truth came back."""
    rec, u8, buf, prm, sw = (a.copy() for a in core.kernel_state())
    run_frame(rec, OP_PRODUCE, 0, u8, buf, prm, sw)
    t_usec = int(rec[0]["k"] * rec[0]["dt_usec"])
    reply = MavCodec(1, 1).hil_actuator_controls(t_usec, [0.0] * 16, 0, 0)
    ta = Turnaround(1)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(4)]
    a, b, c, t = socks
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        t.connect(c.getsockname())
        a.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", 0, 200_000))
        b.settimeout(0.2)
        c.settimeout(0.2)
        q = ta.q
        q["fd"] = a.fileno()
        ta.set_peer(b.getsockname())
        ta.set_truth(t.fileno())
        q["send"], q["truth_ok"], q["spin_s"], q["deadline"] = 1, 1, 1e-4, math.inf
        rec[0]["truth_lo"], rec[0]["truth_hi"] = -1, 0  # the pair due
        b.sendto(reply, a.getsockname())
        frames = serve(ta.io, ta.sa, ta.sa_len, ta.peer, ta.pk, ta.times, ta.ts, ta.hist, rec,
                       u8, buf, prm, sw)
        if frames != 1 or not q["sent"]:
            return False
        return len(b.recv(65535)) > 0 and len(c.recv(65535)) > 0
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()

"""UDP and the monotonic clock from inside numba kernels: the C library's ``recv``, ``recvfrom``,
``send``, ``sendto`` and ``clock_gettime``, called by name (so the kernels that use them can be
cached like any other).

This is IO, for the processes' loops only (the pure cores never import it). A lockstep loop
spends most of its frame waiting for its peer's datagram and then turning it around; done from
Python, the wait is a loop of ``recv_into`` calls that each raise ``BlockingIOError``, and the
turnaround is a chain of Python calls before the reply is sent. ``wait_datagram`` polls in
machine code and stamps the arrival with the clock ``time.perf_counter`` reads, so a loop can
run its frame kernel on the datagram and send the reply in the same call, and do its Python
bookkeeping after the reply is out, while the peer is busy. ``wait_datagram_from`` is the one
spin-then-block receive of both processes' kernels.

``AVAILABLE``: Linux only (where ``time.perf_counter`` reads CLOCK_MONOTONIC too, so the
kernels' stamps and the loops' own compare); elsewhere the loops keep their Python paths.
Errors are the C library's: a negative return, ``errno`` not read (the loops treat every failed
receive as "nothing received" and every failed send as a send error, as their Python paths
do).
"""

from __future__ import annotations

import socket
import struct
import sys
import time
from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

AVAILABLE = (sys.platform.startswith("linux") and hasattr(socket, "MSG_DONTWAIT")
             and hasattr(time, "CLOCK_MONOTONIC"))
MSG_DONTWAIT = int(getattr(socket, "MSG_DONTWAIT", 0))
# The kernels' stamps: CLOCK_MONOTONIC (on Linux the clock of time.perf_counter and
# time.monotonic).
CLOCK_ID = int(getattr(time, "CLOCK_MONOTONIC", 1))
SOCKADDR_BYTES = 128  # sockaddr_storage

_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_PTR = ir.IntType(8).as_pointer()


def _data_ptr(context: Any, builder: Any, arrty: Any, arr: Any, offset: Any) -> Any:
    """The address of ``arr[offset]`` (a byte array) as ``char *``."""
    a = context.make_array(arrty)(context, builder, arr)
    base = builder.bitcast(a.data, _PTR)
    return builder.gep(base, [offset])


def _c_function(builder: Any, name: str, ret: Any, args: list[Any]) -> Any:
    return cgutils.get_or_insert_function(builder.module, ir.FunctionType(ret, args), name)


def _c_recv_typer(typingctx: Any, fd: Any, buf: Any, offset: Any, nbytes: Any, flags: Any) -> Any:
    """``recv(fd, &buf[offset], nbytes, flags)``: bytes received, or -1."""
    sig = types.int64(types.int64, buf, types.int64, types.int64, types.int64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fd_, buf_, off_, n_, fl_ = args
        fn = _c_function(builder, "recv", _I64, [_I32, _PTR, _I64, _I32])
        return builder.call(fn, [builder.trunc(fd_, _I32),
                                 _data_ptr(context, builder, signature.args[1], buf_, off_),
                                 n_, builder.trunc(fl_, _I32)])

    return sig, codegen


c_recv: Any = intrinsic(_c_recv_typer)


def _c_recvfrom_typer(typingctx: Any, fd: Any, buf: Any, offset: Any, nbytes: Any, flags: Any,
               addr: Any, addrlen: Any) -> Any:
    """``recvfrom(fd, &buf[offset], nbytes, flags, addr, &addrlen[0])``: bytes received, or -1.
    ``addr``: a byte array of ``SOCKADDR_BYTES``; ``addrlen``: a uint32 array, in: the size of
    ``addr``, out: the length of the sender's address."""
    sig = types.int64(types.int64, buf, types.int64, types.int64, types.int64, addr, addrlen)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fd_, buf_, off_, n_, fl_, addr_, len_ = args
        zero = context.get_constant(types.int64, 0)
        fn = _c_function(builder, "recvfrom", _I64, [_I32, _PTR, _I64, _I32, _PTR, _PTR])
        return builder.call(fn, [builder.trunc(fd_, _I32),
                                 _data_ptr(context, builder, signature.args[1], buf_, off_),
                                 n_, builder.trunc(fl_, _I32),
                                 _data_ptr(context, builder, signature.args[5], addr_, zero),
                                 _data_ptr(context, builder, signature.args[6], len_, zero)])

    return sig, codegen


c_recvfrom: Any = intrinsic(_c_recvfrom_typer)


def _c_send_typer(typingctx: Any, fd: Any, buf: Any, offset: Any, nbytes: Any, flags: Any) -> Any:
    """``send(fd, &buf[offset], nbytes, flags)`` on a connected socket: bytes sent, or -1."""
    sig = types.int64(types.int64, buf, types.int64, types.int64, types.int64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fd_, buf_, off_, n_, fl_ = args
        fn = _c_function(builder, "send", _I64, [_I32, _PTR, _I64, _I32])
        return builder.call(fn, [builder.trunc(fd_, _I32),
                                 _data_ptr(context, builder, signature.args[1], buf_, off_),
                                 n_, builder.trunc(fl_, _I32)])

    return sig, codegen


c_send: Any = intrinsic(_c_send_typer)


def _c_sendto_typer(typingctx: Any, fd: Any, buf: Any, offset: Any, nbytes: Any, flags: Any,
             addr: Any, addrlen: Any) -> Any:
    """``sendto(fd, &buf[offset], nbytes, flags, addr, addrlen)``: bytes sent, or -1."""
    sig = types.int64(types.int64, buf, types.int64, types.int64, types.int64, addr, types.int64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fd_, buf_, off_, n_, fl_, addr_, len_ = args
        zero = context.get_constant(types.int64, 0)
        fn = _c_function(builder, "sendto", _I64, [_I32, _PTR, _I64, _I32, _PTR, _I32])
        return builder.call(fn, [builder.trunc(fd_, _I32),
                                 _data_ptr(context, builder, signature.args[1], buf_, off_),
                                 n_, builder.trunc(fl_, _I32),
                                 _data_ptr(context, builder, signature.args[5], addr_, zero),
                                 builder.trunc(len_, _I32)])

    return sig, codegen


c_sendto: Any = intrinsic(_c_sendto_typer)


def _clock_gettime_typer(typingctx: Any, clock_id: Any, ts: Any) -> Any:
    sig = types.int64(types.int64, ts)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        cid, ts_ = args
        zero = context.get_constant(types.int64, 0)
        fn = _c_function(builder, "clock_gettime", _I32, [_I32, _PTR])
        r = builder.call(fn, [builder.trunc(cid, _I32),
                              _data_ptr(context, builder, signature.args[1], ts_, zero)])
        return builder.sext(r, _I64)

    return sig, codegen


_clock_gettime: Any = intrinsic(_clock_gettime_typer)


@njit(cache=True, nogil=True)
def clock_s(clock_id: int, ts: Any) -> float:
    """The clock ``clock_id`` in seconds; ``ts``: an int64 (2,) scratch array (a timespec)."""
    _clock_gettime(clock_id, ts)
    return ts[0] + ts[1] * 1e-9


@njit(cache=True, nogil=True)
def wait_datagram_from(fd: int, buf: Any, offset: int, dontwait: int, spin_s: float,
                       clock_id: int, times: Any, ts: Any, sa: Any, sa_len: Any,
                       block: bool) -> int:
    """Receive one datagram into ``buf[offset:]``: poll (``recvfrom`` with ``dontwait``) for up
    to ``spin_s``, then, with ``block``, block (for as long as the socket's SO_RCVTIMEO
    allows; without, the poll looks at least once and the wait ends there); the sender's
    address in ``sa[:sa_len[0]]`` (``SOCKADDR_BYTES``, uint32 (1,)). Its length, or -1
    (nothing: the timeout expired, a signal, an ICMP error, nothing yet without ``block``).
    ``times[0]``: the clock when the wait began, ``times[1]``: when it ended (s,
    ``clock_id``)."""
    t0 = clock_s(clock_id, ts)
    times[0] = t0
    size = buf.size - offset
    n = -1
    if spin_s > 0.0 or not block:
        end = t0 + spin_s
        while True:
            sa_len[0] = sa.size
            n = c_recvfrom(fd, buf, offset, size, dontwait, sa, sa_len)
            if n >= 0 or clock_s(clock_id, ts) >= end:
                break
    if n < 0 and block:
        sa_len[0] = sa.size
        n = c_recvfrom(fd, buf, offset, size, 0, sa, sa_len)
    times[1] = clock_s(clock_id, ts)
    return n


@njit(cache=True, nogil=True)
def wait_datagram(fd: int, buf: Any, dontwait: int, spin_s: float, clock_id: int,
                  times: Any, ts: Any, block: bool) -> int:
    """``wait_datagram_from`` into ``buf``, the sender not kept."""
    sa = np.empty(SOCKADDR_BYTES, np.uint8)
    sa_len = np.empty(1, np.uint32)
    return wait_datagram_from(fd, buf, 0, dontwait, spin_s, clock_id, times, ts, sa, sa_len,
                              block)


def sockaddr_in(addr: tuple[str, int], out: np.ndarray) -> int:
    """``addr`` (an IPv4 host and port, as ``recvfrom`` gives them) as the ``sockaddr_in``
    bytes the C library's ``recvfrom`` fills in, into ``out``; their length, or -1 (not a
    numeric IPv4 address: never equal to a sender's)."""
    try:
        raw = (struct.pack("=H", socket.AF_INET) + struct.pack("!H", addr[1])
               + socket.inet_aton(addr[0]) + bytes(8))
    except (OSError, struct.error, TypeError, IndexError):
        return -1
    out[:len(raw)] = np.frombuffer(raw, np.uint8)
    return len(raw)


def new_scratch(n_times: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The ``times`` (float64 (n_times,), at least 2) and ``ts`` (int64 (2,)) arrays
    ``wait_datagram`` takes."""
    return np.zeros(max(2, n_times)), np.zeros(2, dtype=np.int64)

"""protocols.udp_io: the C library's socket calls and clock from inside kernels, on loopback."""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest
from numba import njit

from protocols import udp_io

pytestmark = pytest.mark.skipif(not udp_io.AVAILABLE, reason="Linux only")


@pytest.fixture
def pair() -> object:
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    a.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", 0, 20_000))  # 20 ms
    yield a, b
    a.close()
    b.close()


@njit(cache=True)
def _sendto(fd: int, buf: np.ndarray, off: int, n: int, addr: np.ndarray, alen: int) -> int:
    return udp_io.c_sendto(fd, buf, off, n, 0, addr, alen)  # type: ignore[no-any-return]


@njit(cache=True)
def _recvfrom(fd: int, buf: np.ndarray, addr: np.ndarray, alen: np.ndarray) -> int:
    return udp_io.c_recvfrom(fd, buf, 0, buf.size, 0, addr, alen)  # type: ignore[no-any-return]


@njit(cache=True)
def _send(fd: int, buf: np.ndarray, off: int, n: int) -> int:
    return udp_io.c_send(fd, buf, off, n, 0)  # type: ignore[no-any-return]


def test_wait_datagram_receives_polled_or_blocking_and_stamps_on_perf_counters_clock(
        pair: tuple[socket.socket, socket.socket]) -> None:
    a, b = pair
    times, ts = udp_io.new_scratch()
    buf = np.zeros(2048, np.uint8)
    for spin_s in (1e-3, 0.0):  # found while polling; found by the blocking receive
        b.sendto(b"frame-" + str(spin_s).encode(), a.getsockname())
        t0 = time.perf_counter()
        n = udp_io.wait_datagram(a.fileno(), buf, udp_io.MSG_DONTWAIT, spin_s, udp_io.CLOCK_ID,
                                 times, ts, True)
        t1 = time.perf_counter()
        assert bytes(buf[:n]) == b"frame-" + str(spin_s).encode()
        assert t0 <= times[0] <= times[1] <= t1


def test_wait_datagram_without_block_polls_once_and_returns(
        pair: tuple[socket.socket, socket.socket]) -> None:
    """``block`` False: nothing waiting gives -1 without blocking (spin 0: one look), a
    datagram already there is received by that look."""
    a, b = pair
    a.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", 20, 0))  # 20 s
    times, ts = udp_io.new_scratch()
    buf = np.zeros(64, np.uint8)
    assert udp_io.wait_datagram(a.fileno(), buf, udp_io.MSG_DONTWAIT, 0.0, udp_io.CLOCK_ID,
                                times, ts, False) == -1
    assert times[1] - times[0] < 10.0  # (a blocking receive would have waited the 20 s)
    b.sendto(b"there", a.getsockname())
    deadline = time.monotonic() + 5.0  # (loopback delivers at once; a bound, not a timing)
    n = -1
    while n < 0 and time.monotonic() < deadline:
        n = udp_io.wait_datagram(a.fileno(), buf, udp_io.MSG_DONTWAIT, 0.0, udp_io.CLOCK_ID,
                                 times, ts, False)
    assert bytes(buf[:n]) == b"there"


def test_wait_datagram_gives_minus_one_after_the_sockets_timeout(
        pair: tuple[socket.socket, socket.socket]) -> None:
    a, _ = pair
    times, ts = udp_io.new_scratch()
    buf = np.zeros(16, np.uint8)
    n = udp_io.wait_datagram(a.fileno(), buf, udp_io.MSG_DONTWAIT, 1e-3, udp_io.CLOCK_ID,
                             times, ts, True)
    assert n == -1
    assert 0.015 <= times[1] - times[0] < 1.0  # polled 1 ms, then blocked until SO_RCVTIMEO
    assert not buf.any()


def test_recvfrom_gives_the_senders_address_and_sendto_answers_it(
        pair: tuple[socket.socket, socket.socket]) -> None:
    a, b = pair
    b.sendto(b"hello", a.getsockname())
    buf = np.zeros(64, np.uint8)
    addr = np.zeros(udp_io.SOCKADDR_BYTES, np.uint8)
    alen = np.array([udp_io.SOCKADDR_BYTES], np.uint32)
    assert _recvfrom(a.fileno(), buf, addr, alen) == 5
    assert bytes(buf[:5]) == b"hello"
    assert alen[0] == 16  # sockaddr_in: family, port (network order), address
    host, port = b.getsockname()
    assert int.from_bytes(bytes(addr[2:4]), "big") == port
    assert socket.inet_ntoa(bytes(addr[4:8])) == host
    buf[:10] = np.frombuffer(b"0123456789", np.uint8)
    assert _sendto(a.fileno(), buf, 2, 4, addr, int(alen[0])) == 4  # bytes 2..5
    assert b.recv(64) == b"2345"


def test_send_on_a_connected_socket_and_errors_are_negative(
        pair: tuple[socket.socket, socket.socket]) -> None:
    a, b = pair
    a.connect(b.getsockname())
    buf = np.frombuffer(b"abcdef", np.uint8).copy()
    assert _send(a.fileno(), buf, 1, 3) == 3
    assert b.recv(64) == b"bcd"
    assert _send(-1, buf, 0, 3) < 0  # not a socket: the C library's -1, nothing raised


def test_clock_is_perf_counters() -> None:
    ts = np.zeros(2, np.int64)
    t0 = time.perf_counter()
    t = udp_io.clock_s(udp_io.CLOCK_ID, ts)
    t1 = time.perf_counter()
    assert t0 <= t <= t1

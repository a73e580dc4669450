"""The ground station's compiled socket drain (``gcs.client.drain_kernel``) on loopback: every
datagram listed in arrival order, in place in the run buffer; on the truth link only the locked
sender's, another sender's datagram handed back with its address for Python to judge."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import numpy as np
import pytest

from gcs.client import _MAX_DATAGRAM_IN, _sockaddr_host_port, drain_kernel
from gcs.tlog import LINK_API, LINK_TRUTH
from protocols import udp_io

pytestmark = pytest.mark.skipif(not udp_io.AVAILABLE, reason="the kernel IO is Linux only")

LIMIT = 1000  # run buffer bytes (each receive has room for _MAX_DATAGRAM_IN more)


@pytest.fixture
def socks() -> Iterator[tuple[socket.socket, socket.socket, socket.socket]]:
    """(receiver, sender a, sender b) on loopback, the receiver non-blocking."""
    out = []
    for _ in range(3):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        out.append(s)
    out[0].setblocking(False)
    yield out[0], out[1], out[2]
    for s in out:
        s.close()


def _scratch() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return (np.zeros(LIMIT + _MAX_DATAGRAM_IN, np.uint8), np.zeros((8, 3), np.int64),
            np.zeros(udp_io.SOCKADDR_BYTES, np.uint8), np.zeros(1, np.uint32))


def test_truth_link_lists_the_peer_and_stops_at_another_sender(socks: tuple[socket.socket, ...]
                                                                ) -> None:
    rx, a, b = socks
    dst = rx.getsockname()
    for k in range(3):
        a.sendto(bytes([k + 1]) * (10 + k), dst)
    b.sendto(b"other", dst)
    a.sendto(b"after", dst)
    buf, dgrams, sa, sa_len = _scratch()
    peer_sa = np.zeros(udp_io.SOCKADDR_BYTES, np.uint8)
    peer_len = udp_io.sockaddr_in(a.getsockname(), peer_sa)
    nd, off, other = drain_kernel(rx.fileno(), buf, 0, LIMIT, dgrams, 0, LINK_TRUTH, peer_len,
                                  peer_sa, sa, sa_len)
    assert (nd, off, other) == (3, 33, 5)
    assert dgrams[:3].tolist() == [[0, 10, LINK_TRUTH], [10, 11, LINK_TRUTH],
                                   [21, 12, LINK_TRUTH]]
    assert bytes(buf[:33]) == b"\x01" * 10 + b"\x02" * 11 + b"\x03" * 12
    assert bytes(buf[33:38]) == b"other"  # received, not listed
    assert _sockaddr_host_port(sa, int(sa_len[0])) == b.getsockname()
    # resumed past it: the peer's next datagram, then an empty socket
    nd, off, other = drain_kernel(rx.fileno(), buf, 38, LIMIT, dgrams, nd, LINK_TRUTH,
                                  peer_len, peer_sa, sa, sa_len)
    assert (nd, off, other) == (4, 43, -1)
    assert dgrams[3].tolist() == [38, 5, LINK_TRUTH] and bytes(buf[38:43]) == b"after"


def test_no_locked_peer_lists_nothing(socks: tuple[socket.socket, ...]) -> None:
    rx, a, _ = socks
    a.sendto(b"first", rx.getsockname())
    buf, dgrams, sa, sa_len = _scratch()
    nd, off, other = drain_kernel(rx.fileno(), buf, 0, LIMIT, dgrams, 0, LINK_TRUTH, 0,
                                  np.zeros(udp_io.SOCKADDR_BYTES, np.uint8), sa, sa_len)
    assert (nd, off, other) == (0, 0, 5)
    assert _sockaddr_host_port(sa, int(sa_len[0])) == a.getsockname()


def test_api_link_takes_any_sender_until_the_run_is_full(socks: tuple[socket.socket, ...]
                                                         ) -> None:
    rx, a, b = socks
    dst = rx.getsockname()
    for k in range(10):
        (a if k % 2 else b).sendto(bytes([k]) * 3, dst)
    buf, dgrams, sa, sa_len = _scratch()
    nd, off, other = drain_kernel(rx.fileno(), buf, 0, LIMIT, dgrams, 0, LINK_API, -1, sa, sa,
                                  sa_len)
    assert (nd, off, other) == (8, 24, -1)  # the rows are full: two wait in the socket
    assert dgrams[:, 1].tolist() == [3] * 8 and set(dgrams[:, 2].tolist()) == {LINK_API}
    assert bytes(buf[:24]) == b"".join(bytes([k]) * 3 for k in range(8))
    nd, off, other = drain_kernel(rx.fileno(), buf, 0, 3, dgrams[:8], 0, LINK_API, -1, sa, sa,
                                  sa_len)
    assert (nd, off) == (2, 6)  # the offset passed the limit after the second

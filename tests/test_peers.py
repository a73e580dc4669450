"""The ground links' peer table (autopilot/peers.py) and the loop's use of it.

Regression for issue 10, defect 3: every sender of a datagram, MAVLink or not, joined the peer
list and never left it; after 1000 source ports the autopilot sent ~138k datagrams/s to ports
where nobody listened and stopped serving its ground stations.
"""

from __future__ import annotations

import random
import select
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from autopilot.loop import API_LINK, GCS_LINK, Loop, build_parser
from autopilot.peers import PeerTable
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols import ports
from protocols.vehicle import load_vehicle

GCS, API = 1, 2
D_GCS, D_API = ("127.0.0.1", 14550), ("127.0.0.1", 14540)


def table(**kw: float) -> PeerTable:
    return PeerTable({GCS: [D_GCS], API: [D_API]}, **kw)  # type: ignore[arg-type]


def addr(k: int) -> tuple[str, int]:
    return ("127.0.0.1", 20000 + k)


def test_defaults_are_silent_until_heard_and_never_leave() -> None:
    t = table()
    assert t.split(0.0) == ([], [(GCS, D_GCS), (API, D_API)])
    assert t.heard(GCS, D_GCS, 1.0)  # became heard: the targets changed
    assert not t.heard(GCS, D_GCS, 1.5)  # still heard: nothing changed
    assert t.split(2.0) == ([(GCS, D_GCS)], [(API, D_API)])
    assert t.expire(1000.0)
    assert t.peers(GCS) == [D_GCS] and t.split(1000.0)[0] == []


def test_joined_peer_goes_silent_then_leaves() -> None:
    t = table(quiet_s=3.0, expiry_s=10.0)
    assert t.heard(API, addr(1), 0.0)
    assert t.peers(API) == [D_API, addr(1)]
    assert not t.expire(2.9)
    assert t.expire(3.1)  # silent now: its telemetry is packed
    assert t.split(3.1)[1] == [(GCS, D_GCS), (API, D_API), (API, addr(1))]
    assert not t.expire(9.0)
    assert t.expire(10.1)  # gone: it receives nothing
    assert t.peers(API) == [D_API] and t.expired == 1


def test_a_full_link_refuses_newcomers_while_its_peers_talk() -> None:
    t = table(max_joined=4)
    for k in range(4):
        assert t.heard(GCS, addr(k), 0.0)
    for k in range(4, 1000):  # a flood of new addresses, each with a valid message
        assert not t.heard(GCS, addr(k), 0.5)
    assert t.peers(GCS) == [D_GCS, *[addr(k) for k in range(4)]] and t.refused == 996
    for k in range(4):  # they keep talking (a HEARTBEAT a second): nobody is pushed out
        t.heard(GCS, addr(k), 2.5)
    assert not t.heard(GCS, addr(5000), 4.0) and len(t.peers(GCS)) == 5


def test_a_newcomer_takes_the_place_of_a_silent_peer() -> None:
    t = table(max_joined=2, quiet_s=3.0, expiry_s=10.0)
    t.heard(GCS, addr(0), 0.0)
    t.heard(GCS, addr(1), 2.0)
    assert t.heard(GCS, addr(2), 4.0)  # addr(0) silent for 4 s: replaced
    assert t.peers(GCS) == [D_GCS, addr(1), addr(2)] and t.evicted == 1
    assert not t.heard(GCS, addr(3), 4.5)  # addr(1) heard 2.5 s ago: kept
    assert t.peers(API) == [D_API]  # the other link is separate


def test_bad_limits_are_refused() -> None:
    with pytest.raises(ValueError):
        table(quiet_s=5.0, expiry_s=1.0)


# --- the loop ----------------------------------------------------------------------------------


def _heartbeat(g: mav.MAVLink) -> bytes:
    b: bytes = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                             mav.MAV_STATE_ACTIVE, 3).pack(g)
    return b


def test_loop_peers_stay_bounded_under_1000_source_ports() -> None:
    n = ports.find_free_instance(random.randint(700, 900))
    loop = Loop(build_parser().parse_args(["--instance", str(n)]),
                AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth")))
    g = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    dest = ("127.0.0.1", ports.gcs_local_port(n))
    garbage_ports: set[int] = set()
    heartbeat_ports: set[int] = set()  # (a closed sender's port may be reused by a later one)
    try:
        for _ in range(10):  # 10 x 100 senders (a socket buffer holds about 100 at once)
            socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(100)]
            for k, s in enumerate(socks):
                s.bind(("127.0.0.1", 0))
                if k % 2:
                    s.sendto(_heartbeat(g), dest)
                    heartbeat_ports.add(s.getsockname()[1])
                else:
                    s.sendto(b"\xfd\x09not mavlink" * 3, dest)
                    garbage_ports.add(s.getsockname()[1])
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:  # drain until the socket is empty
                if not select.select([loop.gcs_sock], [], [], 0.2)[0]:
                    break
                loop._drain(GCS_LINK)
            for s in socks:
                s.close()
        targets = loop._heard_targets + loop._silent_targets
        addrs = [a for _, a in targets]
        assert len(targets) <= 2 + 2 * loop.peers.max_joined  # (was: every sender, 1002)
        # a port that only ever sent garbage never joins
        assert not (garbage_ports - heartbeat_ports) & {p for _, p in addrs}
        assert ("127.0.0.1", ports.gcs_remote_port(n)) in addrs  # the default ground station
        assert ("127.0.0.1", ports.api_remote_port(n)) in addrs
        # the joined ones leave once they are not heard any more
        loop._forget_quiet_peers(time.monotonic() + 60.0)
        assert sorted(a for _, a in loop._heard_targets + loop._silent_targets) == sorted(
            [("127.0.0.1", ports.gcs_remote_port(n)), ("127.0.0.1", ports.api_remote_port(n))])
        assert loop.peers.peers(API_LINK) == [("127.0.0.1", ports.api_remote_port(n))]
    finally:
        for s in loop.socks.values():
            s.close()

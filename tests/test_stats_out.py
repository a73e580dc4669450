"""The autopilot's ``--stats-out`` JSON counts refused setpoints (by rule) and the peer
table's refusals and expiries (the loop in the test process, on its own loopback sockets)."""

from __future__ import annotations

import json
import random
import select
import socket
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from autopilot.loop import GCS_LINK, Loop, build_parser
from autopilot.peers import MAX_JOINED_PER_LINK
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols import ports
from protocols.vehicle import load_vehicle

POS = 0b0000_1001_1111_1000


def _drain(loop: Loop) -> None:
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and select.select([loop.gcs_sock], [], [], 0.3)[0]:
        loop._drain(GCS_LINK)


def test_stats_out_counts_setpoint_and_peer_refusals(tmp_path: Path) -> None:
    n = ports.find_free_instance(random.randint(500, 700))
    out = tmp_path / "stats.json"
    loop = Loop(build_parser().parse_args(["--instance", str(n), "--stats-out", str(out)]),
                AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth")))
    dest = ("127.0.0.1", ports.gcs_local_port(n))
    g = mav.MAVLink(None, srcSystem=255, srcComponent=190)

    def pack(m: mav.MAVLink_message) -> bytes:
        b: bytes = m.pack(g)
        g.seq = (g.seq + 1) % 256
        return b

    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                       mav.MAV_STATE_ACTIVE, 3)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(MAX_JOINED_PER_LINK
                                                                              + 3)]
    try:
        for s in socks:  # 8 join, 3 are refused (the 8 keep talking)
            s.bind(("127.0.0.1", 0))
            s.sendto(pack(hb), dest)
        sp = [mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, POS, x, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0)
            for x in (3e38, 1e9, float("nan"), 1.0)]
        for m in sp:
            socks[0].sendto(pack(m), dest)
        _drain(loop)
        loop._forget_quiet_peers(time.monotonic() + 60.0)  # the joined 8 leave, unheard
        loop._on_exit()
    finally:
        for s in socks:
            s.close()
    st = json.loads(out.read_text())
    assert st["peers"] == {"joins_refused": 3, "evicted": 0, "expired": MAX_JOINED_PER_LINK}
    assert st["setpoints"] == {"accepted": 1, "refused": 3,
                               "refused_by_rule": {"EFL_SP_MAX_HOR": 2, "not finite": 1}}

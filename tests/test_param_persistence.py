"""A PARAM_SET is acknowledged only once its value is saved; a failed save sets it back and says
why; a flood of PARAM_SETs is saved once per pass over the socket, so commands get through.

Regression for issue 10, defect 5: with ``--params`` in a directory that cannot be written,
PARAM_VALUE carried the new value (lost at the next start, a log warning only); PARAM_VALUE went
out before the save; and each PARAM_SET was fsync'd on its own (a flood starved the link).
"""

from __future__ import annotations

import json
import random
import select
import socket
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mav

from autopilot.gcs_link import GcsLink
from autopilot.loop import GCS_LINK, Loop, build_parser
from autopilot.params import REAL32, ParamStore
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols import ports
from protocols.mavlink import MavCodec
from protocols.vehicle import load_vehicle

SRC = ("gcs", 14550)


def _core() -> AutopilotCore:
    return AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))


def _enc(g: mav.MAVLink, msg: Any) -> bytes:
    b: bytes = msg.pack(g)
    g.seq = (g.seq + 1) % 256
    return b


def _param_set(g: mav.MAVLink, name: bytes, value: float) -> bytes:
    return _enc(g, mav.MAVLink_param_set_message(1, 1, name, value, REAL32))


# --- the store ---------------------------------------------------------------------------------


def test_file_with_a_value_beyond_float32_is_refused_with_a_reason(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"format": "eulerfl-params", "version": 1,
                                "params": {"EFL_KV": 1e308, "MIS_TAKEOFF_ALT": 3.0}}))
    store = ParamStore()
    rep = store.load(path)  # (raised OverflowError)
    assert rep.applied == ("MIS_TAKEOFF_ALT",)
    assert len(rep.rejected) == 1 and "EFL_KV" in rep.rejected[0] and "outside" in rep.rejected[0]
    assert store.get("EFL_KV") == 8.0


def test_half_written_save_loads_as_the_previous_good_file(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    good = ParamStore()
    good.set("EFL_KV", 4.0)
    good.save(path)
    good.set("EFL_KV", 5.0)

    def killed() -> None:  # the process dies after the temp file is written, before rename
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        good.save(path, _before_replace=killed)
    fresh = ParamStore()
    fresh.load(path)
    assert fresh.get("EFL_KV") == 4.0
    assert [p.name for p in tmp_path.iterdir()] == ["p.json"]  # no temp file left behind


# --- the link: replies held until the save ------------------------------------------------------


def test_accepted_set_is_answered_after_the_save_only() -> None:
    core = _core()
    link = GcsLink(core)
    link.hold_param_replies = True
    g = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    rx = MavCodec(255, 190)
    assert link.handle(_param_set(g, b"EFL_KV", 4.5), SRC) == []  # nothing before the save
    assert link.params_dirty and link.params_unsaved and core.params.get("EFL_KV") == 4.5
    msgs = [m for _, b in link.commit_params("") for m in rx.parse(b)]
    assert [(m.param_id, m.param_value) for m in msgs] == [("EFL_KV", 4.5)]
    assert not link.params_dirty and not link.params_unsaved


def test_failed_save_reverts_answers_the_old_value_and_says_why() -> None:
    core = _core()
    link = GcsLink(core)
    link.hold_param_replies = True
    g = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    rx = MavCodec(255, 190)
    link.handle(_param_set(g, b"EFL_KV", 4.5), SRC)
    link.handle(_param_set(g, b"EFL_KV", 5.5), SRC)
    link.handle(_param_set(g, b"MIS_TAKEOFF_ALT", 7.0), SRC)
    out = link.commit_params("Permission denied")
    vals = [(m.param_id, m.param_value) for _, b in out for m in rx.parse(b)]
    assert vals == [("EFL_KV", 8.0), ("EFL_KV", 8.0), ("MIS_TAKEOFF_ALT", 2.5)]
    assert core.params.get("EFL_KV") == 8.0 and core.takeoff_alt_m == 2.5
    texts = [st.text for st in core.status_texts]
    assert any("not saved" in t and "Permission denied" in t for t in texts)


# --- the loop: one save per pass, commands answered -----------------------------------------


class _Rig:
    """A ``Loop`` on a free instance (its sockets, no run), and a ground-station socket."""

    def __init__(self, params: Path) -> None:
        n = ports.find_free_instance(random.randint(400, 700))
        args = build_parser().parse_args(["--instance", str(n), "--params", str(params)])
        self.core = _core()
        self.loop = Loop(args, self.core)
        self.gs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gs.bind(("127.0.0.1", 0))
        self.gs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.dest = ("127.0.0.1", ports.gcs_local_port(n))
        self.g = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = MavCodec(255, 190)
        self.saves = 0
        self.events: list[str] = []
        store = self.core.params
        real_save = store.save

        def save(path: Any, **kw: Any) -> None:
            self.saves += 1
            real_save(path, **kw)
            self.events.append("saved")

        store.save = save  # type: ignore[method-assign]
        real_send = self.loop._send

        def send(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
            for m in self.rx.parse(data):
                self.events.append(m.get_type())
            real_send(sock, data, addr)

        self.loop._send = send  # type: ignore[method-assign]

    def send(self, data: bytes) -> None:
        self.gs.sendto(data, self.dest)

    def pump(self, want: str, timeout_s: float = 30.0) -> list[Any]:
        """Drain the loop's GCS socket until a ``want`` message came back; what came back."""
        got: list[Any] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not any(m.get_type() == want for m in got):
            select.select([self.loop.gcs_sock], [], [], 0.05)
            self.loop._drain(GCS_LINK)
            while select.select([self.gs], [], [], 0)[0]:
                got += self.rx.parse(self.gs.recv(65535))
        return got

    def close(self) -> None:
        for s in self.loop.socks.values():
            s.close()
        self.gs.close()


def test_unwritable_params_file_set_is_refused_with_old_value(tmp_path: Path) -> None:
    rig = _Rig(tmp_path / "no-such-dir" / "params.json")
    try:
        rig.send(_param_set(rig.g, b"EFL_KV", 4.5))
        got = rig.pump("PARAM_VALUE")
    finally:
        rig.close()
    pv = [m for m in got if m.get_type() == "PARAM_VALUE"]
    assert [(m.param_id, m.param_value) for m in pv] == [("EFL_KV", 8.0)]
    assert rig.core.params.get("EFL_KV") == 8.0
    texts = [st.text for st in rig.core.status_texts]
    assert any("not saved" in t for t in texts)


def test_flood_of_sets_is_saved_once_per_pass_and_the_command_is_answered(
        tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    rig = _Rig(path)
    n_sets = 100
    try:
        for k in range(n_sets):
            rig.send(_param_set(rig.g, b"EFL_KV", 1.0 + k % 7))
        land = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0,
                                                float("nan"), float("nan"), float("nan"),
                                                float("nan"))
        rig.send(_enc(rig.g, land))
        got = rig.pump("COMMAND_ACK")
        got += rig.pump("PARAM_VALUE", 5.0)
    finally:
        rig.close()
    assert [m.command for m in got if m.get_type() == "COMMAND_ACK"] == [mav.MAV_CMD_NAV_LAND]
    assert 1 <= rig.saves <= 5  # (each set was saved on its own: 100)
    # every PARAM_VALUE went out after a save, and the file holds the last value
    first_save = rig.events.index("saved")
    assert "PARAM_VALUE" not in rig.events[:first_save]
    assert rig.events.count("PARAM_VALUE") >= n_sets  # (each also to the default GCS port)
    assert json.loads(path.read_text())["params"]["EFL_KV"] == 1.0 + (n_sets - 1) % 7

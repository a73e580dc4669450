"""System test: one ``python -m gcs demo`` flight (two real processes), then its recordings read
back with the standard readers: ``flight.rrd`` with Rerun's ``RrdReader`` and ``flight.tlog``
with pymavlink's ``mavutil`` (our dialect swapped in for EULERFL_CONTROL / WIND_MOMENT_ESTIMATE)."""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)
from rerun.chunk import RrdReader  # noqa: E402

from gcs.flightlog import FlightLog  # noqa: E402
from gcs.rerun_log import ENTITY_PATHS, EVENTS, PATHS, SERIES, TIMELINE, VEHICLE  # noqa: E402
from protocols.dialect import eulerfl  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.system

DURATION_S = 4.0
RATE_HZ = 250.0
# the streams recorded at the control rate, from the MAV_CMD_SET_MESSAGE_INTERVAL that asks for
# them at a rate (the autopilot streams them at its defaults until the ground station's first
# interval command, at a moment that depends on wall-clock latency)
TICK_STREAMS = {eulerfl.MAVLINK_MSG_ID_EULERFL_CONTROL: "EULERFL_CONTROL",
                eulerfl.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: "ACTUATOR_OUTPUT_STATUS"}


@dataclass
class Flight:
    out: Path
    log: FlightLog
    summary: dict[str, object]
    wall_s: float


@dataclass
class TlogStats:
    count: collections.Counter[tuple[str, int, int]] = field(default_factory=collections.Counter)
    acks: list[tuple[int, int]] = field(default_factory=list)
    ctrl_us: list[int] = field(default_factory=list)
    rotor_us: list[int] = field(default_factory=list)
    setpoints: list[object] = field(default_factory=list)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    import time

    out = tmp_path_factory.mktemp("demo")
    t = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "gcs", "demo", "--duration", str(DURATION_S), "--sensors", "ideal",
         "--estimator", "truth", "--out", str(out), "--rate", str(int(RATE_HZ))],
        cwd=ROOT, capture_output=True, timeout=120)
    wall = time.monotonic() - t
    assert r.returncode == 0, r.stderr.decode()[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    return Flight(out, FlightLog.load(out / "flight.npz"), summary, wall)


@pytest.fixture(scope="module")
def tlog(flight: Flight) -> TlogStats:
    conn = mavutil.mavlink_connection(str(flight.out / "flight.tlog"))
    conn.mav = eulerfl.MAVLink(conn)  # the project dialect: common + 42500/42501
    st = TlogStats()
    requested: set[str] = set()
    try:
        while (m := conn.recv_match()) is not None:
            key = (m.get_type(), m.get_srcSystem(), m.get_srcComponent())
            st.count[key] += 1
            if key[0] == "COMMAND_ACK" and key[2] == 1:  # the autopilot's (the simulator
                # answers the ground station's state request on the truth link too)
                st.acks.append((int(m.command), int(m.result)))
            elif key[0] == "EULERFL_CONTROL" and key[0] in requested:
                st.ctrl_us.append(int(m.time_usec))
            elif key[0] == "ACTUATOR_OUTPUT_STATUS" and key[0] in requested:
                st.rotor_us.append(int(m.time_usec))
            elif (key[0] == "COMMAND_LONG"
                  and int(m.command) == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
                  and int(m.param1) in TICK_STREAMS and m.param2 > 0):
                requested.add(TICK_STREAMS[int(m.param1)])  # what follows is at its rate
            elif key[0] == "SET_POSITION_TARGET_LOCAL_NED":
                st.setpoints.append(m)
    finally:
        conn.close()
    return st


def _rrd_rows(path: Path) -> tuple[dict[str, int], set[str], dict[str, list[float]]]:
    store = RrdReader(path).store()
    rows: dict[str, int] = collections.defaultdict(int)
    scalars: dict[str, list[float]] = collections.defaultdict(list)
    for chunk in store.stream():
        if chunk.is_static:
            continue
        assert TIMELINE in chunk.timeline_names
        rows[chunk.entity_path] += chunk.num_rows
        rb = chunk.to_record_batch()
        if "Scalars:scalars" in rb.schema.names:
            scalars[chunk.entity_path] += [v[0] for v in rb.column("Scalars:scalars").to_pylist()]
        _ = pa  # pyarrow is the record batch's type; imported so a missing install fails here
    return rows, set(store.schema().entity_paths()), scalars


def test_demo_wrote_the_log_of_the_requested_flight(flight: Flight) -> None:
    n = flight.log.n
    assert flight.summary["rows"] == n
    # the log is the offboard flight at the log rate: duration / dt + 1 rows
    t = flight.log["t"]
    assert t[-1] - t[0] == pytest.approx(DURATION_S, abs=0.02)
    assert n == pytest.approx(DURATION_S / np.median(np.diff(t)) + 1, abs=2)
    for f in ("flight.rrd", "flight.tlog", "flight.npz", "summary.json"):
        assert (flight.out / f).stat().st_size > 0, f


def test_rrd_has_every_entity_with_one_row_per_log_row(flight: Flight) -> None:
    rows, schema_paths, _ = _rrd_rows(flight.out / "flight.rrd")
    n = flight.log.n
    for path in ENTITY_PATHS:
        assert path in schema_paths, path
    for s in SERIES:
        assert rows[s.path] == n, (s.path, rows[s.path], n)
    for path in PATHS:  # /world/path/true, observer, setpoint
        assert rows[path] == n, path
    assert rows[VEHICLE] == n
    assert rows[EVENTS] >= 1
    groups = {"/angles/psi/true", "/angles/theta/desired", "/position/z/observed",
              "/controls/u1", "/controls/u4", "/rotors/0", "/wind/p/estimate", "/wind/r/true",
              "/observer_error/x", "/world/path/setpoint"}
    assert groups <= set(rows)


def test_rrd_values_are_the_flight_log(flight: Flight) -> None:
    _, _, sc = _rrd_rows(flight.out / "flight.rrd")
    log = flight.log
    np.testing.assert_array_equal(sc["/controls/u1"], log["u"][:, 0])
    np.testing.assert_array_equal(sc["/position/z/true"], log["p_true_ned"][:, 2])
    np.testing.assert_array_equal(sc["/angles/phi/desired"], log["ypr_desired"][:, 2])
    # u1 is the thrust: near the weight m g of the 2 kg paper vehicle while it flies
    assert np.all(np.isfinite(sc["/controls/u1"]))
    assert 10.0 < float(np.median(sc["/controls/u1"])) < 30.0
    for path in ("/wind/p/estimate", "/wind/p/true", "/observer_error/x", "/angles/psi/true"):
        assert np.all(np.isfinite(sc[path])), path


def test_rrd_rotor_commands_are_recorded(flight: Flight) -> None:
    _, _, sc = _rrd_rows(flight.out / "flight.rrd")
    rotors = flight.log["rotor_cmd"]
    assert np.all(np.isfinite(rotors))
    assert np.all((rotors >= 0.0) & (rotors <= 1.0))
    # a gentle paper flight: every rotor near the hover command (the same for all four)
    hover = float(np.median(rotors))
    assert 0.2 < hover < 0.9
    assert np.all(np.abs(np.median(rotors, axis=0) - hover) < 0.05)
    for i in range(4):
        np.testing.assert_array_equal(sc[f"/rotors/{i}"], rotors[:, i])


@pytest.mark.xfail(strict=True, reason="two-process flights leave the FlightLog channel "
                   "u_achieved all NaN: no stream carries the saturated allocation to the GCS")
def test_log_u_achieved_is_recorded(flight: Flight) -> None:
    assert np.all(np.isfinite(flight.log["u_achieved"]))


def test_tlog_streams_and_counts(flight: Flight, tlog: TlogStats) -> None:
    c = tlog.count
    ap, gcs, truth = (1, 1), (255, 190), (1, 25)
    assert c[("HEARTBEAT", *ap)] >= 5
    assert c[("HEARTBEAT", *gcs)] >= 1
    assert c[("ATTITUDE", *ap)] >= flight.log.n  # at least the log rate during the flight
    assert c[("HIL_STATE_QUATERNION", *truth)] >= 100.0 * DURATION_S  # truth at 100 Hz
    assert c[("WIND_MOMENT_ESTIMATE", *ap)] >= RATE_HZ * DURATION_S
    assert c[("WIND_MOMENT_ESTIMATE", *truth)] >= DURATION_S  # 1 Hz truth
    # EULERFL_CONTROL at the control rate from the moment it is requested: one per tick, none
    # missing, none repeated, so count = rate x the span it covers (+1)
    us = np.array(tlog.ctrl_us)
    assert len(us) >= RATE_HZ * DURATION_S
    span_s = (us.max() - us.min()) / 1e6
    assert len(us) == pytest.approx(RATE_HZ * span_s + 1, rel=0.02)
    assert np.all(np.diff(us) >= 0)
    assert len(np.unique(us)) == len(us)
    # ACTUATOR_OUTPUT_STATUS (rotor commands) likewise: requested an ACK round trip after
    # EULERFL_CONTROL (the interval commands go one after another while the lockstep pair idles
    # on the ground before t0), so counted over its own span. It ends with the control stream.
    rotor = np.array(tlog.rotor_us)
    assert len(rotor) >= RATE_HZ * DURATION_S
    span_s = (rotor.max() - rotor.min()) / 1e6
    assert len(rotor) == pytest.approx(RATE_HZ * span_s + 1, rel=0.02)
    assert len(np.unique(rotor)) == len(rotor)
    assert abs(int(rotor.max()) - int(us.max())) <= 0.02 * span_s * 1e6
    # truth ODOMETRY beside every HIL_STATE_QUATERNION
    assert c[("ODOMETRY", *truth)] == c[("HIL_STATE_QUATERNION", *truth)]
    # the ground station's setpoints, from 255/190, local NED frame
    assert len(tlog.setpoints) >= DURATION_S * 10
    assert all(int(m.coordinate_frame) == mavutil.mavlink.MAV_FRAME_LOCAL_NED  # type: ignore[attr-defined]
               for m in tlog.setpoints)
    assert c[("SET_POSITION_TARGET_LOCAL_NED", *gcs)] == len(tlog.setpoints)


def test_tlog_acks_for_arm_and_offboard(tlog: TlogStats) -> None:
    accepted = {cmd for cmd, res in tlog.acks if res == mavutil.mavlink.MAV_RESULT_ACCEPTED}
    assert mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM in accepted
    assert mavutil.mavlink.MAV_CMD_DO_SET_MODE in accepted
    assert mavutil.mavlink.MAV_CMD_NAV_LAND in accepted
    # one COMMAND_LONG sent per ACK received (no lost or unanswered command)
    assert tlog.count[("COMMAND_LONG", 255, 190)] == len(tlog.acks)

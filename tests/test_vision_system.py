"""Indoor flight through the two processes in lockstep (system test: real processes): the
simulator sends VISION_POSITION_ESTIMATE at 30 Hz (0.05 s latency, 2 cm noise) and no GPS; the
autopilot's EKF fuses it (EKF2_EV_* defaults; EKF2_MAG_TYPE 1: the magnetometer's heading
as a yaw-only measurement, the simulator's vision has no yaw), the x/y loop closes on it, and
the vehicle hovers 10 s: the estimate stays within centimetres of the truth, the vehicle
within 0.5 m of its setpoint, and the GPS-loss failsafe never fires.

Why EKF2_MAG_TYPE 1: with the default heading fusion (0) the EKF's tilt drifts at rest, about
0.0007 rad/s along the tilt / accelerometer-bias direction a hover cannot observe
(docs/benchmarks.md, "Attitude"), and the lockstep runs on while ``gcs fly`` starts, so the
tilt at takeoff would grow with the machine's slowness (0.1 rad after a 130 s wait of sim time
on a loaded machine with a cold cache: the vehicle flipped)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from protocols import ports
from protocols.param_wire import INT32, value_from_wire, wire_float
from tests.procs import start, stop, wait_autopilot

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.system


def test_vision_without_gps_holds_a_hover(tmp_path: Path) -> None:
    n = ports.find_free_instance(77)
    sim = start(["-m", "simulator", "--instance", str(n), "--vision", "30", "--imu-rate", "250",
                 "--seed", "3"])
    ap = start(["-m", "autopilot", "--instance", str(n), "--rate", "250", "--estimator", "ekf"])
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs_remote_port(n)}",
                                      source_system=255, source_component=190)
    try:
        assert wait_autopilot(conn, ready=True) is not None  # (a cold cache compiles first)
        conn.mav.param_set_send(1, 1, b"EKF2_MAG_TYPE", wire_float(1, INT32), INT32)
        pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=60,
                             condition='PARAM_VALUE.param_id == "EKF2_MAG_TYPE"')
        assert pv is not None and value_from_wire(pv.param_value, INT32) == 1
        conn.close()
        r = subprocess.run([sys.executable, "-m", "gcs", "fly", "--instance", str(n),
                            "--trajectory", "hover", "--duration", "10", "--rate", "250",
                            "--no-figures", "--timeout", "120", "--out", str(tmp_path / "fly")],
                           cwd=REPO, capture_output=True, text=True, timeout=900)
    finally:
        stop(ap)
        stop(sim)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((tmp_path / "fly" / "summary.json").read_text())
    assert not s["crashed"]
    c = s["comparison"]
    # the EKF on vision alone: 1.1 cm rms, 1.9 cm max against truth (seed 3); the vehicle's
    # own offset (0.29 m rms, 0.34 m max, mostly x) is the x/y loop's, as large with RTK GPS
    assert c["estimate_vs_truth"]["horizontal"]["max_abs"] < 0.05, c["estimate_vs_truth"]
    assert c["tracking"]["horizontal"]["max_abs"] < 0.5, c["tracking"]
    assert "GPS lost" not in r.stdout + r.stderr


@pytest.mark.parametrize("args", [["--vision", "0"], ["--vision", "nan"], ["--vision", "1000"],
                                  ["--vision-latency", "2"], ["--vision-noise", "-1"]])
def test_bad_vision_options_exit_2_with_one_line(args: list[str]) -> None:
    r = subprocess.run([sys.executable, "-m", "simulator", *args], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and args[0] in r.stderr, r.stderr

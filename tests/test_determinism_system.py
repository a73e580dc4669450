"""A two-process flight with realistic sensors is the same flight on every run: ``gcs demo``
holds the simulator's clock (started ``--paused``) while it arms, switches to offboard and
sends the trajectory, so the sensor noise the flight meets, drawn along the simulator's clock,
is the same stretch each time. Two runs of one command give bit-for-bit equal summaries."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
COMPARED = ("errors", "observer", "observer_vs_truth", "comparison", "rows", "t0_s")


def _demo(out: Path) -> dict[str, object]:
    # realistic IMU, magnetometer, barometer and GPS (M9N class), the EKF, the x/y loop closed
    r = subprocess.run([sys.executable, "-m", "gcs", "demo", "--duration", "8", "--out",
                        str(out), "--no-figures", "--no-rrd", "--no-progress"],
                       capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    return summary


@pytest.mark.system
def test_realistic_sensor_demo_flown_twice_is_bit_for_bit_the_same(tmp_path: Path) -> None:
    a = _demo(tmp_path / "a")
    b = _demo(tmp_path / "b")
    spec = a["spec"]
    assert isinstance(spec, dict) and (spec["sensors"], spec["estimator"]) == ("realistic", "ekf")
    timing = a["timing"]
    assert isinstance(timing, dict) and "clock_held_s" in timing  # armed on a held clock
    for block in COMPARED:
        assert a[block] == b[block], block

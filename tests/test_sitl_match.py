"""Two-process lockstep SITL against the in-process run, determinism, parallel instances, and a
simulator killed mid-flight (system tests: real processes on loopback).

Tolerances of the match (lockstep, --sensors ideal --estimator truth --ground, 250 Hz, 20 s)
and why. The simulator does not send ODOMETRY yet, so position truth crosses the wire only as
HIL_STATE_QUATERNION: lat/lon degE7 (~1.1 cm in x/y) and alt mm. That one quantization enters
twice: the autopilot's truth estimator flies on it (its z loop sees mm steps, its velocity
cm/s steps), and the ground station measures the tracking error with it. Angles and rates are
float32 on the wire. Measured (see the report in the commit): angle error RMS agree to < 1e-7
rad, x/y RMS to ~2 mm, z RMS 5e-4 m (SITL) against 5e-7 m (in-process): the z tracking error of
the ideal run is far below the 1 mm quantum. So:

- angles: |RMS_sitl - RMS_inproc| < 1e-6 rad (10x the measured float32 gap; a flight whose start
  differs - a late t0, a hold not at the start estimate - gives 1e-3 rad and more);
- x, y: |difference of RMS| < 5 mm, z: RMS_sitl < 2 mm (the quantum plus what it does to the z
  loop); with ODOMETRY floats these can shrink by an order of magnitude;
- the wind estimate converges in both (final within 1 % of the truth) and settles at the same
  time (5 % band, within 0.1 s).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from gcs.lab.reproduce import run_inprocess
from gcs.lab.scenarios import SCENARIOS, FlightSpec
from gcs.tlog import read_tlog
from protocols import ports

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 20.0
ANGLE_TOL_RAD = 1e-6
XY_TOL_M = 5e-3
Z_MAX_RMS_M = 2e-3

pytestmark = pytest.mark.system


def _spec(scenario: str) -> FlightSpec:
    scale, moment, adaptive = SCENARIOS[scenario]
    return FlightSpec(scenario=scenario, duration_s=DURATION_S, control_rate_hz=250.0,
                      model_scale=scale, wind_moment_frd_nm=moment, adaptive=adaptive,
                      ground=True, drag_coefficient=None)  # (the preset's, as the demo flies)


def _demo_cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "gcs", "demo", "--out", str(out), "--no-figures", *extra]


def _ideal(scenario: str, duration: float, instance: int) -> list[str]:
    return ["--scenario", scenario, "--duration", f"{duration:g}", "--rate", "250",
            "--sensors", "ideal", "--estimator", "truth", "--ground",
            "--instance", str(instance)]


def _run_many(cmds: list[list[str]],
              timeout: float = 120.0) -> list[subprocess.CompletedProcess[str]]:
    """Run demos at once (each on its own instance)."""
    procs = [subprocess.Popen(c, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for c in cmds]
    out = []
    for p, c in zip(procs, cmds, strict=True):
        so, se = p.communicate(timeout=timeout)
        out.append(subprocess.CompletedProcess(c, p.returncode, so, se))
    return out


def _free_instances(n: int, start: int) -> list[int]:
    got: list[int] = []
    k = start
    while len(got) < n:
        k = ports.find_free_instance(k)
        got.append(k)
        k += 1
    return got


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """nominal once, wind twice (determinism), run two at a time on free instances."""
    base = tmp_path_factory.mktemp("sitl_match")
    runs = {"nominal": "nominal", "wind": "wind", "wind_again": "wind"}

    def cmds(*keys: str) -> list[list[str]]:  # instances free now, not when the fixture began
        inst = _free_instances(len(keys), 60)
        return [_demo_cmd(base / k, *_ideal(runs[k], DURATION_S, n))
                for k, n in zip(keys, inst, strict=True)]

    t = time.monotonic()
    done = _run_many(cmds("nominal", "wind"))
    done += _run_many(cmds("wind_again"))
    wall = time.monotonic() - t
    out: dict[str, Any] = {"wall_s": wall}
    for k, r in zip(runs, done, strict=True):
        assert r.returncode == 0, f"{k}: {r.stdout}{r.stderr}"
        out[k] = json.loads((base / k / "summary.json").read_text())
    return out


@pytest.mark.parametrize("scenario", ["nominal", "wind"])
def test_lockstep_matches_inprocess(lockstep: dict[str, Any], scenario: str) -> None:
    sitl = lockstep[scenario]
    ref = run_inprocess(_spec(scenario)).summary
    assert sitl["late_start_s"] == 0.0 and not sitl["crashed"] and sitl["landed"]
    assert sitl["timing"]["fence_before_t0_s"] > 0.0  # setpoints provably queued before t0
    assert sitl["rows"] == int(DURATION_S * 125) + 1  # the in-process log ticks (every 2nd)
    for axis in ("psi", "theta", "phi"):
        a, b = ref["errors"][axis]["rms"], sitl["errors"][axis]["rms"]
        assert abs(a - b) < ANGLE_TOL_RAD, (axis, a, b)
    for axis in ("x", "y"):
        a, b = ref["errors"][axis]["rms"], sitl["errors"][axis]["rms"]
        assert abs(a - b) < XY_TOL_M, (axis, a, b)
    assert sitl["errors"]["z"]["rms"] < Z_MAX_RMS_M
    assert ref["errors"]["z"]["rms"] < Z_MAX_RMS_M
    if scenario == "wind":
        for s in (ref, sitl):
            w = s["wind_moment"]
            for est, true in zip(w["estimate_final"], w["true"], strict=True):
                assert est == pytest.approx(true, rel=0.01)
        assert sitl["wind_moment"]["settled_5pct_s"] == pytest.approx(
            ref["wind_moment"]["settled_5pct_s"], abs=0.1)


def test_lockstep_is_deterministic(lockstep: dict[str, Any]) -> None:
    """Bit for bit, although t0 (and the hold before it) depend on wall-clock latency."""
    a, b = lockstep["wind"], lockstep["wind_again"]
    for block in ("errors", "observer", "wind_moment", "observer_vs_truth", "duration_s",
                  "rows"):
        assert a[block] == b[block], block


def test_parallel_demos_do_not_collide(tmp_path: Path) -> None:
    inst = _free_instances(2, 80)
    cmds = [_demo_cmd(tmp_path / f"p{i}", *_ideal("nominal", 3.0, n)) for i, n in enumerate(inst)]
    res = _run_many(cmds)
    for i, r in enumerate(res):
        assert r.returncode == 0, r.stdout + r.stderr
        s = json.loads((tmp_path / f"p{i}" / "summary.json").read_text())
        assert s["instance"] == inst[i] and s["late_start_s"] == 0.0 and s["landed"]
    a, b = (json.loads((tmp_path / f"p{i}" / "summary.json").read_text()) for i in range(2))
    assert a["errors"] == b["errors"]  # same flight, neither saw the other's packets


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(x) for x in f.read().split()]
    except OSError:
        return []


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_simulator_killed_mid_flight(tmp_path: Path) -> None:
    (n,) = _free_instances(1, 90)
    out = tmp_path / "k"
    demo = subprocess.Popen(_demo_cmd(out, *_ideal("nominal", 60.0, n)), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # generous: on one loaded core the demo takes a while to import and start them
        deadline = time.monotonic() + 300.0
        sim = ap = None
        while time.monotonic() < deadline and (sim is None or ap is None):
            assert demo.poll() is None, demo.communicate()
            for c in _children(demo.pid):
                cl = _cmdline(c)
                if "-m simulator" in cl:
                    sim = c
                elif "-m autopilot" in cl:
                    ap = c
            time.sleep(0.05)
        assert sim is not None and ap is not None, "demo did not start its processes"
        # mid-flight: setpoints are being sent (the tlog grows past the ground phase)
        deadline = time.monotonic() + 300.0
        tlog = out / "flight.tlog"
        while time.monotonic() < deadline and (not tlog.exists() or tlog.stat().st_size < 300_000):
            assert demo.poll() is None, demo.communicate()
            time.sleep(0.05)
        os.kill(sim, signal.SIGKILL)
        so, se = demo.communicate(timeout=30)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
    assert demo.returncode == 1, so + se
    assert "simulator exited" in se
    assert "autopilot after the simulator died: STATUSTEXT" in se or "CRITICAL" in se, se
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and _alive(ap):
        time.sleep(0.05)
    assert not _alive(ap) and not _alive(sim), "orphan processes"
    # the failsafe is in the recorded log too
    texts = [r.msg for r in read_tlog(out / "flight.tlog")
             if r.msg.get_type() == "STATUSTEXT" and r.msg.get_srcComponent() == 1]
    crit = [r.msg for r in read_tlog(out / "flight.tlog") if r.msg.get_type() == "HEARTBEAT"
            and r.msg.get_srcComponent() == 1 and r.msg.system_status >= 5]
    assert texts or crit

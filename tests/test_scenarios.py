"""Reference ring: the paper's three scenarios flown in-process, against the numbers the
design must show (issue: nominal converges, uncertain gives the PD law's offset, wind estimate
converges). Each flight is short enough to keep the suite fast."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.lab.reproduce import run_inprocess
from gcs.lab.scenarios import FlightSpec
from protocols.vehicle import GRAVITY_M_S2


def fly(**kw: object) -> dict:
    spec = FlightSpec(**{"duration_s": 30.0, "ground": False, **kw})  # type: ignore[arg-type]
    return run_inprocess(spec).summary


def test_nominal_angles_and_altitude_converge() -> None:
    s = fly(scenario="nominal")
    for name in ("psi", "theta", "phi"):
        assert s["errors"][name]["max_final_10s"] < 1e-3
    assert s["errors"]["z"]["max_final_10s"] < 1e-2
    # the model is exact, so the observer agrees with the truth
    assert s["observer"]["x"]["max"] < 1e-3
    assert s["observer"]["y"]["max"] < 1e-3
    assert s["mode"] == "in-process"
    assert not s["crashed"]


def test_nominal_x_keeps_a_small_open_loop_drift_from_the_initial_step() -> None:
    """x_d(0) = 0.5 enters H_f as a step: the desired pitch rate jumps at t = 0, the angle
    transient integrates into an x velocity error that nothing removes (x/y are open loop)."""
    s = fly(scenario="nominal")
    assert 1e-3 < s["errors"]["x"]["max_final_10s"] < 0.1
    assert s["errors"]["y"]["max_final_10s"] < 1e-3


def test_a_trajectory_starting_at_the_vehicle_tracks_exactly() -> None:
    s = fly(scenario="nominal", trajectory="figure8")
    for name in ("x", "y", "z"):
        assert s["errors"][name]["max_final_10s"] < 1e-3


def test_uncertain_model_leaves_the_pd_altitude_offset() -> None:
    s = fly(scenario="uncertain", model_scale=0.8)
    expected = GRAVITY_M_S2 * (1 - 0.8) / (0.8 * 64.0)  # paper-notes item 6: ~0.0383 m
    assert s["errors"]["z"]["max_final_10s"] == pytest.approx(expected, rel=0.02)
    for name in ("psi", "theta", "phi"):
        assert s["errors"][name]["max_final_10s"] < 1e-3
    # the observer uses the same wrong model: it disagrees with the truth
    assert s["observer"]["x"]["max"] > 1e-3


def test_wind_estimate_converges_with_the_corrected_sign() -> None:
    s = fly(scenario="wind", wind_moment_frd_nm=(0.02, 0.03, 0.04), adaptive=True)
    est = np.array(s["wind_moment"]["estimate_final"])
    np.testing.assert_allclose(est, [0.02, 0.03, 0.04], rtol=0.03)
    for name in ("psi", "theta", "phi"):
        assert s["errors"][name]["max_final_10s"] < 1e-3


def test_wind_without_adaptation_drifts_by_metres() -> None:
    s = fly(scenario="wind", wind_moment_frd_nm=(0.02, 0.03, 0.04), adaptive=False,
            duration_s=40.0)
    drift = math.hypot(s["errors"]["x"]["max_final_10s"], s["errors"]["y"]["max_final_10s"])
    assert drift > 1.0


def test_ground_plane_changes_the_uncertain_flight() -> None:
    """With a ground plane the under-thrusting model sits on it until the altitude error
    builds up, missing the start of the horizontal reference: x/y end far worse than without."""
    free = fly(scenario="uncertain", model_scale=0.8)
    grounded = fly(scenario="uncertain", model_scale=0.8, ground=True)
    assert grounded["errors"]["x"]["max_final_10s"] > 5 * free["errors"]["x"]["max_final_10s"]

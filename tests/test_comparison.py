"""gcs.comparison: the observer / estimate / truth comparison, on arrays whose answers are
derivable by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.comparison import compare, series
from gcs.flightlog import compare_log
from gcs.telemetry_log import TelemetryCollector
from gcs.tlog import LINK_API, LINK_TRUTH
from protocols.dialect import eulerfl as mav

LINK_AUTOPILOT = LINK_API  # (the autopilot's messages: any link but the truth one)

T = np.linspace(0.0, 10.0, 101)


def _flight() -> dict[str, np.ndarray]:
    n = len(T)
    p_true = np.zeros((n, 3))
    p_true[:, 0] = np.cos(T)
    v_true = np.zeros((n, 3))
    p_ref = p_true + np.array([0.0, 0.0, 0.01])  # 1 cm below truth, always
    p_obs = p_true.copy()
    p_obs[:, 0] += 0.1 * T  # the observer drifts 0.1 m/s north
    return {"t": T, "p_true": p_true, "v_true": v_true, "p_ref": p_ref, "p_obs": p_obs}


def test_observer_drift_and_tracking_without_an_estimate() -> None:
    out = compare(**_flight())
    obs = out["observer_vs_truth"]
    assert obs["x"]["drift_per_s"] == pytest.approx(0.1)
    assert obs["x"]["final"] == pytest.approx(1.0)
    assert obs["x"]["max_abs"] == pytest.approx(1.0)
    assert obs["y"]["rms"] == 0.0
    assert obs["horizontal"]["final"] == pytest.approx(1.0)
    assert out["tracking"]["z"]["rms"] == pytest.approx(0.01)
    assert out["tracking"]["x"]["rms"] == 0.0
    assert "estimate_vs_truth" not in out


def test_estimate_error_and_its_3_sigma_consistency() -> None:
    """A constant error of (0.1, -0.2, 0) m with sigma 0.05 m per axis: x inside 3 sigma,
    y outside; NEES = (0.1^2 + 0.2^2 + 0) / 0.05^2 = 20."""
    f = _flight()
    p_est = f["p_true"] + np.array([0.1, -0.2, 0.0])
    v_est = f["v_true"] + np.array([0.0, 0.0, 0.3])
    p_var = np.full((len(T), 3), 0.05 ** 2)
    out = compare(**f, p_est=p_est, v_est=v_est, p_var=p_var)
    est = out["estimate_vs_truth"]
    assert est["x"]["rms"] == pytest.approx(0.1)
    assert est["y"]["mean"] == pytest.approx(-0.2)
    assert est["horizontal"]["rms"] == pytest.approx(np.hypot(0.1, 0.2))
    assert est["velocity"]["z"]["rms"] == pytest.approx(0.3)
    assert est["within_3sigma"] == {"x": 1.0, "y": 0.0, "z": 1.0}
    assert est["nees_position_mean"] == pytest.approx(20.0)
    s = series(**f, p_est=p_est, p_var=p_var)
    assert np.allclose(s["estimate_sigma3"], 0.15)
    assert np.allclose(s["observer_error"][:, 0], 0.1 * T)


def test_missing_samples_are_left_out_not_counted_as_zero() -> None:
    f = _flight()
    p_est = f["p_true"] + 0.5
    p_est[:50] = np.nan  # the estimate starts halfway
    out = compare(**f, p_est=p_est)
    assert out["estimate_vs_truth"]["x"]["rms"] == pytest.approx(0.5)
    assert "within_3sigma" not in out["estimate_vs_truth"]
    all_nan = compare(**f, p_est=np.full((len(T), 3), np.nan))
    assert "estimate_vs_truth" not in all_nan


def test_shapes_are_checked() -> None:
    f = _flight()
    with pytest.raises(ValueError, match="p_est"):
        compare(**f, p_est=np.zeros((3, 3)))


def _packed(msg: object) -> object:
    """The message packed (the recorder decodes a stream from its wire bytes)."""
    msg.pack(mav.MAVLink(None, 1, 1))  # type: ignore[attr-defined]
    return msg


def _control(t_us: int) -> object:
    return _packed(mav.MAVLink_eulerfl_control_message(
        time_usec=t_us, ref_p_ned=[0.0, 0.0, -1.0], ref_yaw=0.0, ypr_desired=[0.0, 0.0, 0.0],
        s=[0.0, 0.0, 0.0], u=[19.6, 0.0, 0.0, 0.0], p_obs_ned=[0.1, 0.0, -1.0]))


def _odometry(link_t_us: int, x: float, var: float) -> object:
    cov = [math.nan] * 21
    cov[0], cov[6], cov[11] = var, var, 4.0 * var
    return _packed(mav.MAVLink_odometry_message(
        time_usec=link_t_us, frame_id=mav.MAV_FRAME_LOCAL_NED,
        child_frame_id=mav.MAV_FRAME_BODY_FRD, x=x, y=0.0, z=-1.0, q=[1.0, 0.0, 0.0, 0.0],
        vx=0.5, vy=0.0, vz=0.0, rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0,
        pose_covariance=cov, velocity_covariance=[math.nan] * 21, reset_counter=0,
        estimator_type=mav.MAV_ESTIMATOR_TYPE_GPS_INS, quality=100))


def test_the_ground_station_reads_the_estimate_and_its_covariance() -> None:
    """The autopilot's ODOMETRY (not the truth link's) fills the estimate channels, with the
    pose covariance's diagonal as variances; LOCAL_POSITION_NED does without variances."""
    col = TelemetryCollector()
    for k in range(11):
        t_us = k * 100_000
        col.add(_control(t_us), LINK_AUTOPILOT)  # type: ignore[arg-type]
        col.add(_odometry(t_us, 0.01 * k, 0.04), LINK_AUTOPILOT)  # type: ignore[arg-type]
        col.add(_odometry(t_us, 0.0, 0.0), LINK_TRUTH)  # type: ignore[arg-type]
    log = col.to_flightlog(0.0, 1.0)
    assert np.allclose(log["p_nav_ned"][:, 0], 0.01 * np.arange(11))
    assert np.allclose(log["v_nav_ned"][:, 0], 0.5)
    assert np.allclose(log["p_nav_var_ned"], [0.04, 0.04, 0.16])
    assert np.allclose(log["p_true_ned"][:, 0], 0.0)
    est = compare_log(log)["estimate_vs_truth"]
    assert est["x"]["final"] == pytest.approx(0.1)
    assert est["within_3sigma"]["x"] == 1.0  # |0.1| <= 3 * 0.2
    lp = TelemetryCollector()
    for k in range(11):
        lp.add(_control(k * 100_000), LINK_AUTOPILOT)  # type: ignore[arg-type]
        lp.add(_odometry(k * 100_000, 0.0, 0.0), LINK_TRUTH)  # type: ignore[arg-type]
        lp.add(mav.MAVLink_local_position_ned_message(  # type: ignore[arg-type]
            time_boot_ms=k * 100, x=0.2, y=0.0, z=-1.0, vx=0.0, vy=0.0, vz=0.0), LINK_AUTOPILOT)
    log = lp.to_flightlog(0.0, 1.0)
    assert np.allclose(log["p_nav_ned"][:, 0], 0.2)
    assert np.all(np.isnan(log["p_nav_var_ned"]))


def test_the_statistics_do_not_depend_on_the_chunk_they_are_read_in() -> None:
    """``compare`` reads its inputs a chunk at a time (a flight of hours, memory-mapped): the
    same numbers, to rounding, from chunks of 7 rows as from one chunk, and the slope is
    np.polyfit's."""
    f = _flight()
    rng = np.random.default_rng(3)
    p_est = f["p_true"] + 0.05 * rng.standard_normal((len(T), 3))
    p_est[10:15] = np.nan  # a gap straddling chunk edges
    var = np.full((len(T), 3), 0.05 ** 2)
    args = (f["t"], f["p_true"], f["v_true"], f["p_ref"], f["p_obs"], p_est, f["v_true"], var)
    whole = compare(*args, chunk_rows=10_000)
    small = compare(*args, chunk_rows=7)

    def flat(d: object, key: str = "") -> dict[str, float]:
        if isinstance(d, dict):
            out: dict[str, float] = {}
            for k, v in d.items():
                out.update(flat(v, f"{key}/{k}"))
            return out
        return {key: float(d)}  # type: ignore[arg-type]

    a, b = flat(whole), flat(small)
    assert a.keys() == b.keys() and len(a) > 40
    for k in a:
        assert b[k] == pytest.approx(a[k], rel=1e-9, abs=1e-12), k
    e = p_est[:, 0] - f["p_true"][:, 0]
    ok = np.isfinite(e)
    slope = np.polyfit(T[ok], e[ok], 1)[0]
    assert whole["estimate_vs_truth"]["x"]["drift_per_s"] == pytest.approx(slope, abs=1e-12)

"""gcs.comparison: the observer / estimate / truth comparison, on arrays whose answers are
derivable by hand."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.comparison import compare, series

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

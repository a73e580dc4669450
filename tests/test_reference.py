"""The reference filter H_f: analytic step response, scipy lsim, DC gain, exact derivatives."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from autopilot.control.reference import (
    HF_A0,
    HF_A1,
    HF_A2,
    HF_GAIN,
    ReferenceFilter,
    foh_matrices,
)

DEN = np.array([1.0, HF_A2, HF_A1, HF_A0])


def _analytic_step(t: np.ndarray, order: int) -> np.ndarray:
    """k-th derivative of the unit-step response of H_f by partial fractions (distinct poles):
    y = 1 + sum_i c_i exp(r_i t), c_i = 0.125 / (r_i D'(r_i))."""
    r = np.roots(DEN)
    dD = np.polyval(np.polyder(DEN), r)
    c = HF_GAIN / (r * dD)
    y = (c[None, :] * r[None, :] ** order * np.exp(np.outer(t, r))).sum(axis=1).real
    return y + (1.0 if order == 0 else 0.0)


def test_constants_are_the_papers() -> None:
    assert (HF_GAIN, HF_A2, HF_A1, HF_A0) == (0.125, 1.5, 0.7, 0.125)
    assert HF_GAIN / HF_A0 == 1.0  # unit DC gain
    assert np.all(np.roots(DEN).real < 0)


def test_step_response_and_all_derivatives_match_analytic() -> None:
    dt, n = 0.01, 3000
    f = ReferenceFilter(1)
    f.reset()
    t = np.arange(n) * dt
    got = np.empty((n, 5))
    for k in range(n):
        got[k] = f.derivatives(np.array([1.0]))[0]
        f.advance(dt, np.array([1.0]))
    for order in range(5):
        want = _analytic_step(t[1:], order)  # t = 0 is the step instant itself
        np.testing.assert_allclose(got[1:, order], want, atol=1e-10, err_msg=f"order {order}")
    # initial jump of y''' is the input gain, y, y', y'' start at rest
    np.testing.assert_allclose(got[0], [0, 0, 0, HF_GAIN, -HF_A2 * HF_GAIN], atol=1e-15)
    assert abs(got[-1, 0] - 1.0) < 1e-3  # DC gain 1 (30 s is ~ 6 time constants of -0.25)


def test_matches_scipy_lsim_for_piecewise_linear_input() -> None:
    # lsim interpolates linearly between samples; with the exact slope as u_dot the FOH step is
    # exact, so the two must agree to rounding.
    dt = 0.02
    t = np.arange(0.0, 40.0, dt)
    u = np.interp(t, [0, 5, 12, 20, 40], [0.0, 2.0, 2.0, -1.0, -1.0])
    ud = np.diff(u) / dt
    _, y_ref, _ = scipy.signal.lsim((np.array([HF_GAIN]), DEN), u, t)
    f = ReferenceFilter(1)
    y = np.empty_like(t)
    for k in range(len(t)):
        y[k] = f.derivatives(u[k:k + 1])[0, 0]
        if k + 1 < len(t):
            f.advance(dt, u[k:k + 1], ud[k:k + 1])
    np.testing.assert_allclose(y, y_ref, atol=1e-9)
    # ignoring u_dot (zero-order hold) is visibly worse: the test can fail
    g = ReferenceFilter(1)
    y0 = np.empty_like(t)
    for k in range(len(t)):
        y0[k] = g.derivatives(u[k:k + 1])[0, 0]
        g.advance(dt, u[k:k + 1])
    assert np.abs(y0 - y_ref).max() > 1e-4


def test_derivatives_are_consistent_with_the_trajectory() -> None:
    # y''' and y'''' from the state formulas vs finite differences of y'' and y''' along a run
    # with a smooth input (u = sin t, u' = cos t).
    dt = 1e-3
    t = np.arange(0.0, 10.0, dt)
    f = ReferenceFilter(1)
    d = np.empty((len(t), 5))
    for k, tk in enumerate(t):
        d[k] = f.derivatives(np.array([np.sin(tk)]), np.array([np.cos(tk)]))[0]
        f.advance(dt, np.array([np.sin(tk)]), np.array([np.cos(tk)]))
    for order in (1, 2, 3, 4):
        fd = (d[2:, order - 1] - d[:-2, order - 1]) / (2 * dt)
        np.testing.assert_allclose(d[1:-1, order], fd, atol=2e-6, err_msg=f"order {order}")


def test_reset_to_value_holds_still_and_channels_are_independent() -> None:
    f = ReferenceFilter(4)
    f.reset(np.array([1.0, -2.0, -3.0, 0.5]))
    for _ in range(100):
        f.advance(0.01, np.array([1.0, -2.0, -3.0, 0.5]))
    np.testing.assert_allclose(f.state[:, 0], [1.0, -2.0, -3.0, 0.5], atol=1e-14)
    np.testing.assert_allclose(f.state[:, 1:], 0.0, atol=1e-14)
    f.advance(0.01, np.array([2.0, -2.0, -3.0, 0.5]))
    assert f.state[0, 0] > 1.0 and np.all(f.state[1:, 1:] == 0.0)


def test_foh_cache_and_bad_dt() -> None:
    assert foh_matrices(0.002) is foh_matrices(0.002)
    with pytest.raises(ValueError):
        foh_matrices(0.0)
    with pytest.raises(ValueError):
        foh_matrices(float("nan"))

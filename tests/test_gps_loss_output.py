"""The EKF's output predictor (EKF2_TAU_POS / EKF2_TAU_VEL) after a GPS outage (issue 11): the
horizontal position and velocity the x/y loop flies on take the filter's reset as the step
``S_RESET_D_NE`` reports, and its corrections after it smoothly, so a 10 Hz receiver's white
noise is no longer a train of steps of the desired tilt; with time constants 0 the output is
the filter's state, bit for bit."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_ekf import CFG, DT, GPS_EVERY, Frame, flight

from autopilot import ekf as ek
from autopilot.ekf import Ekf, EkfConfig
from autopilot.params import ParamError, ParamStore, default_specs
from autopilot.tuning import ekf_config

LOSS = (8.0, 14.0)  # s: no GPS


def _outage_flight(cfg: EkfConfig, disturbed: bool = True) -> list[Frame]:
    """GPS absent over ``LOSS``, when ``disturbed`` while the accelerometer reads 0.5 m/s^2 too
    much north (a disturbance the filter does not model): the first sample after it is reset
    to; undisturbed, it passes the gate of the grown covariance and is fused."""
    frames = flight(11, 17.0, cfg)
    for fr in frames:
        if LOSS[0] < fr.t <= LOSS[1]:
            fr.gps = None
            if not disturbed:
                continue
            w, x, y, z = fr.truth[0:4]  # (body FRD -> NED)
            R_ned_frd = Rotation.from_quat([x, y, z, w]).as_matrix()
            fr.acc = fr.acc + R_ned_frd.T @ np.array([0.5, 0.0, 0.0])
    return frames


def _fly(cfg: EkfConfig, frames: list[Frame]) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                       list[int]]:
    """Per frame: the filter's horizontal position, the output's position and velocity (N, E),
    the status bits."""
    f = Ekf(cfg)
    p, out_p, out_v, sts = [], [], [], []
    for fr in frames:
        sts.append(f.step(fr.t, DT, fr.gyro, fr.acc, fr.mag, fr.palt, fr.gps))
        p.append(f.p_ned_m[0:2])
        out_p.append(f.nav_p_ne_m)
        out_v.append(f.nav_v_ne_m_s)
    return np.array(p), np.array(out_p), np.array(out_v), sts


def test_after_the_reset_the_output_takes_the_corrections_smoothly() -> None:
    cfg = replace(CFG, gps_timeout_s=2.0, gps_pos_noise_m=1.2)  # an M9N-like receiver
    frames = _outage_flight(cfg)
    t = np.array([fr.t for fr in frames])
    p, out_p, out_v, sts = _fly(cfg, frames)
    k = next(i for i, s in enumerate(sts) if s & ek.GPS_RESET and t[i] > LOSS[1])
    # the reset is a step of the output as of the state (what xy_reset shifts the setpoints by)
    np.testing.assert_allclose(out_p[k] - out_p[k - 1], p[k] - p[k - 1], atol=1e-12)
    # the next second: the state steps at each GPS sample, the output by much less
    after = slice(k + 1, k + 1 + 250)
    step_state = np.abs(np.diff(p[after], axis=0)).max()
    step_out = np.abs(np.diff(out_p[after], axis=0)).max()
    assert step_state > 0.02
    assert step_out < 0.25 * step_state
    # the output follows the state: the offset decays within a few time constants
    assert np.abs(out_p[after][-GPS_EVERY:] - p[after][-GPS_EVERY:]).max() < 0.5 * step_state
    assert np.isfinite(out_v).all()


def test_the_first_correction_after_an_outage_is_a_step_as_a_reset() -> None:
    """The x/y loop flew on the observer while the navigation was not valid and moves its
    setpoints by the estimate it finds when it is valid again (``frame.xy_reset``): that
    estimate has the whole first correction in it."""
    cfg = replace(CFG, gps_timeout_s=2.0)
    frames = _outage_flight(cfg, disturbed=False)
    t = np.array([fr.t for fr in frames])
    p, out_p, _, sts = _fly(cfg, frames)
    k = next(i for i, s in enumerate(sts) if s & ek.NAV_VALID and t[i] > LOSS[1])
    assert sts[k] & ek.GPS_FUSED and not sts[k] & ek.GPS_RESET and not sts[k - 1] & ek.NAV_VALID
    assert np.abs(p[k] - p[k - 1]).max() > 0.01  # (a correction, beyond a frame's motion)
    np.testing.assert_allclose(out_p[k] - out_p[k - 1], p[k] - p[k - 1], atol=1e-9)
    # the corrections after it are smoothed
    nxt = next(i for i in range(k + 1, len(sts)) if sts[i] & ek.GPS_FUSED)
    assert abs(out_p[nxt] - out_p[nxt - 1]).max() < abs(p[nxt] - p[nxt - 1]).max()


def test_with_time_constants_zero_the_output_is_the_state() -> None:
    cfg = replace(CFG, gps_timeout_s=2.0, output_tau_pos_s=0.0, output_tau_vel_s=0.0)
    frames = _outage_flight(cfg)[:4000]
    f = Ekf(cfg)
    for fr in frames:
        f.step(fr.t, DT, fr.gyro, fr.acc, fr.mag, fr.palt, fr.gps)
        np.testing.assert_array_equal(f.nav_p_ne_m, f.p_ned_m[0:2])
        np.testing.assert_array_equal(f.nav_v_ne_m_s, f.v_ned_m_s[0:2])


def test_the_time_constants_are_parameters_that_reach_the_filter() -> None:
    ps = ParamStore(default_specs())
    assert ps.get("EKF2_TAU_POS") == 0.25 and ps.get("EKF2_TAU_VEL") == 0.25
    for value in (-0.1, 1.5, math.nan):
        with pytest.raises(ParamError):
            ps.set("EKF2_TAU_POS", value)
    ps.set("EKF2_TAU_POS", 0.5)
    ps.set("EKF2_TAU_VEL", 0.0)
    c = ekf_config(ps)
    assert (c.output_tau_pos_s, c.output_tau_vel_s) == (0.5, 0.0)
    with pytest.raises(ValueError, match="output_tau_pos_s"):
        EkfConfig(output_tau_pos_s=-1.0)

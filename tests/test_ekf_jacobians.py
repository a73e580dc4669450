"""The EKF's Jacobians: the checked-in generated module is what ``autopilot.ekf_derive``
prints, and every Jacobian matches central finite differences of the filter's own nominal
functions (``autopilot.ekf``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot import ekf, ekf_derive, ekf_generated


def _qexp(r: np.ndarray) -> np.ndarray:
    a = float(np.linalg.norm(r))
    if a < 1e-15:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * r / a])


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def _plus(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    out = x.copy()
    out[0:4] = _qmul(x[0:4], _qexp(dx[0:3]))
    out[4:] += dx[3:]
    return out


def _minus(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The error state taking b to a (a = b (+) d)."""
    qe = _qmul(b[0:4] * np.array([1, -1, -1, -1]), a[0:4])
    qe = qe if qe[0] >= 0 else -qe
    return np.concatenate([2.0 * qe[1:4], a[4:] - b[4:]])


def _state(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    q = q if q[0] >= 0 else -q
    return np.concatenate([q, rng.normal(size=3), rng.normal(size=3) * 10,
                           rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.1,
                           rng.normal(size=2), rng.normal(size=1) * 0.1, rng.normal(size=1)])


PHI = 0.97  # the GPS error's decay over the step (exaggerated: exp(-dt / tau) is ~1 - 1e-5)


def _predict(x: np.ndarray, gyro: np.ndarray, acc: np.ndarray, dt: float) -> np.ndarray:
    out = np.empty(ekf.NX)
    ekf.nominal_predict(x, gyro, acc, dt, 9.80665, PHI, out, np.empty((3, 3)))
    return out


def test_generated_module_is_what_the_derivation_prints() -> None:
    assert ekf_derive.OUT.read_text() == ekf_derive.render(), (
        "autopilot/ekf_generated.py is stale: run python -m autopilot.ekf_derive")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_transition_and_noise_jacobians_match_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = _state(rng)
    gyro = rng.normal(size=3) * 2.0  # rad/s: |r| ~ 0.01-0.02 rad per step
    acc = rng.normal(size=3) * 5.0 + np.array([0, 0, -9.8])
    dt = 0.004
    ne, nw = ekf.NE, ekf.NW
    F = np.empty((ne, ne))
    G = np.empty((ne, nw))
    r = (gyro - x[10:13]) * dt
    f = acc - x[13:16]
    ekf_generated.transition_jacobian(*x[0:4], *r, *f, dt, PHI, F)
    ekf_generated.noise_jacobian(*x[0:4], *r, *f, dt, PHI, G)
    f0 = _predict(x, gyro, acc, dt)
    h = 1e-6
    Fn = np.empty((ne, ne))
    for i in range(ne):
        e = np.zeros(ne)
        e[i] = h
        Fn[:, i] = (_minus(_predict(_plus(x, e), gyro, acc, dt), f0)
                    - _minus(_predict(_plus(x, -e), gyro, acc, dt), f0)) / (2 * h)
    np.testing.assert_allclose(F, Fn, atol=1e-8, rtol=1e-6)
    Gn = np.empty((ne, nw))
    for k in range(nw):
        dg, da, dx = np.zeros(3), np.zeros(3), np.zeros(ekf.NX)
        if k < 12:
            vec = [dg, da, dx[10:13], dx[13:16]][k // 3]
            vec[k % 3] = h
        else:  # the GPS error's, the baro offset's and the GPS down error's steps
            dx[16 + k - 12] = h
        if k < 6:
            up = _predict(x, gyro + dg, acc + da, dt)
            dn = _predict(x, gyro - dg, acc - da, dt)
        else:  # a bias step: added to the bias at the end of the step
            up, dn = f0 + dx, f0 - dx
        Gn[:, k] = (_minus(up, f0) - _minus(dn, f0)) / (2 * h)
    np.testing.assert_allclose(G, Gn, atol=1e-8, rtol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_measurement_jacobians_match_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(10 + seed)
    x = _state(rng)
    m = rng.normal(size=3)

    def mag_heading(s: np.ndarray) -> np.ndarray:
        R = np.empty((3, 3))
        ekf.R_ned_frd_from_quat_wxyz_into(s[0:4], R)
        h = R @ m
        return np.array([np.arctan2(h[1], h[0])])

    def yaw(s: np.ndarray) -> np.ndarray:  # about the yaw of x: no wrap at +-pi
        return np.array([math.remainder(ekf.heading(s[0:4]) - ekf.heading(x[0:4]),
                                        2 * math.pi)])

    models = {
        "mag_heading_jacobian": (1, mag_heading),
        "gps_pos_jacobian": (2, lambda s: s[7:9] + s[16:18]),
        "gps_vel_jacobian": (3, lambda s: s[4:7]),
        "gps_hgt_jacobian": (1, lambda s: s[9:10] + s[19:20]),
        "baro_jacobian": (1, lambda s: s[9:10] - s[18:19]),
        "vision_hpos_jacobian": (2, lambda s: s[7:9]),
        "vision_vpos_jacobian": (1, lambda s: s[9:10]),
        "yaw_jacobian": (1, yaw),
    }
    h = 1e-6
    ne = ekf.NE
    for name, (rows, fn) in models.items():
        H = np.empty((rows, ne))
        if name == "mag_heading_jacobian":
            ekf_generated.mag_heading_jacobian(*x[0:4], *m, H)
        elif name == "yaw_jacobian":
            ekf_generated.yaw_jacobian(*x[0:4], H)
        else:
            getattr(ekf_generated, name)(H)
        Hn = np.empty((rows, ne))
        for i in range(ne):
            e = np.zeros(ne)
            e[i] = h
            Hn[:, i] = (fn(_plus(x, e)) - fn(_plus(x, -e))) / (2 * h)
        np.testing.assert_allclose(H, Hn, atol=1e-8, rtol=1e-6, err_msg=name)

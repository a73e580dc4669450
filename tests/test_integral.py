"""The closed loop's integrals (``EulerFLGains.xy_ki``, ``z_ki``; euler_fl's module docstring):
the x/y integral's jets and windup by hand, the altitude integral, the parameters, and a hover
in a steady wind through the rotor drag: a steady offset without the integrals, none with the
defaults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.base import Measurement, Setpoint
from autopilot.control.euler_fl import (
    _P_U1MAX,
    _PAR_N,
    _S_INT,
    _ST_N,
    _T_XSAT,
    _TEL_N,
    EulerFLController,
    EulerFLGains,
    shift_reference_xy,
    xy_feedback,
)
from autopilot.core import FlightCore
from autopilot.params import ParamStore, default_specs
from autopilot.tuning import gains_and_model
from protocols.param_wire import REAL32
from protocols.vehicle import GRAVITY_M_S2, load_vehicle
from simulator.plant import Plant, PlantConfig

G = GRAVITY_M_S2
PAPER = load_vehicle("paper")
X500 = load_vehicle("x500")


def _par(gains: EulerFLGains) -> np.ndarray:
    par = EulerFLController(PAPER, gains).kernel_arrays()[2].copy()
    assert par.shape == (_PAR_N,)
    return par


def _ref(x: tuple[float, ...], y: tuple[float, ...]) -> np.ndarray:
    """The (4 x 5) reference block with x and y (value and 4 derivatives), z and yaw 0."""
    ref = np.zeros(20)
    ref[0:5] = x
    ref[5:10] = y
    return ref


def _feedback(par: np.ndarray, st: np.ndarray, ref: np.ndarray, p: tuple[float, float],
              v: tuple[float, float], dt: float = 0.01, hold: bool = False
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """xy_feedback at level hover (so the model's acceleration and jerk are 0): the desired
    acceleration, jerk and snap (3 each) and the telemetry."""
    acc = np.array([ref[2], ref[7], 0.0])
    jerk = np.array([ref[3], ref[8], 0.0])
    snap = np.array([ref[4], ref[9], 0.0])
    tel = np.zeros(_TEL_N)
    xy_feedback(acc, jerk, snap, ref, np.array([p[0], p[1], -1.0]), np.array([v[0], v[1], 0.0]),
                np.zeros(3), np.zeros(3), G, G, dt, hold, par, st, tel)
    return acc, jerk, snap, tel


def test_the_integral_its_jets_and_its_step_by_hand() -> None:
    """k_p 4, k_v 2 (r = 2), k_i 0.5. x: e = 0.1, e' = 0.2, e'' = 0.3 (the reference's
    acceleration; the level vehicle's is 0), e''' = 0.4 (its jerk; snap 0); I = 0.05.
    e_v = e' + r e = 0.4: f = 2 0.2 + 4 0.1 + 0.05 = 0.85; jerk = 0.4 + 2 0.3 + 4 0.2 +
    0.5 0.4 = 2.0; snap = 0 + 2 0.4 + 4 0.3 + 0.5 (0.3 + 2 0.2) = 2.35; I after dt 0.01:
    0.05 + 0.01 0.5 0.4 = 0.052.
    y: at rest on its reference, I = -0.1: f = -0.1, no derivative, I unchanged."""
    par = _par(EulerFLGains(xy_loop="closed", xy_kp=4.0, xy_kv=2.0, xy_ki=0.5))
    st = np.zeros(_ST_N)
    st[_S_INT], st[_S_INT + 1] = 0.05, -0.1
    ref = _ref((0.1, 0.2, 0.3, 0.4, 0.0), (0.0, 0.0, 0.0, 0.0, 0.0))
    acc, jerk, snap, tel = _feedback(par, st, ref, (0.0, 0.0), (0.0, 0.0))
    assert acc[:2] == pytest.approx([0.3 + 0.85, -0.1], abs=1e-12)
    assert jerk[:2] == pytest.approx([2.0, 0.0], abs=1e-12)
    assert snap[:2] == pytest.approx([2.35, 0.0], abs=1e-12)
    assert st[_S_INT:_S_INT + 2] == pytest.approx([0.052, -0.1], abs=1e-12)


def test_the_integral_freezes_at_the_limits_and_is_bounded() -> None:
    """Windup: the tilt limit acting (a 10 m error asks for 40 m/s^2) or the thrust at a
    limit (``hold``) leaves the integral and the jets without its terms; otherwise each
    component is clipped to ``xy_i_max``."""
    gains = EulerFLGains(xy_loop="closed", xy_kp=4.0, xy_kv=4.0, xy_ki=2.0, xy_i_max=0.5)
    par = _par(gains)
    big = _ref((10.0, 0.0, 0.0, 0.0, 0.0), (0.0,) * 5)
    st = np.zeros(_ST_N)
    st[_S_INT] = 0.3
    acc, jerk, _, tel = _feedback(par, st, big, (0.0, 0.0), (0.0, 0.0))
    assert tel[_T_XSAT] == 1.0  # the tilt limit acted
    assert st[_S_INT] == 0.3 and jerk[0] == 0.0  # e' = e'' = 0: the PD's jerk is 0
    assert math.hypot(acc[0], acc[1]) == pytest.approx(G * math.tan(0.6))
    small = _ref((0.01, 0.0, 0.0, 0.0, 0.0), (0.0,) * 5)
    _feedback(par, st, small, (0.0, 0.0), (0.0, 0.0), hold=True)
    assert st[_S_INT] == 0.3
    _, jerk, _, _ = _feedback(par, st, small, (0.0, 0.0), (0.0, 0.0), dt=100.0)
    assert jerk[0] == pytest.approx(2.0 * 0.01)  # k_i r e: it integrated
    assert st[_S_INT] == 0.5  # 0.3 + 100 * 2 * 0.01, clipped
    st[_S_INT] = 0.3
    off = _par(EulerFLGains(xy_loop="closed", xy_ki=0.0))
    _, jerk, _, _ = _feedback(off, st, small, (0.0, 0.0), (0.0, 0.0))
    assert st[_S_INT] == 0.3 and jerk[0] == 0.0


def test_a_step_of_the_estimate_keeps_the_integral_and_the_feedback() -> None:
    """An EKF reset by (20, -5) m moves the reference filter with it (``shift_reference_xy``,
    as ``frame.xy_reset`` does): the errors, so the feedback, and the integral (a force) are
    what they would have been without the step."""
    par = _par(EulerFLGains(xy_loop="closed", xy_ki=1.0))
    st = np.zeros(_ST_N)
    st[_S_INT], st[_S_INT + 1] = 0.4, -0.2
    st[0:3] = (1.0, 0.1, 0.0)  # x: the reference filter's state (value, rate, acceleration)
    st[3:6] = (2.0, -0.1, 0.0)
    shifted = st.copy()
    shift_reference_xy(shifted, 20.0, -5.0, 0.0, 0.0)
    assert np.array_equal(shifted[_S_INT:_S_INT + 2], st[_S_INT:_S_INT + 2])
    ref = _ref((1.0, 0.1, 0.0, 0.0, 0.0), (2.0, -0.1, 0.0, 0.0, 0.0))
    ref_shifted = _ref((21.0, 0.1, 0.0, 0.0, 0.0), (-3.0, -0.1, 0.0, 0.0, 0.0))
    assert shifted[0] == ref_shifted[0] and shifted[3] == ref_shifted[5]
    a = _feedback(par, st, ref, (0.9, 2.05), (0.0, 0.0))
    b = _feedback(par, shifted, ref_shifted, (20.9, -2.95), (0.0, 0.0))
    for x, y in zip(a[:3], b[:3], strict=True):
        np.testing.assert_allclose(x, y, atol=1e-12)
    np.testing.assert_allclose(st[_S_INT:_S_INT + 2], shifted[_S_INT:_S_INT + 2], atol=1e-12)
    assert st[_S_INT] != 0.4  # it integrated (e_v != 0)


def _hover_tick(ctrl: EulerFLController, z: float, vz: float, n: int) -> np.ndarray:
    """``n`` level ticks at (0, 0, z) moving at vz, setpoint (0, 0, -1): the integrals."""
    sp = Setpoint(p_ned=np.array([0.0, 0.0, -1.0]))
    core = FlightCore(ctrl, PAPER)
    z3 = np.zeros(3)
    for k in range(n):
        core.step_inplace(k * 0.01, 0.01, z3, z3, z3, z, vz, sp, np.array([0.0, 0.0, z]),
                          np.array([0.0, 0.0, vz]), 1)
    return ctrl.closed_loop_integral_ned


def test_the_altitude_integral_by_hand_and_only_in_the_closed_loop() -> None:
    """0.1 m below the setpoint at rest, z_ki 32: ``I_z' = 32 (0 + 64/16 (-0.1)) = -12.8``
    m/s^2 per s, 0.128 per 10 ms tick; the thrust grows by m I_z. Open loop: no integral."""
    ctrl = EulerFLController(PAPER, EulerFLGains(xy_loop="closed", z_ki=32.0))
    ctrl.reset(0.0, _meas_at(-1.0))
    i = _hover_tick(ctrl, -0.9, 0.0, 3)
    assert i == pytest.approx([0.0, 0.0, -3 * 0.128], abs=1e-12)
    u1_before = ctrl.telemetry()["u"][0]
    _hover_tick(ctrl, -0.9, 0.0, 1)
    assert ctrl.telemetry()["u"][0] - u1_before == pytest.approx(PAPER.mass * 0.128, rel=1e-9)
    assert ctrl.telemetry()["integral_ned"][2] == pytest.approx(-3 * 0.128)
    opened = EulerFLController(PAPER, EulerFLGains(xy_loop="open"))
    opened.reset(0.0, _meas_at(-1.0))
    assert np.all(_hover_tick(opened, -0.9, 0.0, 3) == 0.0)
    # the thrust at its limit (far below the setpoint): frozen
    ctrl.reset(0.0, _meas_at(-1.0))
    assert ctrl.kernel_arrays()[2][_P_U1MAX] == pytest.approx(4.0 * PAPER.rotor.max_thrust_n)
    assert np.all(_hover_tick(ctrl, 200.0, 0.0, 3) == 0.0)


def _meas_at(z: float) -> Measurement:
    return Measurement(p_ned=np.array([0.0, 0.0, z]))


def test_retune_keeps_clips_or_clears_the_integrals_and_reset_clears_them() -> None:
    ctrl = EulerFLController(PAPER, EulerFLGains(xy_loop="closed", xy_ki=1.0))
    ctrl.reset(0.0, _meas_at(-1.0))
    st = ctrl.kernel_arrays()[3]
    st[_S_INT:_S_INT + 3] = (1.5, -1.5, 2.5)
    ctrl.retune(PAPER, EulerFLGains(xy_loop="closed", xy_ki=1.0, xy_i_max=1.0))
    assert ctrl.closed_loop_integral_ned == pytest.approx([1.0, -1.0, 2.5])
    ctrl.retune(PAPER, EulerFLGains(xy_loop="closed", xy_ki=1.0, z_ki=0.0))
    assert ctrl.closed_loop_integral_ned == pytest.approx([1.0, -1.0, 0.0])
    ctrl.reset(0.0, _meas_at(-1.0))
    assert np.all(ctrl.closed_loop_integral_ned == 0.0)


@pytest.mark.parametrize("field,value", [("xy_ki", -1.0), ("xy_ki", math.nan), ("z_ki", math.inf),
                                         ("xy_i_max", 0.0), ("z_i_max", math.nan)])
def test_bad_integral_gains_are_refused(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        EulerFLGains(**{field: value})


def test_the_parameters_give_the_gains_and_refuse_out_of_range() -> None:
    params = ParamStore(default_specs(PAPER))
    gains, _ = gains_and_model(params, PAPER)
    d = EulerFLGains()
    assert (gains.xy_ki, gains.xy_i_max, gains.z_ki, gains.z_i_max) == (
        d.xy_ki, d.xy_i_max, d.z_ki, d.z_i_max)
    assert params.handle_param_set("EFL_XY_KI", 1.0, REAL32).accepted
    assert gains_and_model(params, PAPER)[0].xy_ki == 1.0
    for name, value in (("EFL_XY_KI", -0.1), ("EFL_Z_KI", math.nan), ("EFL_XY_I_MAX", 0.0),
                        ("EFL_Z_I_MAX", 100.0)):
        assert not params.handle_param_set(name, value, REAL32).accepted


def _hover_in_wind(gains: EulerFLGains, seconds: float = 30.0) -> np.ndarray:
    """x500 hovering at (0, 0, -1) in a steady 5 m/s wind from the south (+x NED air
    velocity) through its rotor drag, x/y closed on truth at 250 Hz: the last 5 s' mean
    error (x, y, z; setpoint - truth, m)."""
    plant = Plant(X500, PlantConfig(ground=False, wind_ned_m_s=(5.0, 0.0, 0.0)),
                  p_ned=(0.0, 0.0, -1.0))
    core = FlightCore(EulerFLController(X500, gains), X500)
    target = np.array([0.0, 0.0, -1.0])
    core.reset(0.0, plant.ypr, target)
    sp = Setpoint(p_ned=target.copy())
    dt = 1.0 / 250.0
    n = int(round(seconds / dt))
    tail = int(round(5.0 / dt))
    err = np.zeros(3)
    for k in range(n):
        mix = core.step_inplace(k * dt, dt, plant.ypr_view, plant.ypr_rate_view,
                                plant.omega_frd_view, plant.p_ned_view[2], plant.v_ned_view[2],
                                sp, plant.p_ned_view, plant.v_ned_view, 1)
        plant.step(mix.rotor_cmd, dt)
        if k >= n - tail:
            err += target - plant.p_ned_view
    return err / tail


def test_a_steady_wind_leaves_an_offset_without_the_integral_and_none_with_it() -> None:
    """The drag of the wind (k_d n_rotors omega (v - w), ~0.6 m/s^2 on x500 at hover) pushes
    the vehicle downwind (+x): without the integrals it stands off by a / k_p (measured
    0.31 m, 0.6 mm in z); with ``xy_ki`` 1 and the default ``z_ki`` the last 5 s of 30 s are
    within 5 mm (the integral's slow pole, -0.25 rad/s, has brought it from 0.31 m to 0.6 mm,
    measured)."""
    off = _hover_in_wind(EulerFLGains(xy_loop="closed", xy_ki=0.0, z_ki=0.0))
    on = _hover_in_wind(EulerFLGains(xy_loop="closed", xy_ki=1.0))
    assert off[0] < -0.25  # downwind of the setpoint: e = x_d - x < 0
    assert np.all(np.abs(on) < 5e-3)


def test_a_step_on_the_paper_vehicle_settles_with_an_integral_of_1() -> None:
    """A 0.3 m step of x on the paper's vehicle (its rotors saturate in it with the PD
    alone): with ``xy_ki`` 1 it settles (measured: 1.9 % overshoot, 0.75 mm off
    after 12 s, the integral's slow pole); with 2 it grows into an oscillation (measured 147 m
    off after 12 s)."""
    def last_error(ki: float) -> float:
        plant = Plant(PAPER.with_rotor_drag(0.0), PlantConfig(ground=False),
                      p_ned=(0.0, 0.0, -1.0))
        core = FlightCore(EulerFLController(PAPER, EulerFLGains(xy_loop="closed", xy_ki=ki)),
                          PAPER)
        target = np.array([0.3, 0.0, -1.0])
        core.reset(0.0, plant.ypr, target)
        sp = Setpoint(p_ned=target.copy())
        dt = 1.0 / 250.0
        for k in range(3000):
            mix = core.step_inplace(k * dt, dt, plant.ypr_view, plant.ypr_rate_view,
                                    plant.omega_frd_view, plant.p_ned_view[2],
                                    plant.v_ned_view[2], sp, plant.p_ned_view,
                                    plant.v_ned_view, 1)
            plant.step(mix.rotor_cmd, dt)
        return abs(0.3 - plant.p_ned_view[0])

    assert last_error(1.0) < 3e-3
    assert last_error(2.0) > 0.1

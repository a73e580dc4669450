"""The allocation-free fast paths give exactly (bit for bit) the numbers of the plain APIs.

Kinematics ``*_into``, the plant's read-only views, ``Mixer.mix_inplace``,
``EulerFLController.update_inplace`` / ``telemetry_views``, trajectories' ``out=``,
``FlightCore.step_inplace`` (one kernel per tick) and the in-process runner's loop, each against
the slow path it replaces.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control import make_controller
from autopilot.control.base import Measurement, Setpoint
from autopilot.control.euler_fl import EulerFLController, EulerFLGains
from autopilot.core import FlightCore
from autopilot.mixer import Mixer
from autopilot.observer import XYObserver
from gcs.flightlog import CHANNELS
from gcs.lab.reproduce import run_inprocess
from gcs.lab.scenarios import FlightSpec
from gcs.lab.trajectories import NAMED, CsvTrajectory, get_trajectory, paper_helix
from protocols.kinematics import (
    N_from_ypr,
    R_ned_frd_from_quat_wxyz,
    R_ned_frd_from_quat_wxyz_into,
    quat_wxyz_derivative,
    quat_wxyz_derivative_into,
    ypr_from_quat_wxyz,
    ypr_from_quat_wxyz_into,
)
from protocols.vehicle import load_vehicle
from simulator.plant import Plant, PlantConfig

PAPER = load_vehicle("paper")
RNG = np.random.default_rng(11)


def test_kinematics_into_equals_allocating() -> None:
    for _ in range(200):
        q = RNG.standard_normal(4)
        q /= np.linalg.norm(q)
        w = RNG.standard_normal(3)
        R = np.full((3, 3), np.nan)
        R_ned_frd_from_quat_wxyz_into(q, R)
        assert np.array_equal(R, R_ned_frd_from_quat_wxyz(q))
        d = np.full(4, np.nan)
        quat_wxyz_derivative_into(q, w, d)
        assert np.array_equal(d, quat_wxyz_derivative(q, w))
        y = np.full(3, np.nan)
        ypr_from_quat_wxyz_into(q, y)
        assert np.array_equal(y, ypr_from_quat_wxyz(q))


def test_plant_views_are_live_read_only_and_exact() -> None:
    plant = Plant(PAPER, PlantConfig(ground=False), p_ned=(0, 0, -2), ypr=(0.3, -0.2, 0.1),
                  omega_frd=(0.4, -0.3, 0.2))
    ypr_view, rate_view = plant.ypr_view, plant.ypr_rate_view
    for k in range(20):
        if k:
            plant.step(np.array([0.5, 0.52, 0.49, 0.51]), 0.002)
        x = plant.state
        ypr = ypr_from_quat_wxyz(x[6:10])
        assert np.array_equal(ypr_view, ypr) and np.array_equal(plant.ypr, ypr)
        assert np.array_equal(rate_view, plant.ypr_rate)
        # N(ypr) @ omega (paper (1)); the kernel takes N's trig from R's last row, which equals
        # the angles' own to a few rounding errors (tests/test_trig_forms.py)
        np.testing.assert_allclose(rate_view, N_from_ypr(ypr) @ x[10:13], rtol=1e-14,
                                   atol=1e-15)
        assert np.array_equal(plant.p_ned_view, x[0:3])
        assert np.array_equal(plant.v_ned_view, x[3:6])
        assert np.array_equal(plant.omega_frd_view, x[10:13])
    with pytest.raises(ValueError):
        ypr_view[0] = 1.0


@pytest.mark.parametrize("vehicle", [PAPER, load_vehicle("x500")], ids=lambda v: v.name)
def test_mix_inplace_equals_mix(vehicle) -> None:
    mixer = Mixer(vehicle)
    hover = vehicle.hover_thrust_n
    seen_saturated = False
    last = None
    for _ in range(300):
        u = np.array([hover * RNG.uniform(0.0, 5.0), *RNG.normal(0.0, 0.3 * hover, 2),
                      RNG.normal(0.0, 0.05 * hover)])
        ref = mixer.mix(u)
        got = mixer.mix_inplace(u)
        for name in ("rotor_cmd", "thrust_n", "u_achieved"):
            assert np.array_equal(getattr(got, name), getattr(ref, name)), name
        assert (got.saturated, got.limited) == (ref.saturated, ref.limited)
        seen_saturated |= ref.saturated
        if last is not None:
            assert got.rotor_cmd is last.rotor_cmd  # reused, not reallocated
        last = got
    assert seen_saturated
    with pytest.raises(ValueError):
        mixer.mix_inplace(np.array([np.nan, 0.0, 0.0, 0.0]))


def _meas(rng: np.random.Generator) -> Measurement:
    return Measurement(ypr=rng.normal(0, 0.2, 3), ypr_rate=rng.normal(0, 0.3, 3),
                       omega_frd=rng.normal(0, 0.3, 3), p_ned=rng.normal(0, 1, 3),
                       v_ned=rng.normal(0, 0.5, 3))


@pytest.mark.parametrize("adaptive", [False, True])
def test_update_inplace_and_telemetry_views_equal_update(adaptive: bool) -> None:
    slow = EulerFLController(PAPER, EulerFLGains(adaptive=adaptive))
    fast = EulerFLController(PAPER, EulerFLGains(adaptive=adaptive))
    views = fast.telemetry_views()
    rng = np.random.default_rng(3)
    for k in range(200):
        meas, sp = _meas(rng), paper_helix(0.002 * k)
        u_slow = slow.update(0.002 * k, 0.002, meas, sp)
        u_fast = fast.update_inplace(0.002 * k, 0.002, meas, sp)
        assert np.array_equal(u_fast, u_slow)
        tel = slow.telemetry()
        for name, view in views.items():
            assert np.array_equal(view, tel[name]), name
    assert set(views) == {k for k, v in tel.items() if isinstance(v, np.ndarray)}


@pytest.mark.parametrize("name", NAMED)
def test_trajectory_out_equals_fresh(name: str) -> None:
    traj = get_trajectory(name)
    out = Setpoint(attitude_ypr=np.zeros(3), thrust_n=3.0)  # leftovers must be cleared
    p_arr, v_arr = out.p_ned, out.v_ned
    for t in np.linspace(0.0, 30.0, 37):
        ref = traj(float(t))
        got = traj(float(t), out=out)
        assert got is out and out.p_ned is p_arr and out.v_ned is v_arr
        assert np.array_equal(got.p_ned, ref.p_ned) and np.array_equal(got.v_ned, ref.v_ned)
        assert (got.yaw, got.yaw_rate, got.attitude_ypr, got.thrust_n) == (
            ref.yaw, ref.yaw_rate, ref.attitude_ypr, ref.thrust_n)


def test_csv_trajectory_out_equals_fresh() -> None:
    traj = CsvTrajectory(np.array([[0.0, 0, 0, -1, 0], [2.0, 1, 0, -1, 0.5], [5.0, 1, 2, -2, 1]]))
    out = Setpoint()
    for t in (-1.0, 0.0, 0.7, 2.0, 3.3, 5.0, 9.0):
        ref, got = traj(t), traj(t, out=out)
        assert np.array_equal(got.p_ned, ref.p_ned) and np.array_equal(got.v_ned, ref.v_ned)
        assert (got.yaw, got.yaw_rate) == (ref.yaw, ref.yaw_rate)


@pytest.mark.parametrize("adaptive", [False, True])
def test_flight_core_step_inplace_equals_step_and_the_parts(adaptive: bool) -> None:
    """The one-kernel tick == FlightCore.step == controller.update, mixer.mix, observer.update
    written out (the composition FlightCore.step had before the fast path)."""
    model = PAPER.scaled(0.8)
    fast = FlightCore(make_controller("euler-fl", model, adaptive=adaptive), model)
    slow = FlightCore(make_controller("euler-fl", model, adaptive=adaptive), model)
    ctrl = EulerFLController(model, EulerFLGains(adaptive=adaptive))
    mixer, obs = Mixer(model), XYObserver(model)
    p0, ypr0 = np.array([0.5, 0.0, -1.0]), np.zeros(3)
    for core in (fast, slow):
        core.reset(0.0, ypr0, p0)
    obs.reset(p_ned_xy=(0.5, 0.0))
    meas = Measurement(ypr=ypr0.copy(), p_ned=p0.copy())
    ctrl.reset(0.0, meas)
    rng = np.random.default_rng(5)
    sp = Setpoint()
    for k in range(300):
        t = 0.002 * k
        ypr, rate, omega = rng.normal(0, 0.1, 3), rng.normal(0, 0.2, 3), rng.normal(0, 0.2, 3)
        z, vz = -1.0 + rng.normal(0, 0.1), rng.normal(0, 0.1)
        got = fast.step_inplace(t, 0.002, ypr, rate, omega, z, vz, paper_helix(t, out=sp))
        ref = slow.step(t, 0.002, ypr, rate, omega, z, vz, paper_helix(t))
        meas = Measurement(ypr=ypr, ypr_rate=rate, omega_frd=omega,
                           p_ned=np.array([*obs.p_ned_xy, z]), v_ned=np.array([*obs.v_ned_xy, vz]))
        hand = mixer.mix(ctrl.update(t, 0.002, meas, paper_helix(t)))
        obs.update(0.002, ypr, float(hand.u_achieved[0]))
        for name in ("rotor_cmd", "thrust_n", "u_achieved"):
            assert np.array_equal(getattr(got, name), getattr(ref, name)), name
            assert np.array_equal(getattr(got, name), getattr(hand, name)), name
        assert (got.saturated, got.limited) == (ref.saturated, ref.limited)
        assert np.array_equal(fast.observer.state_view, obs.state_view)
        assert np.array_equal(fast.meas.p_ned, slow.meas.p_ned)
    assert fast.last_mix is got and slow.last_mix is ref


def _reference_run(spec: FlightSpec) -> dict[str, np.ndarray]:
    """The in-process loop as it was written before the fast paths: fresh setpoints, plant
    property copies, FlightCore.step, telemetry() dicts, one assignment per channel."""
    traj = get_trajectory(spec.trajectory)
    model = spec.model_vehicle()
    plant = Plant(spec.plant_vehicle(), PlantConfig(
        physics_rate_hz=spec.physics_rate_hz, disturbance_moment_frd_nm=spec.wind_moment_frd_nm,
        ground=spec.ground))
    core = FlightCore(make_controller(spec.controller, model, adaptive=spec.adaptive), model)
    core.reset(0.0, plant.ypr, plant.p_ned)
    dt = 1.0 / spec.control_rate_hz
    n = int(round(spec.duration_s * spec.control_rate_hz))
    decim = int(round(spec.control_rate_hz / spec.log_rate_hz))
    rows: dict[str, list[np.ndarray]] = {k: [] for k in CHANNELS}
    for k in range(n + 1):
        t = k * dt
        ypr, p, v = plant.ypr, plant.p_ned, plant.v_ned
        mix = core.step(t, dt, ypr, plant.ypr_rate, plant.omega_frd, p[2], v[2], traj(t))
        if k % decim == 0 or k == n:
            tel = core.controller.telemetry()
            vals = {"t": np.array([t]), "p_true_ned": p, "v_true_ned": v, "ypr_true": ypr,
                    "ref_p_ned": tel["ref_p_ned"], "ypr_desired": tel["ypr_desired"],
                    "p_obs_ned": core.meas.p_ned.copy(), "ypr_est": ypr, "u": tel["u"],
                    "u_achieved": mix.u_achieved, "rotor_cmd": mix.rotor_cmd,
                    "wind_est_frd": tel["wind_moment_estimate_frd"],
                    "wind_true_frd": np.array(spec.wind_moment_frd_nm), "s": tel["s"],
                    "p_nav_ned": p, "v_nav_ned": v, "p_nav_var_ned": np.full(3, np.nan)}
            for name, val in vals.items():
                rows[name].append(np.asarray(val, dtype=np.float64))
        if k == n:
            break
        plant.step(mix.rotor_cmd, dt)
    return {k: np.array(v) for k, v in rows.items()}


@pytest.mark.parametrize("scenario", ["uncertain", "wind"])
def test_run_inprocess_log_equals_the_reference_loop(scenario: str) -> None:
    scale, moment = (0.8, (0.0, 0.0, 0.0)) if scenario == "uncertain" else (1.0,
                                                                           (0.02, 0.03, 0.04))
    spec = FlightSpec(scenario=scenario, duration_s=1.5, model_scale=scale,
                      wind_moment_frd_nm=moment, adaptive=scenario == "wind", ground=False)
    log = run_inprocess(spec).log
    ref = _reference_run(spec)
    assert log.n == len(ref["t"]) == math.floor(1.5 * 100) + 1
    for name in CHANNELS:
        assert np.array_equal(log.data[name][: log.n], ref[name], equal_nan=True), name

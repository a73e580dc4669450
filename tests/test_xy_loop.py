"""The outer x/y loop (``EulerFLGains.xy_loop``): open is the paper, closed holds the helix,
its step response is the one its gains and the angle loop's give, the desired angles'
derivatives are exact, the fallback without a navigation estimate, validation, selection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot import loop as ap_loop
from autopilot.control import make_controller
from autopilot.control.base import Setpoint
from autopilot.control.euler_fl import EulerFLController, EulerFLGains, default_xy_loop
from autopilot.core import XY_SRC_NAV, XY_SRC_OBSERVER, XY_SRC_OPEN, FlightCore
from autopilot.params import ParamStore
from autopilot.tuning import check_param_set
from autopilot.vehicle import AutopilotConfig, AutopilotCore, autopilot_specs
from gcs.cli import build_parser
from gcs.lab.reproduce import run_inprocess
from gcs.lab.scenarios import PAPER_DRAG_COEFFICIENT, FlightSpec, spec_from_args
from protocols.mavlink import MavCodec
from protocols.param_wire import INT32, REAL32, wire_float
from protocols.vehicle import load_vehicle
from simulator.plant import Plant, PlantConfig

PAPER = load_vehicle("paper")
W = 2.0  # the default gains' double pole (k_p = W^2, k_v = 2 W), rad/s


def _uncertain_wind(xy: str) -> FlightSpec:
    """The paper's -20 % model error and wind moments with adaptation (paper-notes 6-7)."""
    return FlightSpec(duration_s=60.0, model_scale=0.8, wind_moment_frd_nm=(0.02, 0.03, 0.04),
                      adaptive=True, ground=False, xy_loop=xy)


def _horizontal_error(spec: FlightSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = run_inprocess(spec)
    assert not r.summary["crashed"]
    log = r.log
    e = log["ref_p_ned"] - log["p_true_ned"]
    obs = log["p_obs_ned"][:, :2] - log["p_true_ned"][:, :2]
    return log["t"], np.hypot(e[:, 0], e[:, 1]), np.hypot(obs[:, 0], obs[:, 1])


def test_open_loop_drifts_and_closed_loop_holds_the_helix() -> None:
    """Ideal measurements, model -20 %, wind moments, 60 s of the helix: open loop leaves
    0.13 m of horizontal error (measured), closed loop holds it within 3 mm (measured 1.4 mm
    with the default integrals, the model's mass error in the feedback's derivative terms
    along the helix); the observer, which the closed loop does not use, still drifts from
    truth."""
    _, h_open, _ = _horizontal_error(_uncertain_wind("open"))
    _, h_closed, obs_closed = _horizontal_error(_uncertain_wind("closed"))
    assert h_open.max() > 0.08
    assert h_closed.max() < 3e-3
    assert obs_closed.max() > 0.05  # the comparison the mission is about stays meaningful


def _step(step_m: float, vehicle: str = "paper", seconds: float = 6.0, rate_hz: float = 500.0,
          integral: bool = True) -> tuple[np.ndarray, ...]:
    """Hover at rest at x = 0 with the reference at rest at x = step_m (a step of the x
    setpoint past the reference filter): t, x, theta_d, theta_d', theta_d''. The plant
    without rotor drag, as the linear model has it (the paper's). ``integral``: the default
    integrals, else none (the PD alone)."""
    veh = load_vehicle(vehicle)
    plant = Plant(veh.with_rotor_drag(PAPER_DRAG_COEFFICIENT), PlantConfig(ground=False),
                  p_ned=(0.0, 0.0, -1.0))
    gains = EulerFLGains(xy_loop="closed") if integral else EulerFLGains(
        xy_loop="closed", xy_ki=0.0, z_ki=0.0)
    core = FlightCore(EulerFLController(veh, gains), veh)
    target = np.array([step_m, 0.0, -1.0])
    core.reset(0.0, plant.ypr, target)
    core.observer.reset((0.0, 0.0))
    sp = Setpoint(p_ned=target.copy())
    tel = core.controller.telemetry_views()  # type: ignore[attr-defined]
    dt = 1.0 / rate_hz
    n = int(round(seconds * rate_hz))
    out = np.empty((n + 1, 5))
    for k in range(n + 1):
        mix = core.step_inplace(k * dt, dt, plant.ypr_view, plant.ypr_rate_view,
                                plant.omega_frd_view, plant.p_ned_view[2], plant.v_ned_view[2],
                                sp, plant.p_ned_view, plant.v_ned_view, 1)
        out[k] = (k * dt, plant.p_ned_view[0], tel["ypr_desired"][1],
                  tel["ypr_rate_desired"][1], tel["ypr_accel_desired"][1])
        plant.step(mix.rotor_cmd, dt)
    return tuple(out.T)


def _linear_error(t: np.ndarray) -> np.ndarray:
    """The linearised closed loop's error after a unit step (hand-derived): the PD gives
    ``e'' + 2W e' + W^2 e = D`` where ``D = a_d - a`` is the acceleration the attitude has not
    produced yet; the angle loop (double pole at -8) makes it ``D = W^2 (1 + 8t) exp(-8t)``
    (``D(0) = k_p e(0)``: the vehicle starts level). ``e(0) = 1``, ``e'(0) = 0``; RK4."""
    h = 1e-4
    rec = int(round((t[1] - t[0]) / h))

    def acc(s: float, e: float, ed: float) -> float:
        return -2.0 * W * ed - W * W * e + W * W * (1.0 + 8.0 * s) * math.exp(-8.0 * s)

    e, ed, s = 1.0, 0.0, 0.0
    res = np.empty(len(t))
    for i in range(rec * (len(t) - 1) + 1):
        if i % rec == 0:
            res[i // rec] = e
        k1e, k1v = ed, acc(s, e, ed)
        k2e, k2v = ed + h / 2 * k1v, acc(s + h / 2, e + h / 2 * k1e, ed + h / 2 * k1v)
        k3e, k3v = ed + h / 2 * k2v, acc(s + h / 2, e + h / 2 * k2e, ed + h / 2 * k2v)
        k4e, k4v = ed + h * k3v, acc(s + h, e + h * k3e, ed + h * k3v)
        e += h / 6 * (k1e + 2 * k2e + 2 * k3e + k4e)
        ed += h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        s += h
    return res


def _settling(t: np.ndarray, e: np.ndarray, tol: float = 0.02) -> float:
    return float(t[np.nonzero(np.abs(e) > tol)[0][-1] + 1])


def test_a_step_gives_the_response_of_the_gains_and_the_angle_loop() -> None:
    """A 1 cm step of x (small enough that no rotor saturates on the paper's vehicle): the
    error follows the linear model of both loops within 0.5 % of the step, does not overshoot
    (double poles), and settles to 2 % in 3.2 s; the outer loop alone, ``(1 + W t)
    exp(-W t)``, would take 5.83 / W = 2.92 s: the attitude transient adds the rest. The
    integrals off (the linear model is the PD's)."""
    t, x, *_ = _step(0.01, integral=False)
    e = 1.0 - x / 0.01
    lin = _linear_error(t)
    assert np.max(np.abs(e - lin)) < 5e-3
    assert e.min() > -1e-3
    assert _settling(t, e) == pytest.approx(_settling(t, lin), abs=0.05)
    assert _settling(t, lin) == pytest.approx(3.2, abs=0.05)
    assert _settling(t, (1.0 + W * t) * np.exp(-W * t)) == pytest.approx(5.834 / W, abs=0.01)


def test_the_desired_angles_derivatives_include_the_feedbacks() -> None:
    """In the step the whole desired pitch comes from the feedback (the reference is at
    rest), so its rate and acceleration do too: they equal finite differences of the
    desired pitch (dynamic extension, euler_fl's docstring). Treating the feedback's
    derivatives as zero would leave rates of 0.26 rad/s unaccounted for."""
    t, _, th, th1, th2 = _step(0.3)
    k = slice(2, -2)
    fd1 = np.gradient(th, t)[k]
    fd2 = np.gradient(th1, t)[k]
    assert np.max(np.abs(th1)) > 0.2
    assert np.max(np.abs(fd1 - th1[k])) < 1e-3 * np.max(np.abs(th1))
    assert np.max(np.abs(fd2 - th2[k])) < 2e-3 * np.max(np.abs(th2))


def _core(xy: str) -> tuple[FlightCore, Setpoint]:
    core = FlightCore(make_controller("euler-fl", PAPER, xy_loop=xy), PAPER)
    core.reset(0.0, np.zeros(3), np.array([0.0, 0.0, -1.0]))
    return core, Setpoint(p_ned=np.array([0.0, 0.0, -1.0]))


def _tick(core: FlightCore, sp: Setpoint, k: int, nav_p: np.ndarray, nav_v: np.ndarray,
          valid: int, ypr: np.ndarray | None = None) -> np.ndarray:
    z3 = np.zeros(3)
    mix = core.step_inplace(k * 0.002, 0.002, np.zeros(3) if ypr is None else ypr, z3, z3,
                            -1.0, 0.0, sp, nav_p, nav_v, valid)
    return mix.rotor_cmd.copy()


def test_open_loop_ignores_the_navigation_estimate() -> None:
    core_a, sp = _core("open")
    core_b, _ = _core("open")
    for k in range(20):
        a = _tick(core_a, sp, k, np.zeros(3), np.zeros(3), 1)
        b = _tick(core_b, sp, k, np.array([5.0, -3.0, 0.0]), np.array([1.0, 2.0, 0.0]), 1)
        assert np.array_equal(a, b)
    assert core_a.xy_source == XY_SRC_OPEN


def test_closed_loop_without_a_valid_estimate_dead_reckons_from_the_last_one() -> None:
    """nav_valid = 0: the observer, shifted to where the last valid estimate was: the
    feedback continues without a jump (here the estimate says 0.2 m east, the observer 0)."""
    core, sp = _core("closed")
    nav_p, nav_v = np.array([0.0, 0.2, -1.0]), np.array([0.0, 0.1, 0.0])
    tilt = np.array([0.0, 0.0, 0.01])  # a little roll: the observer moves
    for k in range(10):
        _tick(core, sp, k, nav_p, nav_v, 1, tilt)
    assert core.xy_source == XY_SRC_NAV
    assert np.allclose(core.meas.p_ned[:2], nav_p[:2])
    _tick(core, sp, 10, np.full(3, np.nan), np.full(3, np.nan), 0, tilt)
    assert core.xy_source == XY_SRC_OBSERVER
    # one tick of the observer's motion from the last estimate
    assert np.allclose(core.meas.p_ned[:2], nav_p[:2], atol=0.002 * 0.2)
    shift = core.meas.p_ned[:2] - core.observer_belief_view[:2]
    assert np.all(np.isfinite(core.controller.telemetry()["u"]))  # type: ignore[index]
    for k in range(11, 50):
        _tick(core, sp, k, np.full(3, np.nan), np.full(3, np.nan), 0, tilt)
        assert np.allclose(core.meas.p_ned[:2] - core.observer_belief_view[:2], shift,
                           atol=1e-12)
    assert abs(core.observer_belief_view[1]) > 1e-4  # (the observer did move)


def test_closed_loop_never_given_an_estimate_feeds_back_the_observer() -> None:
    core, sp = _core("closed")
    _tick(core, sp, 0, np.zeros(3), np.zeros(3), 0)
    assert core.xy_source == XY_SRC_OBSERVER
    assert np.array_equal(core.meas.p_ned[:2], core.observer_belief_view[:2])


@pytest.mark.parametrize("field,value", [("xy_kp", math.nan), ("xy_kp", -1.0), ("xy_kv", 0.0),
                                         ("xy_kv", math.inf), ("xy_tilt_max", 0.0),
                                         ("xy_tilt_max", math.nan), ("xy_loop", "half")])
def test_the_gains_are_validated(field: str, value: object) -> None:
    with pytest.raises(ValueError):
        EulerFLGains(**{field: value})  # type: ignore[arg-type]


def test_loop_parameters_refused_when_bad_and_the_mode_only_while_landed() -> None:
    params = ParamStore(autopilot_specs(PAPER, False))
    for name, value in (("EFL_XY_KP", -1.0), ("EFL_XY_KV", 0.0), ("EFL_XY_TILT", 2.0)):
        out = check_param_set(params, PAPER, name, value, REAL32)
        res = out if out is not None else params.handle_param_set(name, value, REAL32)
        assert not res.accepted, name
    assert not params.handle_param_set("EFL_XY_KP", math.nan, REAL32).accepted
    one = wire_float(1, INT32)
    refused = check_param_set(params, PAPER, "EFL_XY_LOOP", one, INT32, landed=False)
    assert refused is not None and not refused.accepted and "landed" in refused.error
    assert params.get("EFL_XY_LOOP") == 0
    assert check_param_set(params, PAPER, "EFL_XY_LOOP", one, INT32, landed=True) is None


def test_the_parameter_retunes_the_controller_on_the_ground() -> None:
    core = AutopilotCore(AutopilotConfig(PAPER, estimator="truth"))
    assert core.params.get("EFL_XY_LOOP") == 0
    assert core.handle_param_set("EFL_XY_LOOP", wire_float(1, INT32), INT32).accepted
    core._retune()  # (what the next control tick does with a pending retune)
    assert core.flight.xy_closed()


def test_truth_estimator_fills_the_navigation_fields() -> None:
    core = AutopilotCore(AutopilotConfig(PAPER, estimator="truth", xy_loop="closed"))
    assert core.params.get("EFL_XY_LOOP") == 1 and core.flight.xy_closed()
    sim = MavCodec(1, 25)
    data = (sim.hil_state_quaternion(2000, [1.0, 0, 0, 0], [0.0] * 3, [1.5, -2.0, -1.0],
                                     [0.3, 0.4, 0.0], [0.0, 0.0, -9.81])
            + sim.hil_sensor(2000, [0.0, 0.0, -9.81], [0.0] * 3, [0.21, 0.016, 0.43], 95000.0,
                             488.0, 15.0, 0x1FFF))
    core.rx[:len(data)] = np.frombuffer(data, np.uint8)
    core.lockstep_frame(core.rx, len(data))
    tr = core.truth
    assert tr is not None and core.nav_valid == 1
    assert np.array_equal(core.nav_p_ned, tr.p_ned_m)
    assert np.array_equal(core.nav_v_ned, tr.v_ned_m_s)
    assert np.allclose(core.nav_p_ned, [1.5, -2.0, -1.0], atol=0.02)


def test_selection_per_flight_and_defaults() -> None:
    p = build_parser()
    rep = spec_from_args(p.parse_args(["reproduce", "--out", "x"]), 500.0, False, default_xy="open")
    assert rep.xy_loop == "open"
    demo = spec_from_args(p.parse_args(["demo", "--out", "x", "--xy-loop", "closed"]), 250.0)
    assert demo.xy_loop == "closed"
    onboard = spec_from_args(p.parse_args(["demo", "--out", "x", "--estimator", "onboard"]), 250.0)
    assert onboard.xy_loop == default_xy_loop("onboard")
    assert AutopilotConfig(PAPER, estimator="onboard").xy_loop_mode == default_xy_loop("onboard")
    assert ap_loop.main(["--xy-loop", "sideways"]) == 2


def test_the_mode_is_refused_in_flight_and_nothing_changes() -> None:
    """EFL_XY_LOOP over PARAM_SET while armed and not landed: refused, the reply carries the
    current value, the controller keeps its mode (the switch waits for the ground)."""
    from autopilot.state_machine import Event, State

    core = AutopilotCore(AutopilotConfig(PAPER, estimator="truth"))
    core.params.set("COM_OF_LOSS_T", 60.0)
    sim = MavCodec(1, 25)

    def frame(k: int) -> None:
        data = (sim.hil_state_quaternion(k * 2000, [1.0, 0, 0, 0], [0.0] * 3, [0.0, 0.0, -1.0],
                                         [0.0] * 3, [0.0, 0.0, -9.81])
                + sim.hil_sensor(k * 2000, [0.0, 0.0, -9.81], [0.0] * 3, [0.21, 0.016, 0.43],
                                 95000.0, 488.0, 15.0, 0x1FFF))
        core.rx[:len(data)] = np.frombuffer(data, np.uint8)
        core.lockstep_frame(core.rx, len(data))

    for k in range(5):
        frame(k)
    core.queue.submit_local_ned(core.t_us, 0, 1, 0, (0.0, 0.0, -3.0), (0, 0, 0), 0, 0)
    for ev in (Event.ARM, Event.SET_MODE_OFFBOARD):
        core.apply_actions(core.supervisor.handle(ev, core.t_s, core.facts()).actions)
    for k in range(5, 10):
        frame(k)
    assert core.state is State.FLYING and not core.facts().landed
    out = core.handle_param_set("EFL_XY_LOOP", wire_float(1, INT32), INT32)
    assert not out.accepted and out.reply is not None and out.reply.value == 0
    assert core.params.get("EFL_XY_LOOP") == 0 and not core.flight.xy_closed()

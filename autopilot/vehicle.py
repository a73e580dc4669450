"""The autopilot's core per simulator frame: estimator, supervisor, setpoint, controller. Pure.

``AutopilotCore`` is what ``autopilot.loop`` drives. Time is the simulator's ``time_usec``
(PROTOCOL.md 6); nothing here reads a clock or touches a socket. Per frame:

1. ``on_truth(HilStateQuaternion)`` stores the truth (used by ``--estimator truth``).
2. ``on_sensor(HilSensor) -> (rotor_cmd (4,), armed)``: the estimator runs on every frame
   (``onboard``: ``autopilot.estimator.StateEstimator`` on the IMU, mag and baro; ``truth``: the
   stored truth), the supervisor is polled with the facts, its actions are applied, and on the
   first frame at or after each control deadline ``FlightCore.step`` runs with the setpoint of
   the current state; between deadlines the previous commands are returned.

Setpoint per state: OFFBOARD (``FLYING``) -> the offboard queue's active setpoint at ``t``
(first-order hold); HOLD / OFFBOARD_LOST -> the position and yaw frozen on entry; TAKEOFF ->
``(x0, y0, home_z - MIS_TAKEOFF_ALT)``; LANDING -> x, y, yaw frozen, z ramping down at
``LAND_SPEED_M_S`` to ``LAND_BELOW_GROUND_M`` below home (so the thrust falls once the vehicle
rests); FAILSAFE -> ``SAFE_OUTPUT`` (level attitude, ``SAFE_THRUST_FRAC`` of hover thrust, no
feedback); DISARMED -> motors off (commands 0); ARMED_IDLE -> ``IDLE_CMD`` on every rotor.

Entering OFFBOARD (``Do.TRACK_SETPOINTS``), TAKEOFF and arming reset the controller at rest at
the current estimate (``FlightCore.reset``), as ``gcs.lab.reproduce`` does at t = 0. OFFBOARD
entered on the ground idles the rotors until a setpoint asks to climb (``TAKEOFF_TRIGGER_M``)
and resets the controller at that tick: a trajectory stamped from t0 flies like the in-process
run from t = 0, however long the vehicle waited on the ground before t0.

Landed detection (PX4-like): within ``LANDED_Z_TOL_M`` of home, ``|vz| < LANDED_VZ_M_S`` and
``u1 < LANDED_THRUST_FRAC`` hover thrust, for ``LANDED_TIME_S``. In FAILSAFE (estimate not
trusted) the accelerometer decides: specific force within ``LANDED_ACCEL_TOL`` of g and rates
below ``LANDED_GYRO_RAD_S`` for ``LANDED_TIME_S`` (a resting vehicle reads g, a descending one
reads its thrust/mass).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from autopilot import frame_path as fp
from autopilot.control import make_controller
from autopilot.control.base import Setpoint
from autopilot.control.euler_fl import EulerFLController, EulerFLGains
from autopilot.core import FlightCore
from autopilot.estimator import (
    REJECT_BARO,
    REJECT_IMU,
    REJECT_MAG,
    STATUS_HEALTHY,
    STATUS_INITIALIZED,
    StateEstimator,
)
from autopilot.frame_path import truth_attitude
from autopilot.observer import XYObserver
from autopilot.offboard import SetpointQueue
from autopilot.params import (
    ParamError,
    ParamSpec,
    ParamStore,
    SetOutcome,
    default_specs,
)
from autopilot.state_machine import (
    Action,
    Do,
    Facts,
    Outcome,
    State,
    StatusText,
    Supervisor,
    Timeouts,
)
from protocols.kinematics import N_from_ypr, ypr_from_quat_wxyz
from protocols.mavlink import (
    HIL_SENSOR_UPDATED_MAG,
    HIL_SENSOR_UPDATED_PRESSURE_ALT,
    HilSensor,
    HilStateQuaternion,
)
from protocols.param_wire import ParamValueT, decode_param_id, value_from_wire
from protocols.types import F64Array
from protocols.vehicle import GRAVITY_M_S2, VehicleConfigError, VehicleParams

ESTIMATORS = ("truth", "onboard")
IDLE_CMD = 0.1
"""Normalized rotor command while armed on the ground (motors spinning, far below lift-off)."""
TAKEOFF_TRIGGER_M = 0.2
TAKEOFF_TRIGGER_VZ_M_S = 0.3
"""Offboard entered on the ground: the rotors idle (the controller does not run, so nothing
integrates against the ground) until a setpoint asks to climb more than ``TAKEOFF_TRIGGER_M``
above home or faster than ``TAKEOFF_TRIGGER_VZ_M_S``; the controller starts at rest at that tick
(PX4's offboard takeoff handling works the same way)."""
SAFE_THRUST_FRAC = 0.92
"""FAILSAFE thrust as a fraction of the model's hover thrust: ~0.8 m/s^2 net downwards."""
LAND_SPEED_M_S = 0.5
LAND_BELOW_GROUND_M = 1.0
LANDED_Z_TOL_M = 0.1
LANDED_VZ_M_S = 0.1
LANDED_THRUST_FRAC = 0.7
LANDED_TIME_S = 1.0
LANDED_ACCEL_TOL = 0.3  # m/s^2
LANDED_GYRO_RAD_S = 0.05
TAKEOFF_TOL_M = 0.1
TAKEOFF_VZ_M_S = 0.2
SATURATION_CLEAR_S = 1.0
"""A saturation episode ends after this long without saturation (one STATUSTEXT per episode)."""
RESTART_BACKSTEP_US = 1_000_000
"""A frame this much older than the last one means the simulator restarted its clock."""

_SEV_WARNING = 4
_SEV_INFO = 6

_GAMMA_PARAMS = ("EFL_GAMMA_P", "EFL_GAMMA_Q", "EFL_GAMMA_R")
_MAG_OR_BARO = HIL_SENSOR_UPDATED_MAG | HIL_SENSOR_UPDATED_PRESSURE_ALT


_MDL_PARAMS = ("MDL_MASS", "MDL_IXX", "MDL_IYY", "MDL_IZZ", "MDL_ARM")


@dataclass(frozen=True)
class AutopilotConfig:
    """What the command line sets. ``vehicle`` is the preset; the controller's model is
    ``vehicle.scaled(model_scale)``."""

    vehicle: VehicleParams
    model_scale: float = 1.0
    controller: str = "euler-fl"
    adaptive: bool = False
    rate_hz: float = 250.0
    estimator: str = "onboard"
    sys_id: int = 1

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 10_000.0):
            raise ValueError(f"control rate must be in [1, 10000] Hz, got {self.rate_hz!r}")


def autopilot_specs(model: VehicleParams, adaptive: bool,
                    sys_id: int = 1) -> tuple[ParamSpec, ...]:
    """``params.default_specs`` with the defaults the controller really uses: EFL_GAMMA_* from
    ``EulerFLGains.gamma_for(model)``, EFL_MOM_BOUND from the gains, EFL_ADAPTIVE from the
    configuration."""
    gains = EulerFLGains(adaptive=adaptive)
    gamma = gains.gamma_for(model)
    out = []
    for s in default_specs(model, sys_id):
        if s.name in _GAMMA_PARAMS:
            g = float(gamma[_GAMMA_PARAMS.index(s.name)])
            s = replace(s, default=g, min=min(s.min, g), max=max(s.max, g))
        elif s.name == "EFL_MOM_BOUND":
            s = replace(s, default=gains.moment_bound_nm)
        elif s.name == "EFL_ADAPTIVE":
            s = replace(s, default=1 if adaptive else 0)
        out.append(s)
    return tuple(out)


class AutopilotCore:
    """Estimator + supervisor + offboard queue + flight core, driven by simulator frames."""

    def __init__(self, config: AutopilotConfig) -> None:
        self.config = config
        self.plant_preset = config.vehicle
        model = config.vehicle.scaled(config.model_scale)
        self.params = ParamStore(autopilot_specs(model, config.adaptive, config.sys_id))
        self.params.on_change(self._on_param_change)
        self.model = model
        controller = make_controller(config.controller, model, adaptive=config.adaptive)
        self.flight = FlightCore(controller, model)
        self.supervisor = Supervisor(Timeouts(float(self.params.get("COM_OBL_HOLD_T"))))
        self.queue = SetpointQueue()
        self.estimator = StateEstimator() if config.estimator == "onboard" else None
        self.status_texts: list[StatusText] = []
        self.period_us = max(1, round(1e6 / config.rate_hz))
        # steady_frame's two buffers (autopilot.frame_path layouts); the setpoint of the tick,
        # the truth attitude, rotor_cmd and u live in fb, so the kernel writes them in place
        self._fp_ck = np.zeros(fp.CK_N, np.int64)
        fb = self._fp_fb = np.zeros(fp.FB_N)
        fb[fp.FB_Z_TOL] = LANDED_Z_TOL_M
        fb[fp.FB_VZ_TOL] = LANDED_VZ_M_S
        self._fp_act: object = None  # the active setpoint copied into fb
        self._fp_nxt: object = None  # the next queued one copied into fb
        self._fp_none = np.zeros(1)
        self._sp = Setpoint(p_ned=fb[fp.FB_SP_P:fp.FB_SP_P + 3],
                            v_ned=fb[fp.FB_SP_V:fp.FB_SP_V + 3])
        self._retune_pending = False
        self.restarts = 0
        self._read_params()
        self._reset_clock()
        self.truth: HilStateQuaternion | None = None
        self.sensor: HilSensor | None = None
        self.rotor_cmd = fb[fp.FB_ROTOR_CMD:fp.FB_ROTOR_CMD + 4]
        self.u = fb[fp.FB_U:fp.FB_U + 4]
        self.saturated = False
        self.saturated_episode = False
        self._sat_clear_us = 0
        self.sensor_lost = False
        self.home_z = 0.0
        self._hold_p = np.zeros(3)
        self._hold_yaw = 0.0
        self._land_z0 = 0.0
        self._land_t0 = 0.0
        self._att_mode = False
        self._stale_controller = False
        self._ground_idle = False  # offboard on the ground, waiting for a climb setpoint
        self._landed_since: float | None = None
        self._facts = Facts(sensors_fresh=False)
        # Supervisor polling: pending_events is a pure function of (state, facts) and, in
        # OFFBOARD_LOST only, of the time; a poll that found nothing is not repeated until one
        # of them changes (the facts object is replaced whenever a fact changes).
        self._polled: tuple[State, Facts] | None = None
        # Estimator outputs: live read-only views of its state once it is initialised (the
        # attributes hold the last values, as copies, before that and after a restart).
        self._est_views_live = False
        self._truth_ypr = fb[fp.FB_TRUTH_YPR:fp.FB_TRUTH_YPR + 3]
        self._truth_ypr_rate = fb[fp.FB_TRUTH_YPR_RATE:fp.FB_TRUTH_YPR_RATE + 3]
        mix = self.flight.mixer.mix(np.array([SAFE_THRUST_FRAC * model.hover_thrust_n, 0, 0, 0]))
        self._safe_cmd = mix.rotor_cmd.copy()
        self.ctrl_ticks = 0

    # --- parameters -------------------------------------------------------------------------
    def _read_params(self) -> None:
        g = self.params.get
        self.sens_to_s = float(g("COM_SENS_TO"))
        self.of_loss_us = round(float(g("COM_OF_LOSS_T")) * 1e6)
        self.supervisor.timeouts.offboard_hold_s = float(g("COM_OBL_HOLD_T"))
        self.takeoff_alt_m = float(g("MIS_TAKEOFF_ALT"))

    def _on_param_change(self, name: str, value: ParamValueT) -> None:
        if name.startswith(("EFL_", "MDL_")):
            self._retune_pending = True
        self._read_params()

    def _gains_and_model(self, override: dict[str, ParamValueT] | None = None
                         ) -> tuple[EulerFLGains, VehicleParams]:
        """Gains and model from the parameters (with ``override``); raises ValueError."""
        v = dict(self.params.values)
        if override:
            v.update(override)
        gains = EulerFLGains(
            lambda_v=float(v["EFL_LAMBDA_V"]), lambda_p=float(v["EFL_LAMBDA_P"]),
            lam=float(v["EFL_LAM"]), k_v=float(v["EFL_KV"]),
            gamma=(float(v["EFL_GAMMA_P"]), float(v["EFL_GAMMA_Q"]), float(v["EFL_GAMMA_R"])),
            adaptive=bool(v["EFL_ADAPTIVE"]), moment_bound_nm=float(v["EFL_MOM_BOUND"]),
        )
        model = replace(self.model, mass=float(v["MDL_MASS"]),
                        inertia=(float(v["MDL_IXX"]), float(v["MDL_IYY"]), float(v["MDL_IZZ"])),
                        arm_length=float(v["MDL_ARM"]))
        return gains, model

    def handle_param_set(self, param_id: bytes | str, param_value: float | bytes,
                         param_type: int) -> SetOutcome:
        """PARAM_SET with the controller's own validation: a gain or model the controller
        would refuse (zero gain, inertia violating the triangle inequality) is refused here,
        with the current value in the reply, before anything changes."""
        name = decode_param_id(param_id)
        if name.startswith(("EFL_", "MDL_")) and name in self.params.values:
            try:
                cand = value_from_wire(param_value, param_type)
                if math.isfinite(cand):
                    self._gains_and_model({name: cand})
            except (ValueError, VehicleConfigError, ParamError) as e:
                return SetOutcome(False, self.params.value_message(name), str(e))
        return self.params.handle_param_set(param_id, param_value, param_type)

    def _retune(self) -> None:
        self._retune_pending = False
        try:
            gains, model = self._gains_and_model()
        except (ValueError, VehicleConfigError) as e:  # loaded from a file, say
            self._text(f"Param rejected by controller: {e}"[:50], _SEV_WARNING)
            return
        ctrl = self.flight.controller
        if isinstance(ctrl, EulerFLController):
            ctrl.retune(model, gains)
        if model.mass != self.model.mass:
            old = self.flight.observer
            obs = XYObserver(model)
            obs.reset(old.p_ned_xy, old.v_ned_xy)
            self.flight.observer = obs
        self.model = model
        self.flight.model = model

    # --- clock ------------------------------------------------------------------------------
    def _reset_clock(self) -> None:
        self.t_us = -1  # last consumed frame
        self.t_s = 0.0
        self._next_ctrl_us = 0
        self._last_ctrl_us = -1
        self._last_truth_us = -1

    def classify(self, time_usec: int) -> int:
        """0 new frame, 1 duplicate of the last consumed, 2 older (ignore), 3 clock restarted."""
        last = self.t_us
        if time_usec > last:
            return 0
        if time_usec == last:
            return 1
        if self.sensor_lost or time_usec + RESTART_BACKSTEP_US < last:
            return 3
        return 2

    def restart(self) -> None:
        """The simulator restarted (its clock went back): forget the clock, the estimate and
        the setpoints; keep parameters and the supervisor's state (it recovers via the table)."""
        self.restarts += 1
        self._reset_clock()
        if self.estimator is not None:
            if self._est_views_live:  # keep the last values, as before the views
                self.q_wxyz = self.q_wxyz.copy()
                self.ypr = self.ypr.copy()
                self.ypr_rate = self.ypr_rate.copy()
                self.omega_frd = self.omega_frd.copy()
                self._est_views_live = False
            self.estimator.reset()
        self._polled = None
        self.queue.clear()
        self.truth = None
        self.flight.observer.reset((0.0, 0.0), (0.0, 0.0))
        self.supervisor.entered_s = 0.0
        self._landed_since = None
        self._text("Simulator restarted: clock reset", _SEV_WARNING)

    # --- estimate ---------------------------------------------------------------------------
    def on_truth(self, msg: HilStateQuaternion) -> None:
        self.truth = msg
        self._last_truth_us = msg.time_usec

    def _estimate(self, msg: HilSensor, dt_s: float) -> bool:
        """Run the estimator on one frame; True when the estimate is usable (fresh)."""
        est = self.estimator
        if est is not None:
            fu = msg.fields_updated
            if fu & _MAG_OR_BARO:
                st = est.step(self.t_s, dt_s, msg.gyro_frd_rad_s, msg.accel_frd_m_s2,
                              msg.mag_frd_gauss if fu & HIL_SENSOR_UPDATED_MAG else None,
                              msg.pressure_alt_m if fu & HIL_SENSOR_UPDATED_PRESSURE_ALT
                              else None)
            else:
                st = est.step(self.t_s, dt_s, msg.gyro_frd_rad_s, msg.accel_frd_m_s2, None,
                              None)
            if not st & STATUS_INITIALIZED:
                return False
            if not self._est_views_live:
                self.q_wxyz, self.ypr, self.ypr_rate, self.omega_frd = est.views()
                self._est_views_live = True
            self.z, self.vz = est.z_vz()
            return bool(st & STATUS_HEALTHY)
        tr = self.truth
        if tr is None:
            return False
        self.q_wxyz = tr.q_wxyz
        self.omega_frd = w = tr.omega_frd_rad_s
        ypr = self._truth_ypr
        if w.dtype == np.float64 and tr.q_wxyz.dtype == np.float64:
            truth_attitude(tr.q_wxyz, w, ypr, self._truth_ypr_rate)
            self.ypr = ypr
            self.ypr_rate = self._truth_ypr_rate
        else:  # not from parse_si (a test's own arrays): the same numbers, the slow way
            self.ypr = ypr = ypr_from_quat_wxyz(np.asarray(tr.q_wxyz, np.float64))
            self.ypr_rate = N_from_ypr(ypr) @ np.asarray(w, np.float64)
        self.z = float(tr.p_ned_m[2])
        self.vz = float(tr.v_ned_m_s[2])
        return 0 <= self.t_us - self._last_truth_us <= self.sens_to_s * 1e6

    q_wxyz: F64Array = np.array([1.0, 0.0, 0.0, 0.0])
    ypr: F64Array = np.zeros(3)
    ypr_rate: F64Array = np.zeros(3)
    omega_frd: F64Array = np.zeros(3)
    z: float = 0.0
    vz: float = 0.0

    @property
    def time_boot_ms(self) -> int:
        return max(0, self.t_us) // 1000

    @property
    def armed(self) -> bool:
        return self.supervisor.armed

    @property
    def state(self) -> State:
        return self.supervisor.state

    def belief_p_ned(self) -> F64Array:
        """Position belief: observer x, y and the estimated z (m, NED)."""
        p = np.empty(3)
        p[0:2] = self.flight.observer.p_ned_xy
        p[2] = self.z
        return p

    # --- facts and actions --------------------------------------------------------------------
    def _landed(self, fresh: bool) -> bool:
        st = self.supervisor.state
        if st is State.DISARMED or st is State.ARMED_IDLE:
            self._landed_since = None
            return True
        if st is State.FAILSAFE or not fresh:
            s = self.sensor
            ok = False
            if s is not None:
                f = s.accel_frd_m_s2
                g = s.gyro_frd_rad_s
                fn = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
                gn = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
                ok = abs(fn - GRAVITY_M_S2) < LANDED_ACCEL_TOL and gn < LANDED_GYRO_RAD_S
        else:
            ok = (abs(self.z - self.home_z) < LANDED_Z_TOL_M and abs(self.vz) < LANDED_VZ_M_S
                  and self.u[0] < LANDED_THRUST_FRAC * self.model.hover_thrust_n)
        if not ok:
            self._landed_since = None
            return False
        if self._landed_since is None:
            self._landed_since = self.t_s
        return self.t_s - self._landed_since >= LANDED_TIME_S

    def facts(self) -> Facts:
        """The facts at the current time (what commands are dispatched with), refreshed:
        a setpoint received since the last frame counts."""
        if self.queue.fresh(self.t_us, self.of_loss_us) != self._facts.setpoints_fresh:
            f = self._facts
            self._facts = Facts(f.sensors_fresh, not f.setpoints_fresh, f.landed,
                                f.takeoff_altitude_reached)
        return self._facts

    def _update_facts(self, fresh: bool) -> Facts:
        st = self.supervisor.state
        reached = False
        if st is State.TAKEOFF:
            reached = (abs(self.z - (self.home_z - self.takeoff_alt_m)) < TAKEOFF_TOL_M
                       and abs(self.vz) < TAKEOFF_VZ_M_S)
        f = self._facts
        sp_fresh = self.queue.fresh(self.t_us, self.of_loss_us)
        landed = self._landed(fresh)
        if (f.sensors_fresh != fresh or f.setpoints_fresh != sp_fresh or f.landed != landed
                or f.takeoff_altitude_reached != reached):
            f = Facts(fresh, sp_fresh, landed, reached)
            self._facts = f
        return f

    def _text(self, text: str, severity: int = _SEV_INFO) -> None:
        self.status_texts.append(StatusText(text[:50], severity))

    def _reset_controller(self) -> None:
        p = self.belief_p_ned()
        if self.config.estimator == "truth" and self.truth is not None:
            p[0:2] = self.truth.p_ned_m[0:2]
        self.flight.reset(self.t_s, self.ypr, p)
        self._att_mode = False
        self._stale_controller = False

    def apply_outcomes(self, outcomes: list[Outcome]) -> None:
        for out in outcomes:
            self.apply_actions(out.actions)

    def apply_actions(self, actions: tuple[Action, ...] | list[Action]) -> None:
        """Apply the supervisor's (or a command's) actions; queue its STATUSTEXTs."""
        for a in actions:
            if isinstance(a, StatusText):
                self.status_texts.append(a)
            elif a is Do.MOTORS_ARM:
                self.home_z = self.z
                self._reset_controller()
            elif a is Do.MOTORS_OFF:
                self.rotor_cmd[:] = 0.0
                self.u[:] = 0.0
            elif a is Do.HOLD_POSITION:
                self._hold_p = self.belief_p_ned()
                self._hold_yaw = float(self.ypr[0])
                if self._att_mode:
                    self._reset_controller()
            elif a is Do.START_TAKEOFF:
                self._reset_controller()
                self._hold_p = self.belief_p_ned()
                self._hold_p[2] = self.home_z - self.takeoff_alt_m
                self._hold_yaw = float(self.ypr[0])
            elif a is Do.START_LANDING:
                if self._att_mode or self._stale_controller:
                    self._reset_controller()
                self._hold_p = self.belief_p_ned()
                self._hold_yaw = float(self.ypr[0])
                self._land_z0 = self.z
                self._land_t0 = self.t_s
                self._landed_since = None
            elif a is Do.TRACK_SETPOINTS:
                self._reset_controller()
                self._ground_idle = self._facts.landed
                self.queue.set_base(self.belief_p_ned(), float(self.ypr[0]))
            elif a is Do.SAFE_OUTPUT:  # the state (FAILSAFE) selects the output
                self._stale_controller = True

    # --- per frame ----------------------------------------------------------------------------
    def on_sensor(self, msg: HilSensor, control: bool = True) -> tuple[F64Array, bool]:
        """Consume one HIL_SENSOR (a new frame: ``classify`` gave 0, or 3 after ``restart``).
        Returns the rotor commands for this frame and whether the motors are armed."""
        t_us = msg.time_usec
        dt_us = t_us - self.t_us if self.t_us >= 0 else self.period_us
        self.t_us = t_us
        self.t_s = t_us * 1e-6
        self.sensor = msg
        fresh = self._estimate(msg, dt_us * 1e-6)
        return self._after_estimate(fresh, control)

    def _after_estimate(self, fresh: bool, control: bool) -> tuple[F64Array, bool]:
        """``on_sensor`` after the estimator: facts, supervisor, control."""
        t_us = self.t_us
        t_s = self.t_s
        if self.sensor_lost:
            self.sensor_lost = False
        sup = self.supervisor
        facts = self._update_facts(fresh)
        st = sup.state
        if (st is State.OFFBOARD_LOST or self._polled is None or self._polled[0] is not st
                or self._polled[1] is not facts):
            outcomes = sup.poll(t_s, facts)
            if outcomes:
                self.apply_outcomes(outcomes)
                self._polled = None  # actions may change facts (landed, home): poll again
            else:
                self._polled = (st, facts)
        if control and t_us >= self._next_ctrl_us:
            self.control_tick()
        return self.rotor_cmd, sup.armed

    # --- the steady-flight frame (autopilot.frame_path) --------------------------------------
    def steady_ready(self) -> bool:
        """The next frame may go through ``frame_path.steady_frame_kernel``: flying offboard
        on a position setpoint, the supervisor quiescent for the current facts, no retune."""
        if self.supervisor.state is not State.FLYING:
            return False
        f = self._facts
        p = self._polled
        if (p is None or p[0] is not State.FLYING or p[1] is not f or not f.sensors_fresh
                or not f.setpoints_fresh or f.landed or f.takeoff_altitude_reached):
            return False
        if (self._retune_pending or self._att_mode or self._ground_idle or self.sensor_lost
                or self.t_us < 0
                or self._last_ctrl_us < 0 or self.flight.steady_controller() is None):
            return False
        a = self.queue.active
        if a is None or a.attitude_ypr is not None or self.queue.last_time_us is None:
            return False
        return self.estimator is None or self._est_views_live

    def steady_frame(self, rx: Any, n: int, rx_f: F64Array, home: F64Array, f32: Any,
                     tx: Any, seq: int, sysid: int, compid: int, mode: int,
                     flags_word: int) -> int:
        """Run ``steady_frame_kernel`` on the datagram ``rx[:n]`` (call when ``steady_ready``);
        its code, the frame's values in ``steady_ck`` / ``steady_fb``. Then: ``NOT_DECODED`` ->
        nothing happened; ``DECODED`` -> go on with ``on_truth`` / ``on_sensor``; otherwise ->
        ``steady_commit``; ``FLOWN`` with ``ck[CK_N_TX] > 0``: the reply is ``tx[:n_tx]``."""
        code: int = fp.steady_frame_kernel(
            rx, n, *self.steady_args(rx_f, home, f32, tx, seq, sysid, compid, mode, flags_word))
        return code

    def steady_args(self, rx_f: F64Array, home: F64Array, f32: Any, tx: Any, seq: int,
                    sysid: int, compid: int, mode: int, flags_word: int) -> tuple[Any, ...]:
        """``steady_frame_kernel``'s arguments after ``rx, n``, its buffers loaded with the
        core's state now (call when ``steady_ready``; valid until the core changes: a loop may
        prepare them before the datagram arrives and run the kernel on it at once)."""
        q = self.queue
        a = q.active
        assert a is not None and q.last_time_us is not None
        ctrl = self.flight.steady_controller()
        assert ctrl is not None
        foh, foh_dt, par, st, tel, u = ctrl.kernel_arrays()
        ck = self._fp_ck
        ck[fp.CK_LAST_T] = self.t_us
        ck[fp.CK_NEXT_CTRL] = self._next_ctrl_us
        ck[fp.CK_LAST_CTRL] = self._last_ctrl_us
        ck[fp.CK_NEXT_STAMP] = q.next_stamp_us()
        ck[fp.CK_LAST_SP] = q.last_time_us
        ck[fp.CK_OF_LOSS] = self.of_loss_us
        ck[fp.CK_ACTIVE_T] = a.t_us
        ck[fp.CK_SEQ] = seq
        ck[fp.CK_SYSID] = sysid
        ck[fp.CK_COMPID] = compid
        ck[fp.CK_MODE] = mode
        ck[fp.CK_FLAGS] = flags_word
        fb = self._fp_fb
        fb[fp.FB_HOME_Z] = self.home_z
        fb[fp.FB_U1_LANDED] = LANDED_THRUST_FRAC * self.model.hover_thrust_n
        fb[fp.FB_FOH_DT] = foh_dt
        fb[fp.FB_SENS_TO_US] = self.sens_to_s * 1e6
        obs = self.flight.observer
        fb[fp.FB_INV_MASS] = obs.inv_mass
        if a is not self._fp_act:  # (an active setpoint does not change: copied once)
            fb[fp.FB_ACT_P:fp.FB_ACT_P + 3] = a.p_ned
            fb[fp.FB_ACT_V:fp.FB_ACT_V + 3] = a.v_ned
            fb[fp.FB_ACT_YAW] = a.yaw
            fb[fp.FB_ACT_YAW_RATE] = a.yaw_rate
            self._fp_act = a
        nxt, stamp2 = q.peek()
        ck[fp.CK_NXT_OK] = nxt is not None
        if nxt is not None:
            ck[fp.CK_NEXT2_STAMP] = stamp2
            if nxt is not self._fp_nxt:  # (nor does a queued one, until it is replaced)
                fb[fp.FB_NXT_P:fp.FB_NXT_P + 3] = nxt.p_ned
                fb[fp.FB_NXT_V:fp.FB_NXT_V + 3] = nxt.v_ned
                fb[fp.FB_NXT_YAW] = nxt.yaw
                fb[fp.FB_NXT_YAW_RATE] = nxt.yaw_rate
                self._fp_nxt = nxt
        est = self.estimator
        S, prm = (est.kernel_arrays() if est is not None else (self._fp_none, self._fp_none))
        return (rx_f, home, f32, tx, est is not None, S, prm, ck, fb, self.flight.meas_buffer,
                foh, par, st, tel, u, self.flight.mixer.workspace, obs.state_view)

    @property
    def steady_ck(self) -> Any:
        """The int64 buffer of ``steady_frame`` (``frame_path.CK_*``)."""
        return self._fp_ck

    @property
    def steady_fb(self) -> F64Array:
        """The float64 buffer of ``steady_frame`` (``frame_path.FB_*``)."""
        return self._fp_fb

    def activate_due(self, t_us: int) -> bool:
        """Before a steady frame at ``t_us``: activate the queued setpoints stamped at or
        before it, as ``control_tick`` would at this frame (the supervisor's facts do not
        depend on which setpoint is active, so doing it first changes nothing); True when one
        was."""
        q = self.queue
        if t_us < q.next_stamp_us():
            return False
        q.advance(t_us)
        return True

    def steady_burst(self, next_ctrl_us: int, frames: int, t_us: int = -1,
                     chained: int = 0) -> None:
        """Before ``steady_commit`` of the last of several steady frames that a loop flew in a
        row without committing each one (``sim_io.fly_burst``): the control deadline that
        frame started from, and the ``frames`` control ticks before it; with ``chained``
        queued setpoints activated in the kernel, the queue activates what is due at that
        frame's ``t_us`` (the same ones: the kernel takes only plain activations, one per
        frame). (Everything else ``steady_commit`` records is the latest frame's, the same
        whether the frames before it were committed or not; a loop flies frames in a row only
        while that holds.)"""
        self._next_ctrl_us = next_ctrl_us
        self.ctrl_ticks += frames
        if chained:
            self.queue.advance(t_us)
        self._fp_nxt = None  # (the kernel loaded the chain's into fb: copy the queue's again)

    def steady_commit(self, code: int, truth: HilStateQuaternion,
                      sensor: HilSensor) -> tuple[F64Array, bool]:
        """The core's side of a ``steady_frame`` that returned ``ESTIMATED`` or ``FLOWN``
        (``truth`` and ``sensor`` hold the decoded frame): what ``on_truth`` and ``on_sensor``
        would have recorded, and for ``ESTIMATED`` the rest of ``on_sensor``."""
        ck = self._fp_ck
        fb = self._fp_fb
        t_truth = int(ck[fp.CK_T_TRUTH])
        t_us = int(ck[fp.CK_T_US])
        self.truth = truth
        self._last_truth_us = t_truth
        self.t_us = t_us
        self.t_s = t_s = t_us * 1e-6
        self.sensor = sensor
        est = self.estimator
        if est is not None:
            est_st = int(ck[fp.CK_EST_ST])
            if est_st & (REJECT_IMU | REJECT_MAG | REJECT_BARO):
                est.rejected_count += bin(est_st & 7).count("1")
            fresh = bool(est_st & STATUS_INITIALIZED) and bool(est_st & STATUS_HEALTHY)
            if est_st & STATUS_INITIALIZED:
                self.z = float(fb[fp.FB_Z])
                self.vz = float(fb[fp.FB_VZ])
        else:
            self.q_wxyz = truth.q_wxyz
            self.omega_frd = truth.omega_frd_rad_s
            self.ypr = self._truth_ypr
            self.ypr_rate = self._truth_ypr_rate
            self.z = float(fb[fp.FB_Z])
            self.vz = float(fb[fp.FB_VZ])
            fresh = 0 <= t_us - t_truth <= self.sens_to_s * 1e6
        if code != fp.FLOWN:
            return self._after_estimate(fresh, True)
        # the facts did not change (the kernel checked), so the supervisor is not polled;
        # control_tick's bookkeeping for the tick the kernel ran:
        if ck[fp.CK_ACTIVATED]:  # the kernel flew the next queued setpoint: activate it
            q = self.queue
            q.advance(t_us)
            self._fp_act = q.active
        self._landed_since = None
        self._last_ctrl_us = t_us
        nxt = self._next_ctrl_us + self.period_us
        self._next_ctrl_us = nxt if nxt > t_us else t_us + self.period_us
        sp = self._sp
        sp.attitude_ypr = None
        sp.yaw = float(fb[fp.FB_SP_YAW])
        sp.yaw_rate = float(fb[fp.FB_ACT_YAW_RATE])
        fl = self.flight
        ctrl = fl.steady_controller()
        assert ctrl is not None
        ctrl.ticked(t_s)
        # raises on a non-finite u, as step_inplace does
        mix = fl.mixer.result_for(int(ck[fp.CK_MIX_FLAGS]), ctrl.kernel_arrays()[5])
        fl.last_mix = mix
        self.ctrl_ticks += 1
        self._saturation(mix.saturated, mix.limited, t_us)
        return self.rotor_cmd, True

    def on_sensor_timeout(self) -> None:
        """The loop saw no HIL_SENSOR for COM_SENS_TO of wall time (a dead simulator stops the
        lockstep clock, so only the loop can tell)."""
        if self.sensor_lost:
            return
        self.sensor_lost = True
        self._text("Sensor frames stopped", _SEV_WARNING)
        f = self._facts
        f = Facts(False, f.setpoints_fresh, f.landed, f.takeoff_altitude_reached)
        self._facts = f
        self.apply_outcomes(self.supervisor.poll(self.t_s, f))
        if self.supervisor.state is State.FAILSAFE:
            self.rotor_cmd[:] = self._safe_cmd
            self.u[:] = 0.0
            self.u[0] = SAFE_THRUST_FRAC * self.model.hover_thrust_n

    def control_tick(self) -> None:
        """Run the controller for the newest frame (lockstep: called by ``on_sensor`` at each
        control deadline; real time: called by the loop at each wall deadline)."""
        t_us = self.t_us
        if t_us < 0 or t_us == self._last_ctrl_us:
            return
        dt_us = t_us - self._last_ctrl_us if self._last_ctrl_us >= 0 else self.period_us
        self._last_ctrl_us = t_us
        nxt = self._next_ctrl_us + self.period_us
        self._next_ctrl_us = nxt if nxt > t_us else t_us + self.period_us
        if self._retune_pending:
            self._retune()
        st = self.supervisor.state
        if st is State.DISARMED:
            self.rotor_cmd[:] = 0.0
            self.u[:] = 0.0
            return
        if st is State.ARMED_IDLE:
            self._idle()
            return
        if st is State.FAILSAFE:
            self.rotor_cmd[:] = self._safe_cmd
            self.u[:] = 0.0
            self.u[0] = SAFE_THRUST_FRAC * self.model.hover_thrust_n
            return
        sp = self._sp
        t_s = self.t_s
        sp.attitude_ypr = None
        if st is State.FLYING:
            if self.queue.evaluate(t_us, sp):
                if self._ground_idle:
                    if (sp.p_ned[2] > self.home_z - TAKEOFF_TRIGGER_M
                            and sp.v_ned[2] > -TAKEOFF_TRIGGER_VZ_M_S):
                        self._idle()
                        return
                    self._ground_idle = False  # take off: the controller starts here, at rest
                    self._reset_controller()
                elif self._att_mode:  # back from attitude control: restart the reference here
                    self._reset_controller()
            else:
                a = self.queue.active
                if a is not None and a.attitude_ypr is not None:
                    if self._ground_idle:
                        self._ground_idle = False
                        self._reset_controller()
                    sp.attitude_ypr = a.attitude_ypr
                    sp.thrust_n = a.thrust_frac * 4.0 * self.model.rotor.max_thrust_n
                    self._att_mode = True
                elif self._ground_idle:
                    self._idle()
                    return
                else:
                    self._hold_setpoint(sp, self.queue._base_p, self.queue._base_yaw)
        elif st is State.LANDING:
            self._hold_setpoint(sp, self._hold_p, self._hold_yaw)
            z_end = self.home_z + LAND_BELOW_GROUND_M
            z = min(self._land_z0 + LAND_SPEED_M_S * (t_s - self._land_t0), z_end)
            sp.p_ned[2] = z
            sp.v_ned[2] = LAND_SPEED_M_S if z < z_end else 0.0
        else:  # TAKEOFF, HOLD, OFFBOARD_LOST
            self._hold_setpoint(sp, self._hold_p, self._hold_yaw)
        # step_inplace (when FlightCore has it) skips the allocations; its result is read here.
        step = getattr(self.flight, "step_inplace", self.flight.step)
        mix = step(t_s, dt_us * 1e-6, self.ypr, self.ypr_rate, self.omega_frd, self.z, self.vz,
                   sp)
        self.ctrl_ticks += 1
        self.rotor_cmd[:] = mix.rotor_cmd
        self.u[:] = mix.u_achieved
        self._saturation(mix.saturated, mix.limited, t_us)

    def _idle(self) -> None:
        self.rotor_cmd[:] = IDLE_CMD
        self.u[:] = 0.0

    @staticmethod
    def _hold_setpoint(sp: Setpoint, p: F64Array, yaw: float) -> None:
        sp.p_ned[:] = p
        sp.v_ned[:] = 0.0
        sp.yaw = yaw
        sp.yaw_rate = 0.0

    def _saturation(self, saturated: bool, limited: tuple[str, ...], t_us: int) -> None:
        self.saturated = saturated
        if saturated:
            if not self.saturated_episode:
                self.saturated_episode = True
                self._text(f"Motor saturation: {','.join(limited)} limited", _SEV_WARNING)
            self._sat_clear_us = t_us + round(SATURATION_CLEAR_S * 1e6)
        elif self.saturated_episode and t_us >= self._sat_clear_us:
            self.saturated_episode = False

    def drain_status_texts(self) -> list[StatusText]:
        out = self.status_texts
        self.status_texts = []
        return out

"""The autopilot's core per simulator frame: estimator, supervisor, setpoint, controller. Pure.

``AutopilotCore`` is what ``autopilot.loop`` drives. Time is the simulator's ``time_usec``
(PROTOCOL.md 6); nothing here reads a clock or touches a socket. Every frame runs the compiled
stages of ``autopilot.frame`` (estimate and facts, control deadline, setpoint of the state,
controller, mixer, observer, reply); this class handles what they return as events: a
supervisor poll and its actions, a controller reset, an attitude setpoint or a controller that
is not a kernel, a STATUSTEXT. A frame comes in three ways, all through the same stages:

1. ``lockstep_frame(rx, n)``: a lockstep datagram (HIL_STATE_QUATERNION + HIL_SENSOR) decoded
   in the kernel; the reply (HIL_ACTUATOR_CONTROLS) in ``tx[:n]``.
2. ``on_truth(HilStateQuaternion)`` then ``on_sensor(HilSensor) -> (rotor_cmd (4,), armed)``
   (the general path: any datagram ``parse_si`` reads; a duplicate or restart ``classify``
   finds); ``encode_reply()`` encodes the reply.
3. Real time: ``on_sensor(msg, control=False)`` and ``control_tick()`` at each wall deadline.

Setpoint per state (``autopilot.frame.frame_select``): OFFBOARD (``FLYING``) -> the offboard
queue's active setpoint at ``t`` (first-order hold); HOLD / OFFBOARD_LOST -> the position and
yaw frozen on entry; TAKEOFF -> ``(x0, y0, home_z - MIS_TAKEOFF_ALT)``; MISSION / RTL / a
reposition in HOLD -> a leg from the present position to the target (``autopilot.frame``'s
``_along_leg``; the mission's items, RTL's climb and return: ``_fly_item``, ``_start_rtl``,
advanced on the frame's EV_ARRIVED); LANDING -> x, y, yaw
frozen, z ramping down at ``LAND_SPEED_M_S`` to ``LAND_BELOW_GROUND_M`` below home (so the
thrust falls once the vehicle rests); FAILSAFE -> ``SAFE_OUTPUT`` (level attitude,
``SAFE_THRUST_FRAC`` of hover thrust, no feedback); DISARMED -> motors off (commands 0);
ARMED_IDLE -> ``IDLE_CMD`` on every rotor.

Entering OFFBOARD (``Do.TRACK_SETPOINTS``), TAKEOFF and arming reset the controller at rest at
the current estimate (``FlightCore.reset``), as ``gcs.lab.reproduce`` does at t = 0. OFFBOARD
entered on the ground idles the rotors until a setpoint asks to climb (``TAKEOFF_TRIGGER_M``)
and resets the controller at that tick: a trajectory stamped from t0 flies like the in-process
run from t = 0, however long the vehicle waited on the ground before t0. Landed detection:
``autopilot.frame._landed``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from autopilot import frame as fr
from autopilot.control import make_controller
from autopilot.control.base import Setpoint
from autopilot.control.euler_fl import XY_LOOPS, EulerFLGains, default_xy_loop
from autopilot.core import FlightCore
from autopilot.ekf import Ekf, EkfConfig
from autopilot.estimator import EstimatorConfig, StateEstimator
from autopilot.frame import IDLE_CMD, LANDED_THRUST_FRAC, TAKEOFF_TRIGGER_M
from autopilot.frame_record import FrameRecord
from autopilot.manual import TAKEOFF_STICK_UP, sticks_from_manual_control
from autopilot.mission import (
    DO_CHANGE_SPEED,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_RTL,
    NAV_WAYPOINT,
    MissionProtocol,
    item_target_ned,
)
from autopilot.offboard import SetpointQueue
from autopilot.params import (
    ParamSpec,
    ParamStore,
    SetOutcome,
    default_specs,
)
from autopilot.state_machine import (
    Action,
    Do,
    Event,
    Facts,
    GoTo,
    Outcome,
    SetMissionCurrent,
    State,
    StatusText,
    Supervisor,
    Timeouts,
)
from autopilot.tuning import check_param_set, ekf_config, retune
from protocols.dialect.eulerfl import MISSION_STATE_COMPLETE
from protocols.geomag import home_magnetic_field
from protocols.mavlink import (
    HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
    WIRE_BAD,
    HilSensor,
)
from protocols.param_wire import ParamValueT
from protocols.types import F64Array
from protocols.units import DEFAULT_HOME, Home, geodetic_to_ned
from protocols.vehicle import VehicleConfigError, VehicleParams

__all__ = ["ESTIMATORS", "IDLE_CMD", "TAKEOFF_TRIGGER_M", "AutopilotConfig", "AutopilotCore",
           "autopilot_specs"]

ESTIMATORS = ("truth", "onboard", "ekf")
SAFE_THRUST_FRAC = 0.92
"""FAILSAFE thrust as a fraction of the model's hover thrust: ~0.8 m/s^2 net downwards."""
RX_BYTES = 65535  # the largest datagram ``lockstep_frame`` takes

_SEV_WARNING = 4
_SEV_INFO = 6

_GAMMA_PARAMS = ("EFL_GAMMA_P", "EFL_GAMMA_Q", "EFL_GAMMA_R")
_STATE_CODE = {State.DISARMED: fr.S_DISARMED, State.ARMED_IDLE: fr.S_ARMED_IDLE,
               State.TAKEOFF: fr.S_TAKEOFF, State.FLYING: fr.S_FLYING, State.HOLD: fr.S_HOLD,
               State.OFFBOARD_LOST: fr.S_OFFBOARD_LOST, State.LANDING: fr.S_LANDING,
               State.FAILSAFE: fr.S_FAILSAFE, State.MISSION: fr.S_MISSION,
               State.RTL: fr.S_RTL, State.POSCTL: fr.S_POSCTL}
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
    xy_loop: str | None = None
    """``open`` | ``closed``; None: ``euler_fl.default_xy_loop(estimator)``."""
    home: Home = DEFAULT_HOME
    """The local NED frame's geodetic origin (the simulator's home: ``units.home_from``)."""

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.xy_loop is not None and self.xy_loop not in XY_LOOPS:
            raise ValueError(f"xy_loop must be one of {XY_LOOPS}, got {self.xy_loop!r}")

    @property
    def xy_loop_mode(self) -> str:
        """The x/y mode this configuration flies (its own, or the estimator's default)."""
        return self.xy_loop if self.xy_loop is not None else default_xy_loop(self.estimator)
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 10_000.0):
            raise ValueError(f"control rate must be in [1, 10000] Hz, got {self.rate_hz!r}")


def autopilot_specs(model: VehicleParams, adaptive: bool,
                    sys_id: int = 1, xy_loop: str = "open") -> tuple[ParamSpec, ...]:
    """``params.default_specs`` with the defaults the controller really uses: EFL_GAMMA_* from
    ``EulerFLGains.gamma_for(model)``, EFL_MOM_BOUND from the gains, EFL_ADAPTIVE and
    EFL_XY_LOOP from the configuration."""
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
        elif s.name == "EFL_XY_LOOP":
            s = replace(s, default=XY_LOOPS.index(xy_loop))
        out.append(s)
    return tuple(out)


class AutopilotCore(FrameRecord):
    """Estimator + supervisor + offboard queue + flight core, driven by simulator frames."""

    def __init__(self, config: AutopilotConfig) -> None:
        self.config = config
        self.plant_preset = config.vehicle
        model = config.vehicle.scaled(config.model_scale)
        self.params = ParamStore(autopilot_specs(model, config.adaptive, config.sys_id,
                                                 config.xy_loop_mode))
        self.params.on_change(self._on_param_change)
        self.model = model
        controller = make_controller(config.controller, model, adaptive=config.adaptive,
                                     xy_loop=config.xy_loop_mode)
        self.flight = FlightCore(controller, model)
        self.supervisor = Supervisor(Timeouts(float(self.params.get("COM_OBL_HOLD_T"))))
        self.queue = SetpointQueue()
        self.estimator: StateEstimator | Ekf | None = None
        field = home_magnetic_field(config.home)  # (WMM at home, as the simulator's)
        declination_rad = field.declination_rad
        if config.estimator == "onboard":
            self.estimator = StateEstimator(EstimatorConfig(mag_declination_rad=declination_rad))
        elif config.estimator == "ekf":
            self.estimator = Ekf(ekf_config(self.params, EkfConfig(
                mag_declination_rad=declination_rad, mag_inclination_rad=field.inclination_rad)))
        self.status_texts: list[StatusText] = []
        self.period_us = max(1, round(1e6 / config.rate_hz))
        self.restarts = 0
        self._stale_controller = False
        super().__init__(self.period_us, self.estimator is not None,
                         ekf=config.estimator == "ekf")
        r = self._r
        r["sysid"] = config.sys_id
        r["reply_flags"] = HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
        mix = self.flight.mixer.mix(np.array([SAFE_THRUST_FRAC * model.hover_thrust_n, 0, 0, 0]))
        r["safe_cmd"][:] = mix.rotor_cmd
        self._sp = Setpoint(p_ned=r["sp_p"], v_ned=r["sp_v"])
        self.tx = np.zeros(128, np.uint8)
        """Where ``lockstep_frame`` and ``encode_reply`` encode the reply."""
        self.rx = np.zeros(RX_BYTES, np.uint8)
        """A datagram buffer for ``lockstep_frame`` (the loop receives into it)."""
        self.home = config.home.as_array()
        """The simulator's home (lat_deg, lon_deg, alt_m, m_per_rad_lon) the decoder uses."""
        self._facts = Facts(sensors_fresh=False)
        self.origin = config.home
        """The local NED frame's geodetic origin (the simulator's home)."""
        self.home_ned = np.zeros(3)
        """The home position (NED m, the navigation estimate where the vehicle armed)."""
        self.mission = MissionProtocol(config.sys_id)
        self.mission_out: list[Any] = []
        """MISSION_CURRENT / MISSION_ITEM_REACHED to broadcast (the link drains it)."""
        self.mission_active = False
        """A mission message was ever handled: the link then polls the mission protocol."""
        self._nav_climb = False  # mission started on the ground: climbing before item 1
        self._land_item = -1  # a NAV_LAND item being landed: reached when landed
        self._rtl_phase = 0  # 1 climbing to RTL_RETURN_ALT, 2 flying home
        self._speed_xy = self._speed_up = self._speed_dn = 0.0  # mission leg speeds, m/s
        self.manual_refused = 0
        """MANUAL_CONTROL messages refused (an axis out of range or not finite)."""
        self.estimate_views(self.estimator, live=False)
        self._read_params()
        self._model_changed()
        self._bind()

    # --- the kernels' arguments -----------------------------------------------------------
    def _bind(self) -> None:
        """The stage kernels' array arguments, as the laws hold them now (call again after
        anything that replaces an array: a retune, a Python step that made new FOH
        matrices)."""
        est = self.estimator
        S, prm = est.kernel_arrays() if est is not None else (np.zeros(1), np.zeros(1))
        q = self.queue
        fl = self.flight
        ctrl = fl.kernel_controller()
        if ctrl is not None:
            foh, foh_dt, par, st, tel, u = ctrl.kernel_arrays()
        else:
            foh, foh_dt, par, st, tel, u = np.zeros(1), -1.0, *(np.zeros(1),) * 4
        r = self._r
        r["kernel_ctrl"] = ctrl is not None
        r["foh_dt"] = foh_dt
        r["inv_mass"] = fl.observer.inv_mass
        self._est_args = (S, prm, q.state, fl.meas_buffer, st, fl.observer.state_view)
        self._queue_args = (q.state, q.stamps, q.rows, fl.meas.p_ned)
        self._step_args = (S, fl.meas_buffer, foh, par, st, tel, u, fl.mixer.workspace,
                           fl.observer.state_view)
        self._frame_args = (self.home, self.tx, S, prm, q.state, q.stamps, q.rows,
                            *self._step_args[1:])

    def frame_args(self) -> tuple[Any, ...]:
        """``autopilot.frame.frame``'s arguments after ``fs, rx, n`` (valid until the next
        event a frame returns: an IO kernel that runs ``frame`` itself takes them anew)."""
        self._sync_state()
        return self._frame_args

    def _sync_state(self) -> None:
        self._r["state"] = _STATE_CODE[self.supervisor.state]

    # --- parameters -------------------------------------------------------------------------
    def _read_params(self) -> None:
        g = self.params.get
        self.sens_to_s = float(g("COM_SENS_TO"))
        self.of_loss_us = round(float(g("COM_OF_LOSS_T")) * 1e6)
        self.supervisor.timeouts.offboard_hold_s = float(g("COM_OBL_HOLD_T"))
        self.takeoff_alt_m = float(g("MIS_TAKEOFF_ALT"))
        self.nav_acc_rad_m = float(g("NAV_ACC_RAD"))
        self.rtl_return_alt_m = float(g("RTL_RETURN_ALT"))
        r = self._r
        r["sens_to_us"] = self.sens_to_s * 1e6
        r["of_loss_us"] = self.of_loss_us
        r["takeoff_alt_m"] = self.takeoff_alt_m
        r["man_loss_us"] = round(float(g("COM_RC_LOSS_T")) * 1e6)
        r["man_limits"][:] = (float(g("MPC_VEL_MANUAL")), float(g("MPC_Z_VEL_MAX_UP")),
                              float(g("MPC_Z_VEL_MAX_DN")), math.radians(float(g("MPC_MAN_Y_MAX"))))

    def _model_changed(self) -> None:
        r = self._r
        r["u1_landed_n"] = LANDED_THRUST_FRAC * self.model.hover_thrust_n
        r["safe_u1_n"] = SAFE_THRUST_FRAC * self.model.hover_thrust_n

    def _on_param_change(self, name: str, value: ParamValueT) -> None:
        if name.startswith(("EFL_", "MDL_")):
            self._r["retune_pending"] = 1
        if name.startswith(("EKF_", "EKF2_")) and isinstance(self.estimator, Ekf):
            self.estimator.configure(ekf_config(self.params, self.estimator.config))
        self._read_params()

    def handle_param_set(self, param_id: bytes | str, param_value: float | bytes,
                         param_type: int) -> SetOutcome:
        """PARAM_SET with the controller's own validation (``tuning.check_param_set``)."""
        refused = check_param_set(self.params, self.model, param_id, param_value, param_type,
                                  landed=not self.armed or self._current_facts().landed)
        if refused is not None:
            return refused
        return self.params.handle_param_set(param_id, param_value, param_type)

    def _retune(self) -> None:
        self._r["retune_pending"] = 0
        try:
            self.model = retune(self.params, self.flight, self.model)
        except (ValueError, VehicleConfigError) as e:  # loaded from a file, say
            self._text(f"Param rejected by controller: {e}"[:50], _SEV_WARNING)
            return
        self._model_changed()
        self._bind()

    def restart(self) -> None:
        """The simulator restarted (its clock went back): forget the clock, the estimate and
        the setpoints; keep parameters and the supervisor's state (it recovers via the table)."""
        self.restarts += 1
        self.reset_clock()
        if self.estimator is not None:
            self.estimate_views(self.estimator, live=False)  # (the last values, held)
            self.estimator.reset()
        self.queue.clear()
        self.flight.observer.reset((0.0, 0.0), (0.0, 0.0))
        self.supervisor.entered_s = 0.0
        self._text("Simulator restarted: clock reset", _SEV_WARNING)

    @property
    def armed(self) -> bool:
        return self.supervisor.armed

    @property
    def state(self) -> State:
        return self.supervisor.state

    def belief_p_ned(self) -> F64Array:
        """Position belief: x, y from ``FlightCore.position_xy`` (the navigation estimate with
        the x/y loop closed, else the observer) and the estimated z (m, NED)."""
        p = np.empty(3)
        p[0:2] = self.flight.position_xy(self.nav_p_ned, self.nav_valid)
        p[2] = self.z
        return p

    # --- facts and actions --------------------------------------------------------------------
    def facts(self) -> Facts:
        """The facts at the current time (what commands are dispatched with), refreshed:
        a setpoint received since the last frame counts."""
        r = self._r
        if self.queue.fresh(self.t_us, self.of_loss_us) != bool(r["f_setpoints"]):
            r["f_setpoints"] = not r["f_setpoints"]
            r["poll_state"] = -1
        if fr.manual_fresh(self.fs, self.t_us) != bool(r["f_manual"]):
            r["f_manual"] = not r["f_manual"]
            r["poll_state"] = -1
        return self._current_facts()

    def _current_facts(self) -> Facts:
        r = self._r
        f = self._facts
        mp = self.mission
        v = (bool(r["f_sensors"]), bool(r["f_setpoints"]), bool(r["f_landed"]),
             bool(r["f_reached"]),
             bool(mp.items) and mp.state != MISSION_STATE_COMPLETE,
             bool(r["f_nav"]), bool(r["f_est"]), bool(r["f_manual"]),
             bool(r["man_sticks"][2] > TAKEOFF_STICK_UP),
             not (r["ekf"] and self.flight.xy_closed()) or bool(r["nav_valid"]))
        if (f.sensors_fresh, f.setpoints_fresh, f.landed, f.takeoff_altitude_reached,
                f.mission_ready, f.nav_ok, f.estimate_ok, f.manual_fresh, f.manual_climb,
                f.position_ok) != v:
            f = self._facts = Facts(*v)
        return f

    def manual_control(self, x: float, y: float, z: float, r: float) -> bool:
        """MANUAL_CONTROL's axes (``autopilot.manual``): the sticks position mode flies from
        now, fresh for COM_RC_LOSS_T; False (counted in ``manual_refused``, the sticks
        before kept) when an axis is out of range or not finite."""
        sticks = sticks_from_manual_control(x, y, z, r)
        if sticks is None:
            self.manual_refused += 1
            return False
        rec = self._r
        if (sticks[2] > TAKEOFF_STICK_UP) != (rec["man_sticks"][2] > TAKEOFF_STICK_UP):
            rec["poll_state"] = -1  # (Facts.manual_climb changed: the supervisor looks)
        rec["man_sticks"][:] = sticks
        rec["man_t_us"] = max(0, self.t_us)
        return True

    def _text(self, text: str, severity: int = _SEV_INFO) -> None:
        self.status_texts.append(StatusText(text[:50], severity))

    def _reset_controller(self) -> None:
        p = self.belief_p_ned()
        tr = self.truth
        if self.config.estimator == "truth" and tr is not None:
            p[0:2] = tr.p_ned_m[0:2]
        self.flight.reset(self.t_s, self.ypr, p)
        self._r["att_mode"] = 0
        self._stale_controller = False

    def apply_outcomes(self, outcomes: list[Outcome]) -> None:
        for out in outcomes:
            self.apply_actions(out.actions)
        if self._land_item >= 0 and self.supervisor.state is not State.LANDING:
            if self.supervisor.state is State.DISARMED:  # the mission's NAV_LAND: landed
                self.mission_out += self.mission.reached(self._land_item)
                self.mission.advance()
                self.mission_out.append(self.mission.current_message())
            self._land_item = -1

    def apply_actions(self, actions: tuple[Action, ...] | list[Action]) -> None:
        """Apply the supervisor's (or a command's) actions; queue its STATUSTEXTs."""
        r = self._r
        for a in actions:
            if isinstance(a, StatusText):
                self.status_texts.append(a)
            elif a is Do.MOTORS_ARM:
                r["home_z"] = self.z
                self._reset_controller()
                self.home_ned[:] = self.belief_p_ned()
            elif a is Do.MOTORS_OFF:
                self.rotor_cmd[:] = 0.0
                self.u[:] = 0.0
            elif a is Do.HOLD_POSITION:
                self._hold_here()
                if r["att_mode"]:
                    self._reset_controller()
            elif a is Do.MANUAL_TAKEOFF:
                self._reset_controller()
                self._hold_here()
            elif a is Do.START_TAKEOFF:
                self._reset_controller()
                self._hold_here()
                r["hold_p"][2] = self.home_z - self.takeoff_alt_m
            elif a is Do.START_LANDING:
                if r["att_mode"] or self._stale_controller:
                    self._reset_controller()
                self._hold_here()
                r["land_z0"] = self.z
                r["land_t0"] = self.t_s
                r["landed_timing"] = 0
            elif a is Do.TRACK_SETPOINTS:
                self._reset_controller()
                r["ground_idle"] = self._current_facts().landed
                self.queue.set_base(self.belief_p_ned(), float(self.ypr[0]))
            elif a is Do.SAFE_OUTPUT:  # the state (FAILSAFE) selects the output
                self._stale_controller = True
            elif a is Do.START_MISSION:
                self._start_mission()
            elif a is Do.START_RTL:
                self._start_rtl()
            elif isinstance(a, GoTo):
                self._goto(a)
            elif isinstance(a, SetMissionCurrent) and self.mission.set_current(a.seq):
                if Do.START_MISSION in actions:  # (MISSION_START: that flies it)
                    self.mission_out.append(self.mission.current_message())
                else:
                    self.mission_changed()
        self._sync_state()

    def _hold_here(self) -> None:
        r = self._r
        r["hold_p"][:] = self.belief_p_ned()
        r["hold_yaw"] = float(self.ypr[0])
        r["hold_abs"] = 0
        r["leg"] = 0
        r["nav_check"] = 0
        self._nav_climb = False
        self._rtl_phase = 0

    # --- missions, RTL, reposition: legs the frame flies (``frame._along_leg``) ------------
    def _nav_p(self) -> F64Array:
        """The position the controller flies on (NED m; today x, y from the observer)."""
        return np.array(self.flight.meas.p_ned, dtype=np.float64)

    def _leg_to(self, target: tuple[float, float, float], acc_rad_m: float, hold_s: float,
                check: bool = True, yaw: float = math.nan, world: bool = True) -> None:
        """Fly a straight leg from the position now to ``target`` (NED m) at the leg speeds;
        with ``check``, EV_ARRIVED once within ``acc_rad_m`` for ``hold_s``. ``world``: the
        target is a point in the world (a mission item, home, a reposition), which a reset
        of the estimate does not move (``frame.xy_reset``); else it was taken from the
        estimate (a climb where the vehicle is)."""
        r = self._r
        here = self._nav_p()
        r["leg_p0"][:] = here
        r["hold_p"][:] = target
        r["hold_abs"] = int(world)
        if math.isfinite(yaw):
            r["hold_yaw"] = yaw
        d = np.asarray(target) - here
        h = math.hypot(d[0], d[1])
        length = math.sqrt(h * h + d[2] * d[2])
        speed = math.inf
        if h > 0.0:
            speed = self._speed_xy * length / h
        if d[2] != 0.0:
            vz = self._speed_up if d[2] < 0.0 else self._speed_dn
            speed = min(speed, vz * length / abs(d[2]))
        r["leg_speed"] = speed if math.isfinite(speed) else 1.0
        r["leg_t0"] = self.t_s
        r["leg"] = 1
        r["nav_check"] = int(check)
        r["acc_rad_m"] = acc_rad_m
        r["arrive_hold_s"] = hold_s
        r["arrive_timing"] = 0

    def _leg_speeds(self) -> None:
        g = self.params.get
        self._speed_xy = float(g("MPC_XY_CRUISE"))
        self._speed_up = float(g("MPC_Z_V_AUTO_UP"))
        self._speed_dn = float(g("MPC_Z_V_AUTO_DN"))

    def _start_mission(self) -> None:
        """Fly the current item; on the ground first climb to its altitude (at least
        MIS_TAKEOFF_ALT), as PX4 takes off before a mission's first waypoint."""
        r = self._r
        on_ground = self._current_facts().landed
        if on_ground or r["att_mode"] or self._stale_controller:
            self._reset_controller()
        self._hold_here()
        self._leg_speeds()
        self.mission.restart_pass()
        self._fly_item(climb_first=on_ground)

    def _fly_item(self, climb_first: bool = False) -> None:
        """Set up the leg of the current item (DO_CHANGE_SPEED applied and passed; a
        NAV_RETURN_TO_LAUNCH item hands over to RTL), or end the mission."""
        mp = self.mission
        sup = self.supervisor
        while True:
            if not mp.items:
                self.apply_actions(sup.handle(Event.MISSION_DONE, self.t_s, self.facts()).actions)
                return
            item = mp.items[mp.current]
            if item.command == DO_CHANGE_SPEED:
                self._change_speed(int(item.param1), item.param2)
            elif item.command == NAV_RTL:
                self.mission_out += mp.reached(item.seq)
                mp.advance()
                self.mission_out.append(mp.current_message())
                self.apply_actions(sup.handle(Event.MISSION_RTL, self.t_s, self.facts()).actions)
                return
            else:
                break
            self.mission_out += mp.reached(item.seq)
            if not mp.advance():
                self.mission_out.append(mp.current_message())
                self.apply_actions(sup.handle(Event.MISSION_DONE, self.t_s, self.facts()).actions)
                return
        self.mission_out.append(mp.current_message())
        here = self._nav_p()
        h = self.home_ned
        target = item_target_ned(item, self.origin, (float(h[0]), float(h[1]), float(h[2])),
                                 (float(here[0]), float(here[1]), float(here[2])))
        acc = self.nav_acc_rad_m
        hold = 0.0
        if item.command in (NAV_WAYPOINT, NAV_LOITER_TIME):
            hold = item.param1
            if item.command == NAV_WAYPOINT and item.param2 > 0.0:
                acc = item.param2
        if climb_first:
            z = min(target[2], self.home_z - self.takeoff_alt_m)
            self._nav_climb = True
            self._leg_to((float(here[0]), float(here[1]), z), self.nav_acc_rad_m, 0.0,
                         world=False)
            return
        self._leg_to(target, acc, hold)

    def _change_speed(self, kind: int, speed_m_s: float) -> None:
        if speed_m_s <= 0.0:  # -1, -2: no change
            return
        if kind in (0, 1):
            self._speed_xy = speed_m_s
        elif kind == 2:
            self._speed_up = speed_m_s
        else:
            self._speed_dn = speed_m_s

    def _arrived(self) -> None:
        """The frame reported the target reached (EV_ARRIVED): the next item, RTL's next
        phase."""
        st = self.supervisor.state
        mp = self.mission
        if st is State.MISSION and mp.items:
            if self._nav_climb:
                self._nav_climb = False
                self._fly_item()
                return
            item = mp.items[mp.current]
            if item.command == NAV_LAND:
                self._land_item = item.seq
                xy = self._r["hold_p"][0:2].copy()
                self.apply_actions(self.supervisor.handle(Event.MISSION_LAND, self.t_s,
                                                          self.facts()).actions)
                self._land_at(xy)
                return
            self.mission_out += mp.reached(item.seq)
            if mp.advance():
                self._fly_item()
            else:
                self.mission_out.append(mp.current_message())
                self.apply_actions(self.supervisor.handle(Event.MISSION_DONE, self.t_s,
                                                          self.facts()).actions)
        elif st is State.RTL:
            if self._rtl_phase == 1:
                self._rtl_home()
            else:
                self._rtl_phase = 0
                self.apply_actions(self.supervisor.handle(Event.RTL_HOME, self.t_s,
                                                          self.facts()).actions)
                self._land_at(self.home_ned[0:2])

    def _land_at(self, xy_ned: F64Array) -> None:
        """In LANDING: descend onto ``xy_ned`` (the landing's hold point) rather than where
        the acceptance radius let the vehicle arrive."""
        if self.supervisor.state is State.LANDING:
            self._r["hold_p"][0:2] = xy_ned
            self._r["hold_abs"] = 1

    def _start_rtl(self) -> None:
        """RTL: climb to RTL_RETURN_ALT above home when below it, then fly home at that
        height (or the present one, when higher), then land."""
        r = self._r
        if r["att_mode"] or self._stale_controller:
            self._reset_controller()
        self._hold_here()
        self._leg_speeds()
        here = self._nav_p()
        z_rtl = self.home_z - self.rtl_return_alt_m
        if here[2] > z_rtl + fr.MC_ALT_RAD_M:
            self._rtl_phase = 1
            self._leg_to((float(here[0]), float(here[1]), z_rtl), self.nav_acc_rad_m, 0.0,
                         world=False)
        else:
            self._rtl_home()

    def _rtl_home(self) -> None:
        self._rtl_phase = 2
        z = min(float(self._nav_p()[2]), self.home_z - self.rtl_return_alt_m)
        self._leg_to((float(self.home_ned[0]), float(self.home_ned[1]), z), self.nav_acc_rad_m,
                     0.0)

    def _goto(self, g: GoTo) -> None:
        """MAV_CMD_DO_REPOSITION: a leg to the point, held there (no arrival report)."""
        here = self._nav_p()
        n, e, d = geodetic_to_ned(g.lat_deg, g.lon_deg, g.alt_m, self.origin)
        target = (n if math.isfinite(n) else float(here[0]),
                  e if math.isfinite(e) else float(here[1]),
                  d if math.isfinite(d) else float(here[2]))
        self._leg_speeds()
        self._leg_to(target, self.nav_acc_rad_m, 0.0, check=False, yaw=g.yaw_rad)

    def home_alt_m(self) -> float:
        """The home position's altitude, m AMSL."""
        return self.origin.alt_m - float(self.home_ned[2])

    def mission_changed(self) -> None:
        """The stored mission or its current item changed from the ground: MISSION_CURRENT
        at once; in MISSION fly to the (new) current item, or hold when none is left."""
        self.mission_active = True
        mp = self.mission
        if self.supervisor.state is State.MISSION:
            if mp.items:
                mp.restart_pass()
                self._fly_item()
            else:
                self.apply_actions(self.supervisor.handle(Event.MISSION_DONE, self.t_s,
                                                          self.facts()).actions)
        self.mission_out.append(mp.current_message())

    def drain_mission_out(self) -> list[Any]:
        out = self.mission_out
        self.mission_out = []
        return out

    # --- per frame ----------------------------------------------------------------------------
    def lockstep_frame(self, rx: Any, n: int) -> int:
        """The lockstep datagram ``rx[:n]`` when it is the plain one (HIL_STATE_QUATERNION +
        HIL_SENSOR, good CRCs, a new frame), through every stage: the reply's length, the
        reply in ``tx``. 0 (nothing done) otherwise: the caller parses it (``on_sensor``)."""
        self._sync_state()
        code = fr.frame(self.fs, rx, n, *self._frame_args)
        if code == fr.NOT_DECODED:
            return 0
        if code != fr.DONE:
            self.resume(code)
        return int(self._r["n_tx"])

    def resume(self, code: int) -> None:
        """Continue a frame that ``autopilot.frame.frame`` stopped with ``code`` (not DONE or
        NOT_DECODED): its events, the stages after, the reply."""
        at = code & fr.AT_MASK
        ev = code & ~fr.AT_MASK
        if at == fr.AT_ESTIMATE:
            self._estimated(ev)
            self._control(True)
        elif at == fr.AT_RETUNE:
            self._retune()
            self._select_and_step()
        elif at == fr.AT_SELECT:
            self._selected(ev)
        else:
            self._stepped(ev)
        self.encode_reply()

    def on_sensor(self, msg: HilSensor, control: bool = True) -> tuple[F64Array, bool]:
        """Consume one HIL_SENSOR (a new frame: ``classify`` gave 0, or 3 after ``restart``).
        Returns the rotor commands for this frame and whether the motors are armed."""
        self.put_sensor(msg)
        self._sync_state()
        self._estimated(fr.frame_estimate(self.fs, msg.time_usec, *self._est_args))
        if control:
            self._control(True)
        return self.rotor_cmd, self.supervisor.armed

    def _estimated(self, ev: int) -> None:
        """After ``frame_estimate``: its events (estimator initialised or rejecting a sample,
        the supervisor to poll)."""
        r = self._r
        if ev & fr.EV_EST_INIT:
            self.estimate_views(self.estimator, live=True)
        if ev & fr.EV_REJECT and self.estimator is not None:
            self.estimator.rejected_count += bin(int(r["est_st"]) & 7).count("1")
        if ev & fr.EV_POLL:
            st = self.supervisor.state
            outcomes = self.supervisor.poll(self.t_s, self._current_facts())
            if outcomes:
                self.apply_outcomes(outcomes)  # actions may change facts: poll again next
                r["poll_state"] = -1
            else:
                r["poll_state"] = _STATE_CODE[st]
            self._sync_state()

    def control_tick(self) -> None:
        """Run the controller for the newest frame (lockstep: ``on_sensor`` at each control
        deadline; real time: the loop at each wall deadline)."""
        self._sync_state()
        self._control(False)

    def _control(self, at_deadline: bool) -> None:
        if fr.frame_tick_begin(self.fs, at_deadline) == fr.NO_TICK:
            return
        if self._r["retune_pending"]:
            self._retune()
        self._select_and_step()

    def _select_and_step(self) -> None:
        ev = fr.frame_select(self.fs, *self._queue_args)
        if ev == fr.STEP:
            self._stepped(fr.frame_step(self.fs, *self._step_args))
        elif ev != fr.OUTPUT:
            self._selected(ev)

    def _selected(self, ev: int) -> None:
        """After ``frame_select`` asked for Python: reset the controller, step it here (an
        attitude setpoint, a controller or step that is not a kernel), or both."""
        if ev & fr.EV_RESET:
            self._reset_controller()
        if ev & fr.EV_ARRIVED:
            self._arrived()
        sp = self._sp
        r = self._r
        sp.attitude_ypr = None
        if ev & fr.EV_ATTITUDE:
            a = self.queue.state[0]
            sp.attitude_ypr = r["sp_att"]
            sp.thrust_n = float(a["act_thrust"]) * 4.0 * self.model.rotor.max_thrust_n
            r["att_mode"] = 1
        elif not ev & fr.EV_PYSTEP:
            self._stepped(fr.frame_step(self.fs, *self._step_args))
            return
        sp.yaw = float(r["sp_yaw"])
        sp.yaw_rate = float(r["sp_yaw_rate"])
        mix = self.flight.step_inplace(self.t_s, float(r["dt_s"]), self.ypr, self.ypr_rate,
                                       self.omega_frd, self.z, self.vz, sp, self.nav_p_ned,
                                       self.nav_v_ned, self.nav_valid)
        self.rotor_cmd[:] = mix.rotor_cmd
        self.u[:] = mix.u_achieved
        r["ctrl_ticks"] += 1
        self._bind()  # (the step may have made the controller's FOH matrices anew)
        if fr.saturation(self.fs, int(mix.saturated)):
            self._saturation_text(mix.limited)

    def _stepped(self, ev: int) -> None:
        """After ``frame_step``: u not finite raises (nothing was written); a saturation
        episode begins: its STATUSTEXT."""
        fl = self.flight
        mix = fl.mixer.result_for(int(self._r["mix_flags"]), self._step_args[6])
        fl.last_mix = mix
        if ev & fr.EV_SATURATION:
            self._saturation_text(mix.limited)

    def _saturation_text(self, limited: tuple[str, ...]) -> None:
        self._text(f"Motor saturation: {','.join(limited)} limited", _SEV_WARNING)

    def encode_reply(self) -> bytes:
        """HIL_ACTUATOR_CONTROLS for the current frame (also in ``tx[:n]``)."""
        n = fr.encode_reply(self.fs, self.tx)
        if n == WIRE_BAD:
            raise ValueError(f"rotor commands not encodable: {self.rotor_cmd!r}")
        return self.tx[:n].tobytes()

    def on_sensor_timeout(self) -> None:
        """The loop found the sensor frames stopped (``Loop._wall``: a dead simulator stops
        the lockstep clock, so only the loop can tell)."""
        r = self._r
        if r["sensor_lost"]:
            return
        r["sensor_lost"] = 1
        self._text("Sensor frames stopped", _SEV_WARNING)
        r["f_sensors"] = 0
        r["poll_state"] = -1
        self.apply_outcomes(self.supervisor.poll(self.t_s, self._current_facts()))
        if self.supervisor.state is State.FAILSAFE:
            self.rotor_cmd[:] = r["safe_cmd"]
            self.u[:] = 0.0
            self.u[0] = r["safe_u1_n"]

    def drain_status_texts(self) -> list[StatusText]:
        out = self.status_texts
        self.status_texts = []
        return out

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
yaw frozen on entry; TAKEOFF -> ``(x0, y0, home_z - MIS_TAKEOFF_ALT)``; LANDING -> x, y, yaw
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
from autopilot.control.euler_fl import EulerFLGains
from autopilot.core import FlightCore
from autopilot.ekf import Ekf
from autopilot.estimator import StateEstimator
from autopilot.frame import IDLE_CMD, LANDED_THRUST_FRAC, TAKEOFF_TRIGGER_M
from autopilot.frame_record import FrameRecord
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
    Facts,
    Outcome,
    State,
    StatusText,
    Supervisor,
    Timeouts,
)
from autopilot.tuning import check_param_set, ekf_config, retune
from protocols.mavlink import (
    HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
    WIRE_BAD,
    HilSensor,
)
from protocols.param_wire import ParamValueT
from protocols.types import F64Array
from protocols.units import DEFAULT_HOME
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
               State.FAILSAFE: fr.S_FAILSAFE}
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


class AutopilotCore(FrameRecord):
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
        self.estimator: StateEstimator | Ekf | None = None
        if config.estimator == "onboard":
            self.estimator = StateEstimator()
        elif config.estimator == "ekf":
            self.estimator = Ekf(ekf_config(self.params))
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
        h = DEFAULT_HOME
        self.home = np.array([h.lat_deg, h.lon_deg, h.alt_m, h.m_per_rad_lon])
        """The simulator's home (lat_deg, lon_deg, alt_m, m_per_rad_lon) the decoder uses."""
        self._facts = Facts(sensors_fresh=False)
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
        self._est_args = (S, prm, q.state)
        self._queue_args = (q.state, q.stamps, q.rows)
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
        r = self._r
        r["sens_to_us"] = self.sens_to_s * 1e6
        r["of_loss_us"] = self.of_loss_us
        r["takeoff_alt_m"] = self.takeoff_alt_m

    def _model_changed(self) -> None:
        r = self._r
        r["u1_landed_n"] = LANDED_THRUST_FRAC * self.model.hover_thrust_n
        r["safe_u1_n"] = SAFE_THRUST_FRAC * self.model.hover_thrust_n

    def _on_param_change(self, name: str, value: ParamValueT) -> None:
        if name.startswith(("EFL_", "MDL_")):
            self._r["retune_pending"] = 1
        if name.startswith("EKF_") and isinstance(self.estimator, Ekf):
            self.estimator.configure(ekf_config(self.params, self.estimator.config))
        self._read_params()

    def handle_param_set(self, param_id: bytes | str, param_value: float | bytes,
                         param_type: int) -> SetOutcome:
        """PARAM_SET with the controller's own validation (``tuning.check_param_set``)."""
        refused = check_param_set(self.params, self.model, param_id, param_value, param_type)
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
        """Position belief: observer x, y and the estimated z (m, NED)."""
        p = np.empty(3)
        p[0:2] = self.flight.observer.p_ned_xy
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
        return self._current_facts()

    def _current_facts(self) -> Facts:
        r = self._r
        f = self._facts
        v = (bool(r["f_sensors"]), bool(r["f_setpoints"]), bool(r["f_landed"]),
             bool(r["f_reached"]), bool(r["f_nav"]), bool(r["f_est"]))
        if (f.sensors_fresh, f.setpoints_fresh, f.landed, f.takeoff_altitude_reached,
                f.nav_ok, f.estimate_ok) != v:
            f = self._facts = Facts(*v)
        return f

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

    def apply_actions(self, actions: tuple[Action, ...] | list[Action]) -> None:
        """Apply the supervisor's (or a command's) actions; queue its STATUSTEXTs."""
        r = self._r
        for a in actions:
            if isinstance(a, StatusText):
                self.status_texts.append(a)
            elif a is Do.MOTORS_ARM:
                r["home_z"] = self.z
                self._reset_controller()
            elif a is Do.MOTORS_OFF:
                self.rotor_cmd[:] = 0.0
                self.u[:] = 0.0
            elif a is Do.HOLD_POSITION:
                self._hold_here()
                if r["att_mode"]:
                    self._reset_controller()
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
        self._sync_state()

    def _hold_here(self) -> None:
        self._r["hold_p"][:] = self.belief_p_ned()
        self._r["hold_yaw"] = float(self.ypr[0])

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
                                       self.omega_frd, self.z, self.vz, sp)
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
        """The loop saw no HIL_SENSOR for COM_SENS_TO of wall time (a dead simulator stops the
        lockstep clock, so only the loop can tell)."""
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

"""What the autopilot runs every control tick, the same in-process and in the autopilot process.

``FlightCore`` composes one controller (any ``Controller``), the open-loop x/y observer and the
mixer. It takes the attitude and altitude the estimator (or truth) provides and returns rotor
commands. The observer integrates the thrust actually commanded to the rotors.

``step`` returns a fresh ``MixResult``; ``step_inplace`` is the same tick without allocating
(for loops that run many ticks per second): its ``MixResult`` is owned by the mixer and
overwritten by the next tick. With the paper's controller (``EulerFLController``) and a position
setpoint, a tick is one kernel call, ``euler_fl_core_tick``, that runs the controller's, the
mixer's and the observer's own kernels in turn (no formula is copied; a call from Python costs
about as much as the arithmetic of all three, so one call instead of four halves the tick).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import njit

from autopilot.control.base import Controller, Measurement, Setpoint
from autopilot.control.euler_fl import EulerFLController, euler_fl_tick
from autopilot.mixer import WS_U1_ACHIEVED, Mixer, MixResult, mix_workspace
from autopilot.observer import XYObserver, observer_step
from protocols.types import F64Array
from protocols.vehicle import VehicleParams

# The measurement's arrays are views of one (15,) buffer, filled by one kernel call per tick.
_M_YPR, _M_YPR_RATE, _M_OMEGA, _M_P, _M_V = 0, 3, 6, 9, 12
MEAS_P_NED = _M_P
"""Where the position the controller flies on (NED m) starts in ``FlightCore.meas_buffer``."""


@njit(cache=True)
def _load_measurement(meas: F64Array, ypr: F64Array, ypr_rate: F64Array, omega_frd: F64Array,
                      obs_x: F64Array, z_ned_m: float, vz_ned_m_s: float) -> None:
    """``meas`` = [ypr, ypr_rate, omega_frd, (obs x, obs y, z), (obs vx, obs vy, vz)]."""
    for i in range(3):
        meas[_M_YPR + i] = ypr[i]
        meas[_M_YPR_RATE + i] = ypr_rate[i]
        meas[_M_OMEGA + i] = omega_frd[i]
    meas[_M_P] = obs_x[0]
    meas[_M_P + 1] = obs_x[1]
    meas[_M_P + 2] = z_ned_m
    meas[_M_V] = obs_x[2]
    meas[_M_V + 1] = obs_x[3]
    meas[_M_V + 2] = vz_ned_m_s


@njit(cache=True)
def euler_fl_core_tick(meas: F64Array, ypr: F64Array, ypr_rate: F64Array, omega_frd: F64Array,
                        z_ned_m: float, vz_ned_m_s: float, sp_p: F64Array, sp_yaw: float,
                        sp_v: F64Array, sp_yaw_rate: float, dt: float, foh: F64Array,
                        par: F64Array, st: F64Array, tel: F64Array, u: F64Array,
                        mix_ws: F64Array, obs_x: F64Array, inv_mass: float) -> int:
    """``step_inplace`` for ``EulerFLController`` in one call: measurement, controller, mixer,
    observer. Returns the mixer's flags (-1: u not finite, the observer is then not advanced)."""
    _load_measurement(meas, ypr, ypr_rate, omega_frd, obs_x, z_ned_m, vz_ned_m_s)
    euler_fl_tick(meas[_M_YPR:_M_YPR + 3], meas[_M_YPR_RATE:_M_YPR_RATE + 3],
                  meas[_M_P:_M_P + 3], meas[_M_V:_M_V + 3], sp_p, sp_yaw, sp_v, sp_yaw_rate,
                  dt, foh, par, st, tel, u)
    flags = mix_workspace(u, mix_ws)
    if flags >= 0:
        observer_step(obs_x, dt, ypr, mix_ws[WS_U1_ACHIEVED] * inv_mass)
    return flags


class FlightCore:
    def __init__(self, controller: Controller, model: VehicleParams) -> None:
        self.controller = controller
        self.model = model
        self.observer = XYObserver(model)
        self.mixer = Mixer(model)
        buf = np.zeros(15)
        self._meas_buf = buf
        self.meas = Measurement(
            ypr=buf[_M_YPR:_M_YPR + 3], ypr_rate=buf[_M_YPR_RATE:_M_YPR_RATE + 3],
            omega_frd=buf[_M_OMEGA:_M_OMEGA + 3], p_ned=buf[_M_P:_M_P + 3],
            v_ned=buf[_M_V:_M_V + 3])
        self.last_mix: MixResult | None = None
        # A controller may offer a non-allocating update (EulerFLController.update_inplace).
        self._update: Callable[[float, float, Measurement, Setpoint], F64Array] = getattr(
            controller, "update_inplace", controller.update)
        self._euler_fl = controller if isinstance(controller, EulerFLController) else None

    def kernel_controller(self) -> EulerFLController | None:
        """The controller when ``step_inplace`` runs it as one kernel (``euler_fl_core_tick``),
        which ``autopilot.frame`` then runs inside its own; None otherwise."""
        return self._euler_fl

    @property
    def meas_buffer(self) -> F64Array:
        """The (15,) measurement buffer ``euler_fl_core_tick`` fills."""
        return self._meas_buf

    def reset(self, t: float, ypr: F64Array, p_ned: F64Array) -> None:
        """Start at rest at ``p_ned`` (the observer's known initial position)."""
        self.observer.reset(p_ned_xy=(float(p_ned[0]), float(p_ned[1])), v_ned_xy=(0.0, 0.0))
        m = self.meas
        m.ypr[:] = ypr
        m.ypr_rate[:] = 0.0
        m.omega_frd[:] = 0.0
        m.p_ned[:] = p_ned
        m.v_ned[:] = 0.0
        self.controller.reset(t, m)

    def step(self, t: float, dt: float, ypr: F64Array, ypr_rate: F64Array, omega_frd: F64Array,
             z_ned_m: float, vz_ned_m_s: float, sp: Setpoint) -> MixResult:
        """One control tick: measurement -> controller -> mixer -> observer."""
        mix = self.step_inplace(t, dt, np.asarray(ypr, dtype=np.float64),
                                np.asarray(ypr_rate, dtype=np.float64),
                                np.asarray(omega_frd, dtype=np.float64), z_ned_m, vz_ned_m_s, sp)
        out = MixResult(mix.rotor_cmd.copy(), mix.thrust_n.copy(), mix.u_achieved.copy(),
                        mix.saturated, mix.limited)
        self.last_mix = out
        return out

    def step_inplace(self, t: float, dt: float, ypr: F64Array, ypr_rate: F64Array,
                     omega_frd: F64Array, z_ned_m: float, vz_ned_m_s: float,
                     sp: Setpoint) -> MixResult:
        """``step`` without allocating: the same numbers, but the returned ``MixResult`` (and
        ``last_mix``) is the mixer's, overwritten by the next tick. Arrays must be float64."""
        c = self._euler_fl
        if c is not None and sp.attitude_ypr is None:
            foh, par, st, tel, u = c.kernel_state(t, dt)
            obs = self.observer
            flags = euler_fl_core_tick(
                self._meas_buf, ypr, ypr_rate, omega_frd, float(z_ned_m), float(vz_ned_m_s),
                sp.p_ned, float(sp.yaw), sp.v_ned, float(sp.yaw_rate), dt, foh, par, st, tel, u,
                self.mixer.workspace, obs.state_view, obs.inv_mass)
            mix = self.mixer.result_for(flags, u)
            self.last_mix = mix
            return mix
        _load_measurement(self._meas_buf, ypr, ypr_rate, omega_frd, self.observer.state_view,
                          float(z_ned_m), float(vz_ned_m_s))
        u = self._update(t, dt, self.meas, sp)
        mix = self.mixer.mix_inplace(u)
        self.observer.update(dt, ypr, mix.u_achieved[0])
        self.last_mix = mix
        return mix

    @property
    def belief_p_ned(self) -> F64Array:
        """The autopilot's position belief: observer x, y and the measured z."""
        p = np.empty(3)
        p[0:2] = self.observer.p_ned_xy
        p[2] = self.meas.p_ned[2]
        return p

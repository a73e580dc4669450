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

Where the controller's horizontal position and velocity come from (``_load_measurement``):

- x/y loop open (the paper): the open-loop observer (the paper's law does not use them).
- x/y loop closed, navigation estimate valid (``nav_valid``): the navigation estimate
  (``--estimator truth``: the simulator's truth; ``onboard``: the EKF).
- x/y loop closed, navigation estimate not valid: the open-loop observer, shifted by the
  difference between the last valid estimate and the observer at that tick (position and
  velocity), so the feedback continues from where the estimate left it without a jump and then
  dead-reckons with the observer. Before any valid estimate the shift is zero. When the
  estimate comes back the loop takes it at once (a step of the dead-reckoning error, bounded by
  the loop's tilt limit). The observer itself is never corrected: it stays the paper's.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import njit

from autopilot.control.base import Controller, Measurement, Setpoint
from autopilot.control.euler_fl import EulerFLController, euler_fl_tick_trig, xy_loop_closed
from autopilot.mixer import WS_U1_ACHIEVED, Mixer, MixResult, mix_workspace
from autopilot.observer import XYObserver, observer_step_e3
from protocols.kinematics import R_ned_frd_e3_from_trig, ypr_trig
from protocols.types import F64Array
from protocols.vehicle import VehicleParams

# The measurement's arrays are views of one (23,) buffer, filled by one kernel call per tick:
# the measurement (15), the fallback's shift (estimate - observer: px, py, vx, vy), the source
# of this tick's x/y (XY_SRC_*), the observer's belief at the tick (obs x, obs y, z).
_M_YPR, _M_YPR_RATE, _M_OMEGA, _M_P, _M_V, _M_SHIFT, _M_SRC, _M_OBS = 0, 3, 6, 9, 12, 15, 19, 20
_M_N = 23
XY_SRC_INDEX = _M_SRC
"""Where the measurement buffer holds the tick's x/y source (``XY_SRC_*``)."""
XY_SRC_OPEN, XY_SRC_NAV, XY_SRC_OBSERVER = 0, 1, 2
"""Source of the controller's x/y: open loop (observer, unused), the navigation estimate, the
shifted observer (closed loop without a valid estimate)."""
_NO_NAV = np.zeros(3)
MEAS_P_NED = _M_P
"""Where the position the controller flies on (NED m) starts in ``FlightCore.meas_buffer``."""
MEAS_SHIFT = _M_SHIFT
"""Where the fallback's shift (estimate - observer: x, y m, then vx, vy m/s) starts in
``FlightCore.meas_buffer``."""


@njit(cache=True, inline="always")
def _load_measurement(meas: F64Array, ypr: F64Array, ypr_rate: F64Array, omega_frd: F64Array,
                      obs_x: F64Array, z_ned_m: float, vz_ned_m_s: float, closed: bool,
                      nav_p_ned: F64Array, nav_v_ned: F64Array, nav_valid: int) -> None:
    """``meas`` = [ypr, ypr_rate, omega_frd, (x, y, z), (vx, vy, vz), shift (4), source,
    (obs x, obs y, z)]: x/y from the source the module docstring gives, z and vz from the
    altitude estimate."""
    for i in range(3):
        meas[_M_YPR + i] = ypr[i]
        meas[_M_YPR_RATE + i] = ypr_rate[i]
        meas[_M_OMEGA + i] = omega_frd[i]
    if closed and nav_valid != 0:
        for i in range(2):
            meas[_M_P + i] = nav_p_ned[i]
            meas[_M_V + i] = nav_v_ned[i]
            meas[_M_SHIFT + i] = nav_p_ned[i] - obs_x[i]
            meas[_M_SHIFT + 2 + i] = nav_v_ned[i] - obs_x[2 + i]
        meas[_M_SRC] = XY_SRC_NAV
    elif closed:
        for i in range(2):
            meas[_M_P + i] = obs_x[i] + meas[_M_SHIFT + i]
            meas[_M_V + i] = obs_x[2 + i] + meas[_M_SHIFT + 2 + i]
        meas[_M_SRC] = XY_SRC_OBSERVER
    else:
        meas[_M_P] = obs_x[0]
        meas[_M_P + 1] = obs_x[1]
        meas[_M_V] = obs_x[2]
        meas[_M_V + 1] = obs_x[3]
        meas[_M_SRC] = XY_SRC_OPEN
    meas[_M_P + 2] = z_ned_m
    meas[_M_V + 2] = vz_ned_m_s
    meas[_M_OBS] = obs_x[0]
    meas[_M_OBS + 1] = obs_x[1]
    meas[_M_OBS + 2] = z_ned_m


@njit(cache=True, inline="always")
def euler_fl_core_tick(meas: F64Array, ypr: F64Array, ypr_rate: F64Array, omega_frd: F64Array,
                        z_ned_m: float, vz_ned_m_s: float, sp_p: F64Array, sp_yaw: float,
                        sp_v: F64Array, sp_yaw_rate: float, dt: float, foh: F64Array,
                        par: F64Array, st: F64Array, tel: F64Array, u: F64Array,
                        mix_ws: F64Array, obs_x: F64Array, inv_mass: float,
                        nav_p_ned: F64Array, nav_v_ned: F64Array, nav_valid: int) -> int:
    """``step_inplace`` for ``EulerFLController`` in one call: measurement, controller, mixer,
    observer. Returns the mixer's flags (-1: u not finite, the observer is then not advanced)."""
    _load_measurement(meas, ypr, ypr_rate, omega_frd, obs_x, z_ned_m, vz_ned_m_s,
                      xy_loop_closed(par), nav_p_ned, nav_v_ned, nav_valid)
    # The measured attitude's trig, once for the controller's laws and the observer; the
    # controller takes ``ypr``, ``ypr_rate`` (the measurement's values) and x, y, z as
    # scalars (no views: each costs two atomic reference-count updates).
    trig = ypr_trig(ypr)
    euler_fl_tick_trig(ypr, ypr_rate, (meas[_M_P], meas[_M_P + 1], meas[_M_P + 2]),
                       (meas[_M_V], meas[_M_V + 1], meas[_M_V + 2]), sp_p, sp_yaw, sp_v,
                       sp_yaw_rate, dt, foh, par, st, tel, u, trig)
    flags = mix_workspace(u, mix_ws)
    if flags >= 0:
        cps, sps, cth, sth, cph, sph = trig
        r02, r12, _ = R_ned_frd_e3_from_trig(cps, sps, cth, sth, cph, sph)
        observer_step_e3(obs_x, dt, r02, r12, mix_ws[WS_U1_ACHIEVED] * inv_mass)
    return flags


class FlightCore:
    def __init__(self, controller: Controller, model: VehicleParams) -> None:
        self.controller = controller
        self.model = model
        self.observer = XYObserver(model)
        self.mixer = Mixer(model)
        buf = np.zeros(_M_N)
        self._meas_buf = buf
        self.meas = Measurement(
            ypr=buf[_M_YPR:_M_YPR + 3], ypr_rate=buf[_M_YPR_RATE:_M_YPR_RATE + 3],
            omega_frd=buf[_M_OMEGA:_M_OMEGA + 3], p_ned=buf[_M_P:_M_P + 3],
            v_ned=buf[_M_V:_M_V + 3])
        self.observer_belief_view: F64Array = buf[_M_OBS:_M_OBS + 3]
        """The open-loop observer's position belief at the last tick, before its update
        (obs x, obs y, measured z; m, NED; a live view): the paper's comparison, whatever the
        controller feeds back."""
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
        """The (23,) measurement buffer ``euler_fl_core_tick`` fills."""
        return self._meas_buf

    @property
    def xy_source(self) -> int:
        """Where the last tick's x/y came from (``XY_SRC_*``)."""
        return int(self._meas_buf[_M_SRC])

    def xy_closed(self) -> bool:
        """Whether the controller closes the x/y loop (an ``EulerFLController`` with
        ``xy_loop = "closed"``)."""
        c = self._euler_fl
        return c is not None and c.gains.xy_loop == "closed"

    def reset(self, t: float, ypr: F64Array, p_ned: F64Array) -> None:
        """Start at rest at ``p_ned`` (the observer's known initial position)."""
        self.observer.reset(p_ned_xy=(float(p_ned[0]), float(p_ned[1])), v_ned_xy=(0.0, 0.0))
        m = self.meas
        m.ypr[:] = ypr
        m.ypr_rate[:] = 0.0
        m.omega_frd[:] = 0.0
        m.p_ned[:] = p_ned
        m.v_ned[:] = 0.0
        self._meas_buf[_M_SHIFT:_M_SHIFT + 4] = 0.0
        self.controller.reset(t, m)

    def step(self, t: float, dt: float, ypr: F64Array, ypr_rate: F64Array, omega_frd: F64Array,
             z_ned_m: float, vz_ned_m_s: float, sp: Setpoint, nav_p_ned: F64Array = _NO_NAV,
             nav_v_ned: F64Array = _NO_NAV, nav_valid: int = 0) -> MixResult:
        """One control tick: measurement -> controller -> mixer -> observer."""
        mix = self.step_inplace(t, dt, np.asarray(ypr, dtype=np.float64),
                                np.asarray(ypr_rate, dtype=np.float64),
                                np.asarray(omega_frd, dtype=np.float64), z_ned_m, vz_ned_m_s, sp,
                                np.asarray(nav_p_ned, dtype=np.float64),
                                np.asarray(nav_v_ned, dtype=np.float64), nav_valid)
        out = MixResult(mix.rotor_cmd.copy(), mix.thrust_n.copy(), mix.u_achieved.copy(),
                        mix.saturated, mix.limited)
        self.last_mix = out
        return out

    def step_inplace(self, t: float, dt: float, ypr: F64Array, ypr_rate: F64Array,
                     omega_frd: F64Array, z_ned_m: float, vz_ned_m_s: float,
                     sp: Setpoint, nav_p_ned: F64Array = _NO_NAV,
                     nav_v_ned: F64Array = _NO_NAV, nav_valid: int = 0) -> MixResult:
        """``step`` without allocating: the same numbers, but the returned ``MixResult`` (and
        ``last_mix``) is the mixer's, overwritten by the next tick. Arrays must be float64.
        ``nav_p_ned``, ``nav_v_ned`` (m, m/s NED; x, y used) and ``nav_valid`` are the
        navigation estimate the closed x/y loop feeds back (the module docstring)."""
        c = self._euler_fl
        if c is not None and sp.attitude_ypr is None:
            foh, par, st, tel, u = c.kernel_state(t, dt)
            obs = self.observer
            flags = euler_fl_core_tick(
                self._meas_buf, ypr, ypr_rate, omega_frd, float(z_ned_m), float(vz_ned_m_s),
                sp.p_ned, float(sp.yaw), sp.v_ned, float(sp.yaw_rate), dt, foh, par, st, tel, u,
                self.mixer.workspace, obs.state_view, obs.inv_mass, nav_p_ned, nav_v_ned,
                int(nav_valid))
            mix = self.mixer.result_for(flags, u)
            self.last_mix = mix
            return mix
        _load_measurement(self._meas_buf, ypr, ypr_rate, omega_frd, self.observer.state_view,
                          float(z_ned_m), float(vz_ned_m_s), False, nav_p_ned, nav_v_ned,
                          int(nav_valid))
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

    def position_xy(self, nav_p_ned: F64Array, nav_valid: int) -> F64Array:
        """The horizontal position (m, NED) a hold point or a controller reset starts from, the
        one the controller flies on (``_load_measurement``): with the x/y loop closed the
        navigation estimate when it is valid, else the observer with the fallback's shift;
        with it open the observer (copy)."""
        if self.xy_closed() and nav_valid:
            return np.array(nav_p_ned[0:2], dtype=np.float64)
        p = self.observer.p_ned_xy
        if self.xy_closed():
            p = p + self._meas_buf[_M_SHIFT:_M_SHIFT + 2]
        return p

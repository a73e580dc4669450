"""The batched flight's kernel: N vehicles, each flown exactly as
``gcs.lab.reproduce.run_inprocess`` flies one, by the same per-vehicle kernels.

Per vehicle and control tick ``k`` (``t = k dt``), in ``run_inprocess``'s order:

1. the setpoint: ``gcs.lab.trajectories.named_setpoint`` (the named trajectories' own kernels);
2. the measurement: the plant's truth plus the run's white noise
   (``gcs.lab.measurement_noise.measure``, zero noise: the truth);
   the autopilot's tick: ``autopilot.core.euler_fl_core_tick`` on it (the paper's controller
   with its adaptive estimator, the mixer, the x/y observer);
   a non-finite ``u`` (flags -1) stops the vehicle, flagged ``NONFINITE``;
3. on a log row (``k % decim == 0`` or the last tick) the summary's quantities are added to
   the vehicle's running sums and extremes (``Tally``), with ``gcs.flightlog.summarize``'s
   definitions: angle errors ``wrap(desired - true)``, position errors ``reference - true``,
   the observer's ``belief - true`` for x and y; ``max_final_10s`` over the rows at or after
   ``t_final_from``; on a trace row the whole ``run_inprocess`` log row (``TRACE_CHANNELS``);
4. the plant's control interval: ``simulator.plant.step_kernel``; a crash (the plant's flag)
   stops the vehicle, flagged ``CRASHED``, and so does a non-finite state (``NONFINITE``).

Vehicles share nothing: ``fly_fleet`` runs them in a ``prange`` (each thread a chunk of whole
flights), so run ``i``'s numbers do not depend on its neighbours, on the chunking or on the
number of threads.

Threading layer: numba's default on Linux is GNU OpenMP when libgomp loads, and a process
that forks after its pool started (the campaign's local workers are forked) cannot run a
parallel region in the child. This module asks for a fork-safe layer (``forksafe``: TBB if
installed, else numba's ``workqueue``) unless ``NUMBA_THREADING_LAYER`` says otherwise; the
choice takes effect at the first parallel call.
"""

from __future__ import annotations

import math
import os
from typing import NamedTuple

import numba
import numpy as np
import numpy.typing as npt
from numba import njit, prange

from autopilot.core import euler_fl_core_tick
from autopilot.mixer import WS_ROTOR_CMD, WS_U_ACHIEVED
from gcs.lab import measurement_noise as mn
from gcs.lab.trajectories import named_setpoint
from protocols.borrowed import borrowed
from protocols.kinematics import wrap_pi
from protocols.types import F64Array
from simulator.plant import MODE_CRASHED, OUT_YPR, OUT_YPR_RATE, STATE_SIZE, step_kernel

I64Array = npt.NDArray[np.int64]
U64Array = npt.NDArray[np.uint64]

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "forksafe"  # type: ignore[attr-defined]

RAN, CRASHED, NONFINITE = 0, 1, 2
"""``Tally.status``: flew its whole duration, stopped by a crash, stopped by a non-finite value."""

ERROR_QUANTITIES = 6
"""psi, theta, phi (rad), x, y, z (m): the rows of ``Tally.sq`` and ``Tally.max_final`` first."""
OBSERVER_QUANTITIES = 2
"""The observer's x, y (m): the last rows of ``Tally.sq``."""

TRACE_CHANNELS = ("t", "p_true_ned", "v_true_ned", "ypr_true", "ref_p_ned", "ypr_desired",
                  "p_obs_ned", "ypr_est", "u", "u_achieved", "rotor_cmd", "wind_est_frd",
                  "wind_true_frd", "s", "p_nav_ned", "v_nav_ned", "p_nav_var_ned")
"""The columns of a trace row, in order (``gcs.flightlog.CHANNELS``; a test pins the match)."""
TRACE_COLUMNS = 52


class TelIndex(NamedTuple):
    """Where ``euler_fl_core_tick``'s arrays hold what the summary and the log read (indices
    into a vehicle's ``tel`` and ``meas`` rows, taken from the controller's and the core's own
    views)."""

    ref_p_ned: I64Array  # (3,) into tel: filtered reference position, m
    ypr_desired: I64Array  # (3,) into tel: desired [psi, theta, phi], rad
    u: I64Array  # (4,) into tel: the controller's u
    wind_est_frd: I64Array  # (3,) into tel: A_hat, N m
    s: I64Array  # (3,) into tel: composite error, rad/s
    obs_belief: I64Array  # (3,) into meas: the observer's belief at the tick, m


class Fleet(NamedTuple):
    """N vehicles' kernel arrays, row ``i`` = vehicle ``i``; each row is what the single flight
    hands the same kernels (``Plant.kernel_arrays``, ``EulerFLController.kernel_state``,
    ``Mixer.workspace``, ``XYObserver.state_view``, ``FlightCore.meas_buffer``)."""

    plant_buf: F64Array  # (N, BUF_SIZE) plant state, outputs, modes
    plant_prm: F64Array  # (N, PARAM_SIZE) plant parameters
    par: F64Array  # (N, PAR) controller parameters
    st: F64Array  # (N, ST) controller state
    tel: F64Array  # (N, TEL) controller telemetry
    u: F64Array  # (N, 4) controller output
    foh: F64Array  # (N, 3, 5) reference filter step for the vehicle's dt
    mix_ws: F64Array  # (N, WS) mixer workspace
    obs_x: F64Array  # (N, 4) observer state
    meas: F64Array  # (N, 23) measurement buffer
    sp: F64Array  # (N, 6) setpoint scratch: p_ned, v_ned
    noise_key: U64Array  # (N,) the measurement noise's key (measurement_noise.noise_key)
    noise_sigma: F64Array  # (N, 4) its standard deviations (FlightSpec.sensor_noise)
    measured: F64Array  # (N, measurement_noise.CHANNELS) the tick's measurement scratch
    inv_mass: F64Array  # (N,) 1 / model mass, 1/kg
    wind_true_frd: F64Array  # (N, 3) the plant's disturbance moment (logged), N m
    dt: F64Array  # (N,) control interval, s
    n_steps: I64Array  # (N,) control intervals of the flight
    decim: I64Array  # (N,) ticks per log row of the summary
    trajectory: I64Array  # (N,) ``gcs.lab.trajectories.KERNEL_CODES``
    t_final_from: F64Array  # (N,) the summary's last-10-s window starts here, s


class Tally(NamedTuple):
    """Per-vehicle results the kernel accumulates (zeros and -inf before the flight)."""

    sq: F64Array  # (N, 8) sums of squares: 6 errors, then the observer's x, y
    sq_comp: F64Array  # (N, 8) their running compensations (Neumaier): the sum is sq + sq_comp
    max_final: F64Array  # (N, 6) max |error| over rows with t >= t_final_from (-inf: none)
    max_obs: F64Array  # (N, 2) max |observer error|
    final_obs: F64Array  # (N, 2) the last row's observer error
    rows: I64Array  # (N,) log rows counted
    t_end: F64Array  # (N,) time of the last log row, s
    ticks: I64Array  # (N,) control intervals flown (plant steps)
    status: I64Array  # (N,) RAN, CRASHED, NONFINITE
    trace_rows: I64Array  # (N,) trace rows written


class Trace(NamedTuple):
    """Where traced vehicles write their log rows: vehicle ``i`` from row ``row0[i]`` of
    ``table`` (-1: not traced), every ``decim[i]`` ticks and at the last."""

    table: F64Array  # (rows, TRACE_COLUMNS)
    row0: I64Array  # (N,)
    decim: I64Array  # (N,)


@njit(cache=True, parallel=True)
def fly_fleet(fleet: Fleet, tally: Tally, trace: Trace, ix: TelIndex) -> None:
    """Fly every vehicle of ``fleet`` to its end (in place), results into ``tally``."""
    for i in prange(fleet.dt.shape[0]):
        fly_one(i, fleet, tally, trace, ix)


@njit(cache=True)
def fly_one(i: int, f: Fleet, out: Tally, tr: Trace, ix: TelIndex) -> None:
    """Vehicle ``i``'s whole flight (the module docstring's steps), on copies of its rows that
    only this call holds (``_Own``), written back at the end."""
    o = _own(i, f, out, ix)
    # The loop works on borrowed views of the rows ``o`` holds (``protocols.borrowed``): the
    # per-tick kernels then take no atomic reference counts on them.
    buf, prm, par, st, tel, u, foh = (borrowed(o.plant_buf), borrowed(o.plant_prm),
                                      borrowed(o.par), borrowed(o.st), borrowed(o.tel),
                                      borrowed(o.u), borrowed(o.foh))
    ws, obs_x, meas, sigma, mz, wind = (borrowed(o.mix_ws), borrowed(o.obs_x),
                                        borrowed(o.meas), borrowed(o.noise_sigma),
                                        borrowed(o.measured), borrowed(o.wind_true_frd))
    sq, sq_comp, max_final, max_obs, final_obs = (borrowed(o.sq), borrowed(o.sq_comp),
                                                  borrowed(o.max_final), borrowed(o.max_obs),
                                                  borrowed(o.final_obs))
    own_ix = o.ix
    sp = borrowed(o.sp)
    cmd = ws[WS_ROTOR_CMD:WS_ROTOR_CMD + 4]
    sp_p, sp_v = sp[0:3], sp[3:6]
    p, v, omega = buf[0:3], buf[3:6], buf[10:13]
    ypr, ypr_rate = buf[OUT_YPR:OUT_YPR + 3], buf[OUT_YPR_RATE:OUT_YPR_RATE + 3]
    m_ypr, m_ypr_rate = mz[mn.OUT_YPR:mn.OUT_YPR + 3], mz[mn.OUT_YPR_RATE:mn.OUT_YPR_RATE + 3]
    key, dt, n_steps, decim, code = f.noise_key[i], f.dt[i], f.n_steps[i], f.decim[i], \
        f.trajectory[i]
    inv_mass, t_fin = f.inv_mass[i], f.t_final_from[i]
    row, tr_decim = tr.row0[i], tr.decim[i]
    status = RAN
    ticks = rows = traced = 0
    t_end = 0.0
    for k in range(n_steps + 1):
        t = k * dt
        yaw = named_setpoint(code, t, sp_p, sp_v)
        mn.measure(key, k, sigma, ypr, ypr_rate, p[2], v[2], mz)
        flags = euler_fl_core_tick(meas, m_ypr, m_ypr_rate, omega, mz[mn.OUT_Z], mz[mn.OUT_VZ],
                                   sp_p, yaw, sp_v, 0.0, dt, foh, par, st, tel, u, ws, obs_x,
                                   inv_mass, p, v, 1)
        if flags < 0:
            status = NONFINITE
            break
        if k % decim == 0 or k == n_steps:
            _tally_row(t >= t_fin, buf, tel, meas, own_ix, sq, sq_comp, max_final, max_obs,
                       final_obs)
            rows += 1
            t_end = t
        if row >= 0 and (k % tr_decim == 0 or k == n_steps):
            _trace_row(tr.table[row], t, buf, m_ypr, tel, meas, ws, wind, own_ix)
            row += 1
            traced += 1
        if k == n_steps:
            break
        step_kernel(buf, cmd, dt, True, prm)
        ticks += 1
        if buf[MODE_CRASHED] != 0.0:
            status = CRASHED
            break
        if not _finite(buf, STATE_SIZE):
            status = NONFINITE
            break
    _give_back(i, o, f, out)
    out.rows[i] += rows
    if rows:
        out.t_end[i] = t_end
    out.trace_rows[i] += traced
    out.ticks[i] = ticks
    out.status[i] = status


class _Own(NamedTuple):
    """One vehicle's rows of ``Fleet`` and ``Tally`` and the shared ``TelIndex``, copied into
    arrays of their own: a view of a shared array takes a reference on that array's one
    counter, which every thread would then update at each of the kernels' many views
    (``fly_fleet``'s threads stalled on it); copies give each flight counters of its own."""

    plant_buf: F64Array
    plant_prm: F64Array
    par: F64Array
    st: F64Array
    tel: F64Array
    u: F64Array
    foh: F64Array
    mix_ws: F64Array
    obs_x: F64Array
    meas: F64Array
    sp: F64Array
    noise_sigma: F64Array
    measured: F64Array
    wind_true_frd: F64Array
    sq: F64Array
    sq_comp: F64Array
    max_final: F64Array
    max_obs: F64Array
    final_obs: F64Array
    ix: TelIndex


@njit(cache=True)
def _own(i: int, f: Fleet, out: Tally, ix: TelIndex) -> _Own:
    return _Own(f.plant_buf[i].copy(), f.plant_prm[i].copy(), f.par[i].copy(), f.st[i].copy(),
                f.tel[i].copy(), f.u[i].copy(), f.foh[i].copy(), f.mix_ws[i].copy(),
                f.obs_x[i].copy(), f.meas[i].copy(), f.sp[i].copy(), f.noise_sigma[i].copy(),
                f.measured[i].copy(), f.wind_true_frd[i].copy(), out.sq[i].copy(),
                out.sq_comp[i].copy(), out.max_final[i].copy(), out.max_obs[i].copy(),
                out.final_obs[i].copy(),
                TelIndex(ix.ref_p_ned.copy(), ix.ypr_desired.copy(), ix.u.copy(),
                         ix.wind_est_frd.copy(), ix.s.copy(), ix.obs_belief.copy()))


@njit(cache=True)
def _give_back(i: int, o: _Own, f: Fleet, out: Tally) -> None:
    """The flown state and the tallies back into vehicle ``i``'s rows."""
    f.plant_buf[i] = o.plant_buf
    f.st[i] = o.st
    f.tel[i] = o.tel
    f.u[i] = o.u
    f.mix_ws[i] = o.mix_ws
    f.obs_x[i] = o.obs_x
    f.meas[i] = o.meas
    f.sp[i] = o.sp
    f.measured[i] = o.measured
    out.sq[i] = o.sq
    out.sq_comp[i] = o.sq_comp
    out.max_final[i] = o.max_final
    out.max_obs[i] = o.max_obs
    out.final_obs[i] = o.final_obs


@njit(cache=True)
def _finite(x: F64Array, n: int) -> bool:
    """Whether ``x[:n]`` is all finite (a count, not a slice: a view of the buffer would cost
    a reference count update per tick)."""
    for j in range(n):  # noqa: SIM110 (a plain loop compiles to a plain loop)
        if not math.isfinite(x[j]):
            return False
    return True


@njit(cache=True)
def _add(total: F64Array, comp: F64Array, j: int, x: float) -> None:
    """``total[j] += x`` compensated (Neumaier): ``total[j] + comp[j]`` is the sum within a
    rounding or two, whatever the number of rows (numpy's pairwise sums are as close)."""
    t = total[j] + x
    if abs(total[j]) >= abs(x):
        comp[j] += (total[j] - t) + x
    else:
        comp[j] += (x - t) + total[j]
    total[j] = t


@njit(cache=True)
def _tally_row(final: bool, buf: F64Array, tel: F64Array, meas: F64Array, ix: TelIndex,
               sq: F64Array, sq_comp: F64Array, max_final: F64Array, max_obs: F64Array,
               final_obs: F64Array) -> None:
    """Add one log row's quantities (``gcs.flightlog.SUMMARY_QUANTITIES``) to a vehicle's
    ``Tally`` rows (``final``: the row is in the last-10-s window)."""
    for j in range(ERROR_QUANTITIES):
        if j < 3:
            e = wrap_pi(tel[ix.ypr_desired[j]] - buf[OUT_YPR + j])  # (flightlog._wrap)
        else:
            e = tel[ix.ref_p_ned[j - 3]] - buf[j - 3]
        _add(sq, sq_comp, j, e * e)
        if final:
            max_final[j] = max(max_final[j], abs(e))
    for j in range(OBSERVER_QUANTITIES):
        e = meas[ix.obs_belief[j]] - buf[j]
        _add(sq, sq_comp, ERROR_QUANTITIES + j, e * e)
        max_obs[j] = max(max_obs[j], abs(e))
        final_obs[j] = e


@njit(cache=True)
def _put(row: F64Array, c: int, src: F64Array, idx: I64Array) -> int:
    for j in range(idx.shape[0]):
        row[c + j] = src[idx[j]]
    return c + idx.shape[0]


@njit(cache=True)
def _copy(row: F64Array, c: int, src: F64Array) -> int:
    for j in range(src.shape[0]):
        row[c + j] = src[j]
    return c + src.shape[0]


@njit(cache=True)
def _trace_row(row: F64Array, t: float, buf: F64Array, m_ypr: F64Array, tel: F64Array,
               meas: F64Array, ws: F64Array, wind_true: F64Array, ix: TelIndex) -> None:
    """``run_inprocess``'s log row (``TRACE_CHANNELS``) of the tick at ``t`` (``m_ypr``: the
    measured attitude)."""
    p, v, ypr = buf[0:3], buf[3:6], buf[OUT_YPR:OUT_YPR + 3]
    row[0] = t
    c = _copy(row, 1, p)
    c = _copy(row, c, v)
    c = _copy(row, c, ypr)
    c = _put(row, c, tel, ix.ref_p_ned)
    c = _put(row, c, tel, ix.ypr_desired)
    c = _put(row, c, meas, ix.obs_belief)
    c = _copy(row, c, m_ypr)  # (the attitude estimate: the measurement)
    c = _put(row, c, tel, ix.u)
    c = _copy(row, c, ws[WS_U_ACHIEVED:WS_U_ACHIEVED + 4])
    c = _copy(row, c, ws[WS_ROTOR_CMD:WS_ROTOR_CMD + 4])
    c = _put(row, c, tel, ix.wind_est_frd)
    c = _copy(row, c, wind_true)
    c = _put(row, c, tel, ix.s)
    c = _copy(row, c, p)  # (the navigation estimate: the truth)
    c = _copy(row, c, v)
    for j in range(3):
        row[c + j] = math.nan  # (the truth as estimate publishes no covariance)

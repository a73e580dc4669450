"""CPU time of the parts of the autopilot's core tick (``autopilot.core.euler_fl_core_tick``).

The inputs are those of a real flight: one vehicle of ``bench_batch``'s campaign (the paper's
wind scenario on its helix, adaptive, a model error) flown for ``--ticks`` control ticks, each
tick's measurement, setpoint and the controller's intermediate values (its telemetry and
scratch) recorded. Each part then runs alone, in its own compiled loop, on those recorded
inputs in turn (the state it advances restored at the start of each pass, so every pass
repeats the recorded flight; the whole tick's and the controller's loops hold their arrays as
``gcs.campaign.batch_kernels.fly_one`` does, ``protocols.borrowed``): the whole core tick,
the controller alone, the measurement's load, the reference filter (four channels'
derivatives and steps), the desired-attitude jets, the angle law with the adaptive estimate,
the mixer, the observer; and the cost of a few single operations on the same kind of data
(libm calls, a division) for scale.

Run: ``.venv/bin/python benchmarks/bench_tick.py [--ticks 1000] [--passes 200]
[--repeats 5]``. A script, not a test. It prints, per part, the CPU ns per tick of the best and
the median of ``--repeats`` runs (CPU time of this process, one thread: what one core does,
whatever else the machine runs) and the machine's load before and after.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from collections.abc import Callable

import numba
import numpy as np
from bench_batch import specs  # (the same campaign as bench_batch; run from benchmarks/)
from numba import njit

from autopilot.control.euler_fl import (
    _T_E,
    _T_REF,
    _T_S,
    _T_YPR_ACC_D,
    _T_YPR_RATE_D,
    _angle_torque,
    desired_attitude_jet_values,
    euler_fl_tick,
)
from autopilot.control.reference import reference_advance_at, reference_derivatives_of
from autopilot.core import _load_measurement, euler_fl_core_tick
from autopilot.mixer import WS_ROTOR_CMD, WS_U1_ACHIEVED, mix_workspace
from autopilot.observer import observer_step
from gcs.campaign.batch import build_fleet
from gcs.lab.trajectories import named_setpoint
from protocols.borrowed import borrowed
from protocols.kinematics import ypr_trig
from simulator.plant import OUT_YPR, OUT_YPR_RATE, step_kernel

# A recorded tick's row: the inputs of euler_fl_core_tick, then the controller's state and
# telemetry after the tick, the observer before it, the u the tick gave.
_R_YPR, _R_RATE, _R_OMEGA, _R_P, _R_V, _R_SP, _R_YAW = 0, 3, 6, 9, 12, 15, 21
_R_N = 22


@njit(cache=True)
def _record(buf: np.ndarray, prm: np.ndarray, par: np.ndarray, st: np.ndarray,
            tel: np.ndarray, u: np.ndarray, foh: np.ndarray, ws: np.ndarray, obs_x: np.ndarray,
            meas: np.ndarray, inv_mass: float, dt: float, code: int, rec: np.ndarray,
            tels: np.ndarray, sts: np.ndarray, obss: np.ndarray, us: np.ndarray,
            u1a: np.ndarray) -> None:
    """Fly ``rec.shape[0]`` ticks as ``fly_one`` does (no measurement noise), recording."""
    sp = np.zeros(6)
    cmd = ws[WS_ROTOR_CMD:WS_ROTOR_CMD + 4]
    for k in range(rec.shape[0]):
        yaw = named_setpoint(code, k * dt, sp[0:3], sp[3:6])
        r = rec[k]
        r[_R_YPR:_R_YPR + 3] = buf[OUT_YPR:OUT_YPR + 3]
        r[_R_RATE:_R_RATE + 3] = buf[OUT_YPR_RATE:OUT_YPR_RATE + 3]
        r[_R_OMEGA:_R_OMEGA + 3] = buf[10:13]
        r[_R_P:_R_P + 3] = buf[0:3]
        r[_R_V:_R_V + 3] = buf[3:6]
        r[_R_SP:_R_SP + 6] = sp
        r[_R_YAW] = yaw
        sts[k] = st
        obss[k] = obs_x
        euler_fl_core_tick(meas, r[_R_YPR:_R_YPR + 3], r[_R_RATE:_R_RATE + 3],
                           r[_R_OMEGA:_R_OMEGA + 3], r[_R_P + 2], r[_R_V + 2],
                           r[_R_SP:_R_SP + 3], yaw, r[_R_SP + 3:_R_SP + 6], 0.0, dt, foh, par,
                           st, tel, u, ws, obs_x, inv_mass, r[_R_P:_R_P + 3],
                           r[_R_V:_R_V + 3], 1)
        tels[k] = tel
        us[k] = u
        u1a[k] = ws[WS_U1_ACHIEVED]
        step_kernel(buf, cmd, dt, True, prm)


@njit(cache=True)
def _core(rec: np.ndarray, st0: np.ndarray, obs0: np.ndarray, par: np.ndarray,
          st: np.ndarray, tel: np.ndarray, u: np.ndarray, foh: np.ndarray, ws: np.ndarray,
          obs_x: np.ndarray, meas: np.ndarray, inv_mass: float, dt: float,
          passes: int) -> int:
    rec, par, st, tel, u, foh, ws, obs_x, meas = (  # (as fly_one holds them)
        borrowed(rec), borrowed(par), borrowed(st), borrowed(tel), borrowed(u), borrowed(foh),
        borrowed(ws), borrowed(obs_x), borrowed(meas))
    flags = 0
    for _ in range(passes):
        st[:] = st0
        obs_x[:] = obs0
        for k in range(rec.shape[0]):
            r = rec[k]
            flags += euler_fl_core_tick(
                meas, r[_R_YPR:_R_YPR + 3], r[_R_RATE:_R_RATE + 3], r[_R_OMEGA:_R_OMEGA + 3],
                r[_R_P + 2], r[_R_V + 2], r[_R_SP:_R_SP + 3], r[_R_YAW], r[_R_SP + 3:_R_SP + 6],
                0.0, dt, foh, par, st, tel, u, ws, obs_x, inv_mass, r[_R_P:_R_P + 3],
                r[_R_V:_R_V + 3], 1)
    return flags


@njit(cache=True)
def _controller(rec: np.ndarray, st0: np.ndarray, par: np.ndarray, st: np.ndarray,
                tel: np.ndarray, u: np.ndarray, foh: np.ndarray, dt: float, passes: int
                ) -> float:
    rec, par, st, tel, u, foh = (borrowed(rec), borrowed(par), borrowed(st), borrowed(tel),
                                 borrowed(u), borrowed(foh))
    acc = 0.0
    for _ in range(passes):
        st[:] = st0
        for k in range(rec.shape[0]):
            r = rec[k]
            euler_fl_tick(r[_R_YPR:_R_YPR + 3], r[_R_RATE:_R_RATE + 3], r[_R_P:_R_P + 3],
                          r[_R_V:_R_V + 3], r[_R_SP:_R_SP + 3], r[_R_YAW],
                          r[_R_SP + 3:_R_SP + 6], 0.0, dt, foh, par, st, tel, u)
            acc += u[0]
    return acc


@njit(cache=True)
def _measurement(rec: np.ndarray, obss: np.ndarray, meas: np.ndarray, passes: int) -> float:
    acc = 0.0
    for _ in range(passes):
        for k in range(rec.shape[0]):
            r = rec[k]
            _load_measurement(meas, r[_R_YPR:_R_YPR + 3], r[_R_RATE:_R_RATE + 3],
                              r[_R_OMEGA:_R_OMEGA + 3], obss[k], r[_R_P + 2], r[_R_V + 2],
                              False, r[_R_P:_R_P + 3], r[_R_V:_R_V + 3], 1)
            acc += meas[12]
    return acc


@njit(cache=True)
def _reference(rec: np.ndarray, sts: np.ndarray, foh: np.ndarray, st: np.ndarray,
               out: np.ndarray, passes: int) -> float:
    acc = 0.0
    for _ in range(passes):
        st[:] = sts[0]
        for k in range(rec.shape[0]):
            r = rec[k]
            u_in = (r[_R_SP], r[_R_SP + 1], r[_R_SP + 2], r[_R_YAW])
            ud_in = (r[_R_SP + 3], r[_R_SP + 4], r[_R_SP + 5], 0.0)
            for c in range(4):
                d = reference_derivatives_of(st[3 * c], st[3 * c + 1], st[3 * c + 2], u_in[c],
                                             ud_in[c])
                for i in range(5):
                    out[5 * c + i] = d[i]
            for c in range(4):
                reference_advance_at(st, 3 * c, u_in[c], ud_in[c], foh)
            acc += out[4]
    return acc


@njit(cache=True)
def _jets(tels: np.ndarray, g: float, passes: int) -> float:
    """The open loop's jets: the desired acceleration, jerk and snap are the reference's."""
    acc = 0.0
    for _ in range(passes):
        for k in range(tels.shape[0]):
            t = tels[k]
            jet = desired_attitude_jet_values(t[_T_REF + 2], t[_T_REF + 7], t[_T_REF + 12],
                                              t[_T_REF + 3], t[_T_REF + 8], t[_T_REF + 13],
                                              t[_T_REF + 4], t[_T_REF + 9], t[_T_REF + 14],
                                              t[_T_REF + 15], t[_T_REF + 16], t[_T_REF + 17],
                                              g)
            acc += jet[2]
    return acc


@njit(cache=True)
def _angle(rec: np.ndarray, tels: np.ndarray, sts: np.ndarray, dt: float, par: np.ndarray,
           st: np.ndarray, tel: np.ndarray, passes: int) -> float:
    acc = 0.0
    for _ in range(passes):
        st[:] = sts[0]
        for k in range(rec.shape[0]):
            r, t = rec[k], tels[k]
            ypr, rate = r[_R_YPR:_R_YPR + 3], r[_R_RATE:_R_RATE + 3]
            ed = (rate[0] - t[_T_YPR_RATE_D], rate[1] - t[_T_YPR_RATE_D + 1],
                  rate[2] - t[_T_YPR_RATE_D + 2])
            tau = _angle_torque(ypr_trig(ypr), rate,
                                (t[_T_YPR_ACC_D], t[_T_YPR_ACC_D + 1], t[_T_YPR_ACC_D + 2]),
                                (t[_T_E], t[_T_E + 1], t[_T_E + 2]), ed,
                                (t[_T_S], t[_T_S + 1], t[_T_S + 2]), dt, par, st, tel)
            acc += tau[0]
    return acc


@njit(cache=True)
def _mixer(us: np.ndarray, ws: np.ndarray, passes: int) -> int:
    flags = 0
    for _ in range(passes):
        for k in range(us.shape[0]):
            flags += mix_workspace(us[k], ws)
    return flags


@njit(cache=True)
def _observer(rec: np.ndarray, obss: np.ndarray, u1a: np.ndarray, inv_mass: float,
              dt: float, x: np.ndarray, passes: int) -> float:
    acc = 0.0
    for _ in range(passes):
        x[:] = obss[0]
        for k in range(rec.shape[0]):
            observer_step(x, dt, rec[k, _R_YPR:_R_YPR + 3], u1a[k] * inv_mass)
        acc += x[0]
    return acc


@njit(cache=True)
def _libm(rec: np.ndarray, op: int, passes: int) -> float:
    """One operation per tick on the recorded pitch (0 sin, 1 cos, 2 sin and cos, 3 tan,
    4 asin, 5 sqrt, 6 a division, 7 nothing: the loop itself)."""
    acc = 0.0
    for _ in range(passes):
        for k in range(rec.shape[0]):
            x = rec[k, _R_YPR + 1]
            if op == 0:
                acc += math.sin(x)
            elif op == 1:
                acc += math.cos(x)
            elif op == 2:
                acc += math.sin(x) * math.cos(x)
            elif op == 3:
                acc += math.tan(x)
            elif op == 4:
                acc += math.asin(x)
            elif op == 5:
                acc += math.sqrt(1.0 + x)
            elif op == 6:
                acc += 1.0 / (1.0 + x)
            else:
                acc += x
    return acc


def _cpu_ns(call: Callable[[int], object], ticks: int, passes: int, repeats: int
            ) -> tuple[float, float]:
    call(1)  # compile or load
    runs = []
    for _ in range(repeats):
        c0 = time.process_time()
        call(passes)
        runs.append((time.process_time() - c0) / (passes * ticks) * 1e9)
    return min(runs), statistics.median(runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1000, help="control ticks recorded (2 ms each)")
    ap.add_argument("--passes", type=int, default=200, help="passes over them per run")
    ap.add_argument("--repeats", type=int, default=5, help="runs per part")
    args = ap.parse_args()
    numba.set_num_threads(1)
    f = build_fleet(specs(1, args.ticks * 0.002))
    dt, inv_mass = float(f.dt[0]), float(f.inv_mass[0])
    n = args.ticks
    par, foh = f.par[0], f.foh[0]
    st, tel, u, ws, obs_x, meas = (f.st[0].copy(), f.tel[0].copy(), f.u[0].copy(),
                                   f.mix_ws[0].copy(), f.obs_x[0].copy(), f.meas[0].copy())
    rec = np.zeros((n, _R_N))
    tels, sts = np.zeros((n, tel.size)), np.zeros((n, st.size))
    obss, us, u1a = np.zeros((n, 4)), np.zeros((n, 4)), np.zeros(n)
    _record(f.plant_buf[0].copy(), f.plant_prm[0], par, st.copy(), tel, u, foh, ws.copy(),
            obs_x.copy(), meas, inv_mass, dt, int(f.trajectory[0]), rec, tels, sts, obss, us,
            u1a)
    g = float(par[1])
    ref_out = np.zeros(20)
    parts: list[tuple[str, Callable[[int], object]]] = [
        ("euler_fl_core_tick (whole)", lambda p: _core(rec, sts[0], obss[0], par, st, tel, u,
                                                        foh, ws, obs_x, meas, inv_mass, dt, p)),
        ("controller (euler_fl_tick)", lambda p: _controller(rec, sts[0], par, st, tel, u, foh,
                                                             dt, p)),
        ("measurement (_load_measurement)", lambda p: _measurement(rec, obss, meas, p)),
        ("reference filter (4 channels)", lambda p: _reference(rec, sts, foh, st, ref_out, p)),
        ("desired-attitude jets", lambda p: _jets(tels, g, p)),
        ("angle law + adaptive (_angle_torque)", lambda p: _angle(rec, tels, sts, dt, par, st,
                                                                 tel, p)),
        ("mixer (mix_workspace)", lambda p: _mixer(us, ws, p)),
        ("observer (observer_step)", lambda p: _observer(rec, obss, u1a, inv_mass, dt,
                                                         obs_x, p)),
    ]
    for op, name in enumerate(("sin", "cos", "sin and cos", "tan", "asin", "sqrt",
                               "division", "the loop alone")):
        parts.append((f"  one {name}", lambda p, op=op: _libm(rec, op, p)))
    print(f"load average before: {os.getloadavg()[0]:.2f} (cpus: {os.cpu_count()}); "
          f"{n} ticks x {args.passes} passes, {args.repeats} repeats; CPU ns per tick")
    for name, call in parts:
        best, med = _cpu_ns(call, n, args.passes, args.repeats)
        print(f"  {name:40s} best {best:7.1f}  median {med:7.1f}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

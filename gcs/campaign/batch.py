"""The batched flight: N runs, each its own ``FlightSpec``, flown at once by one compiled kernel.

Each run is ``gcs.lab.reproduce.run_inprocess`` of its spec (ideal measurements from the plant's
truth with the spec's white measurement noise, the paper's controller, a named trajectory): the
vehicle's plant and flight core are set up by the same classes (``Plant``, ``FlightCore``),
their kernel arrays stacked as rows, and ``batch_kernels.fly_fleet`` steps every row with the
same per-vehicle kernels. Instead of a log it keeps the summary's statistics as running sums
and extremes, so ``fly_batch([spec]).run(0)`` equals
``metrics_from_summary(run_inprocess(spec).summary)``: every metric bit for bit except the
``rms`` values, whose sums of squares are added in another order (numpy's pairwise sums per log
chunk; here one compensated running sum, as close to the exact sum), within 1e-12 relative.

A run that stops early (a crash, a non-finite value) ends its summary's last-10-s window at
its own last row, which is known only after the flight: those runs are flown a second time with
that window (the flight is deterministic), and only their ``max_final_10s`` is taken from it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from functools import lru_cache

import numba
import numpy as np

from autopilot.control import make_controller
from autopilot.core import FlightCore
from gcs.campaign.batch_kernels import (
    CRASHED,
    ERROR_QUANTITIES,
    NONFINITE,
    OBSERVER_QUANTITIES,
    TRACE_CHANNELS,
    TRACE_COLUMNS,
    Fleet,
    Tally,
    TelIndex,
    Trace,
    fly_fleet,
)
from gcs.campaign.metrics import ERROR_AXES, METRICS, OBSERVER_AXES, BatchResult
from gcs.flightlog import CHANNELS, FlightLog
from gcs.lab.measurement_noise import CHANNELS as NOISE_CHANNELS
from gcs.lab.measurement_noise import noise_key, sigmas
from gcs.lab.reproduce import build_flight
from gcs.lab.scenarios import FlightSpec
from gcs.lab.trajectories import KERNEL_CODES
from protocols.vehicle import VehicleParams, load_vehicle

MAX_THREADS: int = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]
"""The most threads ``fly_batch`` runs (numba's pool: the CPUs, or ``NUMBA_NUM_THREADS``)."""
FINAL_WINDOW_S = 10.0
"""``max_final_10s``: the summary's window before the last row, s."""


def fly_batch(specs: Sequence[FlightSpec], *, trace_runs: Sequence[int] = (),
              trace_rate_hz: float = 100.0, threads: int | None = None) -> BatchResult:
    """Fly every spec (run ``i`` = ``specs[i]``) and return their ``METRICS``; ``trace_runs``:
    the runs whose logs to return (``run_inprocess``'s channels at ``trace_rate_hz``);
    ``threads``: numba threads (default: numba's current setting). Raises ValueError, before
    flying anything, for a spec this flight cannot fly or a bad option."""
    specs = list(specs)
    if not specs:
        raise ValueError("no runs to fly")
    traced = sorted(set(int(r) for r in trace_runs))
    if traced and not (traced[0] >= 0 and traced[-1] < len(specs)):
        raise ValueError(f"trace_runs must index the {len(specs)} runs, got {list(trace_runs)}")
    if traced and not (math.isfinite(trace_rate_hz) and trace_rate_hz > 0.0):
        raise ValueError(f"trace_rate_hz must be positive and finite, got {trace_rate_hz!r}")
    n_threads = numba.get_num_threads() if threads is None else threads
    if not 1 <= n_threads <= MAX_THREADS:
        raise ValueError(f"threads must be 1..{MAX_THREADS}, got {threads!r}")
    wall0 = time.perf_counter()
    fleet = build_fleet(specs)
    trace, rows = _trace(specs, traced, trace_rate_hz)
    tally = new_tally(len(specs))
    before = numba.get_num_threads()
    numba.set_num_threads(n_threads)
    try:
        fly_fleet(fleet, tally, trace, tel_index())
        early = np.flatnonzero(tally.status != 0)
        if early.size:  # their last-10-s window ends at their own last row
            again = build_fleet([specs[i] for i in early],
                                t_end_s=[float(t) for t in tally.t_end[early]])
            tally2 = new_tally(early.size)
            fly_fleet(again, tally2, _no_trace(early.size), tel_index())
            tally.max_final[early] = tally2.max_final
    finally:
        numba.set_num_threads(before)
    traces = {i: _log(trace.table[r:r + int(tally.trace_rows[i])]) for i, r in rows.items()}
    return BatchResult(metrics=metrics_of(tally), traces=traces,
                       vehicle_steps=int(tally.ticks.sum()),
                       wall_time_s=time.perf_counter() - wall0)


def check_spec(spec: FlightSpec) -> None:
    """ValueError when the batched flight cannot fly ``spec`` (what ``run_inprocess`` refuses,
    and what only its Python path flies: another controller, a CSV trajectory)."""
    if spec.sensors != "ideal" or spec.estimator != "truth":
        raise ValueError("the batched flight measures from truth: use sensors ideal and "
                         "estimator truth, or fly the two-process SITL (gcs demo)")
    if spec.gps_loss is not None or spec.gps_receiver != "m9n":
        raise ValueError("the batched flight has no GPS: gps_loss and gps_receiver fly "
                         "through the two processes (gcs demo)")
    if spec.controller != "euler-fl":
        raise ValueError(f"the batched flight runs the paper's controller (euler-fl), "
                         f"not {spec.controller!r}")
    if spec.trajectory not in KERNEL_CODES:
        raise ValueError(f"the batched flight flies the named trajectories "
                         f"({', '.join(KERNEL_CODES)}), not {spec.trajectory!r}: fly a CSV "
                         "trajectory with gcs reproduce")
    for name in ("duration_s", "control_rate_hz", "physics_rate_hz", "log_rate_hz"):
        value = getattr(spec, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} must be positive and finite, got {value!r}")
    sigmas(spec.sensor_noise)


def build_fleet(specs: Sequence[FlightSpec], t_end_s: Sequence[float] | None = None) -> Fleet:
    """The kernel arrays of ``specs`` (row ``i`` = run ``i``), each set up as ``run_inprocess``
    sets up its plant and flight core; ``t_end_s``: each run's last row, when known (default:
    its duration), for the summary's last-10-s window. Raises ValueError naming the run."""
    rows: list[tuple[np.ndarray, ...]] = []
    inv_mass = np.empty(len(specs))
    plants: dict[str, VehicleParams] = {}  # (a preset is read once, not once per run)
    for i, spec in enumerate(specs):
        try:
            check_spec(spec)
            if spec.vehicle not in plants:
                plants[spec.vehicle] = spec.plant_vehicle()
            model = spec.model_vehicle()
            rows.append(_vehicle_rows(spec, plants[spec.vehicle], model))
        except ValueError as exc:
            raise ValueError(f"run {i}: {exc}") from exc
        inv_mass[i] = 1.0 / model.mass
    buf, prm, par, st, tel, u, foh, ws, obs_x, meas = (np.stack(c) for c in zip(*rows, strict=True))
    n_steps = np.array([int(round(s.duration_s * s.control_rate_hz)) for s in specs])
    dt = np.array([1.0 / s.control_rate_hz for s in specs])
    t_end = n_steps * dt if t_end_s is None else np.asarray(t_end_s, dtype=np.float64)
    return Fleet(
        plant_buf=buf, plant_prm=prm, par=par, st=st, tel=tel, u=u, foh=foh, mix_ws=ws,
        obs_x=obs_x, meas=meas, sp=np.zeros((len(specs), 6)),
        noise_key=np.array([noise_key(s.seed) for s in specs], dtype=np.uint64),
        noise_sigma=np.stack([sigmas(s.sensor_noise) for s in specs]),
        measured=np.zeros((len(specs), NOISE_CHANNELS)),
        inv_mass=inv_mass,
        wind_true_frd=np.array([s.wind_moment_frd_nm for s in specs], dtype=np.float64),
        dt=dt, n_steps=n_steps,
        decim=np.array([max(1, int(round(s.control_rate_hz / s.log_rate_hz))) for s in specs]),
        trajectory=np.array([KERNEL_CODES[s.trajectory] for s in specs]),
        t_final_from=t_end - FINAL_WINDOW_S)


def _vehicle_rows(spec: FlightSpec, vehicle: VehicleParams, model: VehicleParams
                  ) -> tuple[np.ndarray, ...]:
    """One run's (plant_buf, plant_prm, par, st, tel, u, foh, mix_ws, obs_x, meas), set up as
    ``run_inprocess`` sets up its flight (``vehicle``, ``model``: the spec's plant and model)."""
    plant, core = build_flight(spec, vehicle, model)
    ctrl = core.kernel_controller()
    assert ctrl is not None  # (check_spec: the paper's controller)
    foh, par, st, tel, u = ctrl.kernel_state(0.0, 1.0 / spec.control_rate_hz)
    buf, prm = plant.kernel_arrays()
    return (buf, prm, par, st, tel, u, foh, core.mixer.workspace, core.observer.state_view,
            core.meas_buffer)


@lru_cache(maxsize=1)
def tel_index() -> TelIndex:
    """Where the flight core's arrays hold the logged values: each view the controller and the
    core hand out, located by filling their arrays with their own indices."""
    model = load_vehicle("paper")
    core = FlightCore(make_controller("euler-fl", model), model)
    ctrl = core.kernel_controller()
    assert ctrl is not None
    tel = ctrl.kernel_state(0.0, 0.002)[3]
    tel[:] = np.arange(tel.size)
    core.meas_buffer[:] = np.arange(core.meas_buffer.size)
    views = ctrl.telemetry_views()

    def at(view: np.ndarray) -> np.ndarray:
        return np.asarray(view, dtype=np.int64).copy()

    return TelIndex(ref_p_ned=at(views["ref_p_ned"]), ypr_desired=at(views["ypr_desired"]),
                    u=at(views["u"]), wind_est_frd=at(views["wind_moment_estimate_frd"]),
                    s=at(views["s"]), obs_belief=at(core.observer_belief_view))


def new_tally(n: int) -> Tally:
    """The kernel's results for ``n`` runs before they fly."""
    sq_n = ERROR_QUANTITIES + OBSERVER_QUANTITIES
    return Tally(sq=np.zeros((n, sq_n)), sq_comp=np.zeros((n, sq_n)),
                 max_final=np.full((n, ERROR_QUANTITIES), -math.inf),
                 max_obs=np.full((n, OBSERVER_QUANTITIES), -math.inf),
                 final_obs=np.full((n, OBSERVER_QUANTITIES), math.nan),
                 rows=np.zeros(n, dtype=np.int64), t_end=np.zeros(n),
                 ticks=np.zeros(n, dtype=np.int64), status=np.zeros(n, dtype=np.int64),
                 trace_rows=np.zeros(n, dtype=np.int64))


def metrics_of(tally: Tally) -> dict[str, np.ndarray]:
    """``METRICS`` from the kernel's sums, as ``gcs.flightlog.summarize`` reports them."""
    rows = np.maximum(tally.rows, 1)
    rms = np.where(tally.rows > 0, np.sqrt((tally.sq + tally.sq_comp) / rows[:, None]).T,
                   math.nan)
    out: dict[str, np.ndarray] = {}
    for j, axis in enumerate(ERROR_AXES):
        out[f"errors.{axis}.rms"] = rms[j]
        mf = tally.max_final[:, j]
        out[f"errors.{axis}.max_final_10s"] = np.where(mf == -math.inf, math.nan, mf)
    for j, axis in enumerate(OBSERVER_AXES):
        out[f"observer.{axis}.rms"] = rms[ERROR_QUANTITIES + j]
        out[f"observer.{axis}.max"] = tally.max_obs[:, j].copy()
        out[f"observer.{axis}.final"] = tally.final_obs[:, j].copy()
    out["crashed"] = (tally.status == CRASHED).astype(np.float64)
    out["nonfinite"] = (tally.status == NONFINITE).astype(np.float64)
    out["t_end_s"] = tally.t_end.copy()
    return {name: out[name] for name in METRICS}


def _trace(specs: Sequence[FlightSpec], traced: Sequence[int], rate_hz: float
           ) -> tuple[Trace, dict[int, int]]:
    """The trace table with a block of rows per traced run (``run_inprocess``'s row count)."""
    n = len(specs)
    row0 = np.full(n, -1, dtype=np.int64)
    decim = np.ones(n, dtype=np.int64)
    rows: dict[int, int] = {}
    total = 0
    for i in traced:
        s = specs[i]
        decim[i] = max(1, int(round(s.control_rate_hz / rate_hz)))
        row0[i] = rows[i] = total
        total += int(round(s.duration_s * s.control_rate_hz)) // int(decim[i]) + 2
    return Trace(np.full((total, TRACE_COLUMNS), math.nan), row0, decim), rows


def _no_trace(n: int) -> Trace:
    return Trace(np.zeros((0, TRACE_COLUMNS)), np.full(n, -1, dtype=np.int64),
                 np.ones(n, dtype=np.int64))


def _log(table: np.ndarray) -> FlightLog:
    """A ``FlightLog`` of trace rows (columns in ``TRACE_CHANNELS`` order)."""
    data: dict[str, np.ndarray] = {}
    col = 0
    for name in TRACE_CHANNELS:
        width = CHANNELS[name][0]
        data[name] = np.ascontiguousarray(table[:, col:col + width])
        col += width
    return FlightLog(data, len(table))

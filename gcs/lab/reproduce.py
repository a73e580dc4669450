"""In-process runner: the simulator's plant and the autopilot's flight core stepped in one
process, no sockets, for fast exact reproduction of the paper and for tests.

The loop is the only place that reads a clock (to report the real-time factor).

Per tick it allocates nothing: the setpoint is filled in place, the plant's outputs are read
through its read-only views, ``FlightCore.step_inplace`` reuses its arrays, and a log row is one
``np.concatenate`` of live views into a preallocated table whose column blocks are the log's
channels (``benchmarks/bench_inprocess.py`` measures the cost per tick).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.control import make_controller
from autopilot.control.base import Setpoint
from autopilot.core import FlightCore
from gcs.figures import write_figures
from gcs.flightlog import CHANNELS, FlightLog, summarize, write_summary
from gcs.lab.measurement_noise import CHANNELS as NOISE_CHANNELS
from gcs.lab.measurement_noise import (
    OUT_VZ,
    OUT_YPR,
    OUT_YPR_RATE,
    OUT_Z,
    measure,
    noise_key,
    sigmas,
)
from gcs.lab.scenarios import FlightSpec
from gcs.lab.trajectories import get_trajectory
from protocols.vehicle import VehicleParams
from simulator.plant import Plant, PlantConfig


@dataclass
class FlightResult:
    log: FlightLog
    summary: dict[str, Any]


def build_flight(spec: FlightSpec, vehicle: VehicleParams, model: VehicleParams
                 ) -> tuple[Plant, FlightCore]:
    """``spec``'s plant (of ``vehicle``, at its initial state) and flight core (its controller
    on ``model``), reset at t = 0: the set-up of ``run_inprocess`` and of each run of the
    batched flight (``gcs.campaign.batch``)."""
    plant = Plant(vehicle, PlantConfig(physics_rate_hz=spec.physics_rate_hz,
                                       disturbance_moment_frd_nm=spec.wind_moment_frd_nm,
                                       wind_ned_m_s=spec.wind_ned_m_s, ground=spec.ground),
                  p_ned=spec.initial_p_ned_m, ypr=spec.initial_ypr_rad)
    core = FlightCore(make_controller(spec.controller, model, adaptive=spec.adaptive,
                                      gamma=spec.gamma, xy_loop=spec.xy_loop), model)
    core.reset(0.0, plant.ypr, plant.p_ned)
    return plant, core


def run_inprocess(spec: FlightSpec) -> FlightResult:
    """Fly ``spec`` with ideal measurements from the plant's truth (the paper's setting), plus
    the white noise of ``spec.sensor_noise`` on the angles, rates, z and vz the controller
    measures (``gcs.lab.measurement_noise.measure``, keyed by ``spec.seed``)."""
    if spec.sensors != "ideal" or spec.estimator != "truth":
        raise ValueError("the in-process runner measures from truth: use --sensors ideal "
                         "--estimator truth, or fly the two-process SITL (gcs demo)")
    if spec.gps_loss is not None or spec.gps_receiver != "m9n":
        raise ValueError("the in-process runner has no GPS: --gps-loss and --gps-receiver fly "
                         "through the two processes (gcs demo)")
    sigma = sigmas(spec.sensor_noise)
    trajectory = get_trajectory(spec.trajectory)
    plant, core = build_flight(spec, spec.plant_vehicle(), spec.model_vehicle())
    wind_true = np.array(spec.wind_moment_frd_nm, dtype=np.float64)
    no_var = np.full(3, np.nan)  # (the truth as estimate publishes no covariance)

    dt = 1.0 / spec.control_rate_hz
    n_steps = int(round(spec.duration_s * spec.control_rate_hz))
    decim = max(1, int(round(spec.control_rate_hz / spec.log_rate_hz)))
    ctrl = core.controller
    views = getattr(ctrl, "telemetry_views", None)
    tel_views = views() if views is not None else None
    sp = Setpoint()
    t_now = np.zeros(1)
    p_true, v_true = plant.p_ned_view, plant.v_ned_view
    ypr, ypr_rate, omega = plant.ypr_view, plant.ypr_rate_view, plant.omega_frd_view
    step_core, step_plant = core.step_inplace, plant.step
    key = noise_key(spec.seed)
    measured = np.zeros(NOISE_CHANNELS)  # the tick's measurement: the truth plus its noise
    m_ypr, m_ypr_rate = measured[OUT_YPR:OUT_YPR + 3], measured[OUT_YPR_RATE:OUT_YPR_RATE + 3]

    wall0 = time.perf_counter()
    # The log: one table, each channel a block of its columns (in CHANNELS order).
    table = np.full((n_steps // decim + 2, sum(w for w, _ in CHANNELS.values())), np.nan)
    row = 0
    for k in range(n_steps + 1):
        t = k * dt
        trajectory(t, out=sp)
        measure(key, k, sigma, ypr, ypr_rate, p_true[2], v_true[2], measured)
        mix = step_core(t, dt, m_ypr, m_ypr_rate, omega, measured[OUT_Z], measured[OUT_VZ], sp,
                        p_true, v_true, 1)  # (the navigation estimate is the truth)
        if k % decim == 0 or k == n_steps:
            tel = tel_views if tel_views is not None else ctrl.telemetry()
            t_now[0] = t
            np.concatenate((t_now, p_true, v_true, ypr, tel["ref_p_ned"], tel["ypr_desired"],
                            core.observer_belief_view,  # at t, before this tick's update
                            m_ypr, tel["u"], mix.u_achieved, mix.rotor_cmd,
                            tel["wind_moment_estimate_frd"], wind_true, tel["s"],
                            p_true, v_true, no_var),  # (the estimate: the truth)
                           out=table[row])
            row += 1
        if k == n_steps:
            break
        step_plant(mix.rotor_cmd, dt)
        if plant.crashed:
            break
    log = FlightLog(_split_channels(table), row)
    wall = time.perf_counter() - wall0
    summary = summarize(log, scenario=spec.scenario, mode="in-process",
                        control_rate_hz=spec.control_rate_hz, wall_time_s=wall,
                        extra={"spec": spec.as_dict(), "crashed": plant.crashed,
                               "crash_reason": plant.crash_reason})
    return FlightResult(log, summary)


def _split_channels(table: np.ndarray) -> dict[str, np.ndarray]:
    """The log's channels from the columns of ``table`` (contiguous copies)."""
    data: dict[str, np.ndarray] = {}
    col = 0
    for name, (width, _) in CHANNELS.items():
        data[name] = np.ascontiguousarray(table[:, col:col + width])
        col += width
    return data


def write_outputs(result: FlightResult, out_dir: str | Path, figures: bool = True) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_summary(result.summary, out / "summary.json")
    result.log.save(out / "flight.npz")
    if figures:
        write_figures(result.log, out, title=f"({result.summary['scenario']})")
    return out

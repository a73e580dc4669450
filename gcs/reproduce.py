"""In-process runner: the simulator's plant and the autopilot's flight core stepped in one
process, no sockets, for fast exact reproduction of the paper and for tests.

The loop is the only place that reads a clock (to report the real-time factor).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.control import make_controller
from autopilot.core import FlightCore
from gcs.figures import write_figures
from gcs.flightlog import FlightLog, summarize, write_summary
from gcs.scenarios import FlightSpec
from gcs.trajectories import get_trajectory
from simulator.plant import Plant, PlantConfig


@dataclass
class FlightResult:
    log: FlightLog
    summary: dict[str, Any]


def run_inprocess(spec: FlightSpec) -> FlightResult:
    """Fly ``spec`` with ideal measurements from the plant's truth (the paper's setting)."""
    if spec.sensors != "ideal" or spec.estimator != "truth":
        raise ValueError("the in-process runner measures from truth: use --sensors ideal "
                         "--estimator truth, or fly the two-process SITL (gcs demo)")
    trajectory = get_trajectory(spec.trajectory)
    plant_vehicle = spec.plant_vehicle()
    model = spec.model_vehicle()
    plant = Plant(plant_vehicle, PlantConfig(physics_rate_hz=spec.physics_rate_hz,
                                             disturbance_moment_frd_nm=spec.wind_moment_frd_nm,
                                             ground=spec.ground))
    core = FlightCore(make_controller(spec.controller, model, adaptive=spec.adaptive), model)
    core.reset(0.0, plant.ypr, plant.p_ned)
    wind_true = np.array(spec.wind_moment_frd_nm, dtype=np.float64)

    dt = 1.0 / spec.control_rate_hz
    n_steps = int(round(spec.duration_s * spec.control_rate_hz))
    decim = max(1, int(round(spec.control_rate_hz / spec.log_rate_hz)))
    log = FlightLog.allocate(n_steps // decim + 2)
    d = log.data
    ctrl = core.controller

    wall0 = time.perf_counter()
    row = 0
    for k in range(n_steps + 1):
        t = k * dt
        ypr = plant.ypr
        p_true = plant.p_ned
        v_true = plant.v_ned
        mix = core.step(t, dt, ypr, plant.ypr_rate, plant.omega_frd, p_true[2], v_true[2],
                        trajectory(t))
        if k % decim == 0 or k == n_steps:
            tel = ctrl.telemetry()
            d["t"][row, 0] = t
            d["p_true_ned"][row] = p_true
            d["v_true_ned"][row] = v_true
            d["ypr_true"][row] = ypr
            d["ref_p_ned"][row] = tel["ref_p_ned"]
            d["ypr_desired"][row] = tel["ypr_desired"]
            d["p_obs_ned"][row] = core.meas.p_ned  # the belief at t, before this tick's update
            d["ypr_est"][row] = ypr
            d["u"][row] = tel["u"]
            d["u_achieved"][row] = mix.u_achieved
            d["rotor_cmd"][row] = mix.rotor_cmd
            d["wind_est_frd"][row] = tel["wind_moment_estimate_frd"]
            d["wind_true_frd"][row] = wind_true
            d["s"][row] = tel["s"]
            row += 1
        if k == n_steps:
            break
        plant.step(mix.rotor_cmd, dt)
        if plant.crashed:
            break
    wall = time.perf_counter() - wall0
    log.n = row
    summary = summarize(log, scenario=spec.scenario, mode="in-process",
                        control_rate_hz=spec.control_rate_hz, wall_time_s=wall,
                        extra={"spec": _spec_dict(spec), "crashed": plant.crashed,
                               "crash_reason": plant.crash_reason})
    return FlightResult(log, summary)


def _spec_dict(spec: FlightSpec) -> dict[str, Any]:
    out: dict[str, Any] = dict(spec.__dict__)
    out["wind_moment_frd_nm"] = list(spec.wind_moment_frd_nm)
    return out


def write_outputs(result: FlightResult, out_dir: str | Path, figures: bool = True) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_summary(result.summary, out / "summary.json")
    result.log.save(out / "flight.npz")
    if figures:
        write_figures(result.log, out, title=f"({result.summary['scenario']})")
    return out

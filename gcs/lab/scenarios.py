"""Scenarios of the paper's section IV and the flight specification shared by every runner.

``reproduce`` (in-process), ``demo`` and ``fly`` (two processes) take the same options, so a
flight is described once, by ``FlightSpec``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Any

from autopilot.control.euler_fl import XY_LOOPS, default_xy_loop
from protocols.cli_args import positive_number, vector3
from protocols.vehicle import VehicleParams, load_vehicle
from simulator.options import gps_loss, wind_ned
from simulator.sensors import GPS_RECEIVERS

# name -> (model scale, true disturbance moment A_p, A_q, A_r in N m, adaptive estimator on)
SCENARIOS: dict[str, tuple[float, tuple[float, float, float], bool]] = {
    "nominal": (1.0, (0.0, 0.0, 0.0), False),  # section IV.A
    "uncertain": (0.8, (0.0, 0.0, 0.0), False),  # IV.B: -20 % on m, Ix, Iy, Iz, d
    "wind": (1.0, (0.02, 0.03, 0.04), True),  # IV.C
}


PAPER_DRAG_COEFFICIENT = 0.0
"""The rotor drag k_d (kg/rad) of the paper's own flights (``reproduce``, the campaigns, the
golden traces), whatever the preset says: the paper's model has none, its translational
aerodynamics are only the A_i terms. The two-process flights (``demo``, ``fly``) fly the
preset's (``FlightSpec.drag_coefficient`` None), which is where the realistic sensors are."""


@dataclass(frozen=True)
class FlightSpec:
    scenario: str = "nominal"
    duration_s: float = 60.0
    control_rate_hz: float = 500.0
    physics_rate_hz: float = 1000.0
    vehicle: str = "paper"
    model_scale: float = 1.0
    wind_moment_frd_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    adaptive: bool = False
    trajectory: str = "paper-helix"
    seed: int = 0
    sensors: str = "ideal"  # "ideal" | "realistic"
    estimator: str = "truth"  # "truth" | "onboard" | "ekf" (fuses the simulator's GPS)
    controller: str = "euler-fl"
    log_rate_hz: float = 100.0
    gamma: tuple[float, float, float] | None = None  # adaptation gain; None: controller default
    ground: bool = True  # a ground plane at z = 0 (the paper has none: ``reproduce`` turns it off)
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # steady wind, NED, m/s
    gps_loss: tuple[float, float] | None = None  # (start, duration) of no GPS fix, sim s
    gps_receiver: str = "m9n"  # the simulator's GPS receiver class (simulator.sensors)
    xy_loop: str = "open"  # "open" (the paper) | "closed" (outer x/y loop on the nav estimate)
    # The model error per parameter (m, Ix, Iy, Iz, d: protocols.vehicle.MODEL_SCALE_NAMES);
    # None: ``model_scale`` on all five. A Monte Carlo draw sets it.
    model_scales: tuple[float, float, float, float, float] | None = None
    initial_p_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the plant at t = 0
    initial_ypr_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # The in-process flight's white measurement noise, standard deviations of the measured
    # angles (rad), their rates (rad/s), z (m) and vz (m/s) (gcs.lab.measurement_noise,
    # keyed by ``seed``); zero: the truth (the paper's setting).
    sensor_noise: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    # The plant's rotor drag k_d, kg/rad: the paper's 0 by default (the paper's flights and
    # the campaigns); None: the preset's (the two-process flights, whose simulator loads the
    # preset itself, and ``reproduce`` of another preset than the paper's).
    drag_coefficient: float | None = PAPER_DRAG_COEFFICIENT

    def as_dict(self, names: Iterable[str] | None = None) -> dict[str, Any]:
        """The fields (those in ``names``, default all) as JSON-ready values."""
        out: dict[str, Any] = {}
        for name in names if names is not None else self.__dataclass_fields__:
            value = getattr(self, name)
            out[name] = list(value) if isinstance(value, tuple) else value
        return out

    def plant_vehicle(self) -> VehicleParams:
        vehicle = load_vehicle(self.vehicle)
        if self.drag_coefficient is None:
            return vehicle
        return vehicle.with_rotor_drag(self.drag_coefficient)

    def model_vehicle(self) -> VehicleParams:
        if self.model_scales is not None:
            return self.plant_vehicle().scaled_each(self.model_scales)
        return self.plant_vehicle().scaled(self.model_scale)


def _gamma(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) == 1:
        parts = parts * 3
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected G or Gp,Gq,Gr numbers, got {text!r}") from None
    if len(values) != 3 or not all(math.isfinite(v) and v > 0.0 for v in values):
        raise argparse.ArgumentTypeError(f"expected one or three positive numbers, got {text!r}")
    return (values[0], values[1], values[2])


FLOWN_FIELDS = ("scenario", "duration_s", "control_rate_hz", "trajectory", "log_rate_hz",
                "ground", "xy_loop")
"""What the ground station applies to a flight: ``fly`` flies running processes, whose
vehicle, sensors, estimator, disturbance and model were set when they started."""


WIND_MOMENT_TOL_NM = 1e-6  # the truth link's float32 against a scenario's moment


def scenario_disagreements(scenario: str, wind_true_frd_nm: Iterable[float],
                           adaptive: bool) -> list[str]:
    """What a running pair flies that ``scenario`` does not: the true disturbance moment
    (A_p, A_q, A_r in N m, the simulator's truth link; NaN: unknown, not compared) and whether
    the autopilot adapts (EFL_ADAPTIVE). The autopilot's model scale is not visible from
    outside and is not compared. Empty: they agree."""
    _, moment, adapt = SCENARIOS[scenario]
    wind = tuple(float(v) for v in wind_true_frd_nm)
    out: list[str] = []
    if all(math.isfinite(v) for v in wind) and any(
            abs(a - b) > WIND_MOMENT_TOL_NM for a, b in zip(wind, moment, strict=True)):
        out.append("the simulator's true wind moment is ("
                   + ", ".join(f"{v:g}" for v in wind) + f") N m, {scenario}'s is ("
                   + ", ".join(f"{v:g}" for v in moment) + ")")
    if adaptive != adapt:
        out.append(f"the autopilot's EFL_ADAPTIVE is {int(adaptive)}, {scenario}'s is "
                   f"{int(adapt)}")
    return out


def add_flown_arguments(p: argparse.ArgumentParser, running_pair: bool = False) -> None:
    """The options of what the ground station flies (every flying command takes them);
    ``running_pair``: the help of ``fly``, whose processes already run their scenario."""
    p.add_argument("--scenario", choices=sorted(SCENARIOS), default="nominal",
                   help="the scenario the running pair was started with (names the summary)"
                   if running_pair else
                   "paper scenario: sets model scale, wind moment and adaptation")
    p.add_argument("--duration", type=positive_number, default=60.0, help="flight time, s")
    p.add_argument("--rate", type=positive_number, default=None,
                   help="control rate, Hz (default 500 in-process, 250 in SITL)")
    p.add_argument("--trajectory", default="paper-helix",
                   help="paper-helix, circle, figure8, hover, step, or FILE.csv (t,x,y,z,yaw)")
    ground = p.add_mutually_exclusive_group()
    ground.add_argument("--ground", dest="ground", action="store_true", default=None,
                        help="the pair has a ground plane: land and wait for landed (default)"
                        if running_pair else
                        "a ground plane at z = 0: the vehicle starts resting on it")
    ground.add_argument("--no-ground", dest="ground", action="store_false",
                        help="the pair has no ground plane: command land, do not wait"
                        if running_pair else
                        "no ground plane (the paper's setting; default of reproduce)")
    p.add_argument("--xy-loop", choices=XY_LOOPS, default=None,
                   help="set the running autopilot's x/y loop (EFL_XY_LOOP) before arming; "
                        "default: leave it as it is"
                   if running_pair else
                   "x/y open (the paper: never fed back) or closed (outer loop on the "
                   "navigation estimate); default: reproduce open, else per estimator "
                   "(autopilot.control.euler_fl.XY_LOOP_DEFAULT)")


def add_flight_arguments(p: argparse.ArgumentParser) -> None:
    """The options of a flight this process sets up whole (``reproduce``, ``demo``)."""
    add_flown_arguments(p)
    p.add_argument("--physics-rate", type=positive_number, default=1000.0,
                   help="plant integration rate, Hz (at least the control rate)")
    p.add_argument("--vehicle", default="paper",
                   help="vehicle preset name (paper, x500) or a .toml file")
    p.add_argument("--model-scale", type=positive_number, default=None,
                   help="scale of the controller's model m, I, d (uncertain: 0.8)")
    p.add_argument("--wind-moment", type=vector3, default=None, metavar="Ap,Aq,Ar",
                   help="true constant disturbance moment, N m (wind: 0.02,0.03,0.04)")
    adapt = p.add_mutually_exclusive_group()
    adapt.add_argument("--adaptive", dest="adaptive", action="store_true", default=None,
                       help="run the adaptive wind-moment estimator (default: on for wind)")
    adapt.add_argument("--no-adaptive", dest="adaptive", action="store_false")
    p.add_argument("--wind-ned", type=wind_ned, default=None, metavar="vn,ve,vd",
                   help="steady wind, m/s, NED: acts through rotor drag and aerodynamics "
                        "(default 0,0,0)")
    p.add_argument("--gps-receiver", choices=sorted(GPS_RECEIVERS), default=None,
                   help="two processes: the simulator's GPS receiver class, m9n (standalone, "
                        "~1.3 m per axis; default) or rtk (centimetres)")
    p.add_argument("--gps-loss", type=gps_loss, default=None, metavar="START,DURATION",
                   help="two processes: no GPS fix in [START, START + DURATION) s of sim time")
    p.add_argument("--gamma", type=_gamma, default=None, metavar="G|Gp,Gq,Gr",
                   help="adaptation gain Gamma (default (Kv/2)^2 I^2 per axis, from the model)")
    p.add_argument("--seed", type=int, default=0, help="seed of every noise source")
    p.add_argument("--sensors", choices=("ideal", "realistic"), default="ideal")
    p.add_argument("--estimator", choices=("truth", "onboard", "ekf"), default="truth",
                   help="truth: the paper's ideal measurements; onboard: attitude and altitude "
                        "filter (no x/y); ekf: the EKF on IMU, GPS, baro and magnetometer")
    p.add_argument("--controller", default="euler-fl", help="controller name (euler-fl)")


def spec_from_args(args: argparse.Namespace, default_rate_hz: float,
                   default_ground: bool = True, default_xy: str | None = None,
                   drag_coefficient: float | None = None) -> FlightSpec:
    """Scenario defaults, overridden by explicit options; validates the vehicle now.
    ``default_xy``: the x/y mode without ``--xy-loop`` (None: ``default_xy_loop`` of the
    estimator); ``drag_coefficient``: the plant's rotor drag (``PAPER_DRAG_COEFFICIENT`` for
    the paper's flights; None: the preset's)."""
    scale, moment, adaptive = SCENARIOS[args.scenario]
    base = FlightSpec()

    def given(name: str, default: Any) -> Any:  # an option this command has and was given
        value = getattr(args, name, None)
        return default if value is None else value

    spec = FlightSpec(
        scenario=args.scenario,
        duration_s=args.duration,
        control_rate_hz=given("rate", default_rate_hz),
        physics_rate_hz=given("physics_rate", base.physics_rate_hz),
        vehicle=given("vehicle", base.vehicle),
        model_scale=given("model_scale", scale),
        wind_moment_frd_nm=given("wind_moment", moment),
        adaptive=given("adaptive", adaptive),
        trajectory=args.trajectory,
        seed=given("seed", base.seed),
        sensors=given("sensors", base.sensors),
        estimator=given("estimator", base.estimator),
        controller=given("controller", base.controller),
        ground=given("ground", default_ground),
        gamma=given("gamma", None),
        wind_ned_m_s=given("wind_ned", base.wind_ned_m_s),
        gps_loss=given("gps_loss", None),
        gps_receiver=given("gps_receiver", base.gps_receiver),
        drag_coefficient=drag_coefficient,
    )
    xy_default = default_xy if default_xy is not None else default_xy_loop(spec.estimator)
    spec = replace(spec, xy_loop=given("xy_loop", xy_default))
    if spec.physics_rate_hz < spec.control_rate_hz:
        spec = replace(spec, physics_rate_hz=spec.control_rate_hz)
    spec.model_vehicle()  # raises VehicleConfigError with a clear message
    return spec

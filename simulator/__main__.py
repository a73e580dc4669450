"""``python -m simulator``: the SITL simulator process (docs/PROTOCOL.md).

Bad options end with exit code 2 and one line on stderr; SIGINT/SIGTERM end with exit code 0
and a one-line summary on stdout.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any, NoReturn

from protocols.math_threads import one_math_thread

one_math_thread()  # before numpy is imported

import numpy as np  # noqa: E402

from protocols import udp_io  # noqa: E402
from protocols.cli_args import (  # noqa: E402
    HOME_HELP,
    home_option,
    instance_number,
    positive_number,
    rt_priority,
    vector3,
)
from protocols.geomag import home_magnetic_field  # noqa: E402
from protocols.realtime import request_fifo  # noqa: E402
from protocols.units import Home, home_from  # noqa: E402
from protocols.vehicle import VehicleConfigError, load_vehicle  # noqa: E402
from simulator import sim_io  # noqa: E402
from simulator.core import (  # noqa: E402
    MAX_IMU_RATE_HZ,
    MAX_TRUTH_RATE_HZ,
    MIN_IMU_RATE_HZ,
    STAND_RELEASES,
    FrameEncodeError,
    SimulatorCore,
)
from simulator.loop import (  # noqa: E402
    CONTROLS_TIMEOUT_S,
    LoopOptions,
    PortInUseError,
    SimulatorLoop,
    open_sim_socket,
)
from simulator.options import MAX_SIM_TIME_S, gps_loss, wind_ned  # noqa: E402
from simulator.plant import PlantConfig  # noqa: E402
from simulator.sensors import (  # noqa: E402
    GPS_RECEIVERS,
    MAX_GPS_LATENCY_S,
    MAX_VISION_HZ,
    SensorConfig,
)


class _OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


MAX_DURATION_S = MAX_SIM_TIME_S
MAX_PHYSICS_RATE_HZ = 1.0e5
MAX_SPEED_FACTOR = 1.0e4
RESEND_TIMEOUT_RANGE_S = (1e-4, 60.0)
CONTROLS_TIMEOUT_RANGE_S = (1e-3, 60.0)
GPS_RATE_RANGE_HZ = (1.0, 50.0)


def _in_range(lo: float, hi: float, unit: str, lo_open: bool = False) -> Callable[[str], float]:
    """An option type: a finite number in [lo, hi] (``lo_open``: (lo, hi]), else a one-line
    error naming the range."""
    left = "(" if lo_open else "["

    def parse(text: str) -> float:
        value = positive_number(text)
        if value > hi or value < lo or (lo_open and value == lo):
            raise argparse.ArgumentTypeError(
                f"must be in {left}{lo:g}, {hi:g}] {unit}, got {text!r}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    p = _OneLineParser(prog="simulator", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--instance", type=instance_number, default=0,
                   help="SITL instance N: binds 4560+N, truth to 24560+N (default 0)")
    p.add_argument("--bind", default="127.0.0.1", metavar="HOST", help="address to bind")
    p.add_argument("--vehicle", default="paper", metavar="NAME|FILE.toml",
                   help="vehicle preset name (paper, x500) or a .toml file")
    p.add_argument("--wind-moment", type=vector3, default=(0.0, 0.0, 0.0), metavar="Ap,Aq,Ar",
                   help="constant disturbance moment, N m, body FRD (default 0,0,0)")
    p.add_argument("--wind-ned", type=wind_ned, default=(0.0, 0.0, 0.0), metavar="vn,ve,vd",
                   help="steady wind (air velocity), m/s, NED, each within +-100; acts through "
                        "the air-relative velocity (rotor drag, aerodynamics) (default 0,0,0)")
    p.add_argument("--physics-rate", type=_in_range(1.0, MAX_PHYSICS_RATE_HZ, "Hz"),
                   default=1000.0, metavar="HZ",
                   help="RK4 substep rate (default 1000)")
    p.add_argument("--imu-rate", type=_in_range(MIN_IMU_RATE_HZ, MAX_IMU_RATE_HZ, "Hz"),
                   default=250.0, metavar="HZ",
                   help=f"frame (HIL_SENSOR) rate, {MIN_IMU_RATE_HZ:g} to {MAX_IMU_RATE_HZ:g} "
                        "(default 250)")
    p.add_argument("--sensors", choices=("ideal", "realistic"), default="realistic")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    ground = p.add_mutually_exclusive_group()
    ground.add_argument("--ground", dest="ground", action="store_true", default=True,
                        help="a ground plane at z = 0 (default)")
    ground.add_argument("--no-ground", dest="ground", action="store_false")
    hold = p.add_mutually_exclusive_group()
    hold.add_argument("--hold-until-armed", dest="hold", action="store_true", default=None,
                      help="a test stand: the vehicle stays at rest at its initial pose (sensors "
                           "read a vehicle at rest) until the first armed HIL_ACTUATOR_CONTROLS "
                           "(default with --no-ground)")
    hold.add_argument("--no-hold-until-armed", dest="hold", action="store_false",
                      help="integrate from the first frame (with --no-ground: free fall while "
                           "the autopilot is disarmed)")
    p.add_argument("--stand-release", choices=STAND_RELEASES, default="armed",
                   help="armed: the stand lets go on the first armed frame (default); liftoff: "
                        "once armed thrust lifts the vehicle (an autopilot idling its rotors "
                        "while armed is not dropped)")
    p.add_argument("--realtime", action="store_true",
                   help="pace frames to the wall clock, never wait for the autopilot")
    p.add_argument("--rt-priority", type=rt_priority, default=0, metavar="N",
                   help="with --realtime: run under SCHED_FIFO at priority N (1-99; Linux, "
                        "needs root or CAP_SYS_NICE; default 0: normal scheduling)")
    p.add_argument("--speed-factor", type=_in_range(0.0, MAX_SPEED_FACTOR, "x", lo_open=True),
                   default=None, metavar="F",
                   help="lockstep: at most F x real time; real time: F x the wall clock")
    p.add_argument("--paused", action="store_true",
                   help="lockstep: hold the clock at its first frame until a ground station "
                        "moves or releases the hold (SIM_CLOCK_HOLD: gcs demo/fly pace it so, "
                        "for a deterministic flight)")
    p.add_argument("--resend-timeout", type=_in_range(*RESEND_TIMEOUT_RANGE_S, "s"),
                   default=0.05, metavar="S",
                   help="lockstep: resend a frame after S s of wall time (default 0.05)")
    p.add_argument("--controls-timeout", type=_in_range(*CONTROLS_TIMEOUT_RANGE_S, "s"),
                   default=CONTROLS_TIMEOUT_S, metavar="S",
                   help="real time: controls older than S s of sim time are dropped, motors "
                        f"off (a dead autopilot's vehicle falls; default {CONTROLS_TIMEOUT_S:g})")
    p.add_argument("--truth-rate", type=_in_range(0.0, MAX_TRUTH_RATE_HZ, "Hz", lo_open=True),
                   default=100.0, metavar="HZ",
                   help="HIL_STATE_QUATERNION rate on the truth link, sim time (default 100)")
    p.add_argument("--duration", type=_in_range(0.0, MAX_DURATION_S, "s", lo_open=True),
                   default=None, metavar="S",
                   help="stop after S s of sim time, at most 1e7 (default: run until killed)")
    p.add_argument("--gps", action="store_true",
                   help="send HIL_GPS (docs/PROTOCOL.md: time_usec the frame's, the position "
                        "and velocity of time_usec - latency)")
    p.add_argument("--gps-receiver", choices=sorted(GPS_RECEIVERS), default="m9n",
                   help="realistic GPS noise of a receiver class: m9n (standalone u-blox M9N, "
                        "~1.3 m per axis, default) or rtk (centimetres); --sensors ideal: exact")
    p.add_argument("--gps-rate", type=_in_range(*GPS_RATE_RANGE_HZ, "Hz"), default=10.0,
                   metavar="HZ", help="GPS sample rate (default 10)")
    p.add_argument("--gps-latency", type=_in_range(0.0, MAX_GPS_LATENCY_S, "s"), default=None,
                   metavar="S", help="GPS latency: a sample sent at t is the truth of t - S "
                                     "(default 0.15 with realistic sensors, 0 ideal)")
    p.add_argument("--gps-loss", type=gps_loss, default=None, metavar="START,DURATION",
                   help="no GPS fix in [START, START + DURATION) s after the first armed frame "
                        "(--gps-loss-from start: of sim time): HIL_GPS still sent, fix_type 0, "
                        "no satellites")
    p.add_argument("--gps-loss-from", choices=("arming", "start"), default="arming",
                   help="what --gps-loss counts from: the first frame integrated armed "
                        "(default; the loss falls in the flight however long the arming "
                        "took) or the simulator's t = 0")
    p.add_argument("--home", type=home_option, default=None, metavar="LAT,LON,ALT",
                   help=HOME_HELP)
    p.add_argument("--vision", type=_in_range(0.0, MAX_VISION_HZ, "Hz", lo_open=True),
                   default=None, metavar="HZ",
                   help="send VISION_POSITION_ESTIMATE at HZ (an indoor position source: "
                        "motion capture, VIO; docs/PROTOCOL.md; default: none)")
    p.add_argument("--vision-latency", type=_in_range(0.0, MAX_GPS_LATENCY_S, "s"),
                   default=None, metavar="S",
                   help="vision latency: a sample sent at t is of t - S (default 0.05, 0 ideal)")
    p.add_argument("--vision-noise", type=_in_range(0.0, 10.0, "m"), default=None, metavar="M",
                   help="vision position white noise, 1-sigma per axis (default 0.02, 0 ideal)")
    p.add_argument("--log-level", default="WARNING",
                   choices=("DEBUG", "INFO", "WARNING", "ERROR"), type=str.upper)
    p.add_argument("--warm-cache", action="store_true",
                   help="compile the frame and IO kernels into numba's cache (a machine's first "
                        "run: a minute or two), then exit; binds no port (make's install step)")
    return p


def sensor_config(args: argparse.Namespace) -> SensorConfig:
    """The sensor suite's configuration of the parsed options."""
    sensors = (SensorConfig.ideal() if args.sensors == "ideal"
               else SensorConfig().with_gps_receiver(args.gps_receiver))
    gps: dict[str, Any] = {"gps_rate_hz": args.gps_rate}
    if args.gps_latency is not None:
        gps["gps_latency_s"] = args.gps_latency
    if args.gps_loss is not None:
        gps["gps_loss_start_s"], gps["gps_loss_duration_s"] = args.gps_loss
        gps["gps_loss_after_arming"] = args.gps_loss_from == "arming"
    if args.vision is not None:
        gps["vision_sample_hz"] = args.vision
    if args.vision_latency is not None:
        gps["vision_latency_s"] = args.vision_latency
    if args.vision_noise is not None:
        gps["vision_pos_sigma_m"] = args.vision_noise
    return replace(sensors, **gps)


def sensor_config_at(args: argparse.Namespace, home: Home) -> SensorConfig:
    """``sensor_config`` at ``home``: the barometer's home altitude and the World Magnetic
    Model's field there (``protocols.geomag``; the autopilot takes its declination at the
    same home)."""
    return replace(sensor_config(args), home_alt_m=home.alt_m,
                   mag_field_ned_gauss=home_magnetic_field(home).field_ned_gauss)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="simulator: %(levelname)s %(message)s")

    def fail(message: str) -> int:
        print(f"simulator: error: {message}", file=sys.stderr)
        return 2

    if args.rt_priority and not args.realtime:
        return fail("--rt-priority applies to --realtime only (lockstep runs as fast as it "
                    "can and needs no deadline)")
    try:
        vehicle = load_vehicle(args.vehicle)
        plant_config = PlantConfig(physics_rate_hz=args.physics_rate,
                                   wind_ned_m_s=args.wind_ned,
                                   disturbance_moment_frd_nm=args.wind_moment,
                                   ground=args.ground)
        home = home_from(args.home, os.environ)
        sensors = sensor_config_at(args, home)
        core = SimulatorCore(vehicle, plant_config, sensors, imu_rate_hz=args.imu_rate,
                             truth_rate_hz=args.truth_rate, gps=args.gps, home=home,
                             rng=np.random.default_rng(args.seed), hold_until_armed=args.hold,
                             stand_release=args.stand_release)
    except (VehicleConfigError, ValueError) as exc:
        return fail(str(exc).splitlines()[0])
    if args.warm_cache:  # (what SimulatorLoop.warm_up runs, on copies of the core's state)
        core.warm_up()
        if udp_io.AVAILABLE:
            sim_io.warm_up(core)
        print("simulator: kernels ready in numba's cache", file=sys.stderr)
        return 0
    try:
        sock = open_sim_socket(args.bind, args.instance)
    except PortInUseError as exc:
        return fail(str(exc))
    except OSError as exc:
        return fail(f"cannot bind {args.bind}: {exc.strerror or exc}")

    options = LoopOptions(instance=args.instance, bind_host=args.bind, realtime=args.realtime,
                          speed_factor=args.speed_factor, resend_timeout_s=args.resend_timeout,
                          duration_s=args.duration, controls_timeout_s=args.controls_timeout,
                          paused=args.paused)
    try:
        loop = SimulatorLoop(core, options, sock)
    except OSError as exc:
        return fail(f"cannot open the truth link on {args.bind}: {exc.strerror or exc}")
    loop.install_signal_handlers()
    if args.realtime:
        why_not = request_fifo(args.rt_priority)
        if why_not:
            logging.getLogger("simulator").warning(
                "--rt-priority %d: %s; running at normal priority", args.rt_priority, why_not)
    try:
        stats = loop.run()
    except FrameEncodeError as exc:
        return fail(str(exc))
    finally:
        loop.close()
    print(stats.summary(core, args.realtime), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

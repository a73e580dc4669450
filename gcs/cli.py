"""The ground-station command line.

``param``, ``arm``, ``disarm``, ``land`` and ``watch`` talk to a running autopilot (here);
``reproduce`` flies in one process, ``demo`` starts the simulator and the autopilot and flies
them, ``fly`` flies a running autopilot, ``report`` rebuilds the outputs of a recorded flight
(.tlog or flight.npz): those four are ``gcs.lab.commands``.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from gcs.lab.processes import CPU_LAYOUTS
from gcs.lab.scenarios import add_flight_arguments, add_flown_arguments
from gcs.lab.trajectories import TrajectoryError
from protocols.cli_args import non_negative_number, positive_number
from protocols.signing import KEY_FILE_ENV, load_key
from protocols.vehicle import VehicleConfigError

if TYPE_CHECKING:
    from gcs.client import GcsClient


def _cmd(name: str) -> Callable[[argparse.Namespace], int]:
    """A flying command of ``gcs.lab.commands``, imported when run (keeps ``--help`` fast)."""

    def run(args: argparse.Namespace) -> int:
        from gcs.lab import commands

        code: int = getattr(commands, name)(args)
        return code

    return run


def _client(args: argparse.Namespace) -> GcsClient:
    from gcs.client import GcsClient, client_signing
    from gcs.progress import StartupStatus

    addr = None
    if args.connect:
        host, _, port = args.connect.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"--connect wants HOST:PORT, got {args.connect!r}")
        addr = (host, int(port))
    client = GcsClient(args.instance, host=args.host, autopilot_addr=addr, truth=False,
                       signing=client_signing(args.signing_key))
    try:
        with StartupStatus(state=client.state) as status:  # what a loading autopilot says meanwhile
            client.wait_heartbeat(args.timeout, on_text=status.say)
    except BaseException:
        client.close()
        raise
    return client


def cmd_param(args: argparse.Namespace) -> int:
    with _client(args) as c:
        if args.param_command == "list":
            for name, value in c.param_list().items():
                print(f"{name:16s} {value}")
        elif args.param_command == "get":
            value, _ = c.param_get(args.name)
            print(f"{args.name} = {value}")
        else:
            value = c.param_set(args.name, args.value)
            print(f"{args.name} = {value}")
    return 0


def _simple_command(args: argparse.Namespace, what: str) -> int:
    with _client(args) as c:
        if what == "arm":
            c.arm(True)
        elif what == "disarm":
            c.arm(False, force=args.force)
        else:
            c.land()
        print(f"{what}: accepted")
    return 0


def cmd_arm(args: argparse.Namespace) -> int:
    return _simple_command(args, "arm")


def cmd_disarm(args: argparse.Namespace) -> int:
    return _simple_command(args, "disarm")


def cmd_land(args: argparse.Namespace) -> int:
    return _simple_command(args, "land")


def cmd_watch(args: argparse.Namespace) -> int:
    import math
    import time

    tty = sys.stdout.isatty()
    with _client(args) as c:
        st = c.state
        end = math.inf if args.seconds is None else time.monotonic() + args.seconds
        next_print = 0.0
        try:
            while time.monotonic() < end:
                c.poll(0.02)
                if time.monotonic() < next_print:
                    continue
                next_print = time.monotonic() + (0.1 if tty else 1.0)
                att = ("att ypr=(" + ",".join(f"{math.degrees(a):+7.2f}"
                                             for a in st.attitude_ypr) + ") deg"
                       if st.attitude_ypr else "att -")
                pos = ("p=(" + ",".join(f"{v:+7.2f}" for v in st.p_ned) + ") m"
                       if st.p_ned else "p -")
                line = (f"t={st.vehicle_time_s:8.2f} s  {st.mode_name:9s} "
                        f"{'ARMED' if st.armed else 'disarmed':8s} {att}  {pos}")
                if tty:
                    sys.stdout.write("\r" + line + "\x1b[K")
                    sys.stdout.flush()
                else:
                    print(line, flush=True)
        except KeyboardInterrupt:
            pass
        if tty:
            print()
    return 0


def _connection_arguments(p: argparse.ArgumentParser, instance_default: int | None = 0) -> None:
    p.add_argument("--instance", type=int, default=instance_default,
                   help="SITL instance N: ports 14540+N (ours), 14580+N (autopilot), 24560+N "
                        "(truth)" + ("" if instance_default is not None
                                     else "; default: the first free one"))
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--connect", default=None, metavar="HOST:PORT",
                   help="the autopilot's API address (default HOST:14580+N)")
    p.add_argument("--timeout", type=float, default=5.0,
                   help="seconds to wait for the autopilot's heartbeat (while it says it is "
                        "loading, as long as its heartbeats keep coming)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing with the 32-byte key in FILE (64 hex digits): sign "
                        "what is sent, accept only what is signed with it (default: the file "
                        f"${KEY_FILE_ENV} names, if set; demo passes it to its autopilot)")


def _signing_key_file(args: argparse.Namespace) -> None:
    """``--signing-key``, else ``$EULERFL_SIGNING_KEY_FILE``, checked now (a bad file is a
    one-line error before anything starts); ``demo`` hands it to the autopilot it starts
    through the same variable."""
    if not hasattr(args, "signing_key"):
        return
    if args.signing_key is None and os.environ.get(KEY_FILE_ENV):
        args.signing_key = os.environ[KEY_FILE_ENV]
    if args.signing_key is None:
        return
    load_key(args.signing_key)  # (KeyFileError: a ValueError, exit 2)
    if args.command == "demo":
        os.environ[KEY_FILE_ENV] = os.path.abspath(args.signing_key)


def _output_arguments(p: argparse.ArgumentParser, out_default: str) -> None:
    p.add_argument("--out", default=out_default, help=f"output directory (default {out_default})")
    p.add_argument("--rrd", default=None, help="Rerun recording (default OUT/flight.rrd)")
    p.add_argument("--no-rrd", action="store_true", help="skip the Rerun recording")
    p.add_argument("--tlog", default=None, help="telemetry log (default OUT/flight.tlog)")
    p.add_argument("--summary", default=None, help="summary (default OUT/summary.json)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def _flying_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--log-rate", type=float, default=100.0,
                   help="rate of the recorded telemetry, Hz of sim time (default 100)")
    p.add_argument("--setpoint-lead", type=float, default=1.0,
                   help="least sim seconds of setpoints kept ahead of the autopilot (default 1;"
                        " more at high speed: 3 s of wall time at the measured speed)")
    p.add_argument("--margin", type=float, default=1.0,
                   help="least sim time between the offboard ACK and t0 (default 1 s; more at "
                        "high speed: 0.1 s of wall time at the measured speed)")
    p.add_argument("--flow-lead", type=non_negative_number, default=0.5, metavar="S",
                   help="lockstep: the simulator runs at most S sim seconds ahead of the "
                        "telemetry this ground station has taken in (SIM_CLOCK_CONSUMED on the "
                        "truth link), so a slow or starved ground station loses nothing; 0: "
                        "as fast as the pair can (default 0.5)")
    p.add_argument("--rrd-live", default=None, metavar="URL",
                   help="also stream to a running Rerun viewer while flying "
                        "(rerun+http://127.0.0.1:9876/proxy)")
    p.add_argument("--spawn-viewer", action="store_true",
                   help="start a Rerun viewer and stream to it while flying")
    p.add_argument("--land-timeout", type=float, default=90.0,
                   help="wall seconds to wait for landed and disarmed")
    p.add_argument("--no-progress", action="store_true",
                   help="no live progress line on stderr (there is none when stderr is not a "
                        "terminal)")
    p.add_argument("--stall-timeout", type=positive_number, default=10.0, metavar="S",
                   help="give up (exit 1) when the autopilot's clock has not advanced for S "
                        "wall seconds in flight (default 10)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m gcs", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    rep = sub.add_parser("reproduce", help="fly a paper scenario in one process (no sockets)")
    add_flight_arguments(rep)
    rep.add_argument("--out", required=True, help="output directory")
    rep.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    rep.set_defaults(func=_cmd("cmd_reproduce"))

    demo = sub.add_parser("demo", help="start the simulator and the autopilot, fly, stop them")
    add_flight_arguments(demo)
    demo.set_defaults(sensors="realistic", estimator="ekf")
    demo.add_argument("--realtime", action="store_true",
                      help="real time instead of lockstep (both processes)")
    demo.add_argument("--params", default=None, metavar="FILE",
                      help="the autopilot's parameter file, applied at start (python -m "
                           "autopilot --params: its JSON format; PARAM_SETs are saved to it)")
    demo.add_argument("--cpu-layout", choices=CPU_LAYOUTS, default="auto",
                      help="where the three processes run: shared = the simulator and the "
                           "autopilot on one CPU, this ground station on the others; free = "
                           "the scheduler decides; auto (default) = shared on a machine with "
                           "exactly two CPUs, else free")
    _connection_arguments(demo, instance_default=None)
    _output_arguments(demo, "out/demo")
    _flying_arguments(demo)
    demo.set_defaults(func=_cmd("cmd_demo"), timeout=60.0)

    fly = sub.add_parser("fly", help="fly a running autopilot (instance N)",
                         description="Fly a running pair: its vehicle, sensors, estimator, "
                         "disturbance and model are the processes' own (their options).")
    add_flown_arguments(fly, running_pair=True)
    fly.add_argument("--realtime", action="store_true",
                     help="the SITL runs in real time (labels the summary's mode)")
    _connection_arguments(fly)
    _output_arguments(fly, "out/fly")
    _flying_arguments(fly)
    fly.set_defaults(func=_cmd("cmd_fly"))

    par = sub.add_parser("param", help="list, get or set autopilot parameters")
    psub = par.add_subparsers(dest="param_command", required=True)
    pl = psub.add_parser("list", help="every parameter and its value")
    pg = psub.add_parser("get", help="one parameter")
    pg.add_argument("name")
    ps = psub.add_parser("set", help="set one parameter")
    ps.add_argument("name")
    ps.add_argument("value", type=float)
    for p in (pl, pg, ps):
        _connection_arguments(p)
    par.set_defaults(func=cmd_param)

    for name, help_text in (("arm", "arm the vehicle"), ("disarm", "disarm the vehicle"),
                            ("land", "land where the vehicle is")):
        c = sub.add_parser(name, help=help_text)
        _connection_arguments(c)
        if name == "disarm":
            c.add_argument("--force", action="store_true", help="disarm in flight (PX4 21196)")
        c.set_defaults(func={"arm": cmd_arm, "disarm": cmd_disarm, "land": cmd_land}[name])

    watch = sub.add_parser("watch", help="live telemetry: mode, armed, attitude, position")
    _connection_arguments(watch)
    watch.add_argument("--seconds", type=float, default=None, help="stop after S wall seconds")
    watch.set_defaults(func=cmd_watch)

    rep2 = sub.add_parser("report", help="summary, figures and .rrd of a recorded flight")
    rep2.add_argument("log", help="a .tlog written by demo/fly, or a flight.npz")
    rep2.add_argument("--out", default=None, help="output directory (default: beside LOG)")
    rep2.add_argument("--rrd", default=None, help="Rerun recording (default OUT/flight.rrd)")
    rep2.add_argument("--no-rrd", action="store_true", help="skip the .rrd")
    rep2.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    rep2.set_defaults(func=_cmd("cmd_report"))
    _campaign_parser(sub)
    return parser


def _campaign_parser(sub: Any) -> None:
    from protocols.cli_args import positive_number

    camp = sub.add_parser(
        "campaign", help="Monte Carlo campaign: many flights with drawn model error, wind and "
        "initial state; percentiles, failure rate, worst runs (docs/campaigns.md)",
        description="Fly RUNS flights, each drawn from its own seed (a child of SEED), and "
        "write OUT/campaign.json, OUT/runs.parquet, figures and the worst runs' .rrd.")
    camp.add_argument("--runs", type=int, default=100, help="number of runs (default 100)")
    camp.add_argument("--duration", type=positive_number, default=None,
                      help="flight time of each run, s (default: the config's, else 10)")
    camp.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    camp.add_argument("--out", default=None, help="output directory (required)")
    camp.add_argument("--config", default=None, metavar="FILE.toml",
                      help="the distributions (docs/campaigns.md)")
    camp.add_argument("--set", dest="settings", action="append", default=[],
                      metavar="NAME=LO:HI",
                      help="a distribution over the config, e.g. model_scale=0.7:1.3, "
                           "wind_moment_frd_nm.p=0:0.04, trajectory=paper-helix,circle, "
                           "adaptive=on|off|both (repeatable)")
    camp.add_argument("--workers", type=int, default=None, metavar="K",
                      help="local worker processes (default: one per core; 0: this process)")
    camp.add_argument("--dask-scheduler", default=None, metavar="ADDRESS",
                      help="fly on an existing Dask cluster (tcp://host:8786)")
    camp.add_argument("--chunk-runs", type=int, default=None, metavar="N",
                      help="runs per task (default: about four tasks per worker)")
    camp.add_argument("--fail-angle", type=positive_number, default=0.1, metavar="RAD",
                      help="failed: an angle error over the last 10 s above this (default 0.1)")
    camp.add_argument("--fail-xy", type=positive_number, default=0.5, metavar="M",
                      help="failed: an x or y error over the last 10 s above this (default 0.5)")
    camp.add_argument("--fail-z", type=positive_number, default=0.2, metavar="M",
                      help="failed: a z error over the last 10 s above this (default 0.2)")
    camp.add_argument("--worst", type=int, default=3,
                      help="worst runs traced in the figures and the .rrd (default 3)")
    camp.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    camp.add_argument("--no-rrd", action="store_true", help="skip the worst runs' .rrd")
    csub = camp.add_subparsers(dest="campaign_command", required=False)
    rp = csub.add_parser("replay", help="fly one run of a campaign again and compare")
    rp.add_argument("dir", help="the campaign's output directory (its campaign.json)")
    rp.add_argument("run", type=int, help="run index")
    rp.add_argument("--sitl", action="store_true",
                    help="through the simulator and autopilot processes (default: in process)")
    rp.add_argument("--out", dest="replay_out", default=None,
                    help="the flight's outputs (default DIR/replay-RUN)")
    rp.add_argument("--rtol", type=float, default=None,
                    help="relative tolerance (default 1e-6 in process, 0.05 with --sitl)")
    rp.add_argument("--atol", type=float, default=None,
                    help="absolute tolerance (default 1e-9 in process, 5e-3 with --sitl)")
    rp.add_argument("--no-figures", dest="replay_no_figures", action="store_true",
                    help="skip the flight's PNG figures")
    camp.set_defaults(func=cmd_campaign)


def cmd_campaign(args: argparse.Namespace) -> int:
    from pathlib import Path

    from gcs.campaign import campaign as cp
    from gcs.campaign.results import FailureCriterion

    if args.campaign_command == "replay":
        doc = cp.load_campaign(args.dir)
        run = cp.replay_run(doc, args.run)
        out = Path(args.replay_out or Path(args.dir) / f"replay-{args.run}")
        base = cp.SITL_TOLERANCE if args.sitl else cp.IN_PROCESS_TOLERANCE
        tol = cp.Tolerance(rtol=base.rtol if args.rtol is None else args.rtol,
                           atol=base.atol if args.atol is None else args.atol)
        if args.sitl:
            why = cp.sitl_refusal(run.spec)
            if why is not None:
                raise ValueError(f"run {args.run} cannot fly through the two processes: {why}"
                                 "; replay it in process (without --sitl)")
            argv = cp.demo_argv(run.spec, out)
            if args.replay_no_figures:
                argv.append("--no-figures")
            code = main(argv)
            if code not in (0, 1):
                return code
            flown = cp.summary_metrics(out)
        else:
            flown = cp.replay_inprocess(run.spec, out, figures=not args.replay_no_figures)
        stored = doc["runs"][args.run]["metrics"]
        bad = tol.differences(stored, flown)
        cp.print_comparison(stored, flown, bad)
        verdict = f"{len(bad)} metric(s) differ" if bad else "the same"
        how = "through the two processes" if args.sitl else "in process"
        print(f"run {args.run} replayed {how} into {out}: {verdict} "
              f"(|replay - campaign| <= {tol.atol:g} + {tol.rtol:g} |campaign|)")
        return 1 if bad else 0
    if args.out is None:
        raise ValueError("campaign: --out DIR is required")
    if args.worst < 0:
        raise ValueError(f"--worst must be 0 or more, got {args.worst}")
    dist = cp.distribution(args.config, args.settings, args.duration)
    criterion = FailureCriterion(angle_rad=args.fail_angle, xy_m=args.fail_xy, z_m=args.fail_z)
    outputs = cp.fly_campaign(dist, args.seed, args.runs, Path(args.out), criterion=criterion,
                              workers=args.workers, scheduler=args.dask_scheduler,
                              chunk_runs=args.chunk_runs, figures=not args.no_figures,
                              worst=args.worst, rrd=not args.no_rrd)
    cp.print_report(outputs.document)
    print(f"wrote {', '.join(str(f) for f in outputs.files[:2])}"
          + (f" and {len(outputs.files) - 2} more" if len(outputs.files) > 2 else ""))
    return 0
def process_options() -> set[str]:
    """The options of a flight set up whole (``reproduce``, ``demo``) that ``fly`` does not
    take: the running processes were started with them (their own command lines)."""
    full = argparse.ArgumentParser(add_help=False)
    flown = argparse.ArgumentParser(add_help=False)
    add_flight_arguments(full)
    add_flown_arguments(flown, running_pair=True)
    return set(full._option_string_actions) - set(flown._option_string_actions)


def _refuse_process_options(parser: argparse.ArgumentParser, command: str,
                            unknown: list[str]) -> None:
    """Exit 2 on options this command does not take; for ``fly``, saying which belong to
    the processes."""
    if not unknown:
        return
    if command == "fly":
        theirs = process_options()
        given = [u.split("=", 1)[0] for u in unknown if u.split("=", 1)[0] in theirs]
        if given:
            parser.exit(2, f"error: gcs fly: {', '.join(given)} set the running simulator and "
                           "autopilot: give them to python -m simulator / python -m autopilot "
                           "when starting them (gcs fly flies the pair as it was started), or "
                           "use gcs demo\n")
    parser.error(f"unrecognized arguments: {' '.join(unknown)}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    _refuse_process_options(parser, args.command, unknown)
    try:
        _signing_key_file(args)
        code: int = args.func(args)
        return code
    except (VehicleConfigError, TrajectoryError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except RuntimeError as exc:  # GcsError, FlightError, ChildExited: said clearly, no trace
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

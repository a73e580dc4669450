"""The ground-station command line: ``reproduce`` (in-process), ``demo`` (two processes)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from gcs.scenarios import add_flight_arguments, spec_from_args
from gcs.trajectories import TrajectoryError
from protocols.vehicle import VehicleConfigError


def _print_summary(summary: dict[str, object]) -> None:
    errors = summary["errors"]
    assert isinstance(errors, dict)
    print(f"scenario {summary['scenario']} ({summary['mode']}): {summary['duration_s']:.1f} s "
          f"flown in {summary['wall_time_s']:.2f} s wall, "
          f"{summary['real_time_factor']:.0f}x real time")
    for k, v in errors.items():
        print(f"  error {k:5s}: rms {v['rms']:.3e}  max over last 10 s {v['max_final_10s']:.3e}")
    obs = summary["observer"]
    assert isinstance(obs, dict)
    for k, v in obs.items():
        print(f"  observer-truth {k}: rms {v['rms']:.3e}  final {v['final']:+.3e} m")
    wind = summary["wind_moment"]
    print(f"  wind moment: {json.dumps(wind)}")


def cmd_reproduce(args: argparse.Namespace) -> int:
    from gcs.reproduce import run_inprocess, write_outputs

    spec = spec_from_args(args, default_rate_hz=500.0, default_ground=False)
    result = run_inprocess(spec)
    out = write_outputs(result, args.out, figures=not args.no_figures)
    _print_summary(result.summary)
    print(f"wrote {out}/summary.json" + ("" if args.no_figures else " and figures"))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m gcs", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    rep = sub.add_parser("reproduce", help="fly a paper scenario in one process (no sockets)")
    add_flight_arguments(rep)
    rep.add_argument("--out", required=True, help="output directory")
    rep.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    rep.set_defaults(func=cmd_reproduce)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
        return code
    except (VehicleConfigError, TrajectoryError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

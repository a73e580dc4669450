"""The flying commands of ``python -m gcs``: ``reproduce`` (in one process), ``demo`` (starts
the pair and flies it), ``fly`` (flies a running pair) and ``report`` (rebuilds a recorded
flight's outputs)."""

from __future__ import annotations

import functools
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from gcs.client import GcsClient, GcsError, client_signing
from gcs.flightlog import FlightLog
from gcs.lab.flight import (
    DEMO_START_TIMEOUT_S,
    Check,
    FlightOutcome,
    FlyOptions,
    fly,
)
from gcs.lab.outputs import (
    RrdWhileFlying,
    flight_problems,
    flight_summary,
    json_short,
    print_summary,
    write_flight_outputs,
)
from gcs.lab.scenarios import (
    FLOWN_FIELDS,
    PAPER_DRAG_COEFFICIENT,
    XY_LOOPS,
    FlightSpec,
    scenario_disagreements,
    spec_from_args,
)
from gcs.progress import StartupStatus
from gcs.telemetry_log import collect_tlog, expected_rows
from gcs.tlog import TlogWriter
from protocols.dialect import eulerfl as mav


def cmd_reproduce(args: Any) -> int:
    from gcs.lab.reproduce import run_inprocess, write_outputs

    # the paper's vehicle as the paper models it (no rotor drag); another preset as it is
    paper = args.vehicle == FlightSpec.vehicle
    spec = spec_from_args(args, default_rate_hz=500.0, default_ground=False, default_xy="open",
                          drag_coefficient=PAPER_DRAG_COEFFICIENT if paper else None)
    result = run_inprocess(spec)
    out = write_outputs(result, args.out, figures=not args.no_figures)
    print_summary(result.summary)
    print(f"wrote {out}/summary.json" + ("" if args.no_figures else " and figures"))
    return 0


@dataclass
class _Paths:
    out: Path
    summary: Path
    tlog: Path
    rrd: Path | None  # None: no Rerun recording (--no-rrd)


def _paths(args: Any) -> _Paths:
    out = Path(args.out)
    rrd = None if getattr(args, "no_rrd", False) else (
        Path(args.rrd) if args.rrd else out / "flight.rrd")
    return _Paths(out, Path(args.summary) if args.summary else out / "summary.json",
                  Path(args.tlog) if args.tlog else out / "flight.tlog", rrd)


def _fly_options(args: Any, check: Check | None) -> FlyOptions:
    live = None
    if args.rrd_live or args.spawn_viewer:
        from gcs.rerun_log import RerunRecorder

        live = RerunRecorder(None, spawn=args.spawn_viewer, connect_url=args.rrd_live,
                             recording_name="live")
    return FlyOptions(log_rate_hz=args.log_rate, lead_s=args.setpoint_lead,
                      min_margin_s=args.margin,
                      flow_lead_s=(0.0 if getattr(args, "realtime", False)
                                   else getattr(args, "flow_lead", 0.0)),
                      hold_clock=not getattr(args, "realtime", False),
                      heartbeat_timeout_s=args.timeout,
                      land_timeout_s=args.land_timeout, stall_timeout_s=args.stall_timeout,
                      progress=not args.no_progress, check=check, live=live)


def _finish(outcome: FlightOutcome, spec: FlightSpec, args: Any, paths: _Paths, mode: str,
            extra: dict[str, Any], spec_fields: tuple[str, ...] | None = None,
            rrd: RrdWhileFlying | None = None) -> int:
    """Write the outputs; exit code 1 when the record is not the flight asked for (crash,
    offboard lost, late start, rows lost, ended short: each said on stderr and in the
    summary's ``problems``), else 0."""
    with tempfile.TemporaryDirectory(prefix=".flightlog-", dir=paths.out) as tmp:
        # the resampled log lives in memory-mapped files: a flight of hours fits
        log = outcome.collector.to_flightlog(outcome.t0_s, outcome.duration_s,
                                             spec.control_rate_hz, spec.log_rate_hz,
                                             directory=tmp)
        return _write_outputs(log, outcome, spec, args, paths, mode, extra, spec_fields, rrd)


def _write_outputs(log: FlightLog, outcome: FlightOutcome, spec: FlightSpec, args: Any,
                   paths: _Paths, mode: str, extra: dict[str, Any],
                   spec_fields: tuple[str, ...] | None, rrd: RrdWhileFlying | None) -> int:
    problems = flight_problems(log, spec, crashed=outcome.crashed,
                               crash_reason=outcome.crash_reason,
                               offboard_lost=outcome.offboard_lost,
                               late_start_s=outcome.late_start_s)
    extra = dict(extra)
    extra.update({
        "t0_s": outcome.t0_s, "late_start_s": outcome.late_start_s,
        "crashed": outcome.crashed, "crash_reason": outcome.crash_reason,
        "offboard_lost": outcome.offboard_lost, "landed": outcome.landed,
        "setpoints_sent": outcome.setpoints_sent, "messages_received": outcome.messages,
        "times_rejected": outcome.times_rejected, "gcs_cpu_s": outcome.gcs_cpu_s,
        "rows": log.n,
        "rows_expected": expected_rows(spec.duration_s, spec.control_rate_hz, spec.log_rate_hz),
        "problems": problems, "warnings": outcome.warnings, "timing": outcome.timing,
        "tlog": str(paths.tlog),
    })
    summary = flight_summary(log, spec, mode=mode, wall_time_s=outcome.wall_time_s, extra=extra,
                             spec_fields=spec_fields)
    events = outcome.collector.events_in_window(outcome.t0_s)
    if rrd is not None:  # (written while flying: the rest and the events, then closed)
        rrd.close(events)
    outcome.collector.close()
    write_flight_outputs(log, summary, out_dir=paths.out, summary_path=paths.summary,
                         rrd_path=None if rrd is not None else paths.rrd, events=events,
                         figures=not args.no_figures)
    print_summary(summary)
    print(f"  observer drift: {json_short(summary['observer_vs_truth'])}")
    print(f"wrote {paths.summary}, {paths.tlog}" + ("" if paths.rrd is None else f", {paths.rrd}")
          + ("" if args.no_figures else f" and figures in {paths.out}"))
    for text in problems:
        print(f"error: {text}", file=sys.stderr)
    return 1 if problems else 0


def cmd_fly(args: Any) -> int:
    spec = spec_from_args(args, default_rate_hz=250.0)
    spec = _with_log_rate(spec, args.log_rate)
    paths = _paths(args)
    paths.out.mkdir(parents=True, exist_ok=True)
    with TlogWriter(paths.tlog) as tlog:
        client = _client_with_truth(args, tlog)
        with client:
            opts = _fly_options(args, None)
            with StartupStatus(opts.progress, state=client.state) as status:
                client.wait_heartbeat(opts.heartbeat_timeout_s, on_text=status.say)
            _check_scenario(client, spec.scenario, opts.heartbeat_timeout_s)  # (changes nothing)
            spec = replace(spec, xy_loop=_set_xy_loop(client, getattr(args, "xy_loop", None)))
            opts.record = rrd = (None if paths.rrd is None else RrdWhileFlying(paths.rrd, spec))
            try:
                outcome = fly(client, spec, opts)
            except BaseException:
                if rrd is not None:
                    rrd.close()  # (the file closed: what flew until then)
                raise
            finally:
                if opts.live is not None:
                    opts.live.close()
    return _finish(outcome, spec, args, paths, "realtime" if args.realtime else "lockstep",
                   {"instance": args.instance}, spec_fields=FLOWN_FIELDS, rrd=rrd)


def _set_xy_loop(client: GcsClient, want: str | None) -> str:
    """The running autopilot's x/y loop (EFL_XY_LOOP), set to ``want`` first when given (the
    autopilot takes it only while landed); the mode it flies."""
    if want is not None:
        client.param_set("EFL_XY_LOOP", XY_LOOPS.index(want))
    value, _ = client.param_get("EFL_XY_LOOP")
    return XY_LOOPS[int(value)]


def _check_scenario(client: GcsClient, scenario: str, timeout_s: float) -> None:
    """``--scenario`` against what the running pair flies (``scenario_disagreements``): a
    ``ValueError`` (exit code 2, nothing flown) when they differ, so that the summary never
    names a scenario the pair does not fly."""
    wind: list[Any] = []

    def on_batch(streams: dict[str, Any]) -> None:
        rows = streams.get("wind_true")
        if rows is not None and len(rows):
            wind.append(rows[-1, 1:4])

    client.batch_listeners.append(on_batch)
    try:
        if not client.wait_until(lambda: bool(wind), timeout_s):
            raise GcsError(f"no true wind moment (WIND_MOMENT_ESTIMATE) on the truth link "
                           f"within {timeout_s:g} s: is the simulator running?")
    finally:
        client.batch_listeners.remove(on_batch)
    adaptive, _ = client.param_get("EFL_ADAPTIVE")
    wrong = scenario_disagreements(scenario, wind[-1], bool(adaptive))
    if wrong:
        raise ValueError(f"--scenario {scenario}: the running pair does not fly it: "
                         + "; ".join(wrong) + " (start the simulator and the autopilot with "
                         "the scenario's options, or name the scenario they fly)")


def _with_log_rate(spec: FlightSpec, rate: float) -> FlightSpec:
    if not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"--log-rate must be positive, got {rate}")
    return replace(spec, log_rate_hz=rate)


def _client_with_truth(args: Any, tlog: Any, instance: int | None = None) -> GcsClient:
    addr = None
    if getattr(args, "connect", None):
        host, _, port = args.connect.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"--connect wants HOST:PORT, got {args.connect!r}")
        addr = (host, int(port))
    n = args.instance if instance is None else instance
    return GcsClient(n, host=args.host, autopilot_addr=addr, truth=True, tlog=tlog,
                     signing=client_signing(getattr(args, "signing_key", None)))


def _report_failsafe(client: GcsClient, group: Any, wait_s: float = 2.0) -> None:
    """The simulator died: with no frames the autopilot's clock stops, and it must notice on
    its wall clock (COM_SENS_TO) and fail safe. Listen for that (HEARTBEAT system_status
    CRITICAL or worse, or a warning STATUSTEXT) and say what it did, before stopping it."""
    st = client.state
    n_texts = len(st.statustexts)
    deadline = time.monotonic() + wait_s
    seen: list[str] = []
    while time.monotonic() < deadline and not seen:
        if any(c.name == "autopilot" and c.proc.poll() is not None for c in group.children):
            break
        client.poll(0.02)
        for _, sev, text, comp in st.statustexts[n_texts:]:
            if comp == client.target_component and sev <= mav.MAV_SEVERITY_WARNING:
                seen.append(f"STATUSTEXT {text!r}")
        if st.system_status >= mav.MAV_STATE_CRITICAL:
            seen.append(f"HEARTBEAT system_status {mav.enums['MAV_STATE'][st.system_status].name}"
                        f", mode {st.mode_name}")
    print("autopilot after the simulator died: " + ("; ".join(seen) if seen else
          f"no failsafe reported within {wait_s:g} s"), file=sys.stderr)


def _params_file(args: Any) -> Path | None:
    """``--params``: the autopilot's parameter file, which must exist (a ValueError, exit 2)."""
    if getattr(args, "params", None) is None:
        return None
    path = Path(args.params)
    if not path.is_file():
        raise ValueError(f"--params: no such parameter file: {path}")
    return path.resolve()


def cmd_demo(args: Any) -> int:
    from gcs.lab.processes import (
        ChildExitedError,
        ProcessGroup,
        available_cpus,
        cpu_layout,
        running_on,
        start_sitl,
    )
    from protocols.ports import find_free_instance

    spec = spec_from_args(args, default_rate_hz=250.0)
    spec = _with_log_rate(spec, args.log_rate)
    params = _params_file(args)
    paths = _paths(args)
    paths.out.mkdir(parents=True, exist_ok=True)
    mode = "realtime" if args.realtime else "lockstep"
    instance = args.instance if args.instance is not None else find_free_instance()
    # --no-ground: the simulator holds the vehicle on a stand until armed thrust lifts it
    # (simulator_argv), so it does not free-fall while the autopilot is disarmed or idling
    with TlogWriter(paths.tlog) as tlog, ProcessGroup(paths.out) as group:
        client = None
        for attempt in range(3):  # find_free_instance is racy: try the next one on a bind error
            try:
                client = _client_with_truth(args, tlog, instance)
                break
            except GcsError:
                if args.instance is not None or attempt == 2:
                    raise
                instance = find_free_instance(instance + 1)
        assert client is not None
        layout = cpu_layout(available_cpus(), instance, args.cpu_layout)
        pair_cpus, gcs_cpus = layout if layout is not None else (None, None)
        with client, running_on(gcs_cpus):
            print(f"SITL instance {instance} ({mode}): simulator and autopilot starting, "
                  f"logs in {paths.out}/", file=sys.stderr)
            start_sitl(group, spec, instance, args.realtime, params=params)
            opts = _fly_options(args, group.check)
            if pair_cpus is not None:
                opts.on_ready = functools.partial(group.move_to, pair_cpus)
            # the demo started the processes and sees them die (group.check): wait for them
            # as long as a first run's kernel compilation takes
            opts.heartbeat_timeout_s = max(opts.heartbeat_timeout_s, DEMO_START_TIMEOUT_S)
            opts.startup_note_s = 5.0
            opts.record = rrd = (None if paths.rrd is None else RrdWhileFlying(paths.rrd, spec))
            try:
                outcome = fly(client, spec, opts)
            except BaseException as exc:
                if rrd is not None:
                    rrd.close()  # (the file closed: what flew until then)
                if isinstance(exc, ChildExitedError) and exc.name == "simulator":
                    _report_failsafe(client, group)
                raise
            finally:
                if opts.live is not None:
                    opts.live.close()
            codes = group.stop_all()
    cpus = (None if layout is None
            else {"pair": sorted(layout[0]), "ground_station": sorted(layout[1])})
    return _finish(outcome, spec, args, paths, mode,
                   {"instance": instance, "exit_codes": codes, "cpu_layout": cpus}, rrd=rrd)


def cmd_report(args: Any) -> int:
    src = Path(args.log)
    if not src.is_file():
        raise ValueError(f"no such log file: {src}")
    out = Path(args.out) if args.out else src.parent
    old: dict[str, Any] = {}
    side = src.parent / "summary.json"
    if side.is_file():
        try:
            old = json.loads(side.read_text())
        except ValueError:
            old = {}
    spec_d = old.get("spec", {})
    fields: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v)
                              for k, v in spec_d.items() if k in FlightSpec.__dataclass_fields__}
    spec = FlightSpec(**fields)
    events: list[tuple[float, str, str]] = []
    extra: dict[str, Any] = {"source": str(src)}
    if src.suffix == ".npz":
        log = FlightLog.load(src)
    else:
        col = collect_tlog(src)
        window = col.flight_window()
        if window is None:
            raise ValueError(f"{src}: no SET_POSITION_TARGET_LOCAL_NED sent in this log: "
                             "not a flight recorded by gcs demo/fly")
        t0, duration = window
        log = col.to_flightlog(t0, duration, spec.control_rate_hz, spec.log_rate_hz)
        events = col.events_in_window(t0)
        extra["t0_s"] = t0
    mode = str(old.get("mode", "report"))
    wall = float(old.get("wall_time_s", 0.0))
    summary = flight_summary(log, spec, mode=mode, wall_time_s=wall, extra=extra)
    summary_path = out / ("summary.json" if out != src.parent else "summary_report.json")
    rrd = None if args.no_rrd else (Path(args.rrd) if args.rrd else out / "flight.rrd")
    write_flight_outputs(log, summary, out_dir=out, summary_path=summary_path, rrd_path=rrd,
                         events=events, figures=not args.no_figures)
    print_summary(summary)
    print(f"wrote {summary_path}" + ("" if rrd is None else f", {rrd}"))
    return 0

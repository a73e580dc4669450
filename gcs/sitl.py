"""The flight procedure of a two-process SITL flight, shared by ``demo`` and ``fly``.

1. Wait for the autopilot's HEARTBEAT and for its clock to run (sensor frames flowing).
2. Set the message intervals: a light 10 Hz clock on the ground, streams we do not use off;
   EULERFL_CONTROL, LOCAL_POSITION_NED and ATTITUDE at the log rate once offboard is accepted
   (before ``t0``).
3. Arm, retrying while the autopilot answers TEMPORARILY_REJECTED (estimator not ready yet).
4. Pick ``t0`` = the autopilot's clock + a margin (on the control grid), queue timestamped
   setpoints ``t0 + k / 50`` from ``gcs.trajectories`` (position, velocity, yaw, yaw rate), then
   MAV_CMD_DO_SET_MODE offboard. Until ``t0`` the vehicle holds where it is, so the flight from
   ``t0`` is the in-process run from ``t = 0`` (docs/PROTOCOL.md, "Timestamped setpoints").
5. Keep ``lead_s`` of sim time of setpoints ahead of the autopilot's reported clock (paced by
   the telemetry clock, not the wall clock: in lockstep the simulator runs many times faster
   than real time) until ``t0 + duration``.
6. MAV_CMD_NAV_LAND, wait for landed and disarmed.

Trajectory time is ``t - t0`` over ``[0, duration]`` in every output.
"""

from __future__ import annotations

import contextlib
import math
import resource
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.client import CommandRefusedError, GcsClient, GcsError
from gcs.flightlog import FlightLog, summarize, write_summary
from gcs.scenarios import FlightSpec
from gcs.telemetry_log import TelemetryCollector, observer_vs_truth
from gcs.tlog import LINK_TRUTH
from gcs.trajectories import get_trajectory
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavMessage

SETPOINT_RATE_HZ = 50.0
Check = Callable[[], None]


class FlightError(RuntimeError):
    """The flight could not be flown (no autopilot, arming refused...)."""


@dataclass
class FlyOptions:
    log_rate_hz: float = 100.0
    lead_s: float = 1.0  # sim time of setpoints kept ahead of the autopilot's clock
    margin_wall_s: float = 0.5  # t0 lies this much wall time (at the measured speed) ahead
    min_margin_s: float = 1.0  # ... and at least this much sim time
    heartbeat_timeout_s: float = 10.0
    arm_timeout_s: float = 20.0
    land_timeout_s: float = 90.0  # wall
    stall_timeout_s: float = 10.0  # wall seconds without the autopilot's clock advancing
    progress: bool = False
    check: Check | None = None  # raises when something we depend on died (demo: processes)
    live: Any = None  # a gcs.rerun_log.RerunRecorder fed while flying


@dataclass
class FlightOutcome:
    collector: TelemetryCollector
    t0_s: float
    duration_s: float
    wall_time_s: float
    late_start_s: float
    crashed: bool = False
    crash_reason: str = ""
    offboard_lost: bool = False
    landed: bool = False
    setpoints_sent: int = 0
    messages: int = 0
    gcs_cpu_s: float = 0.0  # CPU time of the ground station from heartbeat to landed
    warnings: list[str] = field(default_factory=list)


def _warn(out: list[str], text: str) -> None:
    out.append(text)
    print(f"warning: {text}", file=sys.stderr)


def _wait(client: GcsClient, pred: Callable[[], bool], timeout_s: float, check: Check | None,
          what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if check is not None:
            check()
        if time.monotonic() > deadline:
            raise FlightError(f"timed out after {timeout_s:g} s waiting for {what}")
        client.poll(0.01)


def _speed(client: GcsClient, wall_s: float, check: Check | None) -> float:
    """Sim seconds per wall second of the autopilot's clock, measured over ``wall_s``."""
    st = client.state
    t_a, w_a = st.vehicle_time_s, time.monotonic()
    end = w_a + wall_s
    while time.monotonic() < end:
        client.poll(0.005)
        if check is not None:
            check()
    return max(st.vehicle_time_s - t_a, 0.0) / max(time.monotonic() - w_a, 1e-6)


def _configure_streams(client: GcsClient, opts: FlyOptions, warnings: list[str],
                       flying: bool) -> None:
    """Before the flight only a light clock (10 Hz): on the ground a lockstep pair runs 50x real
    time and full-rate telemetry would bury the ground station (its view of the autopilot's
    clock, hence t0, would lag). At offboard (before t0) the recorded streams go to the log
    rate."""
    log = opts.log_rate_hz if flying else 10.0
    wanted = [
        (mav.MAVLINK_MSG_ID_EULERFL_CONTROL, log if flying else 0.0, flying),
        (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, log, False),
        (mav.MAVLINK_MSG_ID_ATTITUDE, log, False),
    ]
    if not flying:
        wanted += [
            (mav.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE, min(opts.log_rate_hz, 10.0), False),
            (mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 10.0, False),
            (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 0.0, False),  # 0: off (not recorded)
            (mav.MAVLINK_MSG_ID_HIGHRES_IMU, 0.0, False),
        ]
    for msg_id, hz, needed in wanted:
        name = mav.mavlink_map[msg_id].msgname
        try:
            client.set_message_interval(msg_id, hz)
        except CommandRefusedError as exc:
            if needed:
                raise FlightError(f"the autopilot refused to stream {name}: {exc}") from exc
            _warn(warnings, f"stream {name} at {hz:g} Hz: {exc}")
        except GcsError as exc:  # no ACK
            if needed:
                raise FlightError(str(exc)) from exc
            _warn(warnings, f"stream {name} at {hz:g} Hz: {exc}")


def _arm(client: GcsClient, opts: FlyOptions) -> None:
    deadline = time.monotonic() + opts.arm_timeout_s
    last = ""
    while True:
        if opts.check is not None:
            opts.check()
        try:
            client.arm(True)
            return
        except CommandRefusedError as exc:
            if exc.result != mav.MAV_RESULT_TEMPORARILY_REJECTED:
                raise FlightError(f"arming: {exc}") from exc
            last = str(exc)
        if time.monotonic() > deadline:
            raise FlightError(f"vehicle not ready to arm after {opts.arm_timeout_s:g} s ({last})")
        client.wait_until(lambda: False, 0.2)


class _Progress:
    """One live line on stderr: sim time, position, tracking errors, real-time factor."""

    def __init__(self, enabled: bool, duration_s: float) -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self.duration_s = duration_s
        self.next_wall = 0.0
        self.ref: tuple[float, ...] | None = None
        self.p: tuple[float, ...] | None = None

    def show(self, t: float, rtf: float, col: TelemetryCollector) -> None:
        now = time.monotonic()
        if not self.enabled or now < self.next_wall:
            return
        self.next_wall = now + 0.1
        self.p = col.latest_truth_p()
        pos = err = ""
        if self.p is not None:
            pos = f"p=({self.p[0]:+6.2f},{self.p[1]:+6.2f},{self.p[2]:+6.2f}) m"
            if self.ref is not None:
                e = [self.ref[i] - self.p[i] for i in range(3)]
                err = f"err=({e[0]:+.3f},{e[1]:+.3f},{e[2]:+.3f}) m"
        sys.stderr.write(f"\r t={t:6.2f}/{self.duration_s:.1f} s  {pos}  {err}  "
                         f"{rtf:5.1f}x \x1b[K")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def fly(client: GcsClient, spec: FlightSpec, opts: FlyOptions) -> FlightOutcome:
    """Fly ``spec.trajectory`` for ``spec.duration_s`` through ``client`` (see module doc)."""
    trajectory = get_trajectory(spec.trajectory)
    col = TelemetryCollector()
    st = client.state
    warnings: list[str] = []
    progress = _Progress(opts.progress, spec.duration_s)
    t0_box = [math.inf]
    crash: list[str] = []
    live = opts.live

    def on_message(msg: MavMessage, link: int) -> None:
        col.add(msg, link)
        mid = msg.get_msgId()
        if link == LINK_TRUTH:
            if mid == mav.MAVLINK_MSG_ID_STATUSTEXT and col.events:
                text = col.events[-1][1]
                if "crash" in text.lower():
                    crash.append(text)
            return
        if mid == mav.MAVLINK_MSG_ID_EULERFL_CONTROL and col.control:
            row = col.control[-1]
            progress.ref = row[1:4]
            if live is not None and row[0] >= t0_box[0]:
                sample: dict[str, Any] = {"t": row[0] - t0_box[0], "ref_p_ned": row[1:4],
                                          "ypr_desired": row[4:7], "s": row[7:10],
                                          "u": row[10:14], "p_obs_ned": row[14:17]}
                p = col.latest_truth_p()
                if p is not None:
                    sample["p_true_ned"] = p
                live.append(sample)

    client.listeners.append(on_message)
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    try:
        # 1. heartbeat, running clock
        try:
            _wait(client, lambda: st.heartbeat_wall_s is not None, opts.heartbeat_timeout_s,
                  opts.check, f"the autopilot's HEARTBEAT on {client.autopilot_addr}")
        except FlightError as exc:
            raise FlightError(f"{exc} (is the autopilot running on instance "
                              f"{client.instance}?)") from exc
        _configure_streams(client, opts, warnings, flying=False)
        t_seen = st.vehicle_time_s
        _wait(client, lambda: st.vehicle_time_s > t_seen, opts.heartbeat_timeout_s, opts.check,
              "the autopilot's clock to run (is the simulator running?)")
        # 2. arm
        _arm(client, opts)
        # 3. t0 on the control grid, queue the first setpoints, offboard
        arm_latency_s = client.last_command_latency[0]
        speed = _speed(client, 0.3, opts.check)
        # t0 must lie beyond the offboard command's round trip in sim time: measured on the
        # arming command, and as wall time at the measured speed (lockstep may run 50x).
        margin = max(opts.min_margin_s, opts.margin_wall_s * speed, 4.0 * arm_latency_s)
        grid_ms = 100  # a multiple of every control period we fly (2, 4, 5, 10 ms)
        t0_ms = int(math.ceil((st.vehicle_time_s + margin) * 1000.0 / grid_ms)) * grid_ms
        t0 = t0_ms * 1e-3  # the same float the collector computes from a stamp
        t0_box[0] = t0
        n_sp = int(round(spec.duration_s * SETPOINT_RATE_HZ))
        k = 0

        def stream(upto_s: float) -> None:
            nonlocal k
            while k <= n_sp and k / SETPOINT_RATE_HZ <= upto_s:
                tk = k / SETPOINT_RATE_HZ
                sp = trajectory(tk)
                stamp_ms = t0_ms + int(round(tk * 1000.0))
                client.send_position_target(stamp_ms, sp.p_ned, sp.v_ned, sp.yaw, sp.yaw_rate)
                col.setpoints.append((stamp_ms * 1e-3, float(sp.p_ned[0]), float(sp.p_ned[1]),
                                      float(sp.p_ned[2])))
                k += 1

        stream(opts.lead_s)
        try:
            client.set_offboard()
        except CommandRefusedError as exc:
            raise FlightError(f"offboard: {exc}") from exc
        offboard_latency = client.last_command_latency
        offboard_tries = client.last_command_tries
        _configure_streams(client, opts, warnings, flying=True)
        late = st.vehicle_time_s - t0
        if late > 0:
            _warn(warnings, f"offboard started {late:.3f} s after t0 (its ACK took "
                  f"{offboard_latency[0]:.3f} s sim, {offboard_latency[1]:.3f} s wall, "
                  f"{offboard_tries} tries; ground speed measured {speed:.0f}x): the first "
                  f"{late:.3f} s differ from the in-process run (raise --margin)")
        # 4. fly, paced by the autopilot's clock
        end = t0 + spec.duration_s
        wall_t0: float | None = None
        wall_end: float | None = None
        last_t, last_t_wall = st.vehicle_time_s, time.monotonic()
        offboard_seen = False
        checks = 0
        while st.vehicle_time_s < end:
            client.poll(0.002)
            now_t = st.vehicle_time_s
            stream(min(now_t + opts.lead_s, end) - t0)
            if wall_t0 is None and now_t >= t0:
                wall_t0 = st.vehicle_time_wall_s
            if st.offboard:
                offboard_seen = True
            elif offboard_seen and st.armed:
                _warn(warnings, f"left offboard at t={now_t - t0:.2f} s "
                      f"(mode {st.mode_name}): setpoint stream late?")
                break
            if crash:
                break
            rtf = ((now_t - last_t) / max(time.monotonic() - last_t_wall, 1e-9)
                   if now_t > t0 else 0.0)
            progress.show(now_t - t0, rtf, col)
            if now_t > last_t:
                if time.monotonic() - last_t_wall > 0.5:
                    last_t, last_t_wall = now_t, time.monotonic()
            elif time.monotonic() - last_t_wall > opts.stall_timeout_s:
                raise FlightError(f"the autopilot's clock stopped at {now_t:.3f} s "
                                  f"for {opts.stall_timeout_s:g} s")
            checks += 1
            if opts.check is not None and checks % 50 == 0:
                opts.check()
        wall_end = st.vehicle_time_wall_s
        progress.done()
        wall = (wall_end - wall_t0) if wall_t0 is not None else 0.0
        outcome = FlightOutcome(col, t0, spec.duration_s, wall, max(late, 0.0),
                                crashed=bool(crash), crash_reason=crash[0] if crash else "",
                                offboard_lost=not st.offboard and not crash,
                                setpoints_sent=k, warnings=warnings)
        # 5. land (without a ground plane there is nothing to land on: command it, do not wait)
        if not crash:
            if spec.ground:
                outcome.landed = _land(client, opts, warnings)
            else:
                with contextlib.suppress(GcsError):
                    client.land()
        outcome.messages = client.rx_messages
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        outcome.gcs_cpu_s = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
        return outcome
    finally:
        client.listeners.remove(on_message)


def _land(client: GcsClient, opts: FlyOptions, warnings: list[str]) -> bool:
    st = client.state
    try:
        client.land()
    except GcsError as exc:
        _warn(warnings, f"land: {exc}")
        return False
    deadline = time.monotonic() + opts.land_timeout_s
    while time.monotonic() < deadline:
        client.poll(0.01)
        if opts.check is not None:
            opts.check()
        on_ground = st.landed_state in (mav.MAV_LANDED_STATE_ON_GROUND,
                                        mav.MAV_LANDED_STATE_UNDEFINED)
        if not st.armed and on_ground and st.heartbeat_wall_s is not None:
            return True
    _warn(warnings, f"not landed and disarmed after {opts.land_timeout_s:g} s "
          f"(mode {st.mode_name}, armed {st.armed})")
    return False


# ---------------------------------------------------------------- outputs


def spec_dict(spec: FlightSpec) -> dict[str, Any]:
    out: dict[str, Any] = dict(spec.__dict__)
    out["wind_moment_frd_nm"] = list(spec.wind_moment_frd_nm)
    return out


def flight_summary(log: FlightLog, spec: FlightSpec, *, mode: str, wall_time_s: float,
                   extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """``gcs.flightlog.summarize`` plus the SITL blocks (``observer_vs_truth``, spec...)."""
    more: dict[str, Any] = {"spec": spec_dict(spec), "observer_vs_truth": observer_vs_truth(log)}
    if extra:
        more.update(extra)
    return summarize(log, scenario=spec.scenario, mode=mode,
                     control_rate_hz=spec.control_rate_hz, wall_time_s=wall_time_s, extra=more)


def write_flight_outputs(log: FlightLog, summary: dict[str, Any], *, out_dir: Path,
                         summary_path: Path, rrd_path: Path | None,
                         events: list[tuple[float, str, str]], figures: bool = True) -> list[Path]:
    """summary.json, flight.npz, figures and the .rrd."""
    from gcs.figures import write_figures

    written = []
    out_dir.mkdir(parents=True, exist_ok=True)
    summary_path.parent.mkdir(parents=True, exist_ok=True)
    write_summary(summary, summary_path)
    written.append(summary_path)
    log.save(out_dir / "flight.npz")
    written.append(out_dir / "flight.npz")
    if figures:
        written += write_figures(log, out_dir, title=f"({summary['scenario']}, {summary['mode']})")
    if rrd_path is not None:
        from gcs.rerun_log import write_rrd

        ok_events = [(float(t), text, level) for t, text, level in events if np.isfinite(t)]
        written.append(write_rrd(log, rrd_path, events=ok_events))
    return written


# ---------------------------------------------------------------- commands (gcs.cli)


@dataclass
class _Paths:
    out: Path
    summary: Path
    tlog: Path
    rrd: Path


def _paths(args: Any) -> _Paths:
    out = Path(args.out)
    return _Paths(out, Path(args.summary) if args.summary else out / "summary.json",
                  Path(args.tlog) if args.tlog else out / "flight.tlog",
                  Path(args.rrd) if args.rrd else out / "flight.rrd")


def _fly_options(args: Any, check: Check | None) -> FlyOptions:
    live = None
    if args.rrd_live or args.spawn_viewer:
        from gcs.rerun_log import RerunRecorder

        live = RerunRecorder(None, spawn=args.spawn_viewer, connect_url=args.rrd_live,
                             recording_name="live")
    return FlyOptions(log_rate_hz=args.log_rate, lead_s=args.setpoint_lead,
                      min_margin_s=args.margin, heartbeat_timeout_s=args.timeout,
                      land_timeout_s=args.land_timeout, progress=True, check=check, live=live)


def _finish(outcome: FlightOutcome, spec: FlightSpec, args: Any, paths: _Paths, mode: str,
            extra: dict[str, Any]) -> int:
    log = outcome.collector.to_flightlog(outcome.t0_s, outcome.duration_s)
    extra = dict(extra)
    extra.update({
        "t0_s": outcome.t0_s, "late_start_s": outcome.late_start_s,
        "crashed": outcome.crashed, "crash_reason": outcome.crash_reason,
        "offboard_lost": outcome.offboard_lost, "landed": outcome.landed,
        "setpoints_sent": outcome.setpoints_sent, "messages_received": outcome.messages,
        "gcs_cpu_s": outcome.gcs_cpu_s,
        "rows": log.n, "warnings": outcome.warnings,
        "tlog": str(paths.tlog),
    })
    summary = flight_summary(log, spec, mode=mode, wall_time_s=outcome.wall_time_s, extra=extra)
    events = outcome.collector.events_in_window(outcome.t0_s)
    write_flight_outputs(log, summary, out_dir=paths.out, summary_path=paths.summary,
                         rrd_path=paths.rrd, events=events, figures=not args.no_figures)
    from gcs.cli import _print_summary

    _print_summary(summary)
    print(f"  observer drift: {json_short(summary['observer_vs_truth'])}")
    print(f"wrote {paths.summary}, {paths.tlog}, {paths.rrd}"
          + ("" if args.no_figures else f" and figures in {paths.out}"))
    # A late start means the summary is not comparable with the in-process run: say so.
    ok = not (outcome.crashed or outcome.offboard_lost or outcome.late_start_s > 0.0)
    return 0 if ok else 1


def json_short(block: dict[str, Any]) -> str:
    parts = []
    for axis in ("x", "y"):
        if axis in block:
            b = block[axis]
            parts.append(f"{axis} {b['drift_m_s']:+.2e} m/s final {b['final']:+.3f} m")
    return ", ".join(parts) or "n/a"


def cmd_fly(args: Any) -> int:
    from gcs.scenarios import spec_from_args
    from gcs.tlog import TlogWriter

    spec = spec_from_args(args, default_rate_hz=250.0)
    spec = _with_log_rate(spec, args.log_rate)
    paths = _paths(args)
    paths.out.mkdir(parents=True, exist_ok=True)
    with TlogWriter(paths.tlog) as tlog:
        client = _client_with_truth(args, tlog)
        with client:
            opts = _fly_options(args, None)
            try:
                outcome = fly(client, spec, opts)
            finally:
                if opts.live is not None:
                    opts.live.close()
    return _finish(outcome, spec, args, paths, "realtime" if args.realtime else "lockstep",
                   {"instance": args.instance})


def _with_log_rate(spec: FlightSpec, rate: float) -> FlightSpec:
    from dataclasses import replace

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
    return GcsClient(n, host=args.host, autopilot_addr=addr, truth=True, tlog=tlog)


def cmd_demo(args: Any) -> int:
    from gcs.processes import ProcessGroup, start_sitl
    from gcs.scenarios import spec_from_args
    from gcs.tlog import TlogWriter
    from protocols.ports import find_free_instance

    spec = spec_from_args(args, default_rate_hz=250.0)
    spec = _with_log_rate(spec, args.log_rate)
    paths = _paths(args)
    paths.out.mkdir(parents=True, exist_ok=True)
    mode = "realtime" if args.realtime else "lockstep"
    instance = args.instance if args.instance is not None else find_free_instance()
    if not spec.ground:
        print("warning: --no-ground: the vehicle falls while disarmed, before offboard starts; "
              "it cannot fly like the in-process run (which controls from t = 0)",
              file=sys.stderr)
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
        with client:
            print(f"SITL instance {instance} ({mode}): simulator and autopilot starting, "
                  f"logs in {paths.out}/", file=sys.stderr)
            start_sitl(group, spec, instance, args.realtime)
            opts = _fly_options(args, group.check)
            try:
                outcome = fly(client, spec, opts)
            finally:
                if opts.live is not None:
                    opts.live.close()
            codes = group.stop_all()
    return _finish(outcome, spec, args, paths, mode,
                   {"instance": instance, "exit_codes": codes})


def cmd_report(args: Any) -> int:
    import json

    from gcs.flightlog import FlightLog
    from gcs.telemetry_log import collect_tlog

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
        log = col.to_flightlog(t0, duration)
        events = col.events_in_window(t0)
        extra["t0_s"] = t0
    mode = str(old.get("mode", "report"))
    wall = float(old.get("wall_time_s", 0.0))
    summary = flight_summary(log, spec, mode=mode, wall_time_s=wall, extra=extra)
    summary_path = out / ("summary.json" if out != src.parent else "summary_report.json")
    rrd = None if args.no_rrd else (Path(args.rrd) if args.rrd else out / "flight.rrd")
    write_flight_outputs(log, summary, out_dir=out, summary_path=summary_path, rrd_path=rrd,
                         events=events, figures=not args.no_figures)
    from gcs.cli import _print_summary

    _print_summary(summary)
    print(f"wrote {summary_path}" + ("" if rrd is None else f", {rrd}"))
    return 0

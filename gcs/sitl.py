"""The flight procedure of a two-process SITL flight, shared by ``demo`` and ``fly``.

The flight must not depend on wall-clock latency: in lockstep the pair runs 10-100x real time,
so a command round trip of 0.1 s wall is seconds of sim time. Hence:

1. Wait for the autopilot's HEARTBEAT and for its clock to run (sensor frames flowing). On the
   ground only a light 10 Hz clock is streamed; streams we do not record are off.
2. Arm (retrying while TEMPORARILY_REJECTED), then read where the vehicle is from the
   autopilot's own estimate (LOCAL_POSITION_NED, ATTITUDE yaw): what it resets its reference
   filter to on entering offboard.
3. HOLD there: a "now" setpoint, then setpoints stamped on the 20 ms grid kept ahead of the
   clock (freshness counts from the newest stamp) by ``lead_s`` (see 5), pumped at every poll
   (``GcsClient.pump``) while MAV_CMD_DO_SET_MODE offboard and the recorded streams'
   intervals are requested, however long their round trips take.
4. After the ACK, ``t0`` = the clock + a margin sized on the measured speed, on the 100 ms
   grid; trajectory setpoints ``t0 + k / 50`` from ``gcs.trajectories`` replace the hold
   stamps from t0 on (same stamp: the newer one replaces the queued one). The vehicle holds at
   rest until t0, so the flight from ``t0`` is the in-process run from ``t = 0``.
5. Fence: MAV_CMD_REQUEST_MESSAGE; the requested message carries the autopilot's clock when it
   handled everything sent before it, which proves the first setpoints arrived before t0
   (else a warning and exit code 1). Setpoints keep ``lead_s`` = max(``lead_s``, ``lead_wall_s``
   x the peak measured speed) of sim time ahead of the clock, many to a datagram.
6. Until ``t0 + duration``: paced by the telemetry clock, not the wall clock. Then
   MAV_CMD_NAV_LAND, wait for landed and disarmed.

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

from autopilot import px4_modes
from gcs.client import CommandRefusedError, GcsClient, GcsError, vehicle_time_s
from gcs.flightlog import FlightLog, summarize, write_summary
from gcs.scenarios import FlightSpec
from gcs.telemetry_log import TelemetryCollector, observer_vs_truth
from gcs.tlog import LINK_TRUTH
from gcs.trajectories import get_trajectory
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavMessage

SETPOINT_RATE_HZ = 50.0
MAX_BURST = 400  # setpoints per send (20 datagrams): the rest follows at the next poll
UPFRONT_MAX_SETPOINTS = 12_000  # the autopilot queues 20000 (autopilot.offboard.MAX_QUEUED),
# hold stamps included: a trajectory up to this size is sent ahead whole
Check = Callable[[], None]


DEMO_START_TIMEOUT_S = 600.0
"""``gcs demo``: longest wait for its own autopilot's first HEARTBEAT and running clock."""


class FlightError(RuntimeError):
    """The flight could not be flown (no autopilot, arming refused...)."""


@dataclass
class FlyOptions:
    log_rate_hz: float = 100.0
    lead_s: float = 1.0  # least sim time of setpoints kept ahead of the autopilot's clock ...
    lead_wall_s: float = 3.0  # ... and this much wall time at the peak measured speed (a ground
    # station starved of CPU for a while on a loaded machine must not starve the autopilot)
    margin_wall_s: float = 0.1  # t0 lies this much wall time (at the measured speed) past the
    min_margin_s: float = 0.5  # clock after the offboard ACK, and at least this much sim time
    # (and at least twice the flow lead: the simulator is at most that far ahead of our view)
    flow_lead_s: float = 0.0  # lockstep flow control (GcsClient.flow_lead_s); 0: off
    heartbeat_timeout_s: float = 10.0
    startup_note_s: float | None = None  # say why, when the first HEARTBEAT takes this long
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
    timing: dict[str, float] = field(default_factory=dict)  # offboard entry, hold, fence...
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


def _configure_streams(client: GcsClient, opts: FlyOptions, warnings: list[str],
                       flying: bool, spec: FlightSpec) -> None:
    """Request only what is recorded, at the rate it is recorded.

    On the ground a light clock (10 Hz): a lockstep pair runs 50-100x real time and full-rate
    telemetry would bury the ground station (late ACKs, a lagging view of the clock). Once
    offboard is accepted (before t0): EULERFL_CONTROL and WIND_MOMENT_ESTIMATE on every control
    tick, ATTITUDE at the log rate. Every tick, because a stream's phase is set by the sim time
    at which its interval command is handled, which depends on wall-clock latency; sampled on
    every tick the log is the same whatever that latency (``to_flightlog`` then keeps the
    in-process run's log ticks). LOCAL_POSITION_NED (not recorded) stays at 10 Hz."""
    tick = spec.control_rate_hz
    wanted = [
        (mav.MAVLINK_MSG_ID_EULERFL_CONTROL, tick if flying else 0.0, flying),
        (mav.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE, tick if flying else 10.0, False),
        (mav.MAVLINK_MSG_ID_ATTITUDE, opts.log_rate_hz if flying else 10.0, False),
        (mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, tick if flying else 0.0, False),
    ]
    if not flying:
        wanted += [
            (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0, False),
            (mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 10.0, False),
            # 0: off (not recorded)
            (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 0.0, False),
            (mav.MAVLINK_MSG_ID_HIGHRES_IMU, 0.0, False),
            (mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 0.0, False),
            (mav.MAVLINK_MSG_ID_ATTITUDE_TARGET, 0.0, False),
            (mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 0.0, False),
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


class _SpeedMeter:
    """Sim seconds per wall second of the autopilot's clock: the highest rate seen over windows
    of ``window_s`` wall (a lead sized on the peak never starves when the pair speeds up)."""

    def __init__(self, st: Any, window_s: float = 0.2, floor: float = 1.0) -> None:
        self.st = st
        self.window_s = window_s
        self.peak = floor
        self.current = floor
        self._t, self._w = st.vehicle_time_s, time.monotonic()

    def update(self) -> float:
        now = time.monotonic()
        if now - self._w >= self.window_s:
            t = self.st.vehicle_time_s
            self.current = max(t - self._t, 0.0) / (now - self._w)
            self.peak = max(self.peak, self.current)
            self._t, self._w = t, now
        return self.peak


class _AfterAck:
    """The autopilot's clock on the first timestamped message that follows the ACK of
    ``command``: an upper bound of its clock when it handled the command (and everything we
    sent before it: one socket, in order). With MAV_CMD_REQUEST_MESSAGE the requested message
    comes right after the ACK, so the bound is exact."""

    def __init__(self, command: int) -> None:
        self.command = command
        self.acked = False
        self.t_s: float | None = None

    def __call__(self, msg: MavMessage, link: int) -> None:
        if link == LINK_TRUTH or self.t_s is not None:
            return
        mid = msg.get_msgId()
        if mid == mav.MAVLINK_MSG_ID_COMMAND_ACK:
            if msg.command == self.command:
                self.acked = True
        elif self.acked:
            self.t_s = vehicle_time_s(msg, mid)


def _grid_ceil_ms(t_s: float, grid_ms: int) -> int:
    return int(math.ceil(t_s * 1000.0 / grid_ms - 1e-9)) * grid_ms


def fly(client: GcsClient, spec: FlightSpec, opts: FlyOptions) -> FlightOutcome:
    """Fly ``spec.trajectory`` for ``spec.duration_s`` through ``client`` (see module doc)."""
    trajectory = get_trajectory(spec.trajectory)
    trajectory(0.0)  # compiles / loads its numba kernel now (~2 s), not between t0 and t0 - 1 s
    col = TelemetryCollector()
    st = client.state
    warnings: list[str] = []
    progress = _Progress(opts.progress, spec.duration_s)
    t0_box = [math.inf]
    crash: list[str] = []
    live = opts.live

    wall_t0_box: list[float | None] = [None]  # wall time the vehicle's clock reached t0

    def on_message(msg: MavMessage, link: int) -> None:
        col.add(msg, link)
        if wall_t0_box[0] is None and st.vehicle_time_s >= t0_box[0]:
            # here, not in the flight loop below: at 50x a short flight can pass while this
            # process waits for the fence's ACK
            wall_t0_box[0] = st.vehicle_time_wall_s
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
    client.flow_lead_s = opts.flow_lead_s  # from here on the simulator waits for us
    meter = _SpeedMeter(st)
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    try:
        # 1. heartbeat, running clock
        t_wait = time.monotonic()
        noted = [False]

        def heartbeat_seen() -> bool:
            if (not noted[0] and opts.startup_note_s is not None
                    and time.monotonic() - t_wait > opts.startup_note_s):
                noted[0] = True
                print("waiting for the autopilot's first HEARTBEAT (it loads its kernels "
                      "before it talks; a first run on a machine compiles them, a minute or "
                      "two)", file=sys.stderr)
            return st.heartbeat_wall_s is not None

        try:
            _wait(client, heartbeat_seen, opts.heartbeat_timeout_s,
                  opts.check, f"the autopilot's HEARTBEAT on {client.autopilot_addr}")
        except FlightError as exc:
            raise FlightError(f"{exc} (is the autopilot running on instance "
                              f"{client.instance}?)") from exc
        _configure_streams(client, opts, warnings, flying=False, spec=spec)
        try:  # the trajectory's setpoints are stamped: they must wait for their time
            client.enable_stamped_setpoints()
        except GcsError as exc:
            raise FlightError(f"the autopilot does not take timestamped setpoints: {exc}") from exc
        t_seen = st.vehicle_time_s
        _wait(client, lambda: st.vehicle_time_s > t_seen, opts.heartbeat_timeout_s, opts.check,
              "the autopilot's clock to run (is the simulator running?)")
        # 2. arm, then where the vehicle is (the autopilot's own estimate: what it resets its
        # reference filter to on entering offboard)
        _arm(client, opts)
        st.p_ned = None
        st.attitude_ypr = None
        client.request_message(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, check=False)
        _wait(client, lambda: st.p_ned is not None and st.attitude_ypr is not None, 5.0,
              opts.check, "LOCAL_POSITION_NED and ATTITUDE (the hold point)")
        assert st.p_ned is not None and st.attitude_ypr is not None
        hold_p = st.p_ned
        hold_yaw = st.attitude_ypr[0]
        # 3. HOLD there: one "now" setpoint, then stamped ones on the 20 ms grid kept ahead of
        # the clock (freshness counts from the newest stamp), while offboard is requested and
        # the recorded streams are configured, however long their round trips take.
        grid_ms = int(round(1000.0 / SETPOINT_RATE_HZ))  # 20
        hold_next_ms = [_grid_ceil_ms(st.vehicle_time_s, grid_ms)]

        def lead_s() -> float:
            return max(opts.lead_s, opts.lead_wall_s * meter.update())

        def pump_hold() -> None:
            upto_ms = (st.vehicle_time_s + lead_s()) * 1000.0
            frames = []
            while hold_next_ms[0] <= upto_ms and len(frames) < MAX_BURST:
                frames.append(client.position_target_frame(
                    hold_next_ms[0], hold_p, (0.0, 0.0, 0.0), hold_yaw, 0.0, hold=True))
                hold_next_ms[0] += grid_ms
            if frames:
                client.send_frames(frames)

        client.send_position_target(0, hold_p, (0.0, 0.0, 0.0), hold_yaw, 0.0, hold=True)
        pump_hold()
        client.pump = pump_hold
        entry = _AfterAck(int(mav.MAV_CMD_DO_SET_MODE))
        client.listeners.append(entry)
        try:
            client.set_offboard()
        except CommandRefusedError as exc:
            raise FlightError(f"offboard: {exc}") from exc
        offboard_latency = client.last_command_latency
        offboard_tries = client.last_command_tries
        _configure_streams(client, opts, warnings, flying=True, spec=spec)
        client.listeners.remove(entry)
        t_ack = entry.t_s if entry.t_s is not None else st.vehicle_time_s
        # 4. t0 after the ACK, on the 100 ms grid, past the clock by a margin sized on the
        # measured speed (the one-way trip of the first trajectory setpoints, not a command's
        # round trip). Hold stamps at or after t0 are replaced by the trajectory's (same stamp:
        # the newer setpoint replaces the queued one; the fence below proves they came in time).
        speed = meter.update()
        margin = max(opts.min_margin_s, opts.margin_wall_s * speed, 2.0 * opts.flow_lead_s)
        t0_ms = _grid_ceil_ms(st.vehicle_time_s + margin, 100)
        t0 = t0_ms * 1e-3  # the same float the collector computes from a stamp
        t0_box[0] = t0
        n_sp = int(round(spec.duration_s * SETPOINT_RATE_HZ))
        k = 0
        end = t0 + spec.duration_s

        def stream(upto_s: float) -> None:
            nonlocal k
            frames = []
            while k <= n_sp and k / SETPOINT_RATE_HZ <= upto_s and len(frames) < MAX_BURST:
                tk = k / SETPOINT_RATE_HZ
                sp = trajectory(tk)
                stamp_ms = t0_ms + k * grid_ms
                frames.append(client.position_target_frame(stamp_ms, sp.p_ned, sp.v_ned,
                                                           sp.yaw, sp.yaw_rate))
                col.setpoints.append((stamp_ms * 1e-3, float(sp.p_ned[0]), float(sp.p_ned[1]),
                                      float(sp.p_ned[2])))
                k += 1
            if frames:
                client.send_frames(frames)

        tail_next_ms = [t0_ms + (n_sp + 1) * grid_ms]
        last = trajectory(n_sp / SETPOINT_RATE_HZ)

        # The whole trajectory goes out as fast as the bursts allow when the autopilot's queue
        # holds it: the flight then cannot depend on how long this process is descheduled
        # (under load, a lead of a few seconds of sim time ran out and setpoints came late).
        whole = n_sp + 1 <= UPFRONT_MAX_SETPOINTS

        def pump_flight() -> None:
            stream((end if whole else min(st.vehicle_time_s + lead_s(), end)) - t0)
            if k > n_sp:
                # After the trajectory: hold at its end point, stamped ahead of the clock, until
                # the land command is through, so the stream never goes stale (COM_OF_LOSS_T)
                # while a loaded ground station catches up; this also replaces any hold stamps
                # sent past the end before t0.
                upto_ms = max(hold_next_ms[0], int((st.vehicle_time_s + lead_s()) * 1e3))
                frames = [client.position_target_frame(ms, last.p_ned, (0.0, 0.0, 0.0),
                                                       last.yaw, 0.0, hold=True)
                          for ms in range(tail_next_ms[0], upto_ms, grid_ms)][:MAX_BURST]
                if frames:
                    client.send_frames(frames)
                    tail_next_ms[0] += len(frames) * grid_ms
                hold_next_ms[0] = 0

        client.pump = pump_flight
        stream(max(st.vehicle_time_s + lead_s(), t0) - t0)
        # 5. proof that the first trajectory setpoints arrived before t0
        fence = _AfterAck(int(mav.MAV_CMD_REQUEST_MESSAGE))
        client.listeners.append(fence)
        try:
            t_sent = st.vehicle_time_s
            client.request_message(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, check=False)
            fence_rtt = client.last_command_latency
            fence_tries = client.last_command_tries
            client.wait_until(lambda: fence.t_s is not None, 2.0)
        finally:
            client.listeners.remove(fence)
        t_fence = fence.t_s if fence.t_s is not None else st.vehicle_time_s
        late = t_fence - t0
        if late >= 0:
            _warn(warnings, f"the first setpoints may have arrived after t0: the autopilot "
                  f"answered at {t_fence:.3f} s >= t0 = {t0:.3f} s (speed {speed:.0f}x, margin "
                  f"{margin:.2f} s sim): the flight may differ from the in-process run")
        if not st.offboard and st.heartbeat_wall_s is not None:
            client.wait_until(lambda: st.offboard, 1.0)
        hold_s = t0 - t_ack
        # 6. fly, paced by the autopilot's clock (the pump streams; poll wakes it)
        last_t, last_t_wall = st.vehicle_time_s, time.monotonic()
        offboard_seen = False
        checks = 0
        while st.vehicle_time_s < end:
            client.poll(0.002)
            now_t = st.vehicle_time_s
            if st.offboard:
                offboard_seen = True
            elif offboard_seen and st.armed and now_t < end:
                _warn(warnings, f"left offboard at t={now_t - t0:.2f} s "
                      f"(mode {st.mode_name}): setpoint stream late?")
                break
            if crash:
                break
            rtf = meter.current if now_t > t0 else 0.0
            progress.show(now_t - t0, rtf, col)
            if now_t > last_t:
                last_t, last_t_wall = now_t, time.monotonic()
            elif time.monotonic() - last_t_wall > opts.stall_timeout_s:
                raise FlightError(f"the autopilot's clock stopped at {now_t:.3f} s "
                                  f"for {opts.stall_timeout_s:g} s")
            checks += 1
            if opts.check is not None and checks % 50 == 0:
                opts.check()
        wall_end = st.vehicle_time_wall_s
        progress.done()
        wall_t0 = wall_t0_box[0]
        wall = (wall_end - wall_t0) if wall_t0 is not None else 0.0
        outcome = FlightOutcome(col, t0, spec.duration_s, wall, max(late, 0.0),
                                crashed=bool(crash), crash_reason=crash[0] if crash else "",
                                offboard_lost=not st.offboard and not crash,
                                setpoints_sent=k, warnings=warnings)
        outcome.timing = {
            "offboard_ack_s": t_ack, "hold_s": hold_s, "t_fence_s": t_fence,
            "fence_before_t0_s": t0 - t_fence, "speed_peak": meter.peak,
            "margin_s": margin, "lead_s": lead_s(), "fence_sent_s": t_sent,
            "fence_rtt_sim_s": fence_rtt[0], "fence_rtt_wall_s": fence_rtt[1],
            "fence_tries": fence_tries,
            "offboard_ack_latency_wall_s": offboard_latency[1],
            "offboard_ack_latency_sim_s": offboard_latency[0], "offboard_tries": offboard_tries,
        }
        # 7. land (without a ground plane there is nothing to land on: command it, do not wait);
        # the end-point hold keeps streaming until the land command is through
        if not crash:
            if spec.ground:
                outcome.landed = _land(client, opts, warnings)
            else:
                with contextlib.suppress(GcsError):
                    client.land()
        client.pump = None
        outcome.messages = client.rx_messages
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        outcome.gcs_cpu_s = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
        return outcome
    finally:
        client.pump = None
        client.listeners.remove(on_message)
        if client.flow_lead_s > 0.0:
            client.end_flow_control()


def _landing_or_down(st: Any) -> bool:
    """The heartbeat says the vehicle is landing (PX4 AUTO.LAND) or already disarmed."""
    return (not st.armed or st.mode == (px4_modes.MainMode.AUTO, px4_modes.AutoSubMode.LAND))


def _land(client: GcsClient, opts: FlyOptions, warnings: list[str]) -> bool:
    st = client.state
    try:
        # patient: on a loaded machine a ground station that reads slower than the telemetry
        # streams loses datagrams, ACKs among them (10 tries of 1 s)
        client.land(timeout_s=1.0, retries=9)
    except CommandRefusedError as exc:
        _warn(warnings, f"land: {exc}")
        return False
    except GcsError as exc:
        # no ACK: taken all the same if the heartbeat shows the landing
        client.wait_until(lambda: _landing_or_down(st), 2.0)
        if not _landing_or_down(st):
            _warn(warnings, f"land: {exc}")
            return False
        _warn(warnings, f"land: {exc}, but the vehicle is landing (mode {st.mode_name})")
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
    written = []
    out_dir.mkdir(parents=True, exist_ok=True)
    summary_path.parent.mkdir(parents=True, exist_ok=True)
    write_summary(summary, summary_path)
    written.append(summary_path)
    log.save(out_dir / "flight.npz")
    written.append(out_dir / "flight.npz")
    if figures:
        from gcs.figures import write_figures  # matplotlib: ~2 s to import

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
                      min_margin_s=args.margin,
                      flow_lead_s=(0.0 if getattr(args, "realtime", False)
                                   else getattr(args, "flow_lead", 0.0)),
                      heartbeat_timeout_s=args.timeout,
                      land_timeout_s=args.land_timeout, progress=True, check=check, live=live)


def _finish(outcome: FlightOutcome, spec: FlightSpec, args: Any, paths: _Paths, mode: str,
            extra: dict[str, Any]) -> int:
    log = outcome.collector.to_flightlog(outcome.t0_s, outcome.duration_s,
                                         spec.control_rate_hz, spec.log_rate_hz)
    extra = dict(extra)
    extra.update({
        "t0_s": outcome.t0_s, "late_start_s": outcome.late_start_s,
        "crashed": outcome.crashed, "crash_reason": outcome.crash_reason,
        "offboard_lost": outcome.offboard_lost, "landed": outcome.landed,
        "setpoints_sent": outcome.setpoints_sent, "messages_received": outcome.messages,
        "gcs_cpu_s": outcome.gcs_cpu_s,
        "rows": log.n, "warnings": outcome.warnings, "timing": outcome.timing,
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


def cmd_demo(args: Any) -> int:
    from gcs.processes import ChildExitedError, ProcessGroup, start_sitl
    from gcs.scenarios import spec_from_args
    from gcs.tlog import TlogWriter
    from protocols.ports import find_free_instance

    spec = spec_from_args(args, default_rate_hz=250.0)
    spec = _with_log_rate(spec, args.log_rate)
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
        with client:
            print(f"SITL instance {instance} ({mode}): simulator and autopilot starting, "
                  f"logs in {paths.out}/", file=sys.stderr)
            start_sitl(group, spec, instance, args.realtime)
            opts = _fly_options(args, group.check)
            # the demo started the processes and sees them die (group.check): wait for them
            # as long as a first run's kernel compilation takes
            opts.heartbeat_timeout_s = max(opts.heartbeat_timeout_s, DEMO_START_TIMEOUT_S)
            opts.startup_note_s = 5.0
            try:
                outcome = fly(client, spec, opts)
            except ChildExitedError as exc:
                if exc.name == "simulator":
                    _report_failsafe(client, group)
                raise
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
    from gcs.cli import _print_summary

    _print_summary(summary)
    print(f"wrote {summary_path}" + ("" if rrd is None else f", {rrd}"))
    return 0

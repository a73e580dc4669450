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
   grid; trajectory setpoints ``t0 + k / 50`` from ``gcs.lab.trajectories`` replace the hold
   stamps from t0 on (same stamp: the newer one replaces the queued one). The vehicle holds at
   rest until t0, so the flight from ``t0`` is the in-process run from ``t = 0``.
5. Fence: the first trajectory setpoints and MAV_CMD_REQUEST_MESSAGE in one datagram, resent
   over the first half of the margin until its ACK comes (a lossy link loses setpoints, and
   MAVLink has no ACK for them); the requested message carries the autopilot's clock when it
   handled that datagram, which proves the first setpoints arrived before t0 (else a warning
   and exit code 1). Setpoints keep ``lead_s`` = max(``lead_s``, ``lead_wall_s``
   x the peak measured speed, twice the flow lead granted), at most ``MAX_LEAD_S``, of sim time
   ahead of the clock, many to a datagram and at most ``MAX_BURST`` per pass. With flow
   control the simulator is never let past the newest stamp sent (``GcsClient.flow_cover_s``),
   so the stream cannot go stale however long this process is busy elsewhere. The speed is
   measured from the first clock value seen, between the wall times at which new values were
   seen, and capped at ``MAX_SPEED``: a clock that was already at 6000 s when the ground
   station started is not 6000 s flown in one window.
6. Until ``t0 + duration``: paced by the telemetry clock, not the wall clock. Then
   MAV_CMD_NAV_LAND, wait for landed and disarmed.

Trajectory time is ``t - t0`` over ``[0, duration]`` in every output.

In lockstep (``FlyOptions.hold_clock``) the ground station paces the clock while it sets the
flight up, so that every run of the same command flies the same frames, realistic sensors and
all: it holds the simulator's clock (SIM_CLOCK_HOLD, docs/PROTOCOL.md) at ``HOLD_AHEAD_S``
past the clock it first sees (a simulator started ``--paused`` stands at 0 until then), waits
until the simulator says where it stands and the autopilot has taken that frame, and does 1-5
there: everything it sends arrives between the same two frames. While the autopilot refuses
to arm for a reason that passes (its estimator not ready yet), the hold moves on by
``ARM_STEP_S`` of sim time and it asks again; t0 is ``T0_AFTER_ARM_S`` after the hold at which
it armed, the whole trajectory is sent (when the autopilot's queue holds it) and fenced before
the clock is released. Without the hold (real time) the steps run on a moving clock as above.
"""

from __future__ import annotations

import contextlib
import math
import resource
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.client import (
    AUTOPILOT_COMPONENT_ID,
    LOAD_LIMIT_S,
    MAX_DATAGRAM,
    CommandRefusedError,
    GcsClient,
    GcsError,
    VehicleState,
)
from gcs.lab.scenarios import FlightSpec
from gcs.lab.trajectories import get_trajectory
from gcs.progress import FlightProgress, StartupStatus
from gcs.telemetry_log import TelemetryCollector
from gcs.tlog import LINK_TRUTH
from protocols import px4_modes
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavMessage
from protocols.signing import SIGNATURE_BYTES

SETPOINT_RATE_HZ = 50.0
GRID_MS = int(round(1000.0 / SETPOINT_RATE_HZ))  # 20: the setpoints' stamp grid
MAX_BURST = 400  # setpoints encoded and sent per pass (20 datagrams): the rest at the next poll
HOLD_STAMP_MS = 200  # hold stamps after the first of a run lie on this grid (a multiple of
# GRID_MS: every one of them is on the trajectory's grid too, so a trajectory or tail stamp
# replaces it): a tail kept a lead of up to MAX_LEAD_S ahead costs the autopilot 10x fewer
# setpoints to parse than on the 20 ms grid
UPFRONT_MAX_SETPOINTS = 12_000  # the autopilot queues 20000 (autopilot.offboard.MAX_QUEUED),
# hold stamps included: a trajectory up to this size is sent ahead whole
MAX_LEAD_S = 300.0  # sim s of setpoints kept ahead at most (15000: within the queue)
MAX_SPEED = 2000.0  # sim s per wall s: no pair runs faster; a faster reading is not believed
FENCE_TRIES = 8  # sends of the fence's datagram before t0 at most (20 % loss each way: a try
# fails with probability 0.36, eight in a row once in ~3500 flights)
FENCE_WALL_S = 0.5  # a fence try lasts at most this much wall time while the clock stands
HOLD_AHEAD_S = 0.5  # the first clock hold lies this far past the clock first seen (sim s) ...
HOLD_GRID_MS = 100  # ... on this grid (every supported frame period divides it)
ARM_STEP_S = 0.5  # not ready to arm at a hold: the next hold this much sim time later
T0_AFTER_ARM_S = 1.0  # a held flight's t0: this much sim time after the hold it armed at
HOLD_ANSWER_S = 10.0  # wall: no truth link, or no SIM_CLOCK_HOLD back within this long (a
# simulator that does not hold its clock): the flight is set up on a running clock, said so
HOLD_POINT_ASK_S = 0.5  # wall: the hold point's messages asked for again after this long ...
HOLD_POINT_TRIES = 40  # ... this many times (a lost request or reply costs one period)
STALL_ASK_S = 2.0  # wall: a stalled flight asks the simulator for its state this long ...
STALL_ASK_TRIES = 4  # ... and the autopilot for a message this many times (0.5 s each)
Check = Callable[[], None]


DEMO_START_TIMEOUT_S = 1800.0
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
    # (and at least twice the flow lead granted: the simulator is at most that far ahead of
    # our view)
    flow_lead_s: float = 0.0  # lockstep flow control (GcsClient.flow_lead_s); 0: off
    heartbeat_timeout_s: float = 10.0
    startup_note_s: float | None = None  # say what a loading autopilot waits for after this long
    load_limit_s: float = LOAD_LIMIT_S  # longest wait for an autopilot that says it is loading
    arm_timeout_s: float = 20.0  # wall, without the clock hold
    hold_clock: bool = False  # lockstep: hold the simulator's clock while setting up (module doc)
    ready_within_s: float = 120.0  # with the hold: sim s from the first hold within which the
    # vehicle must be ready to arm (its estimator: a GPS fix, the EKF's position)
    land_timeout_s: float = 90.0  # wall
    stall_timeout_s: float = 10.0  # wall seconds without the autopilot's clock advancing
    progress: bool = False
    check: Check | None = None  # raises when something we depend on died (demo: processes)
    on_ready: Callable[[], None] | None = None  # called once, as arming begins (the processes
    # have loaded their kernels: the demo then moves them to their CPUs, cpu_layout)
    live: Any = None  # a gcs.rerun_log.RerunRecorder fed while flying
    record: Callable[[TelemetryCollector, float], None] | None = None  # called with the
    # collector and t0 (inf before it is set) after each telemetry batch: the .rrd written
    # while flying (gcs.lab.outputs.RrdWhileFlying)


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
    times_rejected: int = 0  # telemetry with an implausible clock, dropped (GcsClient)
    truth_foreign: int = 0  # truth-port datagrams from another address than the simulator's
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
    """Arm once the heartbeat says the vehicle can (STANDBY, not BOOT: SYS_STATUS's pre-arm
    bit); a temporary refusal is retried until ``arm_timeout_s``."""
    deadline = time.monotonic() + opts.arm_timeout_s
    st = client.state
    _wait(client, lambda: st.system_status != mav.MAV_STATE_BOOT, opts.arm_timeout_s,
          opts.check, "the vehicle to be ready to arm (its HEARTBEAT says MAV_STATE_BOOT)")
    last = ""
    while True:
        refused = _try_arm(client, opts)
        if refused is None:
            return
        last = refused
        if time.monotonic() > deadline:
            raise FlightError(f"vehicle not ready to arm after {opts.arm_timeout_s:g} s ({last})")
        client.wait_until(lambda: False, 0.2)


class SpeedMeter:
    """Sim seconds per wall second of the autopilot's clock: the highest rate seen over windows
    of ``window_s`` wall (a lead sized on the peak never starves when the pair speeds up).

    Measured between the wall times at which the client saw new clock values, from the first
    value seen on (before it the clock is unknown, not zero), and capped at ``MAX_SPEED``."""

    def __init__(self, st: VehicleState, window_s: float = 0.2, floor: float = 1.0) -> None:
        self.st = st
        self.window_s = window_s
        self.peak = floor
        self.current = floor
        self._t: float | None = None
        self._w = 0.0

    def update(self) -> float:
        t, w = self.st.vehicle_time_s, self.st.vehicle_time_wall_s
        if self._t is None:
            if w > 0.0:  # the first clock value seen: the meter starts here
                self._t, self._w = t, w
            return self.peak
        if w - self._w >= self.window_s:
            self.current = min(max(t - self._t, 0.0) / (w - self._w), MAX_SPEED)
            self.peak = max(self.peak, self.current)
            self._t, self._w = t, w
        return self.peak


class _AfterAck:
    """The autopilot's clock on the first timestamped message that follows the ACK of
    ``command`` (``GcsClient.ack_clock_s``): an upper bound of its clock when it handled the
    command (and everything we sent before it: one socket, in order). With
    MAV_CMD_REQUEST_MESSAGE the requested message comes right after the ACK, so the bound is
    exact."""

    def __init__(self, client: GcsClient, command: int) -> None:
        self.client = client
        self.command = command
        client.ack_clock_s.pop(command, None)

    @property
    def t_s(self) -> float | None:
        return self.client.ack_clock_s.get(self.command)


def _try_arm(client: GcsClient, opts: FlyOptions) -> str | None:
    """One arming try: None when armed, the refusal's text when the vehicle is not ready yet
    (MAV_RESULT_TEMPORARILY_REJECTED); any other refusal is a FlightError."""
    if opts.check is not None:
        opts.check()
    try:
        client.arm(True)
        return None
    except CommandRefusedError as exc:
        if exc.result != mav.MAV_RESULT_TEMPORARILY_REJECTED:
            raise FlightError(f"arming: {exc}") from exc
        return str(exc)


def _grid_ceil_ms(t_s: float, grid_ms: int) -> int:
    return int(math.ceil(t_s * 1000.0 / grid_ms - 1e-9)) * grid_ms


class SetpointStream:
    """The setpoints of one flight, stamped on the 20 ms grid: hold points before t0, the
    trajectory from t0, its end point after it (hold points on the ``HOLD_STAMP_MS`` grid after
    the first of a run); each ``pump`` encodes at most ``MAX_BURST``.
    How far to send is decided on the integer stamps (ms), not on float sums of times."""

    def __init__(self, client: GcsClient, spec: FlightSpec, col: TelemetryCollector,
                 lead_s: Callable[[], float]) -> None:
        self.client = client
        self.st = client.state
        self.col = col
        self.lead_s = lead_s
        self.trajectory = get_trajectory(spec.trajectory)
        self.trajectory(0.0)  # compiles / loads its numba kernel now (~2 s), not near t0
        self.n_sp = int(round(spec.duration_s * SETPOINT_RATE_HZ))
        # the whole trajectory goes out as fast as the bursts allow when the autopilot's queue
        # holds it: the flight then cannot depend on how long this process is descheduled
        self.whole = self.n_sp + 1 <= UPFRONT_MAX_SETPOINTS
        self.k = 0  # next trajectory setpoint
        self.t0_ms = 0
        self.hold_p: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.hold_yaw = 0.0
        self.hold_next_ms = 0
        self.tail_next_ms = 0
        self.newest_ms = 0  # the newest stamp sent
        self.last = self.trajectory(self.n_sp / SETPOINT_RATE_HZ)

    def _upto_ms(self) -> float:
        return (self.st.vehicle_time_s + self.lead_s()) * 1000.0

    def start_hold(self, p_ned: tuple[float, float, float], yaw: float) -> None:
        """A "now" setpoint at ``p_ned``, then hold stamps ahead of the clock (``pump_hold``)."""
        self.hold_p, self.hold_yaw = p_ned, yaw
        self.hold_next_ms = _grid_ceil_ms(self.st.vehicle_time_s, GRID_MS)
        self.client.send_position_target(0, p_ned, (0.0, 0.0, 0.0), yaw, 0.0, hold=True)
        self.pump_hold()

    def pump_hold(self) -> None:
        self.hold_next_ms = self._hold_frames(self.hold_next_ms, self._upto_ms(),
                                              self.hold_p, self.hold_yaw)

    def _hold_frames(self, next_ms: int, upto_ms: float, p_ned: Any, yaw: float) -> int:
        """Send hold stamps from ``next_ms`` up to ``upto_ms`` (at most ``MAX_BURST``): the
        first at ``next_ms``, the next ones on the ``HOLD_STAMP_MS`` grid; returns the next
        stamp. A hold's velocity is zero, so its first-order hold is the same point between
        sparse stamps as between stamps 20 ms apart."""
        frames: list[bytes] = []
        last_ms = next_ms
        while next_ms <= upto_ms and len(frames) < MAX_BURST:
            frames.append(self.client.position_target_frame(next_ms, p_ned, (0.0, 0.0, 0.0),
                                                            yaw, 0.0, hold=True))
            last_ms = next_ms
            next_ms = (next_ms // HOLD_STAMP_MS + 1) * HOLD_STAMP_MS
        if frames:
            self.client.send_frames(frames)
            self._covered(last_ms)
        return next_ms

    def start_trajectory(self, t0_ms: int) -> None:
        self.t0_ms = t0_ms
        self.tail_next_ms = t0_ms + (self.n_sp + 1) * GRID_MS
        self.stream(max(self._upto_ms(), float(t0_ms)))

    def stream(self, upto_ms: float) -> None:
        """Trajectory setpoints stamped ``t0 + k * 20 ms <= upto_ms``, at most MAX_BURST."""
        frames: list[bytes] = []
        while (self.k <= self.n_sp and self.t0_ms + self.k * GRID_MS <= upto_ms
               and len(frames) < MAX_BURST):
            sp = self.trajectory(self.k / SETPOINT_RATE_HZ)
            stamp_ms = self.t0_ms + self.k * GRID_MS
            frames.append(self.client.position_target_frame(stamp_ms, sp.p_ned, sp.v_ned,
                                                            sp.yaw, sp.yaw_rate))
            self.col.setpoints.append((stamp_ms * 1e-3, float(sp.p_ned[0]),
                                       float(sp.p_ned[1]), float(sp.p_ned[2])))
            self.k += 1
        if frames:
            self.client.send_frames(frames)
            self._covered(self.t0_ms + (self.k - 1) * GRID_MS)

    def _covered(self, stamp_ms: int) -> None:
        """A setpoint stamped ``stamp_ms`` is sent: with flow control the simulator is not let
        past the newest stamp sent (``GcsClient.flow_cover_s``)."""
        self.newest_ms = max(self.newest_ms, stamp_ms)
        self.client.flow_cover_s = self.newest_ms * 1e-3

    def first_frames(self, n: int) -> list[bytes]:
        """The frames of the first ``n`` trajectory setpoints (stamps ``t0, t0 + 20 ms, ...``),
        encoded again: the same stamps and values as ``stream`` sent, so a copy that arrives
        twice replaces its queued twin with itself."""
        out = []
        for k in range(min(n, self.n_sp + 1)):
            sp = self.trajectory(k / SETPOINT_RATE_HZ)
            out.append(self.client.position_target_frame(self.t0_ms + k * GRID_MS, sp.p_ned,
                                                         sp.v_ned, sp.yaw, sp.yaw_rate))
        return out

    def pump_flight(self) -> None:
        self.stream(math.inf if self.whole else self._upto_ms())
        if self.k > self.n_sp:
            # After the trajectory: hold at its end point, stamped ahead of the clock, until
            # the land command is through, so the stream never goes stale (COM_OF_LOSS_T)
            # while a loaded ground station catches up; this also replaces any hold stamps
            # sent past the end before t0.
            upto_ms = max(float(self.hold_next_ms), self._upto_ms())
            self.tail_next_ms = self._hold_frames(self.tail_next_ms, upto_ms,
                                                  self.last.p_ned, self.last.yaw)
            self.hold_next_ms = 0


class _Flight:
    """One flight through ``client``: the state its listener, pumps and phases share."""

    def __init__(self, client: GcsClient, spec: FlightSpec, opts: FlyOptions) -> None:
        self.client, self.spec, self.opts = client, spec, opts
        self.st = client.state
        self.col = TelemetryCollector()
        self.warnings: list[str] = []
        self.progress = FlightProgress(opts.progress, spec.duration_s, state=self.st)
        self.meter = SpeedMeter(self.st)
        self.setpoints = SetpointStream(client, spec, self.col, self.lead_s)
        self.t0_s = math.inf
        self.wall_t0: float | None = None  # wall time the vehicle's clock reached t0
        self.crash_reason = ""
        self.timing: dict[str, float] = {}
        self.t_hold: float | None = None  # where the held clock stands (sim s); None: not held

    def lead_s(self) -> float:
        """Sim seconds of setpoints kept ahead of the autopilot's clock (see module doc, 5),
        and at least twice the flow lead granted (``GcsClient.flow_lead_now_s``: the simulator
        may run that far past a run taken in, which may lie that far past this view), so the
        cover it may not pass (``GcsClient.flow_cover_s``) seldom holds it back."""
        return min(max(self.opts.lead_s, self.opts.lead_wall_s * self.meter.update(),
                       2.0 * self.client.flow_lead_now_s()), MAX_LEAD_S)

    def on_batch(self, streams: dict[str, Any]) -> None:
        """The recorded streams' rows of one run of datagrams (``GcsClient.batch_listeners``)."""
        col = self.col
        n_control = len(col.control)
        col.add_batch(streams)
        self._clock_seen()
        if self.opts.record is not None:
            self.opts.record(col, self.t0_s)
        if "control" in streams and col.control:
            self.progress.ref = col.control.last()[1:4]
            if self.opts.live is not None:
                self._live(col.control.rows_from(n_control))

    def _clock_seen(self) -> None:
        if self.wall_t0 is None and self.st.vehicle_time_s >= self.t0_s:
            # here, not in the flight loop: at 50x a short flight can pass while this
            # process waits for the fence's ACK
            self.wall_t0 = self.st.vehicle_time_wall_s

    def on_message(self, msg: MavMessage, link: int) -> None:
        col = self.col
        n_control = len(col.control)
        col.add(msg, link, self.st.truth_time_s if link == LINK_TRUTH
                else self.st.autopilot_time_s)
        self._clock_seen()
        if self.opts.record is not None:
            self.opts.record(col, self.t0_s)
        mid = msg.get_msgId()
        if link == LINK_TRUTH:
            if mid == mav.MAVLINK_MSG_ID_STATUSTEXT and col.events:
                text = col.events[-1][1]
                if "crash" in text.lower() and not self.crash_reason:
                    self.crash_reason = text
            return
        if mid == mav.MAVLINK_MSG_ID_EULERFL_CONTROL and col.control:
            self.progress.ref = col.control.last()[1:4]
            if self.opts.live is not None:
                self._live(col.control.rows_from(n_control))

    def _live(self, rows: Any) -> None:
        """Control rows (``TelemetryCollector.control`` layout) from t0 on to the live viewer,
        with the newest true position."""
        rows = rows[rows[:, 0] >= self.t0_s]
        if len(rows) == 0:
            return
        block: dict[str, Any] = {"t": rows[:, 0] - self.t0_s, "ref_p_ned": rows[:, 1:4],
                                 "ypr_desired": rows[:, 4:7], "s": rows[:, 7:10],
                                 "u": rows[:, 10:14], "p_obs_ned": rows[:, 14:17]}
        p = self.col.latest_truth_p()
        if p is not None:
            block["p_true_ned"] = np.tile(p, (len(rows), 1))
        self.opts.live.append_block(block)

    # ---------------------------------------------------------------- phases (module doc)

    def wait_ready(self) -> None:
        """1. The autopilot's HEARTBEAT, light streams, stamped setpoints, a running clock."""
        client, opts, st = self.client, self.opts, self.st
        # what a loading autopilot is waiting for (gcs.progress)
        status = StartupStatus(opts.progress, opts.startup_note_s, state=st)
        try:
            client.wait_heartbeat(opts.heartbeat_timeout_s, opts.load_limit_s,
                                  on_text=status.say, check=opts.check)
        except GcsError as exc:
            raise FlightError(str(exc)) from exc
        finally:
            status.close()
        if opts.hold_clock:
            self._first_hold()
        _configure_streams(client, opts, self.warnings, flying=False, spec=self.spec)
        try:  # the trajectory's setpoints are stamped: they must wait for their time
            client.enable_stamped_setpoints()
        except GcsError as exc:
            raise FlightError(f"the autopilot does not take timestamped setpoints: {exc}") from exc
        if self.t_hold is None:
            t_seen = st.vehicle_time_s
            _wait(client, lambda: st.vehicle_time_s > t_seen, opts.heartbeat_timeout_s,
                  opts.check, "the autopilot's clock to run (is the simulator running?)")
        # the simulator answers with its crash, if any, before the ACK of the request: a
        # vehicle that crashed before this flight is known before arming
        if client.truth_sock is not None and not client.request_simulator_state(
                opts.heartbeat_timeout_s, opts.check):
            raise FlightError(f"the simulator did not answer on the truth link within "
                              f"{opts.heartbeat_timeout_s:g} s (is it running?)")

    def _first_hold(self) -> None:
        """The first clock hold, ``HOLD_AHEAD_S`` past the clock seen; without a truth link or
        an answer to the hold within ``HOLD_ANSWER_S`` (no simulator that holds its clock) a
        warning, the hold released, and the flight set up on the running clock."""
        client, st = self.client, self.st
        client.wait_until(lambda: client.truth_peer is not None, HOLD_ANSWER_S)
        why = "no truth link from the simulator"
        if client.truth_peer is not None:
            first_ms = _grid_ceil_ms(st.vehicle_time_s + HOLD_AHEAD_S, HOLD_GRID_MS)
            client.hold_clock(first_ms * 1e-3)
            if client.wait_until(lambda: st.clock_held_s is not None, HOLD_ANSWER_S):
                self.hold_at(first_ms * 1e-3)
                return
            why = "the simulator did not hold its clock (SIM_CLOCK_HOLD)"
            client.hold_clock(None)
        _warn(self.warnings, f"{why}: the flight is set up on a running clock and depends "
              "on wall-clock latency")

    def hold_at(self, t_s: float) -> float:
        """Hold the lockstep clock at ``t_s`` (``GcsClient.hold_clock``) and wait until the
        simulator says where it stands and the autopilot's clock is there (a requested
        message's time: it has taken the last frame, so what is sent now is handled before
        the next one). Returns that time; a clock already past ``t_s`` when the hold came
        stands later, with a warning (the flight then depends on wall-clock latency)."""
        client, st, opts = self.client, self.st, self.opts
        client.hold_clock(t_s)
        _wait(client, lambda: st.clock_held_s is not None, opts.heartbeat_timeout_s,
              opts.check, f"the simulator to hold its clock at {t_s:.3f} s (SIM_CLOCK_HOLD: a "
              "lockstep simulator on its truth link?)")
        held = st.clock_held_s
        assert held is not None
        held_ms = round(held * 1e6) // 1000
        deadline = time.monotonic() + opts.heartbeat_timeout_s
        while True:  # (the autopilot may not have taken the simulator's last frame yet)
            after = _AfterAck(client, int(mav.MAV_CMD_REQUEST_MESSAGE))
            client.request_message(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, check=False)
            client.wait_until(lambda a=after: a.t_s is not None, 2.0)  # type: ignore[misc]
            if after.t_s is not None and round(after.t_s * 1e3) >= held_ms:
                break
            if opts.check is not None:
                opts.check()
            if time.monotonic() > deadline:
                raise FlightError(f"the autopilot's clock did not reach the held {held:.3f} s")
        if held > t_s + 1e-6:
            _warn(self.warnings, f"the clock was at {held:.3f} s when the hold at {t_s:.3f} s "
                  "came (start the simulator with --paused): the flight depends on wall-clock "
                  "latency")
        self.t_hold = held
        return held

    def arm_held(self) -> None:
        """Arm at the held clock; a refusal for a passing reason (TEMPORARILY_REJECTED: the
        estimator not ready yet) moves the hold on by ``ARM_STEP_S`` of sim time and asks
        again, up to ``ready_within_s`` after the first hold."""
        assert self.t_hold is not None
        client, opts = self.client, self.opts
        last_s = self.t_hold + opts.ready_within_s
        while True:
            refused = _try_arm(client, opts)
            if refused is None:
                return
            why = refused
            t_next = _grid_ceil_ms(self.t_hold + ARM_STEP_S, HOLD_GRID_MS) * 1e-3
            if t_next > last_s:
                raise FlightError(f"vehicle not ready to arm by {self.t_hold:.1f} s of sim "
                                  f"time ({why})")
            self.hold_at(t_next)

    def arm_and_hold(self) -> None:
        """2-3. Arm; hold where the autopilot's own estimate puts the vehicle (what it resets
        its reference filter to on entering offboard) while offboard is requested."""
        client, st = self.client, self.st
        if self.crash_reason:  # (the simulator's answer to the state request said so)
            raise FlightError(f"the vehicle crashed before this flight: {self.crash_reason}")
        if self.opts.on_ready is not None:
            self.opts.on_ready()
        if self.t_hold is not None:
            self.arm_held()
        else:
            _arm(client, self.opts)
        st.p_ned = None
        st.attitude_ypr = None
        # Each requested message is sent once; with the clock held no stream brings another,
        # so a lost one is asked for again (every HOLD_POINT_ASK_S, HOLD_POINT_TRIES times).
        for _ in range(HOLD_POINT_TRIES):
            if st.p_ned is None:
                client.request_message(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, check=False)
            if st.attitude_ypr is None:
                client.request_message(mav.MAVLINK_MSG_ID_ATTITUDE, check=False)
            if client.wait_until(lambda: st.p_ned is not None and st.attitude_ypr is not None,
                                 HOLD_POINT_ASK_S):
                break
        _wait(client, lambda: st.p_ned is not None and st.attitude_ypr is not None, 0.0,
              self.opts.check, f"LOCAL_POSITION_NED and ATTITUDE (the hold point; "
              f"{HOLD_POINT_TRIES} requests of {HOLD_POINT_ASK_S:g} s)")
        assert st.p_ned is not None and st.attitude_ypr is not None
        self.setpoints.start_hold(st.p_ned, st.attitude_ypr[0])
        client.pump = self.setpoints.pump_hold
        entry = _AfterAck(client, int(mav.MAV_CMD_DO_SET_MODE))
        try:
            client.set_offboard()
        except CommandRefusedError as exc:
            raise FlightError(f"offboard: {exc}") from exc
        self.timing["offboard_ack_latency_sim_s"] = client.last_command_latency[0]
        self.timing["offboard_ack_latency_wall_s"] = client.last_command_latency[1]
        self.timing["offboard_tries"] = client.last_command_tries
        _configure_streams(client, self.opts, self.warnings, flying=True, spec=self.spec)
        self.timing["offboard_ack_s"] = entry.t_s if entry.t_s is not None else st.vehicle_time_s

    def start_trajectory(self) -> None:
        """4. t0 after the ACK, on the 100 ms grid, past the clock by a margin sized on the
        measured speed (the one-way trip of the first trajectory setpoints). Hold stamps at
        or after t0 are replaced by the trajectory's (same stamp: the newer one replaces the
        queued one; the fence proves they came in time)."""
        speed = self.meter.update()
        if self.t_hold is not None:  # (held: nothing moves until the fence is through)
            margin = T0_AFTER_ARM_S
            t0_ms = _grid_ceil_ms(self.t_hold + margin, HOLD_GRID_MS)
        else:
            margin = max(self.opts.min_margin_s, self.opts.margin_wall_s * speed,
                         2.0 * max(self.opts.flow_lead_s, self.client.flow_lead_now_s()))
            t0_ms = _grid_ceil_ms(self.st.vehicle_time_s + margin, 100)
        self.t0_s = t0_ms * 1e-3  # the same float the collector computes from a stamp
        self.timing.update(margin_s=margin, speed_at_t0=speed,
                           hold_s=self.t0_s - self.timing["offboard_ack_s"])
        self.client.pump = self.setpoints.pump_flight
        self.setpoints.start_trajectory(t0_ms)
        sp = self.setpoints
        if self.t_hold is not None and sp.whole:  # all of it sent while the clock stands
            _wait(self.client, lambda: sp.k > sp.n_sp, self.opts.heartbeat_timeout_s,
                  self.opts.check, "the trajectory's setpoints to be sent")

    def fence(self) -> float:
        """5. Proof that the first trajectory setpoints arrived before t0; returns how late
        they may have been (0: in time).

        The first setpoints that fit and MAV_CMD_REQUEST_MESSAGE go out in one datagram: its
        ACK proves that datagram was handled, setpoints and all, and the requested message
        that follows carries the autopilot's clock then. MAVLink has no ACK for setpoints, so
        on a lossy link the datagram is resent, ``FENCE_TRIES`` times at most, spaced over the
        first half of the margin (sim time, or ``FENCE_WALL_S`` of wall time while the clock
        stands), until an ACK comes: a copy that arrives later is its own twin (same stamps).
        None is sent past the half margin, so no copy can come after its stamps' time and
        start the trajectory anew. Without an ACK by then the command alone goes on through
        ``GcsClient.command``'s retries: the bound it gives is late (a warning)."""
        client, st = self.client, self.st
        cmd = int(mav.MAV_CMD_REQUEST_MESSAGE)
        fence = _AfterAck(client, cmd)
        half_margin_s = 0.5 * self.timing["margin_s"]
        frames = self._fence_frames()
        t_sent, w_sent = st.vehicle_time_s, time.monotonic()
        tries, next_s, next_wall = 0, -math.inf, -math.inf
        while (cmd not in client.ack_clock_s and tries < FENCE_TRIES
               and st.vehicle_time_s < self.t0_s - half_margin_s):
            if st.vehicle_time_s >= next_s or time.monotonic() >= next_wall:
                client.send_frames(frames + [self._fence_command(tries)])
                tries += 1
                next_s = st.vehicle_time_s + half_margin_s / FENCE_TRIES
                next_wall = time.monotonic() + FENCE_WALL_S
            client.poll(0.002)
            if self.opts.check is not None:
                self.opts.check()
        if cmd in client.ack_clock_s:
            self.timing.update(fence_rtt_sim_s=st.vehicle_time_s - t_sent,
                               fence_rtt_wall_s=time.monotonic() - w_sent)
        else:
            client.request_message(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, check=False)
            tries += client.last_command_tries
            self.timing.update(fence_rtt_sim_s=client.last_command_latency[0],
                               fence_rtt_wall_s=client.last_command_latency[1])
        self.timing.update(fence_sent_s=t_sent, fence_tries=tries,
                           fence_setpoints=len(frames))
        client.wait_until(lambda: fence.t_s is not None, 2.0)
        t_fence = fence.t_s if fence.t_s is not None else st.vehicle_time_s
        self.timing.update(t_fence_s=t_fence, fence_before_t0_s=self.t0_s - t_fence)
        late = t_fence - self.t0_s
        if late >= 0:
            _warn(self.warnings, f"the first setpoints may have arrived after t0: the autopilot "
                  f"answered at {t_fence:.3f} s >= t0 = {self.t0_s:.3f} s (speed "
                  f"{self.timing['speed_at_t0']:.0f}x, margin {self.timing['margin_s']:.2f} s "
                  "sim): the flight may differ from the in-process run")
        if self.t_hold is not None:
            self.timing["clock_held_s"] = self.t_hold
            client.hold_clock(None)  # everything is in: the clock runs
        if not st.offboard and st.heartbeat_wall_s is not None:
            client.wait_until(lambda: st.offboard, 1.0)
        return max(late, 0.0)

    def _fence_command(self, confirmation: int) -> bytes:
        """MAV_CMD_REQUEST_MESSAGE LOCAL_POSITION_NED, the fence's command frame."""
        c = self.client
        return c.codec.pack(mav.MAVLink_command_long_message, c.target_system,
                            c.target_component, mav.MAV_CMD_REQUEST_MESSAGE, confirmation,
                            float(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED), 0.0, 0.0, 0.0, 0.0,
                            0.0, 0.0)

    def _fence_frames(self) -> list[bytes]:
        """The first trajectory setpoints that fit in one datagram with the fence's command
        (``GcsClient.send_frames`` packs frames into datagrams of ``MAX_DATAGRAM`` bytes;
        each frame grows by a signature when the link is signed)."""
        extra = SIGNATURE_BYTES if self.client.signing is not None else 0
        room = MAX_DATAGRAM - (len(self._fence_command(0)) + extra)
        frames: list[bytes] = []
        for f in self.setpoints.first_frames(MAX_DATAGRAM // 16):  # (MAVLink 2 trims zeros)
            if frames and len(f) + extra > room:
                break
            frames.append(f)
            room -= len(f) + extra
        return frames

    def fly_to_end(self) -> None:
        """6. Until t0 + duration, paced by the autopilot's clock (the pump streams)."""
        client, st, opts = self.client, self.st, self.opts
        end = self.t0_s + self.spec.duration_s
        last_t, last_t_wall = st.vehicle_time_s, time.monotonic()
        offboard_seen = False
        checks = 0
        while st.vehicle_time_s < end and not self.crash_reason:
            client.poll(0.002)
            now_t = st.vehicle_time_s
            if st.offboard:
                offboard_seen = True
            elif offboard_seen and st.armed and now_t < end:
                _warn(self.warnings, f"left offboard at t={now_t - self.t0_s:.2f} s "
                      f"(mode {st.mode_name}): setpoint stream late?")
                break
            self.progress.show(now_t - self.t0_s,
                               self.meter.current if now_t > self.t0_s else 0.0, self.col)
            if now_t > last_t:
                last_t, last_t_wall = now_t, time.monotonic()
            elif time.monotonic() - last_t_wall > opts.stall_timeout_s:
                raise FlightError(f"the autopilot's clock stopped at {now_t:.3f} s "
                                  f"for {opts.stall_timeout_s:g} s ({self._stall_report()})")
            checks += 1
            if opts.check is not None and checks % 50 == 0:
                opts.check()
        self.progress.done()

    def _stall_report(self) -> str:
        """What each process of a stalled pair says when asked (for the error, not a verdict):
        the simulator's answer to a state request (its clock, "autopilot silent N s: clock
        held at T s" when the autopilot stopped answering its frames), and whether the
        autopilot answers a command (a process that answers neither is stuck, not waiting)."""
        client, st = self.client, self.st
        n_texts = len(st.statustexts)
        if client.truth_sock is None:
            sim = "no truth link"
        elif client.request_simulator_state(STALL_ASK_S):
            said = [text for _, _, text, comp in st.statustexts[n_texts:]
                    if comp != AUTOPILOT_COMPONENT_ID]
            sim = (f"the simulator answers, its truth at {st.truth_time_s:.3f} s"
                   + (": " + "; ".join(said) if said else ""))
        else:
            sim = f"the simulator did not answer a state request within {STALL_ASK_S:g} s"
        try:
            client.request_message(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, timeout_s=0.5,
                                   retries=STALL_ASK_TRIES - 1, check=False)
            ap = "the autopilot answers commands"
        except GcsError:
            ap = f"the autopilot did not answer a command ({STALL_ASK_TRIES} tries of 0.5 s)"
        return f"{sim}; {ap}"

    def outcome(self, late_s: float) -> FlightOutcome:
        wall = (self.st.vehicle_time_wall_s - self.wall_t0) if self.wall_t0 is not None else 0.0
        crashed = bool(self.crash_reason)
        out = FlightOutcome(self.col, self.t0_s, self.spec.duration_s, wall, late_s,
                            crashed=crashed, crash_reason=self.crash_reason,
                            offboard_lost=not self.st.offboard and not crashed,
                            setpoints_sent=self.setpoints.k, warnings=self.warnings)
        self.timing.update(speed_peak=self.meter.peak, lead_s=self.lead_s())
        out.timing = self.timing
        return out

    def crash_after_landing(self, outcome: FlightOutcome) -> None:
        """8. A crash on the way down or at touchdown (a tip-over, a hard landing: also after
        a failsafe took the vehicle out of offboard) into ``outcome``: the simulator's crash
        STATUSTEXT heard while landing, else its answer to a state request ("crashed at T s:
        ..."), which a lost datagram does not hide. A crashed vehicle has not landed."""
        client = self.client
        if not self.crash_reason and client.truth_sock is not None and \
                not client.request_simulator_state(self.opts.heartbeat_timeout_s,
                                                   self.opts.check):
            _warn(outcome.warnings, f"the simulator did not answer on the truth link within "
                  f"{self.opts.heartbeat_timeout_s:g} s after the landing: a crash at "
                  "touchdown would not be known")
        if self.crash_reason:
            outcome.crashed, outcome.crash_reason = True, self.crash_reason
            outcome.offboard_lost = outcome.landed = False


def fly(client: GcsClient, spec: FlightSpec, opts: FlyOptions) -> FlightOutcome:
    """Fly ``spec.trajectory`` for ``spec.duration_s`` through ``client`` (see module doc)."""
    flight = _Flight(client, spec, opts)
    client.listeners.append(flight.on_message)
    client.batch_listeners.append(flight.on_batch)
    client.flow_lead_s = opts.flow_lead_s  # from here on the simulator waits for us
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    try:
        flight.wait_ready()
        flight.arm_and_hold()
        flight.start_trajectory()
        late_s = flight.fence()
        flight.fly_to_end()
        outcome = flight.outcome(late_s)
        # 7. land (without a ground plane there is nothing to land on: command it, do not wait);
        # the end-point hold keeps streaming until the land command is through
        if not outcome.crashed:
            if spec.ground:
                outcome.landed = _land(client, opts, outcome.warnings)
            else:
                with contextlib.suppress(GcsError):
                    client.land()
            flight.crash_after_landing(outcome)
        client.pump = None
        client.flow_cover_s = math.inf  # (no stream to keep fresh any more)
        outcome.messages = client.rx_messages
        outcome.times_rejected = client.times_rejected
        outcome.truth_foreign = client.truth_foreign
        if client.truth_foreign:
            _warn(outcome.warnings, f"{client.truth_foreign} datagrams from other addresses "
                  f"than the simulator's on the truth link ignored")
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        outcome.gcs_cpu_s = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
        return outcome
    finally:
        flight.progress.done()
        client.pump = None
        client.flow_cover_s = math.inf
        client.listeners.remove(flight.on_message)
        client.batch_listeners.remove(flight.on_batch)
        if client.clock_hold_s is not None:
            client.hold_clock(None)
        if client.flow_lead_s > 0.0:
            client.end_flow_control()


def _landing_or_down(st: VehicleState) -> bool:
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

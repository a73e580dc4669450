"""The simulator's per-frame computation, written once and compiled: take the autopilot's
reply, step the plant, sample the sensors, encode the next frame and the truth link's
per-frame messages. Pure: no sockets, clocks or files; the process loop (``simulator.loop``,
through ``simulator.sim_io`` where the platform has the C library's calls) and
``SimulatorCore`` both call ``run_frame``, and Python sees only what it returns as events.

Rules kept here (docs/PROTOCOL.md, "Simulator <-> autopilot"):

- Frame ``k`` has ``time_usec = k * dt_usec``; one integration advances the plant by exactly
  ``dt_s = dt_usec * 1e-6``.
- Lockstep (``OP_REPLY``): every good MAVLink 2 HIL_ACTUATOR_CONTROLS in the datagram is read
  in order; the first one stamped with the current frame's time, once that frame was produced,
  is taken (its ``controls[0..3]`` and ``mode & MAV_MODE_FLAG_SAFETY_ARMED`` held) and the
  plant advances one frame with it; every other one is stale (counted, nothing changed).
  ``OP_APPLY``: the same rule for the reply already in ``ctl``/``reply_t``/``reply_mode``.
- Real time (``OP_HOLD``): every HIL_ACTUATOR_CONTROLS in the datagram is held, the newest
  last; ``OP_STEP`` integrates one frame with what is held.
- Real time: controls held ``lapse_frames`` frames ago or more (``lapse_frames`` > 0) are
  dropped before the step: commands 0 and disarmed (motors off), counted in ``lapses``. In
  lockstep the frame advances only with a reply, so they never age.
- Non-finite rotor commands are taken as 0 (motor off) and counted (``bad_controls``).
- The test stand (``held``): until the first frame integrated with the armed flag held, the
  plant stays put (``R_RELEASED`` on the frame that releases it, which is integrated).
- ``OP_PRODUCE``: the sensors are sampled once per frame; the frame is HIL_STATE_QUATERNION,
  HIL_GPS (``gps`` and the suite's GPS bit fresh: ``time_usec`` the frame's, the suite's GPS
  sample of the truth ``latency`` earlier, its fix type, satellites, eph/epv),
  VISION_POSITION_ESTIMATE (the suite's vision bit fresh: ``usec`` the frame's, its sample's
  position, yaw NaN, the variances of its noise, yaw's NaN), HIL_SENSOR with
  ``fields_updated`` from the suite's fresh bits, in one datagram at ``u8[:frame_len]``.
- ``OP_TRUTH`` (after ``OP_PRODUCE``, not after a step with an event: the event's STATUSTEXT
  goes first on the truth link, then a call with ``OP_TRUTH`` alone): what the truth link has
  due at the frame's time, at
  ``u8[TRUTH_AT:TRUTH_AT + truth_len]``: on the truth grid (cells ``[truth_lo, truth_hi)`` of
  ``truth_period`` us) the frame's HIL_STATE_QUATERNION re-framed with the truth link's
  sequence numbers and ODOMETRY (float32 NED position and velocity); on the 1 s grid
  WIND_MOMENT_ESTIMATE (estimate NaN, truth the plant's constant disturbance moment).

The state is one record (``FRAME``, a numpy structured array of one element) with named
fields; the plant and the sensor suite keep their own buffers (``simulator.plant``,
``simulator.sensors``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from protocols.mavlink import (
    HIL_SENSOR_UPDATED_BARO,
    HIL_SENSOR_UPDATED_IMU,
    HIL_SENSOR_UPDATED_MAG,
    MAV_MODE_FLAG_SAFETY_ARMED,
    hil_gps_kernel,
    hil_sensor_kernel,
    hil_state_quaternion_kernel,
    next_hil_actuator_controls_kernel,
    odometry_truth_encode_kernel,
    reframe_kernel,
    vision_position_estimate_kernel,
    wind_moment_estimate_encode_kernel,
)
from protocols.types import F64Array
from simulator.plant import BAD_COMMAND, MODE_ON_GROUND, OUT_SPECIFIC_FORCE, STATE_SIZE, step_kernel
from simulator.sensors import (
    N_OUT,
    O_GPS_FIX,
    O_GPS_P,
    O_PRESSURE,
    W_OUT,
    W_VIS_P,
    W_VIS_SIGMA,
    Fresh,
    gps_loss_on_arming,
    needs_normals,
    sample_kernel,
)

FRAME = np.dtype([
    ("k", np.int64),  # index of the current frame
    ("dt_usec", np.int64),  # frame period, us
    ("dt_s", np.float64),  # the same, s
    ("sys", np.int64),  # MAVLink system and component id of both links
    ("comp", np.int64),
    ("seq", np.int64),  # next sequence number of the HIL link
    ("truth_seq", np.int64),  # next sequence number of the truth link
    ("gps", np.int64),  # 1: HIL_GPS in the frame when fresh
    ("armed", np.int64),  # armed flag of the held reply
    ("produced", np.int64),  # 1: the current frame is sampled and encoded
    ("held", np.int64),  # 1: on the test stand, not yet released
    ("fresh", np.int64),  # ``Fresh`` bits of the current frame's sample
    ("frame_len", np.int64),  # bytes of the frame at u8[0:]
    ("hsq_len", np.int64),  # of which its HIL_STATE_QUATERNION
    ("truth_len", np.int64),  # bytes of the truth messages at u8[TRUTH_AT:]
    ("truth_period", np.int64),  # HIL_STATE_QUATERNION + ODOMETRY grid of the truth link, us
    ("truth_lo", np.int64),  # the cell of the last pair sent: [lo, hi)
    ("truth_hi", np.int64),
    ("wind_lo", np.int64),  # the cell of the last WIND_MOMENT_ESTIMATE: [lo, hi), 1 s
    ("wind_hi", np.int64),
    ("reply_t", np.int64),  # OP_APPLY: the reply's time_usec and mode
    ("reply_mode", np.int64),
    ("replies", np.int64),  # counters: replies taken, stale replies, non-finite commands
    ("stale", np.int64),
    ("bad_controls", np.int64),
    ("held_k", np.int64),  # the frame at which the held controls came
    ("lapse_frames", np.int64),  # real time: controls this many frames old are dropped (0: never)
    ("lapses", np.int64),  # counter: times they were
    ("cmd", np.float64, (4,)),  # held rotor commands, normalised
    ("ctl", np.float64, (16,)),  # controls of the last reply read
    ("home", np.float64, (4,)),  # lat deg, lon deg, alt m AMSL, m per rad of longitude
    ("disturbance", np.float64, (3,)),  # the plant's constant disturbance moment, FRD, N m
    ("nan3", np.float64, (3,)),  # WIND_MOMENT_ESTIMATE's estimate: unknown
    ("vis_var", np.float64, (4,)),  # scratch: VISION_POSITION_ESTIMATE's variances x, y, z, yaw
])

TX_BYTES = 384  # the frame: HIL_STATE_QUATERNION + HIL_GPS + VISION_POSITION_ESTIMATE +
# HIL_SENSOR <= 76 + 51 + 129 + 77 bytes
TRUTH_AT = TX_BYTES
TRUTH_BYTES = 512  # HIL_STATE_QUATERNION + ODOMETRY + WIND_MOMENT_ESTIMATE <= 76 + 245 + 44
RX_AT = TRUTH_AT + TRUTH_BYTES  # then the receive buffer: a whole UDP datagram fits
RX_BYTES = 65536
U8_BYTES = RX_AT + RX_BYTES

# Operations of one call (bits), and what it returns (bits).
OP_REPLY, OP_HOLD, OP_APPLY, OP_STEP, OP_PRODUCE, OP_TRUTH = 1, 2, 4, 8, 16, 32
R_ADVANCED, R_STALE, R_NO_REPLY, R_PRODUCED, R_TRUTH = 1, 2, 4, 8, 16
R_GROUND_CHANGED, R_RELEASED, R_REFILL, R_WIRE_BAD, R_STEPPED = 32, 64, 128, 256, 512
R_TRUTH_DONE = 1024  # the truth step ran (R_TRUTH: and something was due)
R_EVENTS = R_GROUND_CHANGED | R_RELEASED | R_REFILL | R_WIRE_BAD
"""Results Python must see: a STATUSTEXT to post, random numbers to draw, a frame it cannot
send."""

Record = Any  # one element of a FRAME array, in a kernel: its fields are attributes
_FRESH_MAG = int(Fresh.MAG)
_FRESH_BARO = int(Fresh.BARO)
_FRESH_GPS = int(Fresh.GPS)
_FRESH_VISION = int(Fresh.VISION)


@njit(cache=True)
def _accept(s: Record, t: int, mode: int) -> int:
    """The lockstep rule for one reply (controls in ``s.ctl``): R_ADVANCED when it answers the
    produced current frame (controls and armed flag held), else R_STALE."""
    if s.produced == 0 or t != s.k * s.dt_usec:
        s.stale += 1
        return R_STALE
    _hold(s, mode)
    s.replies += 1
    return R_ADVANCED


@njit(cache=True)
def _hold(s: Record, mode: int) -> None:
    """Real time: the reply in ``s.ctl`` is the newest; hold its controls and armed flag."""
    for j in range(4):
        s.cmd[j] = s.ctl[j]
    s.armed = 1 if mode & MAV_MODE_FLAG_SAFETY_ARMED else 0
    s.held_k = s.k


@njit(cache=True)
def _lapse(s: Record) -> None:
    """Real time: controls ``lapse_frames`` old are dropped (motors off, disarmed): the
    vehicle of a dead autopilot falls instead of flying on its last command."""
    if s.lapse_frames <= 0 or s.k - s.held_k < s.lapse_frames or s.armed == 0:
        return
    for j in range(4):
        s.cmd[j] = 0.0
    s.armed = 0
    s.lapses += 1


@njit(cache=True)
def _take(s: Record, u8: np.ndarray, n_rx: int, lockstep: bool) -> int:
    """The HIL_ACTUATOR_CONTROLS in ``u8[RX_AT:RX_AT + n_rx]``, in order."""
    r = R_NO_REPLY
    i, end = RX_AT, RX_AT + n_rx
    while True:
        i, t, mode, _ = next_hil_actuator_controls_kernel(u8, i, end, s.ctl)
        if i < 0:
            return r
        r &= ~R_NO_REPLY
        if not lockstep:
            _hold(s, mode)
        elif r & R_ADVANCED:
            s.stale += 1  # the frame moved on: a second reply in one datagram is old
            r |= R_STALE
        else:
            r |= _accept(s, t, mode)


@njit(cache=True)
def _step(s: Record, buf: F64Array, prm: F64Array) -> int:
    """Integrate one frame with the held commands (or stay put on the stand)."""
    r = 0
    _lapse(s)
    armed = s.armed != 0
    if s.held != 0 and armed:
        s.held = 0
        r |= R_RELEASED
    if s.held == 0:
        ground0 = buf[MODE_ON_GROUND]
        if step_kernel(buf, s.cmd, s.dt_s, armed, prm) == BAD_COMMAND:
            s.bad_controls += 1
            for i in range(4):
                if not math.isfinite(s.cmd[i]):
                    s.cmd[i] = 0.0
            step_kernel(buf, s.cmd, s.dt_s, armed, prm)
        if buf[MODE_ON_GROUND] != ground0:
            r |= R_GROUND_CHANGED
    s.k += 1
    s.produced = 0
    return r | R_STEPPED


@njit(cache=True)
def _produce(s: Record, u8: np.ndarray, buf: F64Array, sw: F64Array) -> int:
    """Sample the sensors and encode the current frame at ``u8[0:]``."""
    t_usec = s.k * s.dt_usec
    x = buf[:STATE_SIZE]
    f_frd = buf[OUT_SPECIFIC_FORCE:OUT_SPECIFIC_FORCE + 3]
    if s.armed != 0 and s.k > 0:  # (the frame before this one was integrated armed)
        gps_loss_on_arming(sw, (s.k - 1) * s.dt_usec * 1e-6)
    fresh = sample_kernel(t_usec * 1e-6, x[0:3], x[3:6], x[6:10], x[10:13], f_frd, sw)
    r = R_REFILL if needs_normals(sw) else 0
    s.produced = 1
    s.fresh = fresh
    fields = HIL_SENSOR_UPDATED_IMU
    if fresh & _FRESH_MAG:
        fields |= HIL_SENSOR_UPDATED_MAG
    if fresh & _FRESH_BARO:
        fields |= HIL_SENSOR_UPDATED_BARO
    seq = s.seq
    n = hil_state_quaternion_kernel(u8, 0, seq, s.sys, s.comp, t_usec, x, f_frd, s.home)
    if n < 0:
        return r | R_WIRE_BAD
    s.hsq_len = n
    seq += 1
    out = sw[W_OUT:W_OUT + N_OUT]
    if s.gps != 0 and fresh & _FRESH_GPS:
        g = O_GPS_FIX
        m = hil_gps_kernel(u8, n, seq, s.sys, s.comp, t_usec, out[O_GPS_P:O_GPS_P + 3],
                           out[O_GPS_P + 3:O_GPS_P + 6], s.home, int(out[g]), int(out[g + 1]),
                           int(out[g + 2]), int(out[g + 3]))
        if m < 0:
            return r | R_WIRE_BAD
        n += m
        seq += 1
    if fresh & _FRESH_VISION:
        for i in range(3):
            s.vis_var[i] = sw[W_VIS_SIGMA] * sw[W_VIS_SIGMA]
        s.vis_var[3] = math.nan
        m = vision_position_estimate_kernel(u8, n, seq, s.sys, s.comp, t_usec,
                                            sw[W_VIS_P:W_VIS_P + 3], math.nan, s.vis_var)
        if m < 0:
            return r | R_WIRE_BAD
        n += m
        seq += 1
    m = hil_sensor_kernel(u8, n, seq, s.sys, s.comp, t_usec, out, out[O_PRESSURE],
                          out[O_PRESSURE + 1], out[O_PRESSURE + 2], fields)
    if m < 0:
        return r | R_WIRE_BAD
    s.frame_len = n + m
    s.seq = (seq + 1) & 0xFF
    return r | R_PRODUCED


@njit(cache=True)
def _truth(s: Record, u8: np.ndarray, buf: F64Array) -> int:
    """The truth link's messages due at the produced frame's time, at ``u8[TRUTH_AT:]``."""
    t_usec = s.k * s.dt_usec
    n = 0
    o = TRUTH_AT
    if not s.truth_lo <= t_usec < s.truth_hi:
        lo = t_usec // s.truth_period * s.truth_period
        s.truth_lo, s.truth_hi = lo, lo + s.truth_period
        m = reframe_kernel(u8, o, u8, 0, s.truth_seq, s.sys, s.comp)
        if m < 0:
            return R_WIRE_BAD
        n += m
        m = odometry_truth_encode_kernel(u8, o + n, s.truth_seq + 1, s.sys, s.comp, t_usec,
                                         buf)
        if m < 0:
            return R_WIRE_BAD
        n += m
        s.truth_seq = (s.truth_seq + 2) & 0xFF
    if not s.wind_lo <= t_usec < s.wind_hi:
        s.wind_lo = t_usec // 1_000_000 * 1_000_000
        s.wind_hi = s.wind_lo + 1_000_000
        m = wind_moment_estimate_encode_kernel(u8, o + n, s.truth_seq, s.sys, s.comp, t_usec,
                                               s.nan3, s.disturbance)
        if m < 0:
            return R_WIRE_BAD
        n += m
        s.truth_seq = (s.truth_seq + 1) & 0xFF
    s.truth_len = n
    return R_TRUTH_DONE | (R_TRUTH if n else 0)


@njit(cache=True)
def run_frame(fs: np.ndarray, op: int, n_rx: int, u8: np.ndarray, buf: F64Array,
              prm: F64Array, sw: F64Array) -> int:
    """The operations ``op`` (``OP_*`` bits, in the order reply, step, produce, truth) on the
    record ``fs[0]`` (``FRAME``), the byte buffer ``u8`` (``U8_BYTES``: frame, truth, received
    datagram of ``n_rx`` bytes at ``RX_AT``), the plant's ``buf``/``prm`` and the sensor suite's
    workspace ``sw``. A reply that advanced the frame implies the step. Returns ``R_*`` bits;
    after ``R_WIRE_BAD`` (a value the wire cannot carry) nothing later in ``op`` ran."""
    s = fs[0]
    r = 0
    if op & OP_APPLY:  # the reply already in s.ctl, s.reply_t, s.reply_mode
        if op & OP_HOLD:
            _hold(s, s.reply_mode)
        else:
            r |= _accept(s, s.reply_t, s.reply_mode)
    elif op & (OP_REPLY | OP_HOLD):
        r |= _take(s, u8, n_rx, (op & OP_REPLY) != 0)
    if r & R_ADVANCED:
        op |= OP_STEP
    elif op & OP_REPLY or op & (OP_APPLY | OP_HOLD) == OP_APPLY:
        return r  # nothing advanced: the current frame stays as it is
    if op & OP_STEP:
        r |= _step(s, buf, prm)
    if op & OP_PRODUCE and s.produced == 0:
        r |= _produce(s, u8, buf, sw)
        if r & R_WIRE_BAD:
            return r
    if op & OP_TRUTH and s.produced != 0 and not r & (R_GROUND_CHANGED | R_RELEASED):
        r |= _truth(s, u8, buf)  # (after an event its STATUSTEXT goes first: Python's call)
    return r

"""Offboard setpoints: a timestamped queue of SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET.

Rules (docs/PROTOCOL.md, "Offboard"), pure: time is an argument, integer microseconds of the
autopilot's clock (the simulator's time_usec), so a stamp ``time_boot_ms`` compares exactly with
the frame time (floats ``ms * 1e-3`` and ``us * 1e-6`` can differ by an ulp and activate a
setpoint one frame late).

- A setpoint stamped ``time_boot_ms`` in the future of ``t_now`` is queued and becomes active at
  its stamp; ``time_boot_ms = 0`` or in the past means now (stamped with ``t_now``).
- The active setpoint is the newest (by stamp) whose stamp is not in the future. It is evaluated
  at ``t`` as ``p + v (t - t_sp)``, ``yaw + yaw_rate (t - t_sp)`` (first-order hold); ``v`` and
  ``yaw_rate`` are also passed on as the reference filter's feedforward.
- type_mask: position, velocity, yaw and yaw rate bits are honoured per component; an ignored
  position component (or yaw) continues from the previous active setpoint evaluated at the new
  stamp (so a velocity-only stream integrates), an ignored velocity (or yaw rate) is zero.
  Acceleration bits are ignored (the reference filter makes its own); FORCE_SET is refused.
- Refused without changing anything (counted in ``rejected`` and, by reason, ``refusals``; the
  latest reason in ``last_refusal``): frames other than MAV_FRAME_LOCAL_NED, a used field that
  is NaN or infinite, a used field beyond the envelope (``SetpointEnvelope``: the EFL_SP_MAX_*
  parameters), a full queue (``max_queued``). A position setpoint is checked component by
  component as it is sent: its used position against the horizontal distance from the local
  origin (home) and the height above / depth below it, its used velocity's norm against the
  speed, a used acceleration against the acceleration limit (accelerations are not flown, but
  a value no vehicle can fly is still refused), yaw against ``YAW_LIMIT_RAD`` and yaw rate
  against the yaw-rate limit.
- Freshness (COM_OF_LOSS_T) counts from the newest received setpoint's time: its receive time
  for "now" setpoints, its stamp for queued ones.
- SET_ATTITUDE_TARGET: quaternion -> desired ``ypr``, thrust 0..1 -> ``thrust_frac``; the
  caller turns the fraction into newtons (4 x max rotor thrust of its model). Refused: a
  quaternion whose norm is not within 0.5..1.5 or whose tilt (angle between body down and
  world down) exceeds the envelope's tilt limit, thrust outside 0..1.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from autopilot.control.base import Setpoint
from protocols.kinematics import wrap_pi, ypr_from_quat_wxyz
from protocols.types import F64Array

MAV_FRAME_LOCAL_NED = 1
IGNORE_X, IGNORE_Y, IGNORE_Z = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
FORCE_SET = 512
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048
ATT_IGNORE_THRUST = 64
ATT_IGNORE_ATTITUDE = 128
MAX_QUEUED = 20_000
"""A whole 60 s trajectory at 250 Hz (15 000 setpoints) fits: a ground station may send it all
ahead of a simulator running many times faster than real time."""


@dataclass(slots=True)
class OffboardSetpoint:
    """One accepted setpoint: active from ``t_s`` (s). Position mode unless ``attitude_ypr``."""

    t_us: int
    p_ned: F64Array = field(default_factory=lambda: np.zeros(3))
    v_ned: F64Array = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    yaw_rate: float = 0.0
    mask: int = 0  # POSITION_TARGET_TYPEMASK as received (ignored components resolved on use)
    attitude_ypr: F64Array | None = None
    thrust_frac: float = 0.0


@njit(cache=True)
def _foh_into(p_out: F64Array, v_out: F64Array, p: F64Array, v: F64Array, yaw: float,
              yaw_rate: float, dt: float) -> float:
    """First-order hold: ``p_out = p + v dt``, ``v_out = v``; returns ``wrap_pi(yaw +
    yaw_rate dt)``. One call instead of a few numpy temporaries per tick."""
    for k in range(3):
        p_out[k] = p[k] + v[k] * dt
        v_out[k] = v[k]
    return wrap_pi(yaw + yaw_rate * dt)


_NO_STAMP_US = 2**62

# A queued setpoint is one row of ``SetpointQueue.rows`` (float64; stamps apart, int64):
_R_P, _R_V, _R_YAW, _R_YAW_RATE, _R_ATT, _R_THRUST, _R_KIND, _R_MASK = 0, 3, 6, 7, 8, 11, 12, 13
_R_N = 14
KIND_NONE, KIND_POSITION, KIND_ATTITUDE = 0, 1, 2

QUEUE_DTYPE = np.dtype([
    ("head", np.int64), ("tail", np.int64),  # the queued rows are rows[head:tail], by stamp
    ("has_last", np.int64), ("last_time_us", np.int64),  # freshness reference (has_last: set)
    ("act_kind", np.int64), ("act_t_us", np.int64), ("act_mask", np.int64),  # the active one
    ("act_p", np.float64, (3,)), ("act_v", np.float64, (3,)), ("act_yaw", np.float64),
    ("act_yaw_rate", np.float64), ("act_att", np.float64, (3,)), ("act_thrust", np.float64),
    ("base_p", np.float64, (3,)), ("base_yaw", np.float64),  # what ignored components
    # continue from while no position setpoint is active
], align=True)
"""The queue's state record (one element): the active setpoint (position or attitude, NED m,
m/s, rad, rad/s; thrust as a fraction) and the bounds of the queued rows."""


@njit(cache=True)
def activate_row(qs: Any, t_us: int, row: F64Array) -> None:
    """Make ``row`` (stamped ``t_us``) the active setpoint: a position component (or yaw) it
    ignores continues from the previous active position setpoint evaluated at ``t_us`` (from
    the base without one)."""
    q = qs[0]
    kind = int(row[_R_KIND])
    mask = int(row[_R_MASK])
    cont = kind == KIND_POSITION and (mask & (IGNORE_X | IGNORE_Y | IGNORE_Z | IGNORE_YAW)) != 0
    if cont:
        if q.act_kind == KIND_POSITION:
            dt = (t_us - q.act_t_us) * 1e-6
            for k in range(3):
                if mask & (IGNORE_X << k):
                    row[_R_P + k] = q.act_p[k] + q.act_v[k] * dt
            if mask & IGNORE_YAW:
                row[_R_YAW] = q.act_yaw + q.act_yaw_rate * dt
        else:
            for k in range(3):
                if mask & (IGNORE_X << k):
                    row[_R_P + k] = q.base_p[k]
            if mask & IGNORE_YAW:
                row[_R_YAW] = q.base_yaw
        mask &= ~(IGNORE_X | IGNORE_Y | IGNORE_Z | IGNORE_YAW)
    q.act_kind = kind
    q.act_t_us = t_us
    q.act_mask = mask
    for k in range(3):
        q.act_p[k] = row[_R_P + k]
        q.act_v[k] = row[_R_V + k]
        q.act_att[k] = row[_R_ATT + k]
    q.act_yaw = row[_R_YAW]
    q.act_yaw_rate = row[_R_YAW_RATE]
    q.act_thrust = row[_R_THRUST]


@njit(cache=True)
def queue_insert(qs: Any, stamps: Any, rows: F64Array, t_sp: int, row: F64Array, queued: bool,
                 max_queued: int) -> bool:
    """``row`` stamped ``t_sp``: queued in stamp order (``queued``; a row of the same stamp
    replaced), else made the active setpoint at once; the freshness reference moved to
    ``t_sp`` when it is newer. False, with nothing changed, when the queue holds
    ``max_queued`` rows already."""
    q = qs[0]
    if queued:
        h, tl = q.head, q.tail
        i = h + np.searchsorted(stamps[h:tl], t_sp)
        if i < tl and stamps[i] == t_sp:
            rows[i, :] = row  # same stamp: the newer one replaces it
        else:
            if tl - h >= max_queued:
                return False
            if tl == stamps.size:  # move the queued rows to the front (h > 0 here)
                for k in range(tl - h):
                    stamps[k] = stamps[h + k]
                    rows[k, :] = rows[h + k]
                i -= h
                tl -= h
                h = 0
                q.head = 0
            for k in range(tl, i, -1):
                stamps[k] = stamps[k - 1]
                rows[k, :] = rows[k - 1]
            stamps[i] = t_sp
            rows[i, :] = row
            q.tail = tl + 1
    else:
        activate_row(qs, t_sp, row)
    if q.has_last == 0 or t_sp > q.last_time_us:
        q.has_last = 1
        q.last_time_us = t_sp
    return True


@njit(cache=True)
def queue_fresh(qs: Any, t_us: int, timeout_us: int) -> bool:
    """A setpoint was received (or is stamped) within ``timeout_us`` of ``t_us``."""
    q = qs[0]
    return q.has_last != 0 and t_us - q.last_time_us <= timeout_us


@njit(cache=True)
def queue_advance(qs: Any, stamps: Any, rows: F64Array, t_us: int) -> int:
    """Activate, in stamp order, every queued setpoint stamped at or before ``t_us``; how
    many."""
    q = qs[0]
    n = 0
    while q.head < q.tail and stamps[q.head] <= t_us:
        activate_row(qs, stamps[q.head], rows[q.head])
        q.head += 1
        n += 1
    return n


@njit(cache=True)
def queue_evaluate(qs: Any, stamps: Any, rows: F64Array, t_us: int, p_out: F64Array,
                   v_out: F64Array) -> tuple[bool, float, float]:
    """``SetpointQueue.evaluate``: (a position setpoint is active, yaw, yaw rate), its
    position and velocity at ``t_us`` in ``p_out`` / ``v_out`` (first-order hold)."""
    queue_advance(qs, stamps, rows, t_us)
    q = qs[0]
    if q.act_kind != KIND_POSITION:
        return False, 0.0, 0.0
    yaw = _foh_into(p_out, v_out, q.act_p, q.act_v, q.act_yaw, q.act_yaw_rate,
                    (t_us - q.act_t_us) * 1e-6)
    return True, yaw, q.act_yaw_rate


def _bad(*xs: float) -> bool:
    return not all(math.isfinite(x) for x in xs)


YAW_LIMIT_RAD = 8.0 * math.pi
"""A yaw beyond four turns either way is refused: it is an angle, and far beyond that a float
no longer resolves it."""


@dataclass(frozen=True)
class SetpointEnvelope:
    """What an offboard setpoint may ask for (SI; the EFL_SP_MAX_* parameters, ``from_params``).
    Positions are about the local NED origin (home)."""

    max_horizontal_m: float = 1000.0
    max_up_m: float = 1000.0
    max_down_m: float = 10.0
    max_speed_m_s: float = 20.0
    max_accel_m_s2: float = 50.0
    max_yaw_rate_rad_s: float = 10.0
    max_tilt_rad: float = 1.2

    @classmethod
    def from_params(cls, get: Callable[[str], float]) -> SetpointEnvelope:
        """From a parameter getter (``ParamStore.get``)."""
        return cls(float(get("EFL_SP_MAX_HOR")), float(get("EFL_SP_MAX_UP")),
                   float(get("EFL_SP_MAX_DOWN")), float(get("EFL_SP_MAX_VEL")),
                   float(get("EFL_SP_MAX_ACC")), float(get("EFL_SP_MAX_YAWR")),
                   float(get("EFL_SP_MAX_TILT")))


@functools.lru_cache(maxsize=64)
def _used_components(type_mask: int) -> tuple[tuple[int, ...], tuple[int, ...],
                                              tuple[int, ...]]:
    """The position, velocity and acceleration components a type_mask uses (a stream sends
    one mask or a few: worked out once each)."""
    return (tuple(k for k in range(3) if not type_mask & (IGNORE_X << k)),
            tuple(k for k in range(3) if not type_mask & (IGNORE_VX << k)),
            tuple(k for k in range(3) if not type_mask & (IGNORE_AX << k)))


def local_ned_refusal(env: SetpointEnvelope, frame: int, type_mask: int, time_boot_ms: int,
                      p: tuple[float, float, float], v: tuple[float, float, float],
                      a: tuple[float, float, float], yaw: float, yaw_rate: float
                      ) -> tuple[str, str]:
    """Why a SET_POSITION_TARGET_LOCAL_NED is refused: (kind, reason), ("", "") when it is
    accepted. ``kind`` names the rule (for counting), ``reason`` says it with the value."""
    if frame != MAV_FRAME_LOCAL_NED:
        return "frame", f"frame {frame}, only LOCAL_NED (1)"
    if type_mask & FORCE_SET:
        return "force", "FORCE_SET is not supported"
    if time_boot_ms < 0:
        return "stamp", f"time_boot_ms {time_boot_ms} < 0"
    used_p, used_v, used_a = _used_components(type_mask)
    isfinite = math.isfinite
    if (not all(isfinite(p[k]) for k in used_p) or not all(isfinite(v[k]) for k in used_v)
            or not all(isfinite(a[k]) for k in used_a)
            or (not type_mask & IGNORE_YAW and not isfinite(yaw))
            or (not type_mask & IGNORE_YAW_RATE and not isfinite(yaw_rate))):
        return "not finite", "a used field is NaN or infinite"
    if 0 in used_p or 1 in used_p:
        x = p[0] if 0 in used_p else 0.0
        y = p[1] if 1 in used_p else 0.0
        d = math.hypot(x, y)
        if d > env.max_horizontal_m:
            return "EFL_SP_MAX_HOR", f"{d:.3g} m from home > EFL_SP_MAX_HOR"
    if 2 in used_p:
        if -p[2] > env.max_up_m:
            return "EFL_SP_MAX_UP", f"{-p[2]:.3g} m up > EFL_SP_MAX_UP"
        if p[2] > env.max_down_m:
            return "EFL_SP_MAX_DOWN", f"{p[2]:.3g} m down > EFL_SP_MAX_DOWN"
    speed = math.sqrt(sum(v[k] * v[k] for k in used_v))
    if speed > env.max_speed_m_s:
        return "EFL_SP_MAX_VEL", f"speed {speed:.3g} m/s > EFL_SP_MAX_VEL"
    accel = math.sqrt(sum(a[k] * a[k] for k in used_a))
    if accel > env.max_accel_m_s2:
        return "EFL_SP_MAX_ACC", f"accel {accel:.3g} m/s2 > EFL_SP_MAX_ACC"
    if not type_mask & IGNORE_YAW and abs(yaw) > YAW_LIMIT_RAD:
        return "yaw", f"yaw {yaw:.3g} rad beyond 4 turns"
    if not type_mask & IGNORE_YAW_RATE and abs(yaw_rate) > env.max_yaw_rate_rad_s:
        return "EFL_SP_MAX_YAWR", f"yaw rate {yaw_rate:.3g} > EFL_SP_MAX_YAWR"
    return "", ""


def attitude_refusal(env: SetpointEnvelope, type_mask: int, time_boot_ms: int,
                     q_wxyz: tuple[float, float, float, float], thrust: float
                     ) -> tuple[str, str]:
    """Why a SET_ATTITUDE_TARGET is refused: (kind, reason), ("", "") when it is accepted."""
    if type_mask & (ATT_IGNORE_ATTITUDE | ATT_IGNORE_THRUST):
        return "mask", "attitude and thrust are both required"
    if time_boot_ms < 0:
        return "stamp", f"time_boot_ms {time_boot_ms} < 0"
    if _bad(*q_wxyz, thrust):
        return "not finite", "a used field is NaN or infinite"
    if not 0.0 <= thrust <= 1.0:
        return "thrust", f"thrust {thrust:.3g} outside 0..1"
    w, x, y, z = q_wxyz
    n2 = w * w + x * x + y * y + z * z
    if not 0.25 < n2 < 2.25:
        return "quaternion", f"quaternion norm {math.sqrt(n2):.3g} not ~1"
    # body z in world z: R[2][2] = (w^2 - x^2 - y^2 + z^2) / |q|^2 = cos(tilt)
    cos_tilt = (w * w - x * x - y * y + z * z) / n2
    tilt = math.acos(max(-1.0, min(1.0, cos_tilt)))
    if tilt > env.max_tilt_rad:
        return "EFL_SP_MAX_TILT", f"tilt {tilt:.3g} rad > EFL_SP_MAX_TILT"
    return "", ""


class SetpointQueue:
    """Accepts, queues and evaluates offboard setpoints (see the module docstring). Its state
    is the record ``state`` (``QUEUE_DTYPE``) and the queued rows (``stamps``, ``rows``),
    which the autopilot's frame (``autopilot.frame``) advances in its own kernel."""

    def __init__(self, max_queued: int = MAX_QUEUED,
                 envelope: SetpointEnvelope | None = None) -> None:
        self.max_queued = max_queued
        self.envelope = envelope if envelope is not None else SetpointEnvelope()
        self.refusals: dict[str, int] = {}  # refused setpoints by rule
        self.last_refusal = ""
        cap = max(1, max_queued)
        self.state = np.zeros(1, QUEUE_DTYPE)
        self.stamps = np.zeros(cap, np.int64)
        self.rows = np.zeros((cap, _R_N))
        self._q = self.state[0]
        self.rejected = 0
        self.accepted = 0

    # --- input ------------------------------------------------------------------------------
    def set_base(self, p_ned: F64Array, yaw: float) -> None:
        """Where ignored components continue from while no setpoint is active (the position at
        entry into offboard)."""
        self._q["base_p"][:] = p_ned
        self._q["base_yaw"] = float(yaw)

    @property
    def base(self) -> tuple[F64Array, float]:
        """``set_base``'s position (a live view) and yaw."""
        return self._q["base_p"], float(self._q["base_yaw"])

    def _stamp(self, t_now_us: int, time_boot_ms: int) -> tuple[int, bool]:
        t_sp = time_boot_ms * 1000
        if time_boot_ms <= 0 or t_sp <= t_now_us:
            return t_now_us, False
        return t_sp, True

    def _insert(self, t_sp: int, row: F64Array, queued: bool) -> bool:
        if not queue_insert(self.state, self.stamps, self.rows, t_sp, row, queued,
                            self.max_queued):
            return self._refuse("queue full", f"queue full ({self.max_queued})")
        self.accepted += 1
        return True

    def _refuse(self, kind: str, reason: str) -> bool:
        self.rejected += 1
        self.refusals[kind] = self.refusals.get(kind, 0) + 1
        self.last_refusal = reason
        return False

    def submit_local_ned(self, t_now_us: int, time_boot_ms: int, frame: int, type_mask: int,
                         p: tuple[float, float, float], v: tuple[float, float, float],
                         yaw: float, yaw_rate: float,
                         a: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED (``a``: its acceleration, checked, not flown). True
        if accepted; refused ones change nothing but the refusal counts."""
        kind, reason = local_ned_refusal(self.envelope, frame, type_mask, time_boot_ms, p, v,
                                         a, yaw, yaw_rate)
        if kind:
            return self._refuse(kind, reason)
        t_sp, queued = self._stamp(t_now_us, time_boot_ms)
        row = np.zeros(_R_N)
        for k in range(3):
            row[_R_P + k] = 0.0 if type_mask & (IGNORE_X << k) else p[k]
            row[_R_V + k] = 0.0 if type_mask & (IGNORE_VX << k) else v[k]
        row[_R_YAW] = 0.0 if type_mask & IGNORE_YAW else float(yaw)
        row[_R_YAW_RATE] = 0.0 if type_mask & IGNORE_YAW_RATE else float(yaw_rate)
        row[_R_KIND] = KIND_POSITION
        row[_R_MASK] = type_mask
        return self._insert(t_sp, row, queued)

    def submit_attitude(self, t_now_us: int, time_boot_ms: int, type_mask: int,
                        q_wxyz: tuple[float, float, float, float], thrust: float) -> bool:
        """A SET_ATTITUDE_TARGET (attitude and thrust required; body rates are not used)."""
        kind, reason = attitude_refusal(self.envelope, type_mask, time_boot_ms, q_wxyz, thrust)
        if kind:
            return self._refuse(kind, reason)
        q = np.array(q_wxyz, dtype=np.float64)
        n = float(np.linalg.norm(q))
        t_sp, queued = self._stamp(t_now_us, time_boot_ms)
        row = np.zeros(_R_N)
        row[_R_ATT:_R_ATT + 3] = ypr_from_quat_wxyz(q / n)
        row[_R_THRUST] = float(thrust)
        row[_R_KIND] = KIND_ATTITUDE
        row[_R_MASK] = type_mask
        return self._insert(t_sp, row, queued)

    # --- evaluation -------------------------------------------------------------------------
    @property
    def active(self) -> OffboardSetpoint | None:
        """A copy of the active setpoint (None before the first)."""
        q = self._q
        kind = int(q["act_kind"])
        if kind == KIND_NONE:
            return None
        sp = OffboardSetpoint(int(q["act_t_us"]), q["act_p"].copy(), q["act_v"].copy(),
                              float(q["act_yaw"]), float(q["act_yaw_rate"]), int(q["act_mask"]))
        if kind == KIND_ATTITUDE:
            sp.attitude_ypr = q["act_att"].copy()
            sp.thrust_frac = float(q["act_thrust"])
        return sp

    def advance(self, t_us: int) -> OffboardSetpoint | None:
        """Activate every queued setpoint whose stamp is at or before ``t_us``; the active one."""
        queue_advance(self.state, self.stamps, self.rows, t_us)
        return self.active

    def evaluate(self, t_us: int, out: Setpoint) -> bool:
        """Fill ``out`` with the active position setpoint at ``t_us`` (first-order hold).
        False (``out`` untouched) when there is none or it is an attitude setpoint."""
        p = np.empty(3)
        v = np.empty(3)
        ok, yaw, yaw_rate = queue_evaluate(self.state, self.stamps, self.rows, t_us, p, v)
        if not ok:
            return False
        out.p_ned[:] = p
        out.v_ned[:] = v
        out.yaw = yaw
        out.yaw_rate = yaw_rate
        out.attitude_ypr = None
        return True

    def next_stamp_us(self) -> int:
        """The stamp of the next queued setpoint (us); a huge number when none is queued."""
        q = self._q
        return int(self.stamps[q["head"]]) if q["tail"] > q["head"] else _NO_STAMP_US

    @property
    def last_time_us(self) -> int | None:
        """The freshness reference (us): the newest received setpoint's time (None: none)."""
        q = self._q
        return int(q["last_time_us"]) if q["has_last"] else None

    def fresh(self, t_us: int, timeout_us: int) -> bool:
        """A setpoint was received (or is stamped) within ``timeout_us`` of ``t_us``."""
        return bool(queue_fresh(self.state, t_us, timeout_us))

    @property
    def queued(self) -> int:
        return int(self._q["tail"] - self._q["head"])

    def clear(self) -> None:
        """Forget everything but the base (a restarted clock makes old stamps meaningless)."""
        q = self._q
        base_p, base_yaw = q["base_p"].copy(), float(q["base_yaw"])
        self.state[:] = np.zeros(1, QUEUE_DTYPE)
        q["base_p"][:] = base_p
        q["base_yaw"] = base_yaw

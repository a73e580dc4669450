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

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass, field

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
YAW_LIMIT_RAD = 8.0 * math.pi
"""A yaw beyond four turns either way is refused: it is an angle, and far beyond that a float
no longer resolves it."""


def _bad(*xs: float) -> bool:
    return not all(math.isfinite(x) for x in xs)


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
    used_p = [k for k in range(3) if not type_mask & (IGNORE_X << k)]
    used_v = [k for k in range(3) if not type_mask & (IGNORE_VX << k)]
    used_a = [k for k in range(3) if not type_mask & (IGNORE_AX << k)]
    scalars = [p[k] for k in used_p] + [v[k] for k in used_v] + [a[k] for k in used_a]
    if not type_mask & IGNORE_YAW:
        scalars.append(yaw)
    if not type_mask & IGNORE_YAW_RATE:
        scalars.append(yaw_rate)
    if _bad(*scalars):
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
    """Accepts, queues and evaluates offboard setpoints (see the module docstring)."""

    def __init__(self, max_queued: int = MAX_QUEUED,
                 envelope: SetpointEnvelope | None = None) -> None:
        self.max_queued = max_queued
        self.envelope = envelope if envelope is not None else SetpointEnvelope()
        self.refusals: dict[str, int] = {}  # refused setpoints by rule
        self.last_refusal = ""
        self._queue: list[OffboardSetpoint] = []  # sorted by t_s, all in the future when added
        self._stamps: list[float] = []
        self.active: OffboardSetpoint | None = None
        self.last_time_us: int | None = None  # freshness reference
        self.rejected = 0
        self.accepted = 0
        self._base_p = np.zeros(3)  # what an ignored component continues from, before any
        self._base_yaw = 0.0

    # --- input ------------------------------------------------------------------------------
    def set_base(self, p_ned: F64Array, yaw: float) -> None:
        """Where ignored components continue from while no setpoint is active (the position at
        entry into offboard)."""
        self._base_p[:] = p_ned
        self._base_yaw = float(yaw)

    def _stamp(self, t_now_us: int, time_boot_ms: int) -> tuple[int, bool]:
        t_sp = time_boot_ms * 1000
        if time_boot_ms <= 0 or t_sp <= t_now_us:
            return t_now_us, False
        return t_sp, True

    def _insert(self, sp: OffboardSetpoint, queued: bool) -> bool:
        if queued:
            i = bisect.bisect_left(self._stamps, sp.t_us)
            if i < len(self._stamps) and self._stamps[i] == sp.t_us:
                self._queue[i] = sp  # same stamp: the newer one replaces it
            else:
                if len(self._queue) >= self.max_queued:
                    return self._refuse("queue full", f"queue full ({self.max_queued})")
                self._queue.insert(i, sp)
                self._stamps.insert(i, sp.t_us)
        else:
            self._activate(sp)
        if self.last_time_us is None or sp.t_us > self.last_time_us:
            self.last_time_us = sp.t_us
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
        sp = OffboardSetpoint(t_sp, mask=type_mask)
        for k in range(3):
            sp.p_ned[k] = 0.0 if type_mask & (IGNORE_X << k) else p[k]
            sp.v_ned[k] = 0.0 if type_mask & (IGNORE_VX << k) else v[k]
        sp.yaw = 0.0 if type_mask & IGNORE_YAW else float(yaw)
        sp.yaw_rate = 0.0 if type_mask & IGNORE_YAW_RATE else float(yaw_rate)
        return self._insert(sp, queued)

    def submit_attitude(self, t_now_us: int, time_boot_ms: int, type_mask: int,
                        q_wxyz: tuple[float, float, float, float], thrust: float) -> bool:
        """A SET_ATTITUDE_TARGET (attitude and thrust required; body rates are not used)."""
        kind, reason = attitude_refusal(self.envelope, type_mask, time_boot_ms, q_wxyz, thrust)
        if kind:
            return self._refuse(kind, reason)
        q = np.array(q_wxyz, dtype=np.float64)
        n = float(np.linalg.norm(q))
        t_sp, queued = self._stamp(t_now_us, time_boot_ms)
        sp = OffboardSetpoint(t_sp, mask=type_mask, attitude_ypr=ypr_from_quat_wxyz(q / n),
                              thrust_frac=float(thrust))
        return self._insert(sp, queued)

    # --- evaluation -------------------------------------------------------------------------
    def _continue(self, t_us: int) -> tuple[F64Array, float]:
        """Position and yaw the current active setpoint gives at ``t_us`` (base without one)."""
        a = self.active
        if a is None or a.attitude_ypr is not None:
            return self._base_p.copy(), self._base_yaw
        dt = (t_us - a.t_us) * 1e-6
        return a.p_ned + a.v_ned * dt, a.yaw + a.yaw_rate * dt

    def _activate(self, sp: OffboardSetpoint) -> None:
        if sp.attitude_ypr is None and sp.mask & (IGNORE_X | IGNORE_Y | IGNORE_Z | IGNORE_YAW):
            p_prev, yaw_prev = self._continue(sp.t_us)
            for k in range(3):
                if sp.mask & (IGNORE_X << k):
                    sp.p_ned[k] = p_prev[k]
            if sp.mask & IGNORE_YAW:
                sp.yaw = yaw_prev
            sp.mask &= ~(IGNORE_X | IGNORE_Y | IGNORE_Z | IGNORE_YAW)
        self.active = sp

    def advance(self, t_us: int) -> OffboardSetpoint | None:
        """Activate every queued setpoint whose stamp is at or before ``t_us``; the active one."""
        q = self._queue
        if q and q[0].t_us <= t_us:
            n = bisect.bisect_right(self._stamps, t_us)
            for sp in q[:n]:
                self._activate(sp)
            del q[:n]
            del self._stamps[:n]
        return self.active

    def evaluate(self, t_us: int, out: Setpoint) -> bool:
        """Fill ``out`` with the active position setpoint at ``t_us`` (first-order hold).
        False (``out`` untouched) when there is none or it is an attitude setpoint."""
        a = self.advance(t_us)
        if a is None or a.attitude_ypr is not None:
            return False
        dt = (t_us - a.t_us) * 1e-6
        out.yaw = _foh_into(out.p_ned, out.v_ned, a.p_ned, a.v_ned, a.yaw, a.yaw_rate, dt)
        out.yaw_rate = a.yaw_rate
        out.attitude_ypr = None
        return True

    def peek(self) -> tuple[OffboardSetpoint | None, int]:
        """The next queued setpoint when activating it is a plain assignment (a position
        setpoint with no component to continue from the previous one; None otherwise), and
        the stamp of the one after it (a huge number when there is none)."""
        q = self._queue
        if not q:
            return None, _NO_STAMP_US
        sp = q[0]
        plain = sp.attitude_ypr is None and not sp.mask & (IGNORE_X | IGNORE_Y | IGNORE_Z
                                                           | IGNORE_YAW)
        return (sp if plain else None), (q[1].t_us if len(q) > 1 else _NO_STAMP_US)

    def fill_upcoming(self, vals: F64Array, ints: np.ndarray, k: int) -> None:
        """The queued setpoints after the next one (``peek``'s), up to ``k``, for a kernel that
        activates several in a row (``autopilot.sim_io.fly_burst``): ``vals[i]`` = p (3), v (3),
        yaw, yaw rate; ``ints`` = [count, the stamp after the last one given (a huge number
        when none), stamps (k), 1 where the activation is plain (k)]."""
        q = self._queue
        n = min(k, max(0, len(q) - 1))
        ints[0] = n
        ints[1] = q[n + 1].t_us if len(q) > n + 1 else _NO_STAMP_US
        for i in range(n):
            sp = q[i + 1]
            row = vals[i]
            row[0:3] = sp.p_ned
            row[3:6] = sp.v_ned
            row[6] = sp.yaw
            row[7] = sp.yaw_rate
            ints[2 + i] = sp.t_us
            ints[2 + k + i] = int(sp.attitude_ypr is None and not sp.mask & (
                IGNORE_X | IGNORE_Y | IGNORE_Z | IGNORE_YAW))

    def next_stamp_us(self) -> int:
        """The stamp of the next queued setpoint (us); a huge number when none is queued."""
        return self._queue[0].t_us if self._queue else _NO_STAMP_US

    def fresh(self, t_us: int, timeout_us: int) -> bool:
        """A setpoint was received (or is stamped) within ``timeout_us`` of ``t_us``."""
        return self.last_time_us is not None and t_us - self.last_time_us <= timeout_us

    @property
    def queued(self) -> int:
        return len(self._queue)

    def clear(self) -> None:
        """Forget everything (a restarted clock makes old stamps meaningless)."""
        self._queue.clear()
        self._stamps.clear()
        self.active = None
        self.last_time_us = None

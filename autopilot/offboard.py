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
- Refused without changing anything: frames other than MAV_FRAME_LOCAL_NED, a used field that
  is NaN or infinite, a full queue (``max_queued``).
- Freshness (COM_OF_LOSS_T) counts from the newest received setpoint's time: its receive time
  for "now" setpoints, its stamp for queued ones.
- SET_ATTITUDE_TARGET: quaternion -> desired ``ypr``, thrust 0..1 -> ``thrust_frac``; the
  caller turns the fraction into newtons (4 x max rotor thrust of its model).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from autopilot.control.base import Setpoint
from protocols.kinematics import wrap_pi, ypr_from_quat_wxyz
from protocols.types import F64Array

MAV_FRAME_LOCAL_NED = 1
IGNORE_X, IGNORE_Y, IGNORE_Z = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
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


def _bad(*xs: float) -> bool:
    return not all(math.isfinite(x) for x in xs)


class SetpointQueue:
    """Accepts, queues and evaluates offboard setpoints (see the module docstring)."""

    def __init__(self, max_queued: int = MAX_QUEUED) -> None:
        self.max_queued = max_queued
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
                    self.rejected += 1
                    return False
                self._queue.insert(i, sp)
                self._stamps.insert(i, sp.t_us)
        else:
            self._activate(sp)
        if self.last_time_us is None or sp.t_us > self.last_time_us:
            self.last_time_us = sp.t_us
        self.accepted += 1
        return True

    def submit_local_ned(self, t_now_us: int, time_boot_ms: int, frame: int, type_mask: int,
                         p: tuple[float, float, float], v: tuple[float, float, float],
                         yaw: float, yaw_rate: float) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED. True if accepted; refused ones change nothing."""
        if frame != MAV_FRAME_LOCAL_NED or type_mask & FORCE_SET or time_boot_ms < 0:
            self.rejected += 1
            return False
        used: list[float] = []
        for k, bit in enumerate((IGNORE_X, IGNORE_Y, IGNORE_Z)):
            if not type_mask & bit:
                used.append(p[k])
        for k, bit in enumerate((IGNORE_VX, IGNORE_VY, IGNORE_VZ)):
            if not type_mask & bit:
                used.append(v[k])
        if not type_mask & IGNORE_YAW:
            used.append(yaw)
        if not type_mask & IGNORE_YAW_RATE:
            used.append(yaw_rate)
        if _bad(*used):
            self.rejected += 1
            return False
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
        if type_mask & (ATT_IGNORE_ATTITUDE | ATT_IGNORE_THRUST) or time_boot_ms < 0:
            self.rejected += 1
            return False
        if _bad(*q_wxyz, thrust) or not 0.0 <= thrust <= 1.0:
            self.rejected += 1
            return False
        q = np.array(q_wxyz, dtype=np.float64)
        n = float(np.linalg.norm(q))
        if not 0.5 < n < 1.5:
            self.rejected += 1
            return False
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

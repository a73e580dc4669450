"""The autopilot frame's state record (``autopilot.frame.FRAME_DTYPE``) and its named views.

``FrameRecord`` owns the record of one core: the kernels of ``autopilot.frame`` read and write
it; Python reads the frame's values through the properties here (the time, the estimate's
z and vz, the truth and the sensor frame as message objects viewing the record, the outputs)
and copies a parsed message in (``on_truth``, ``put_sensor``).
"""

from __future__ import annotations

import math
from typing import Any

from autopilot import frame as fr
from autopilot.ekf import Ekf
from autopilot.estimator import StateEstimator
from protocols.mavlink import (
    LOCKSTEP_GPS,
    LOCKSTEP_VISION,
    VISION_COV_INDEX,
    HilGps,
    HilSensor,
    HilStateQuaternion,
)
from protocols.types import F64Array

RESTART_BACKSTEP_US = 1_000_000
"""A frame this much older than the last one means the simulator restarted its clock."""


class FrameRecord:
    """One core's frame record and its Python views."""

    q_wxyz: F64Array
    ypr: F64Array
    ypr_rate: F64Array
    omega_frd: F64Array

    def __init__(self, period_us: int, onboard: bool, ekf: bool = False) -> None:
        self.fs = fs = fr.new_frame_state(period_us)
        """The record (one element; ``autopilot.frame.FRAME_DTYPE``)."""
        r = self._r = fs[0]
        r["onboard"] = onboard or ekf
        r["ekf"] = ekf
        self._rx_f = rx_f = r["rx_f"]
        self.rotor_cmd: F64Array = r["rotor_cmd"]
        """Rotor commands of the current frame (0..1; a live view)."""
        self.u: F64Array = r["u"]
        """Achieved u of the last tick (u1..u3 N, u4 N m; a live view)."""
        self.nav_p_ned: F64Array = r["nav_p_ned"]
        """Navigation estimate of the position (m, NED; a live view): the truth with
        ``--estimator truth``, the EKF's with ``--estimator ekf``; valid when ``nav_valid``."""
        self.nav_v_ned: F64Array = r["nav_v_ned"]
        """Navigation estimate of the velocity (m/s, NED; a live view)."""
        self._truth = HilStateQuaternion(-1, rx_f[0:4], rx_f[4:7], rx_f[7:10], rx_f[10:13],
                                         rx_f[13:16])
        self._sensor = HilSensor(-1, rx_f[16:19], rx_f[19:22], rx_f[22:25], 0.0, 0.0, 0.0, 0)

    def reset_clock(self) -> None:
        """No frame consumed, no truth, no control tick yet (a restarted simulator)."""
        r = self._r
        r["t_us"] = -1
        r["next_ctrl_us"] = 0
        r["last_ctrl_us"] = -1
        r["t_truth_us"] = -1
        r["poll_state"] = -1
        r["landed_timing"] = 0

    @property
    def t_us(self) -> int:
        """Time of the last consumed frame (us; -1 before the first)."""
        return int(self._r["t_us"])

    @property
    def t_s(self) -> float:
        t = int(self._r["t_us"])
        return t * 1e-6 if t >= 0 else 0.0

    def classify(self, time_usec: int) -> int:
        """0 new frame, 1 duplicate of the last consumed, 2 older (ignore), 3 clock restarted."""
        last = self.t_us
        if time_usec > last:
            return 0
        if time_usec == last:
            return 1
        if self.sensor_lost or time_usec + RESTART_BACKSTEP_US < last:
            return 3
        return 2


    def estimate_views(self, est: StateEstimator | Ekf | None, live: bool) -> None:
        """Point ``q_wxyz``, ``ypr``, ``ypr_rate``, ``omega_frd`` at the estimate: the
        estimator ``est``'s live views (``live``), its last values held in the record (before it is
        initialised, after a restart), or the truth."""
        r = self._r
        if est is None:
            rx_f = self._rx_f
            self.q_wxyz, self.omega_frd = rx_f[0:4], rx_f[4:7]
            self.ypr, self.ypr_rate = r["truth_ypr"], r["truth_ypr_rate"]
        elif live:
            self.q_wxyz, self.ypr, self.ypr_rate, self.omega_frd = est.views()
            r["est_live"] = 1
        else:
            if r["est_live"]:
                r["held_q"][:] = self.q_wxyz
                r["held_ypr"][:] = self.ypr
                r["held_ypr_rate"][:] = self.ypr_rate
                r["held_omega"][:] = self.omega_frd
            r["est_live"] = 0
            self.q_wxyz, self.ypr = r["held_q"], r["held_ypr"]
            self.ypr_rate, self.omega_frd = r["held_ypr_rate"], r["held_omega"]

    def on_truth(self, msg: HilStateQuaternion) -> None:
        """Copy a parsed HIL_STATE_QUATERNION into the record."""
        rx_f = self._rx_f
        rx_f[0:4] = msg.q_wxyz
        rx_f[4:7] = msg.omega_frd_rad_s
        rx_f[7:10] = msg.p_ned_m
        rx_f[10:13] = msg.v_ned_m_s
        rx_f[13:16] = msg.accel_frd_m_s2
        r = self._r
        r["t_truth_us"] = msg.time_usec
        r["ias"] = msg.ind_airspeed_m_s
        r["tas"] = msg.true_airspeed_m_s

    def put_sensor(self, msg: HilSensor) -> None:
        """Copy a parsed HIL_SENSOR into the record (``frame_estimate`` then takes it)."""
        rx_f = self._rx_f
        rx_f[16:19] = msg.accel_frd_m_s2
        rx_f[19:22] = msg.gyro_frd_rad_s
        rx_f[22:25] = msg.mag_frd_gauss
        r = self._r
        r["has_sensor"] = 1
        r["fu"] = msg.fields_updated
        r["sid"] = msg.sensor_id
        r["abs_p"] = msg.abs_pressure_pa
        r["diff_p"] = msg.diff_pressure_pa
        r["palt"] = msg.pressure_alt_m
        r["temp"] = msg.temperature_degc

    def put_gps(self, msg: HilGps) -> None:
        """Copy a parsed HIL_GPS into the record (the next ``frame_estimate`` takes it)."""
        g = LOCKSTEP_GPS
        rx_f = self._rx_f
        rx_f[g:g + 3] = msg.p_ned_m
        rx_f[g + 3:g + 6] = msg.v_ned_m_s
        rx_f[g + 6] = msg.hdop
        rx_f[g + 7] = msg.vdop
        rx_f[g + 8] = float(msg.time_usec)
        rx_f[g + 9] = float(msg.fix_type)
        rx_f[g + 11] = float(msg.satellites_visible)
        self._r["gps_new"] = 1
        self._r["gps_seen"] = 1

    def gps_fix(self) -> HilGps | None:
        """The last HIL_GPS received (SI, position about the origin; a copy), None before
        the first."""
        if not self._r["gps_seen"]:
            return None
        g = LOCKSTEP_GPS
        rx_f = self._rx_f
        return HilGps(int(rx_f[g + 8]), rx_f[g:g + 3].copy(), rx_f[g + 3:g + 6].copy(),
                      int(rx_f[g + 9]), int(rx_f[g + 11]), float(rx_f[g + 6]),
                      float(rx_f[g + 7]), None)

    def put_vision(self, msg: Any) -> None:
        """Copy a parsed VISION_POSITION_ESTIMATE (pymavlink's object) into the record, as
        ``protocols.mavlink.lockstep_frame_kernel`` lays it out (the next ``frame_estimate``
        hands it to the EKF, which validates it)."""
        v = LOCKSTEP_VISION
        rx_f = self._rx_f
        rx_f[v:v + 3] = (msg.x, msg.y, msg.z)
        rx_f[v + 3] = msg.yaw
        rx_f[v + 4] = float(msg.usec)
        cov = list(msg.covariance)
        unknown = len(cov) < 21 or math.isnan(cov[0])
        for k, i in enumerate(VISION_COV_INDEX):
            rx_f[v + 5 + k] = math.nan if unknown else cov[i]
        self._r["vis_new"] = 1

    @property
    def truth(self) -> HilStateQuaternion | None:
        """The last truth (views of the record), None before the first (or after a restart)."""
        t = int(self._r["t_truth_us"])
        if t < 0:
            return None
        tr = self._truth
        tr.time_usec = t
        tr.ind_airspeed_m_s = float(self._r["ias"])
        tr.true_airspeed_m_s = float(self._r["tas"])
        return tr

    @property
    def sensor(self) -> HilSensor | None:
        """The last HIL_SENSOR (views of the record), None before the first."""
        r = self._r
        if not r["has_sensor"]:
            return None
        s = self._sensor
        s.time_usec = int(r["t_us"])
        s.abs_pressure_pa = float(r["abs_p"])
        s.pressure_alt_m = float(r["palt"])
        s.temperature_degc = float(r["temp"])
        s.fields_updated = int(r["fu"])
        s.diff_pressure_pa = float(r["diff_p"])
        s.sensor_id = int(r["sid"])
        return s

    @property
    def z(self) -> float:
        return float(self._r["z"])

    @property
    def vz(self) -> float:
        return float(self._r["vz"])

    @property
    def home_z(self) -> float:
        """The home altitude (NED z, m): where the vehicle armed."""
        return float(self._r["home_z"])

    @home_z.setter
    def home_z(self, value: float) -> None:
        self._r["home_z"] = value

    @property
    def nav_valid(self) -> int:
        """1 when the navigation estimate (``nav_p_ned``, ``nav_v_ned``) is usable (truth fresh;
        the EKF GPS-aided and healthy), else 0."""
        return int(self._r["nav_valid"])

    @property
    def xy_source(self) -> int:
        """Where the last control tick's x/y came from (``autopilot.core.XY_SRC_*``)."""
        return int(self._r["xy_src"])

    @property
    def saturated(self) -> bool:
        return bool(self._r["saturated"])

    @property
    def saturated_episode(self) -> bool:
        return bool(self._r["sat_episode"])

    @property
    def sensor_lost(self) -> bool:
        return bool(self._r["sensor_lost"])

    @property
    def ctrl_ticks(self) -> int:
        return int(self._r["ctrl_ticks"])

    @property
    def ground_idle(self) -> bool:
        """Offboard entered on the ground: idling until a setpoint asks to climb."""
        return bool(self._r["ground_idle"])

    @ground_idle.setter
    def ground_idle(self, value: bool) -> None:
        self._r["ground_idle"] = bool(value)

    @property
    def time_boot_ms(self) -> int:
        return max(0, self.t_us) // 1000

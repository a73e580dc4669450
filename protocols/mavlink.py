"""MAVLink 2 codec shared by the simulator, the autopilot and the ground station. No IO.

Bytes in, messages out (``MavCodec.parse``); values in, bytes out (``MavCodec.encode`` and the
SI-in encoders). Sockets live in the processes. Rules this module keeps:

- Messages are those of the project dialect ``protocols.dialect.eulerfl`` (common +
  WIND_MOMENT_ESTIMATE); objects are pymavlink's generated message classes, so ground-station
  code written for pymavlink reads them unchanged (``get_type()``, ``get_srcSystem()``, fields).
- Outgoing frames are MAVLink 2, unsigned, with trailing zero bytes of the payload truncated
  (at least one byte kept), exactly as pymavlink packs them. One sequence counter per codec.
- Incoming: MAVLink 2 (signed or not; signatures are not checked) and MAVLink 1 frames. Bytes
  that are not part of a frame with a good CRC are dropped and counted in ``stats``; ``parse``
  never raises on its input and the next good frame after garbage is always found.
  By default every ``parse`` call is one datagram (UDP): an incomplete frame at its end is
  dropped. With ``stream=True`` (TCP, serial) the tail is kept for the next call.
- The lockstep hot path (HIL_SENSOR, HIL_STATE_QUATERNION, HIL_ACTUATOR_CONTROLS, and HIL_GPS)
  is packed and unpacked with precompiled ``struct.Struct`` and fastcrc, not pymavlink's
  generic path; tests check it byte for byte against pymavlink's own encoder and decoder.
- SI in, SI out: the encoders take SI values with frame and unit in the argument names and
  convert with ``protocols.units`` only; ``decode_*`` return SI dataclasses whose fields carry
  the same names. Integer wire fields saturate at their type's range.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# pymavlink uses fastcrc too whenever it is importable (its generated x25crc checks for it).
from fastcrc.crc16 import mcrf4xx as _mcrf4xx
from llvmlite import ir as llir
from numba import njit
from numba.core import types as nbtypes
from numba.extending import intrinsic, register_jitable

from protocols import units
from protocols.dialect import eulerfl as dialect
from protocols.mavframe import STX_V2 as _STX_V2
from protocols.mavframe import frame_v2
from protocols.types import F64Array
from protocols.units import DEFAULT_HOME, Home

MavMessage = Any
"""A pymavlink message object of the generated dialect (``dialect.MAVLink_message``)."""

# --- constants from common.xml (re-exported so callers need not import the dialect) -----------

MAV_MODE_FLAG_SAFETY_ARMED: int = dialect.MAV_MODE_FLAG_SAFETY_ARMED  # 128
HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP: int = dialect.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP  # 1

HIL_SENSOR_UPDATED_XACC: int = dialect.HIL_SENSOR_UPDATED_XACC
HIL_SENSOR_UPDATED_YACC: int = dialect.HIL_SENSOR_UPDATED_YACC
HIL_SENSOR_UPDATED_ZACC: int = dialect.HIL_SENSOR_UPDATED_ZACC
HIL_SENSOR_UPDATED_XGYRO: int = dialect.HIL_SENSOR_UPDATED_XGYRO
HIL_SENSOR_UPDATED_YGYRO: int = dialect.HIL_SENSOR_UPDATED_YGYRO
HIL_SENSOR_UPDATED_ZGYRO: int = dialect.HIL_SENSOR_UPDATED_ZGYRO
HIL_SENSOR_UPDATED_XMAG: int = dialect.HIL_SENSOR_UPDATED_XMAG
HIL_SENSOR_UPDATED_YMAG: int = dialect.HIL_SENSOR_UPDATED_YMAG
HIL_SENSOR_UPDATED_ZMAG: int = dialect.HIL_SENSOR_UPDATED_ZMAG
HIL_SENSOR_UPDATED_ABS_PRESSURE: int = dialect.HIL_SENSOR_UPDATED_ABS_PRESSURE
HIL_SENSOR_UPDATED_DIFF_PRESSURE: int = dialect.HIL_SENSOR_UPDATED_DIFF_PRESSURE
HIL_SENSOR_UPDATED_PRESSURE_ALT: int = dialect.HIL_SENSOR_UPDATED_PRESSURE_ALT
HIL_SENSOR_UPDATED_TEMPERATURE: int = dialect.HIL_SENSOR_UPDATED_TEMPERATURE
HIL_SENSOR_UPDATED_RESET: int = dialect.HIL_SENSOR_UPDATED_RESET
HIL_SENSOR_UPDATED_ACCEL = 0x7  # x, y, z acc
HIL_SENSOR_UPDATED_GYRO = 0x38  # x, y, z gyro
HIL_SENSOR_UPDATED_MAG = 0x1C0  # x, y, z mag
HIL_SENSOR_UPDATED_BARO = 0x1A00  # abs pressure, pressure alt, temperature
HIL_SENSOR_UPDATED_IMU = HIL_SENSOR_UPDATED_ACCEL | HIL_SENSOR_UPDATED_GYRO

MAV_TYPE_QUADROTOR: int = dialect.MAV_TYPE_QUADROTOR
MAV_AUTOPILOT_GENERIC: int = dialect.MAV_AUTOPILOT_GENERIC
MAV_STATE_STANDBY: int = dialect.MAV_STATE_STANDBY

MSG_ID_HEARTBEAT: int = dialect.MAVLINK_MSG_ID_HEARTBEAT
MSG_ID_HIL_SENSOR: int = dialect.MAVLINK_MSG_ID_HIL_SENSOR
MSG_ID_HIL_STATE_QUATERNION: int = dialect.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
MSG_ID_HIL_GPS: int = dialect.MAVLINK_MSG_ID_HIL_GPS
MSG_ID_HIL_ACTUATOR_CONTROLS: int = dialect.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
MSG_ID_WIND_MOMENT_ESTIMATE: int = dialect.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE

_STX_V1 = 0xFE
_IFLAG_SIGNED = 0x01
_SIGNATURE_LEN = 13
_CRC_EXTRA_HIL_SENSOR: int = dialect.MAVLink_hil_sensor_message.crc_extra
_CRC_EXTRA_HIL_STATE_QUATERNION: int = dialect.MAVLink_hil_state_quaternion_message.crc_extra
_CRC_EXTRA_HIL_GPS: int = dialect.MAVLink_hil_gps_message.crc_extra
MSG_ID_VISION_POSITION_ESTIMATE: int = dialect.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE
_CRC_EXTRA_VISION_POSITION_ESTIMATE: int = (
    dialect.MAVLink_vision_position_estimate_message.crc_extra)
VISION_COV_INDEX = (0, 6, 11, 20)
"""Where VISION_POSITION_ESTIMATE's covariance (the upper triangle of the 6 x 6 of x, y, z,
roll, pitch, yaw, row-major) holds the variances of x, y, z and yaw; NaN at 0: unknown."""
_CRC_EXTRA_HIL_ACTUATOR_CONTROLS: int = dialect.MAVLink_hil_actuator_controls_message.crc_extra


def _floats(x: Sequence[float]) -> Sequence[float]:
    """Python floats from a numpy array (iterating one element-wise is ~10x slower)."""
    return x.tolist() if isinstance(x, np.ndarray) else x


def _sat_i16(x: int) -> int:
    return -32768 if x < -32768 else (32767 if x > 32767 else x)


def _sat_u16(x: int) -> int:
    return 0 if x < 0 else (65535 if x > 65535 else x)


def _sat_i32(x: int) -> int:
    return -(2**31) if x < -(2**31) else (2**31 - 1 if x > 2**31 - 1 else x)


# --- the hot messages: payload layouts, checked against the generated classes at import -------

# Wire (sorted) field order, arrays flattened; the generated ``unpacker`` must agree.
_S_HIL_SENSOR = struct.Struct("<Q13fIB")
_S_HIL_STATE_QUATERNION = struct.Struct("<Q4f3f3i3h2H3h")
_S_HIL_GPS = struct.Struct("<Q3i3H3hH3BH")
_S_HIL_ACTUATOR_CONTROLS = struct.Struct("<QQ16fB")

_HOT_LAYOUTS: dict[int, tuple[struct.Struct, list[str]]] = {
    MSG_ID_HIL_SENSOR: (_S_HIL_SENSOR, dialect.MAVLink_hil_sensor_message.ordered_fieldnames),
    MSG_ID_HIL_STATE_QUATERNION: (
        _S_HIL_STATE_QUATERNION,
        dialect.MAVLink_hil_state_quaternion_message.ordered_fieldnames,
    ),
    MSG_ID_HIL_GPS: (_S_HIL_GPS, dialect.MAVLink_hil_gps_message.ordered_fieldnames),
    MSG_ID_HIL_ACTUATOR_CONTROLS: (
        _S_HIL_ACTUATOR_CONTROLS,
        dialect.MAVLink_hil_actuator_controls_message.ordered_fieldnames,
    ),
}
_HOT_WIRE_ORDER = {
    MSG_ID_HIL_SENSOR: [
        "time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag",
        "abs_pressure", "diff_pressure", "pressure_alt", "temperature", "fields_updated", "id",
    ],
    MSG_ID_HIL_STATE_QUATERNION: [
        "time_usec", "attitude_quaternion", "rollspeed", "pitchspeed", "yawspeed", "lat", "lon",
        "alt", "vx", "vy", "vz", "ind_airspeed", "true_airspeed", "xacc", "yacc", "zacc",
    ],
    MSG_ID_HIL_GPS: [
        "time_usec", "lat", "lon", "alt", "eph", "epv", "vel", "vn", "ve", "vd", "cog",
        "fix_type", "satellites_visible", "id", "yaw",
    ],
    MSG_ID_HIL_ACTUATOR_CONTROLS: ["time_usec", "flags", "controls", "mode"],
}  # fmt: skip
for _mid, (_s, _names) in _HOT_LAYOUTS.items():
    _cls = dialect.mavlink_map[_mid]
    if _s.size != _cls.unpacker.size or _names != _HOT_WIRE_ORDER[_mid]:
        raise ImportError(f"protocols.mavlink: hot layout of {_cls.msgname} disagrees with dialect")


# --- SI dataclasses ------------------------------------------------------------------------------


@dataclass(slots=True)
class HilSensor:
    """HIL_SENSOR in SI: IMU (body FRD), magnetometer (gauss, body FRD), barometer."""

    time_usec: int
    accel_frd_m_s2: F64Array
    gyro_frd_rad_s: F64Array
    mag_frd_gauss: F64Array
    abs_pressure_pa: float
    pressure_alt_m: float
    temperature_degc: float
    fields_updated: int
    diff_pressure_pa: float = 0.0
    sensor_id: int = 0


@dataclass(slots=True)
class HilStateQuaternion:
    """HIL_STATE_QUATERNION in SI: attitude (w, x, y, z; FRD -> NED), rates (FRD), NED state."""

    time_usec: int
    q_wxyz: F64Array
    omega_frd_rad_s: F64Array
    p_ned_m: F64Array
    v_ned_m_s: F64Array
    accel_frd_m_s2: F64Array
    ind_airspeed_m_s: float = 0.0
    true_airspeed_m_s: float = 0.0


@dataclass(slots=True)
class HilGps:
    """HIL_GPS in SI: position as local NED about a home, velocity NED."""

    time_usec: int
    p_ned_m: F64Array
    v_ned_m_s: F64Array
    fix_type: int
    satellites_visible: int
    hdop: float
    vdop: float
    yaw_rad: float | None
    gps_id: int = 0


@dataclass(slots=True)
class HilActuatorControls:
    """HIL_ACTUATOR_CONTROLS: 16 normalized outputs, MAV_MODE_FLAG mode, flags."""

    time_usec: int
    controls: F64Array
    mode: int
    flags: int

    @property
    def armed(self) -> bool:
        return bool(self.mode & MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def lockstep(self) -> bool:
        return bool(self.flags & HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP)


@dataclass(slots=True)
class WindMomentEstimate:
    """WIND_MOMENT_ESTIMATE: adaptive estimate A_hat and true moment (NaN if unknown), N m FRD."""

    time_usec: int
    estimate_frd_n_m: F64Array
    truth_frd_n_m: F64Array


@dataclass(slots=True)
class ParseStats:
    """Counters of ``MavCodec.parse``. Every dropped byte is in ``bytes_dropped``."""

    packets: int = 0
    bytes_dropped: int = 0
    bad_crc: int = 0
    truncated: int = 0
    unknown_msgid: int = 0
    bad_header: int = 0
    bad_payload: int = 0


# --- the codec -----------------------------------------------------------------------------------


class MavCodec:
    """MAVLink 2 encoder and parser for one endpoint (``system_id``, ``component_id``). No IO."""

    def __init__(
        self, system_id: int, component_id: int, *, stream: bool = False, home: Home = DEFAULT_HOME
    ) -> None:
        self.system_id = system_id
        self.home = home
        self.component_id = component_id
        self.stream = stream
        # pymavlink's MAVLink object with no file: used for the generic pack/decode paths and
        # as the holder of the sequence number shared by every encoder of this codec.
        self.mav = dialect.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.stats = ParseStats()
        self._tail = b""

    # -- encoding ---------------------------------------------------------------------------------

    def _next_seq(self) -> int:
        seq: int = self.mav.seq
        self.mav.seq = (seq + 1) & 0xFF
        return seq

    def encode(self, msg: MavMessage) -> bytes:
        """Any dialect message object to one MAVLink 2 frame (pymavlink's generic packer)."""
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return buf

    def _frame(self, msgid: int, crc_extra: int, payload: bytes) -> bytes:
        seq = self.mav.seq
        self.mav.seq = (seq + 1) & 0xFF
        return frame_v2(msgid, crc_extra, payload, seq, self.system_id, self.component_id)

    def reframe(self, frame: bytes | bytearray | memoryview) -> bytes:
        """An unsigned MAVLink 2 ``frame`` (from any codec) with this codec's header: its
        sequence number, system and component id, and the CRC recomputed; the same bytes as
        encoding the message again here, for the cost of a header (the simulator's truth link
        re-sends the frame's HIL_STATE_QUATERNION this way)."""
        msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        plen = frame[1]
        return self._frame(msgid, _RX_TABLE[msgid][0][0], bytes(frame[10 : 10 + plen]))

    def pack(self, cls: Any, *values: Any) -> bytes:
        """Any dialect message class and its field values (in ``cls.fieldnames`` order, arrays
        as sequences, char arrays as bytes) to one MAVLink 2 frame, with a precompiled struct.

        Byte for byte what pymavlink's ``cls(*values).pack(mav)`` gives, at a few microseconds:
        the telemetry streams use it (tests/test_mavlink_wire.py checks it against pymavlink).
        """
        layout = _PACK_LAYOUTS.get(cls)
        if layout is None:
            layout = _PACK_LAYOUTS[cls] = _pack_layout(cls)
        packer, perm, lengths = layout
        flat: list[Any] = []
        for i, n in zip(perm, lengths, strict=True):
            if n:
                flat.extend(values[i])
            else:
                flat.append(values[i])
        return self._frame(cls.id, cls.crc_extra, packer.pack(*flat))

    def heartbeat(
        self,
        type: int = MAV_TYPE_QUADROTOR,
        autopilot: int = MAV_AUTOPILOT_GENERIC,
        base_mode: int = 0,
        custom_mode: int = 0,
        system_status: int = MAV_STATE_STANDBY,
    ) -> bytes:
        """HEARTBEAT (MAVLink version 3)."""
        return self.encode(
            self.mav.heartbeat_encode(type, autopilot, base_mode, custom_mode, system_status, 3)
        )

    def hil_sensor(
        self,
        time_usec: int,
        accel_frd_m_s2: Sequence[float],
        gyro_frd_rad_s: Sequence[float],
        mag_frd_gauss: Sequence[float],
        abs_pressure_pa: float,
        pressure_alt_m: float,
        temperature_degc: float,
        fields_updated: int,
        *,
        diff_pressure_pa: float = 0.0,
        sensor_id: int = 0,
    ) -> bytes:
        """HIL_SENSOR frame. The wire carries m/s^2, rad/s, gauss, hPa, m, degC."""
        ax, ay, az = _floats(accel_frd_m_s2)
        gx, gy, gz = _floats(gyro_frd_rad_s)
        mx, my, mz = _floats(mag_frd_gauss)
        payload = _S_HIL_SENSOR.pack(
            time_usec, ax, ay, az, gx, gy, gz, mx, my, mz,
            units.pa_to_hpa(abs_pressure_pa), units.pa_to_hpa(diff_pressure_pa),
            pressure_alt_m, temperature_degc, fields_updated, sensor_id,
        )  # fmt: skip
        return self._frame(MSG_ID_HIL_SENSOR, _CRC_EXTRA_HIL_SENSOR, payload)

    def hil_state_quaternion(
        self,
        time_usec: int,
        q_wxyz: Sequence[float],
        omega_frd_rad_s: Sequence[float],
        p_ned_m: Sequence[float],
        v_ned_m_s: Sequence[float],
        accel_frd_m_s2: Sequence[float],
        home: Home = DEFAULT_HOME,
        *,
        ind_airspeed_m_s: float = 0.0,
        true_airspeed_m_s: float = 0.0,
    ) -> bytes:
        """HIL_STATE_QUATERNION frame: lat/lon degE7 and alt mm AMSL from ``p_ned_m`` about
        ``home``; velocity NED cm/s; acceleration FRD mG; quaternion FRD -> NED (w, x, y, z)."""
        qw, qx, qy, qz = _floats(q_wxyz)
        wx, wy, wz = _floats(omega_frd_rad_s)
        pn, pe, pd = _floats(p_ned_m)
        vn, ve, vd = _floats(v_ned_m_s)
        an, ae, ad = _floats(accel_frd_m_s2)
        lat, lon, alt = units.ned_to_wire(pn, pe, pd, home)
        m_s_to_cm_s, m_s2_to_mg = units.m_s_to_cm_s, units.m_s2_to_mg
        payload = _S_HIL_STATE_QUATERNION.pack(
            time_usec, qw, qx, qy, qz, wx, wy, wz, lat, lon, _sat_i32(alt),
            _sat_i16(m_s_to_cm_s(vn)), _sat_i16(m_s_to_cm_s(ve)), _sat_i16(m_s_to_cm_s(vd)),
            _sat_u16(m_s_to_cm_s(ind_airspeed_m_s)), _sat_u16(m_s_to_cm_s(true_airspeed_m_s)),
            _sat_i16(m_s2_to_mg(an)), _sat_i16(m_s2_to_mg(ae)), _sat_i16(m_s2_to_mg(ad)),
        )  # fmt: skip
        return self._frame(MSG_ID_HIL_STATE_QUATERNION, _CRC_EXTRA_HIL_STATE_QUATERNION, payload)

    def hil_gps(
        self,
        time_usec: int,
        p_ned_m: Sequence[float],
        v_ned_m_s: Sequence[float],
        home: Home = DEFAULT_HOME,
        *,
        fix_type: int = 3,
        satellites_visible: int = 10,
        eph_cm: int = 100,
        epv_cm: int = 100,
        yaw_rad: float | None = None,
        gps_id: int = 0,
    ) -> bytes:
        """HIL_GPS frame. ``eph_cm``/``epv_cm``: 1-sigma horizontal (one axis) / vertical
        position accuracy, cm (65535: unknown); vel and cog follow from ``v_ned_m_s`` (cog in
        [0, 36000) cdeg); yaw 0 means unknown, north is sent as 36000. Without a fix
        (``fix_type`` 0 or 1) position, velocity and cog are sent as 0 and ``p_ned_m``,
        ``v_ned_m_s`` are not read (they may be NaN)."""
        fix = fix_type >= 2
        vn, ve, vd = _floats(v_ned_m_s) if fix else (0.0, 0.0, 0.0)
        lat = lon = alt = cog = 0
        if fix:
            pn, pe, pd = _floats(p_ned_m)
            lat, lon, alt = units.ned_to_wire(pn, pe, pd, home)
            cog = units.rad_to_cdeg(math.atan2(ve, vn)) % 36000
        yaw = 0 if yaw_rad is None else (units.rad_to_cdeg(yaw_rad) % 36000 or 36000)
        payload = _S_HIL_GPS.pack(
            time_usec, lat, lon, _sat_i32(alt), _sat_u16(eph_cm), _sat_u16(epv_cm),
            _sat_u16(units.m_s_to_cm_s(math.hypot(vn, ve))),
            _sat_i16(units.m_s_to_cm_s(vn)), _sat_i16(units.m_s_to_cm_s(ve)),
            _sat_i16(units.m_s_to_cm_s(vd)),
            cog, fix_type, satellites_visible, gps_id, yaw,
        )  # fmt: skip
        return self._frame(MSG_ID_HIL_GPS, _CRC_EXTRA_HIL_GPS, payload)

    def hil_actuator_controls(
        self, time_usec: int, controls: Sequence[float], mode: int, flags: int
    ) -> bytes:
        """HIL_ACTUATOR_CONTROLS frame: ``controls`` has 16 entries (fewer are zero-padded)."""
        c = list(_floats(controls))
        if len(c) < 16:
            c.extend([0.0] * (16 - len(c)))
        payload = _S_HIL_ACTUATOR_CONTROLS.pack(time_usec, flags, *c[:16], mode)
        return self._frame(MSG_ID_HIL_ACTUATOR_CONTROLS, _CRC_EXTRA_HIL_ACTUATOR_CONTROLS, payload)

    def wind_moment_estimate(
        self,
        time_usec: int,
        estimate_frd_n_m: Sequence[float],
        truth_frd_n_m: Sequence[float] | None = None,
    ) -> bytes:
        """WIND_MOMENT_ESTIMATE frame; ``truth_frd_n_m=None`` sends NaN (unknown)."""
        truth = [math.nan] * 3 if truth_frd_n_m is None else [float(v) for v in truth_frd_n_m]
        est = [float(v) for v in estimate_frd_n_m]
        return self.encode(self.mav.wind_moment_estimate_encode(time_usec, est, truth))

    # -- parsing ----------------------------------------------------------------------------------

    def parse(self, data: bytes | bytearray | memoryview) -> list[MavMessage]:
        """All good frames in ``data`` (plus the kept tail in stream mode), in order, as
        pymavlink message objects.

        Never raises on the content of ``data``; rejected bytes are counted in ``stats``.
        """
        return self._scan(data, _RX_TABLE)

    def parse_si(self, data: bytes | bytearray | memoryview) -> list[Any]:
        """Like ``parse``, but HIL_SENSOR, HIL_STATE_QUATERNION, HIL_GPS, HIL_ACTUATOR_CONTROLS
        and WIND_MOMENT_ESTIMATE come out directly as SI dataclasses (``HilSensor`` ...;
        positions about ``self.home``), without building pymavlink objects: the lockstep path.
        Every other message is a pymavlink message object.
        """
        return self._scan(data, _RX_SI_TABLE)

    def _scan(self, data: bytes | bytearray | memoryview, table: dict[int, Any]) -> list[Any]:
        buf = data if type(data) is bytes else bytes(data)
        if self._tail:
            buf = self._tail + buf
            self._tail = b""
        out: list[Any] = []
        stats = self.stats
        home = self.home
        n = len(buf)
        i = 0
        while i < n:
            c = buf[i]
            if c in (_STX_V2, _STX_V1):
                j = i
            else:  # resynchronise on the next start byte of either version
                j2 = buf.find(b"\xfd", i)
                j1 = buf.find(b"\xfe", i)
                j = j1 if j2 < 0 else (j2 if j1 < 0 or j2 < j1 else j1)
                if j < 0:
                    stats.bytes_dropped += n - i
                    return out
                stats.bytes_dropped += j - i
                i = j
            v2 = buf[j] == _STX_V2
            hlen = 10 if v2 else 6
            if n - j < hlen + 2:
                if self._incomplete(buf, j):
                    return out
                i = j + 1
                continue
            plen = buf[j + 1]
            if v2:
                iflags = buf[j + 2]
                if iflags & ~_IFLAG_SIGNED:
                    stats.bad_header += 1
                    stats.bytes_dropped += 1
                    i = j + 1
                    continue
                msgid = buf[j + 7] | (buf[j + 8] << 8) | (buf[j + 9] << 16)
                total = 12 + plen + (_SIGNATURE_LEN if iflags & _IFLAG_SIGNED else 0)
            else:
                msgid = buf[j + 5]
                total = 8 + plen
            if n - j < total:
                if self._incomplete(buf, j):
                    return out
                i = j + 1
                continue
            entry = table.get(msgid)
            if entry is None:
                stats.unknown_msgid += 1
                stats.bytes_dropped += 1
                i = j + 1
                continue
            crc_extra, fast = entry
            pend = j + hlen + plen
            if _mcrf4xx(crc_extra, _mcrf4xx(buf[j + 1 : pend])) != buf[pend] | (buf[pend + 1] << 8):
                stats.bad_crc += 1
                stats.bytes_dropped += 1
                i = j + 1
                continue
            try:
                if fast is not None:
                    msg = fast(buf, j, hlen, plen, total, home)
                else:
                    msg = self.mav.decode(bytearray(buf[j : j + total]))
            except Exception:  # a CRC-valid frame pymavlink cannot decode: drop it, go on
                stats.bad_payload += 1
                stats.bytes_dropped += total
                i = j + total
                continue
            stats.packets += 1
            out.append(msg)
            i = j + total
        return out

    def _incomplete(self, buf: bytes, j: int) -> bool:
        """An incomplete frame starts at ``j``: keep it (stream) or drop its first byte."""
        if self.stream:
            self._tail = buf[j:]
            return True
        self.stats.truncated += 1
        self.stats.bytes_dropped += 1
        return False


# --- fast decoders: one struct.unpack, then an instance of pymavlink's own message class -------
#
# The instance is filled through ``__dict__`` from a template taken from a pymavlink-built
# instance (skipping the generated ``__init__``s, which cost more than the whole unpack); tests
# check that every attribute equals what ``MAVLink.decode`` produces for the same frame.

_Header = dialect.MAVLink_header


_PACK_LAYOUTS: dict[Any, tuple[struct.Struct, tuple[int, ...], tuple[int, ...]]] = {}


def _pack_layout(cls: Any) -> tuple[struct.Struct, tuple[int, ...], tuple[int, ...]]:
    """(wire-order struct, index into ``fieldnames`` of each wire-order field, array lengths
    (0 = scalar) in wire order). Char arrays are one ``Ns`` item, hence length 0."""
    names = list(cls.fieldnames)
    perm = tuple(names.index(n) for n in cls.ordered_fieldnames)
    types = [cls.fieldtypes[i] for i in perm]
    lengths = tuple(0 if t == "char" else int(n) for t, n in zip(types, cls.array_lengths,
                                                                      strict=True))
    return struct.Struct(cls.unpacker.format), perm, lengths


def _template(cls: Any, *args: Any) -> tuple[Any, dict[str, Any]]:
    base = dict(cls(*args).__dict__)
    for name in cls.fieldnames:
        del base[name]
    return cls, base


def _new(
    cls_tpl: tuple[Any, dict[str, Any]],
    fields: Any,
    buf: bytes,
    j: int,
    hlen: int,
    plen: int,
    total: int,
) -> MavMessage:
    """An instance of the template's class with ``fields`` (a mapping or (name, value) pairs)."""
    cls, tpl = cls_tpl
    msg = object.__new__(cls)
    d = msg.__dict__
    d.update(tpl)
    d.update(fields)
    pend = j + hlen + plen
    if hlen == 10:
        d["_header"] = _Header(
            cls.id, buf[j + 2], buf[j + 3], plen, buf[j + 4], buf[j + 5], buf[j + 6]
        )
        d["_signed"] = total > plen + 12
    else:
        d["_header"] = _Header(cls.id, 0, 0, plen, buf[j + 2], buf[j + 3], buf[j + 4])
    d["_msgbuf"] = bytearray(buf[j : j + total])
    d["_payload"] = buf[j + hlen : pend]
    d["_crc"] = buf[pend] | (buf[pend + 1] << 8)
    return msg


def _payload(buf: bytes, j: int, hlen: int, plen: int, size: int) -> bytes:
    p = buf[j + hlen : j + hlen + plen]
    if plen < size:  # MAVLink 2 truncated trailing zeros (or MAVLink 1 without extensions)
        return p + bytes(size - plen)
    return p[:size]  # extensions newer than our dialect are ignored


_T_HIL_SENSOR = _template(dialect.MAVLink_hil_sensor_message, *([0] * 16))
_T_HIL_STATE_QUATERNION = _template(
    dialect.MAVLink_hil_state_quaternion_message, 0, [0.0] * 4, *([0] * 14)
)
_T_HIL_GPS = _template(dialect.MAVLink_hil_gps_message, *([0] * 15))
_T_HIL_ACTUATOR_CONTROLS = _template(
    dialect.MAVLink_hil_actuator_controls_message, 0, [0.0] * 16, 0, 0
)
_N_HIL_SENSOR = _HOT_WIRE_ORDER[MSG_ID_HIL_SENSOR]
_N_HIL_STATE_QUATERNION_TAIL = _HOT_WIRE_ORDER[MSG_ID_HIL_STATE_QUATERNION][2:]
_N_HIL_GPS = _HOT_WIRE_ORDER[MSG_ID_HIL_GPS]


def _fast_hil_sensor(
    buf: bytes, j: int, hlen: int, plen: int, total: int, home: Home
) -> MavMessage:
    t = _S_HIL_SENSOR.unpack(_payload(buf, j, hlen, plen, _S_HIL_SENSOR.size))
    return _new(_T_HIL_SENSOR, zip(_N_HIL_SENSOR, t, strict=True), buf, j, hlen, plen, total)


def _fast_hil_state_quaternion(
    buf: bytes, j: int, hlen: int, plen: int, total: int, home: Home
) -> MavMessage:
    t = _S_HIL_STATE_QUATERNION.unpack(_payload(buf, j, hlen, plen, _S_HIL_STATE_QUATERNION.size))
    fields = dict(zip(_N_HIL_STATE_QUATERNION_TAIL, t[5:], strict=True))
    fields["time_usec"] = t[0]
    fields["attitude_quaternion"] = list(t[1:5])
    return _new(_T_HIL_STATE_QUATERNION, fields, buf, j, hlen, plen, total)


def _fast_hil_gps(buf: bytes, j: int, hlen: int, plen: int, total: int, home: Home) -> MavMessage:
    t = _S_HIL_GPS.unpack(_payload(buf, j, hlen, plen, _S_HIL_GPS.size))
    return _new(_T_HIL_GPS, zip(_N_HIL_GPS, t, strict=True), buf, j, hlen, plen, total)


def _fast_hil_actuator_controls(
    buf: bytes, j: int, hlen: int, plen: int, total: int, home: Home
) -> MavMessage:
    t = _S_HIL_ACTUATOR_CONTROLS.unpack(_payload(buf, j, hlen, plen, _S_HIL_ACTUATOR_CONTROLS.size))
    fields = {"time_usec": t[0], "flags": t[1], "controls": list(t[2:18]), "mode": t[18]}
    return _new(_T_HIL_ACTUATOR_CONTROLS, fields, buf, j, hlen, plen, total)


class FastDecoder:
    """Any message class without char fields: wire payload -> an instance of pymavlink's own
    class (one precompiled ``struct.unpack``, the instance filled from a template as above),
    with the attributes ``MAVLink.decode`` gives it (tests/test_gcs_fast_rx.py checks every
    such class field by field). pymavlink's generic decode costs ~10-30 us a message: the
    ground station's receive path at 100x real time and the autopilot's offboard setpoints
    (50 a sim second) both pay it per message."""

    def __init__(self, cls: Any) -> None:
        self.layout, perm, lengths = _pack_layout(cls)
        names = cls.fieldnames
        spans: list[tuple[str, int, int]] = []  # (name, first item, array length or 0)
        pos = 0
        for i, n in zip(perm, lengths, strict=True):
            spans.append((names[i], pos, n))
            pos += max(1, n)
        self.scalars = tuple((nm, a) for nm, a, n in spans if n == 0)
        self.arrays = tuple((nm, a, a + n) for nm, a, n in spans if n > 0)
        length = dict(zip(perm, lengths, strict=True))  # (by index into fieldnames)
        self.template = _template(cls, *([0] * length[k] if length[k] else 0
                                         for k in range(len(names))))

    def __call__(self, buf: bytes, j: int, hlen: int, plen: int, total: int,
                 home: object) -> MavMessage:
        t = self.layout.unpack(_payload(buf, j, hlen, plen, self.layout.size))
        fields: dict[str, Any] = {nm: t[a] for nm, a in self.scalars}
        for nm, a, b in self.arrays:
            fields[nm] = list(t[a:b])
        return _new(self.template, fields, buf, j, hlen, plen, total)


_FAST_DECODERS = {
    MSG_ID_HIL_SENSOR: _fast_hil_sensor,
    MSG_ID_HIL_STATE_QUATERNION: _fast_hil_state_quaternion,
    MSG_ID_HIL_GPS: _fast_hil_gps,
    MSG_ID_HIL_ACTUATOR_CONTROLS: _fast_hil_actuator_controls,
}


def _fast_decoder(mid: int, cls: Any) -> Any:
    """The fast decoder of ``cls``: its own, the generic one, None (char fields: pymavlink's
    decode)."""
    own = _FAST_DECODERS.get(mid)
    if own is not None:
        return own
    return None if "char" in cls.fieldtypes else FastDecoder(cls)


# msgid -> (CRC_EXTRA as one byte, fast decoder or None for pymavlink's generic decode)
_RX_TABLE: dict[int, tuple[bytes, Any]] = {
    mid: (bytes((cls.crc_extra,)), _fast_decoder(mid, cls))
    for mid, cls in dialect.mavlink_map.items()
}


# --- wire values -> SI dataclasses ---------------------------------------------------------------
#
# One function per message from the payload tuple in wire order; ``decode_*`` (from a pymavlink
# message) and ``parse_si`` (from bytes) both go through it.

_f64 = np.float64


def _hil_sensor_si(t: Sequence[Any]) -> HilSensor:
    v = np.array(t[1:10], dtype=_f64)
    return HilSensor(
        t[0], v[0:3], v[3:6], v[6:9], units.hpa_to_pa(t[10]), t[12], t[13], t[14],
        units.hpa_to_pa(t[11]), t[15],
    )  # fmt: skip


def _hil_state_quaternion_si(t: Sequence[Any], home: Home) -> HilStateQuaternion:
    # Scalars are converted in Python and packed into one array (one numpy call, then views).
    cm, mg = units.cm_s_to_m_s, units.mg_to_m_s2
    n, e, d = units.wire_to_ned(t[8], t[9], t[10], home)
    v = np.array(
        (t[1], t[2], t[3], t[4], t[5], t[6], t[7], n, e, d, cm(t[11]), cm(t[12]), cm(t[13]),
         mg(t[16]), mg(t[17]), mg(t[18])),
        dtype=_f64,
    )  # fmt: skip
    return HilStateQuaternion(
        t[0], v[0:4], v[4:7], v[7:10], v[10:13], v[13:16], cm(t[14]), cm(t[15])
    )


def _hil_gps_si(t: Sequence[Any], home: Home) -> HilGps:
    cm = units.cm_s_to_m_s
    n, e, d = units.wire_to_ned(t[1], t[2], t[3], home)
    v = np.array((n, e, d, cm(t[7]), cm(t[8]), cm(t[9])), dtype=_f64)
    return HilGps(
        t[0], v[0:3], v[3:6], t[11], t[12], t[4] * 1.0e-2, t[5] * 1.0e-2,
        None if t[14] == 0 else units.cdeg_to_rad(t[14] % 36000),
        t[13],
    )  # fmt: skip


def _hil_actuator_controls_si(t: Sequence[Any]) -> HilActuatorControls:
    return HilActuatorControls(t[0], np.array(t[2:18], dtype=_f64), t[18], t[1])


def _wind_moment_estimate_si(t: Sequence[Any]) -> WindMomentEstimate:
    v = np.array(t[1:7], dtype=_f64)
    return WindMomentEstimate(t[0], v[0:3], v[3:6])


_S_WIND_MOMENT_ESTIMATE = struct.Struct("<Q3f3f")


def _si_decoder(layout: struct.Struct, to_si: Any, with_home: bool) -> Any:
    size = layout.size
    unpack = layout.unpack

    if with_home:

        def decode(buf: bytes, j: int, hlen: int, plen: int, total: int, home: Home) -> Any:
            return to_si(unpack(_payload(buf, j, hlen, plen, size)), home)

    else:

        def decode(buf: bytes, j: int, hlen: int, plen: int, total: int, home: Home) -> Any:
            return to_si(unpack(_payload(buf, j, hlen, plen, size)))

    return decode


_SI_DECODERS = {
    MSG_ID_HIL_SENSOR: _si_decoder(_S_HIL_SENSOR, _hil_sensor_si, False),
    MSG_ID_HIL_STATE_QUATERNION: _si_decoder(
        _S_HIL_STATE_QUATERNION, _hil_state_quaternion_si, True
    ),
    MSG_ID_HIL_GPS: _si_decoder(_S_HIL_GPS, _hil_gps_si, True),
    MSG_ID_HIL_ACTUATOR_CONTROLS: _si_decoder(
        _S_HIL_ACTUATOR_CONTROLS, _hil_actuator_controls_si, False
    ),
    MSG_ID_WIND_MOMENT_ESTIMATE: _si_decoder(
        _S_WIND_MOMENT_ESTIMATE, _wind_moment_estimate_si, False
    ),
}
_RX_SI_TABLE: dict[int, tuple[bytes, Any]] = {
    mid: (crc, _SI_DECODERS.get(mid, fast)) for mid, (crc, fast) in _RX_TABLE.items()
}


# --- numba wire kernels: the simulator's frame (simulator.frame) --------------------------------
#
# The same bytes as ``MavCodec.hil_state_quaternion`` / ``hil_gps`` / ``hil_sensor`` /
# ``_frame`` and the same values as ``parse_si`` of HIL_ACTUATOR_CONTROLS, written into / read
# from uint8 buffers inside a kernel (tests/test_mavlink_wire.py checks byte for byte). Unit
# conversions are ``protocols.units``' own functions compiled by numba; ``ned_to_wire`` is
# repeated here (it takes a ``Home``) operation for operation. A value the wire cannot carry
# (non-finite, out of the int32 range, beyond float32) makes the kernel return ``WIRE_BAD``.

WIRE_BAD = -1
_WIRE_MAX = 2.0e9  # |rounded value| below this fits int32 before saturation
for _fn in (units.m_s_to_cm_s, units.m_s2_to_mg, units.pa_to_hpa, units.rad_to_cdeg):
    register_jitable(_fn)
_DEG_PER_RAD_K = 180.0 / math.pi  # == protocols.units._DEG_PER_RAD
_EARTH_RADIUS_K = units.EARTH_RADIUS_M


@njit(cache=True)
def crc_x25_kernel(buf: Any, start: int, end: int, crc: int) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25) of ``buf[start:end]`` continuing from ``crc`` (a byte
    at a time through ``_CRC_TABLE``; tests pin it to the bitwise form and to pymavlink)."""
    for i in range(start, end):
        crc = (crc >> 8) ^ _CRC_TABLE[(crc ^ buf[i]) & 0xFF]
    return crc


@njit(cache=True)
def _put_uint(b: Any, o: int, v: int, n: int) -> None:
    for i in range(n):
        b[o + i] = (v >> (8 * i)) & 0xFF


@njit(cache=True)
def frame_crc_kernel(b: Any, o: int, plen: int, crc_extra: int) -> int:
    """The checksum of the MAVLink 2 frame at ``b[o:]`` with a ``plen``-byte payload: X.25 of
    its bytes after the start byte, then of ``crc_extra`` (``_mcrf4xx``)."""
    crc = crc_x25_kernel(b, o + 1, o + 10 + plen, 0xFFFF)
    return ((crc >> 8) ^ _CRC_TABLE[(crc ^ crc_extra) & 0xFF]) & 0xFFFF


@njit(cache=True)
def _sat(v: int, lo: int, hi: int) -> int:
    return lo if v < lo else (hi if v > hi else v)


@njit(cache=True)
def frame_kernel(b: Any, o: int, size: int, msgid: int, crc_extra: int, seq: int, sysid: int,
                 compid: int) -> int:
    """Frame the payload already in ``b[o + 10 : o + 10 + size]`` as ``MavCodec._frame`` does
    (trailing zeros truncated, at least one byte kept); returns the frame's length."""
    plen = size
    while plen > 1 and b[o + 9 + plen] == 0:
        plen -= 1
    b[o] = _STX_V2
    b[o + 1] = plen
    b[o + 2] = 0
    b[o + 3] = 0
    b[o + 4] = seq & 0xFF
    b[o + 5] = sysid
    b[o + 6] = compid
    _put_uint(b, o + 7, msgid, 3)
    end = o + 10 + plen
    crc = frame_crc_kernel(b, o, plen, crc_extra)
    b[end] = crc & 0xFF
    b[end + 1] = crc >> 8
    return 12 + plen


@njit(cache=True)
def hil_state_quaternion_kernel(b: Any, o: int, seq: int, sysid: int, compid: int, t_usec: int,
                                x: Any, f_frd: Any, home: Any) -> int:
    """``MavCodec.hil_state_quaternion(t_usec, x[6:10], x[10:13], x[0:3], x[3:6], f_frd,
    home)`` (``x`` the plant state, ``home`` = (lat_deg, lon_deg, alt_m, m_per_rad_lon))
    written at ``b[o:]``; its length, or WIRE_BAD."""
    lat_f = (home[0] + x[0] * _DEG_PER_RAD_K / _EARTH_RADIUS_K) * 1.0e7
    lon_f = (home[1] + x[1] * _DEG_PER_RAD_K / home[3]) * 1.0e7
    alt_f = (home[2] - x[2]) * 1000.0
    if not (abs(lat_f) < _WIRE_MAX and abs(lon_f) < _WIRE_MAX and abs(alt_f) < _WIRE_MAX):
        return WIRE_BAD  # (NaN fails too)
    for i in range(3):
        if not (abs(x[3 + i]) < 1.0e15 and abs(f_frd[i]) < 1.0e15):
            return WIRE_BAD
    p = o + 10
    _put_uint(b, p, t_usec, 8)
    for i in range(7):
        if not _put_f32(b, p + 8 + 4 * i, x[6 + i]):
            return WIRE_BAD
    _put_uint(b, p + 36, round(lat_f), 4)
    _put_uint(b, p + 40, round(lon_f), 4)
    _put_uint(b, p + 44, round(alt_f), 4)
    for i in range(3):
        _put_uint(b, p + 48 + 2 * i, _sat(units.m_s_to_cm_s(x[3 + i]), -32768, 32767), 2)
    _put_uint(b, p + 54, 0, 4)  # ind_airspeed, true_airspeed
    for i in range(3):
        _put_uint(b, p + 58 + 2 * i, _sat(units.m_s2_to_mg(f_frd[i]), -32768, 32767), 2)
    return frame_kernel(b, o, 64, MSG_ID_HIL_STATE_QUATERNION, _CRC_EXTRA_HIL_STATE_QUATERNION,
                        seq, sysid, compid)


@njit(cache=True)
def hil_sensor_kernel(b: Any, o: int, seq: int, sysid: int, compid: int, t_usec: int,
                      v: Any, abs_pressure_pa: float, pressure_alt_m: float,
                      temperature_degc: float, fields_updated: int) -> int:
    """``MavCodec.hil_sensor(t_usec, v[0:3], v[3:6], v[6:9], abs_pressure_pa, pressure_alt_m,
    temperature_degc, fields_updated)`` at ``b[o:]``; its length, or WIRE_BAD."""
    p = o + 10
    _put_uint(b, p, t_usec, 8)
    ok = True
    for i in range(9):
        ok &= _put_f32(b, p + 8 + 4 * i, v[i])
    ok &= _put_f32(b, p + 44, units.pa_to_hpa(abs_pressure_pa))
    ok &= _put_f32(b, p + 48, 0.0)  # diff_pressure
    ok &= _put_f32(b, p + 52, pressure_alt_m)
    ok &= _put_f32(b, p + 56, temperature_degc)
    if not ok:
        return WIRE_BAD
    _put_uint(b, p + 60, fields_updated, 4)
    b[p + 64] = 0  # id
    return frame_kernel(b, o, 65, MSG_ID_HIL_SENSOR, _CRC_EXTRA_HIL_SENSOR, seq, sysid, compid)


@njit(cache=True)
def hil_gps_kernel(b: Any, o: int, seq: int, sysid: int, compid: int, t_usec: int,
                   p_ned: Any, v_ned: Any, home: Any, fix_type: int, satellites_visible: int,
                   eph_cm: int, epv_cm: int) -> int:
    """``MavCodec.hil_gps(t_usec, p_ned, v_ned, home, fix_type=..., satellites_visible=...,
    eph_cm=..., epv_cm=...)`` (yaw unknown, id 0) at ``b[o:]``; its length, or WIRE_BAD.
    Without a fix (``fix_type`` < 2) position, velocity and cog are 0 and ``p_ned``, ``v_ned``
    are not read."""
    p = o + 10
    _put_uint(b, p, t_usec, 8)
    if fix_type >= 2:
        lat_f = (home[0] + p_ned[0] * _DEG_PER_RAD_K / _EARTH_RADIUS_K) * 1.0e7
        lon_f = (home[1] + p_ned[1] * _DEG_PER_RAD_K / home[3]) * 1.0e7
        alt_f = (home[2] - p_ned[2]) * 1000.0
        if not (abs(lat_f) < _WIRE_MAX and abs(lon_f) < _WIRE_MAX and abs(alt_f) < _WIRE_MAX):
            return WIRE_BAD  # (NaN fails too)
        vn, ve, vd = v_ned[0], v_ned[1], v_ned[2]
        if not (abs(vn) < 1.0e15 and abs(ve) < 1.0e15 and abs(vd) < 1.0e15):
            return WIRE_BAD
        _put_uint(b, p + 8, round(lat_f), 4)
        _put_uint(b, p + 12, round(lon_f), 4)
        _put_uint(b, p + 16, round(alt_f), 4)
        _put_uint(b, p + 24, _sat(units.m_s_to_cm_s(math.hypot(vn, ve)), 0, 65535), 2)
        _put_uint(b, p + 26, _sat(units.m_s_to_cm_s(vn), -32768, 32767), 2)
        _put_uint(b, p + 28, _sat(units.m_s_to_cm_s(ve), -32768, 32767), 2)
        _put_uint(b, p + 30, _sat(units.m_s_to_cm_s(vd), -32768, 32767), 2)
        _put_uint(b, p + 32, units.rad_to_cdeg(math.atan2(ve, vn)) % 36000, 2)
    else:
        for i in range(8, 34):
            b[p + i] = 0  # lat, lon, alt, vel, vn, ve, vd, cog: no measurement
    _put_uint(b, p + 20, _sat(eph_cm, 0, 65535), 2)
    _put_uint(b, p + 22, _sat(epv_cm, 0, 65535), 2)
    b[p + 34] = _sat(fix_type, 0, 255)
    b[p + 35] = _sat(satellites_visible, 0, 255)
    b[p + 36] = 0  # id
    _put_uint(b, p + 37, 0, 2)  # yaw: unknown
    return frame_kernel(b, o, 39, MSG_ID_HIL_GPS, _CRC_EXTRA_HIL_GPS, seq, sysid, compid)


@njit(cache=True)
def vision_position_estimate_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                    usec: int, p_ned: Any, yaw: float, var: Any) -> int:
    """VISION_POSITION_ESTIMATE at ``b[o:]``: ``usec``, x, y, z = ``p_ned`` (m), roll and
    pitch NaN (not measured), ``yaw`` (rad, NaN: none), the covariance's x, y, z, yaw
    variances ``var[0:4]`` (``VISION_COV_INDEX``; NaN at 0: unknown), the rest 0,
    reset_counter 0; its length, or WIRE_BAD (a value beyond float32)."""
    p = o + 10
    _put_uint(b, p, usec, 8)
    ok = True
    for i in range(3):
        ok &= _put_f32(b, p + 8 + 4 * i, p_ned[i])
    ok &= _put_f32(b, p + 20, math.nan)
    ok &= _put_f32(b, p + 24, math.nan)
    ok &= _put_f32(b, p + 28, yaw)
    for i in range(21):
        _put_uint(b, p + 32 + 4 * i, 0, 4)
    for k in range(4):
        ok &= _put_f32(b, p + 32 + 4 * VISION_COV_INDEX[k], var[k])
    b[p + 116] = 0
    if not ok:
        return WIRE_BAD
    return frame_kernel(b, o, 117, MSG_ID_VISION_POSITION_ESTIMATE,
                        _CRC_EXTRA_VISION_POSITION_ESTIMATE, seq, sysid, compid)


def _crc_extra_by_id() -> np.ndarray:
    """CRC_EXTRA of every dialect message by id, -1 where no message has that id."""
    t = np.full(max(dialect.mavlink_map) + 1, -1, np.int16)
    for mid, cls in dialect.mavlink_map.items():
        t[mid] = cls.crc_extra
    return t


_CRC_EXTRA_BY_ID = _crc_extra_by_id()


@njit(cache=True)
def next_hil_actuator_controls_kernel(b: Any, i: int, end: int,
                                      controls: Any) -> tuple[int, int, int, int]:
    """The first good MAVLink 2 HIL_ACTUATOR_CONTROLS (signed or not) in ``b[i:end]``:
    (the index just past it, time_usec, mode, flags) with ``controls[:16]`` set, the values
    ``parse_si`` gives; (-1, 0, 0, 0) when there is none. As ``MavCodec.parse`` scans: a good
    MAVLink 2 frame of another dialect message is stepped over by its length, anything else
    (a bad CRC, an unknown id, an incomplete frame, garbage) a byte at a time; MAVLink 1 is
    not read."""
    n_ids = _CRC_EXTRA_BY_ID.shape[0]
    while i + 12 <= end:
        if b[i] != _STX_V2 or (b[i + 2] & ~_IFLAG_SIGNED) != 0:
            i += 1
            continue
        plen = int(b[i + 1])
        total = 12 + plen + (_SIGNATURE_LEN if b[i + 2] & _IFLAG_SIGNED else 0)
        if i + total > end:
            i += 1
            continue
        msgid = b[i + 7] | (b[i + 8] << 8) | (b[i + 9] << 16)
        extra = int(_CRC_EXTRA_BY_ID[msgid]) if msgid < n_ids else -1
        if extra < 0 or frame_crc_kernel(b, i, plen, extra) != (
                b[i + 10 + plen] | (b[i + 11 + plen] << 8)):
            i += 1
            continue
        if msgid != MSG_ID_HIL_ACTUATOR_CONTROLS:
            i += total
            continue
        p = i + 10
        t = _get_uint(b, p, plen, 0, 8)
        fl = _get_uint(b, p, plen, 8, 8)
        for k in range(16):
            controls[k] = float(_f32_from_bits(  # type: ignore[call-arg]
                _get_uint(b, p, plen, 16 + 4 * k, 4)))
        return i + total, t, _get_uint(b, p, plen, 80, 1), fl
    return -1, 0, 0, 0


# --- numba wire kernels: the autopilot's lockstep frame (autopilot.loop) -----------------------
#
# The reader of one simulator datagram (HIL_STATE_QUATERNION then HIL_SENSOR, nothing else) gives
# the values ``parse_si`` gives, operation for operation (``protocols.units``' own conversions,
# ``geodetic_to_ned`` repeated here since it takes a ``Home``); tests/test_autopilot_fast_paths.py
# checks it bit for bit. Anything else is the caller's to parse the general way.

for _fn_rx in (units.cm_s_to_m_s, units.mg_to_m_s2, units.hpa_to_pa, units.dege7_to_deg,
               units.mm_to_m):
    register_jitable(_fn_rx)
_RAD_PER_DEG_K = math.pi / 180.0  # math.radians(x) == x * (pi / 180) (CPython)
LOCKSTEP_RX_FLOATS = 53
"""Length of the float64 output of ``lockstep_frame_kernel`` (see there for the layout)."""
LOCKSTEP_GPS = 31
"""Where the HIL_GPS values start in that output (see ``lockstep_frame_kernel``)."""
LOCKSTEP_VISION = 43
"""Where the VISION_POSITION_ESTIMATE values start in that output."""


@njit(cache=True)
def _frame_ok(b: Any, o: int, n: int, msgid: int, crc_extra: int) -> int:
    """Length of the good MAVLink 2 frame of ``msgid`` at ``b[o:n]`` (signed or not), or 0."""
    if n - o < 12 or b[o] != _STX_V2 or (b[o + 2] & ~_IFLAG_SIGNED) != 0:
        return 0
    plen = int(b[o + 1])
    total = 12 + plen + (_SIGNATURE_LEN if b[o + 2] & _IFLAG_SIGNED else 0)
    if n - o < total or (b[o + 7] | (b[o + 8] << 8) | (b[o + 9] << 16)) != msgid:
        return 0
    if frame_crc_kernel(b, o, plen, crc_extra) != (b[o + 10 + plen] | (b[o + 11 + plen] << 8)):
        return 0
    return total


@njit(cache=True)
def _get_uint(b: Any, p: int, plen: int, i: int, n: int) -> int:
    """Unsigned little-endian ``n`` bytes at payload offset ``i`` (zeros past ``plen``)."""
    v = 0
    for k in range(n):
        if i + k < plen:
            v |= int(b[p + i + k]) << (8 * k)
    return v


payload_uint = _get_uint
"""Unsigned little-endian ``n`` bytes at payload offset ``i`` of the frame whose payload
starts at ``b[p]`` (zeros past ``plen``): for decoders outside this module (gcs.rxbatch)."""


@njit(cache=True)
def _get_int(b: Any, p: int, plen: int, i: int, n: int) -> int:
    v = _get_uint(b, p, plen, i, n)
    half = 1 << (8 * n - 1)
    return v - 2 * half if v >= half else v


@njit(cache=True)
def _get_f32(b: Any, p: int, plen: int, i: int) -> float:
    """The float32 at payload offset ``i`` (zeros past ``plen``), as a float (a bit cast,
    ``_f32_from_bits``)."""
    return float(_f32_from_bits(_get_uint(b, p, plen, i, 4)))  # type: ignore[call-arg]


@njit(cache=True)
def lockstep_frame_kernel(b: Any, n: int, last_t_usec: int, out: Any, home: Any
                          ) -> tuple[bool, int, int, int, int, float, float, float, float,
                                     float, float]:
    """One simulator datagram ``b[:n]``: when it is exactly a good MAVLink 2
    HIL_STATE_QUATERNION, optionally a good HIL_GPS, then a good HIL_SENSOR whose
    ``time_usec`` is newer than ``last_t_usec``, the SI values ``parse_si`` gives, and nothing
    is written otherwise.

    ``out`` (``LOCKSTEP_RX_FLOATS`` float64): [0:4] q_wxyz, [4:7] omega_frd, [7:10] p_ned
    (about ``home`` = (lat_deg, lon_deg, alt_m, m_per_rad_lon)), [10:13] v_ned, [13:16] accel_frd
    of the truth; [16:19] accel, [19:22] gyro, [22:25] mag of the sensor; from
    ``LOCKSTEP_GPS`` (31) the HIL_GPS: [31:34] p_ned about ``home``, [34:37] v_ned, [37] eph,
    [38] epv (m: the wire's cm), [39] time_usec, [40] fix_type, [41] 1.0 when the datagram
    had one (0.0 and the rest as it was otherwise), [42] satellites_visible; from
    ``LOCKSTEP_VISION`` (43) an optional VISION_POSITION_ESTIMATE between them: [43:46] x, y, z
    (m, NED), [46] yaw (rad), [47] usec, [48:52] the variances of x, y, z, yaw (NaN: unknown),
    [52] 1.0 when the datagram had one. Returns (ok, truth time_usec, sensor time_usec,
    fields_updated, sensor id, abs_pressure_pa,
    diff_pressure_pa, pressure_alt_m, temperature_degc, ind_airspeed_m_s, true_airspeed_m_s)."""
    bad = (False, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    n1 = _frame_ok(b, 0, n, MSG_ID_HIL_STATE_QUATERNION, _CRC_EXTRA_HIL_STATE_QUATERNION)
    if n1 == 0:
        return bad
    ng = _frame_ok(b, n1, n, MSG_ID_HIL_GPS, _CRC_EXTRA_HIL_GPS)
    nv = _frame_ok(b, n1 + ng, n, MSG_ID_VISION_POSITION_ESTIMATE,
                   _CRC_EXTRA_VISION_POSITION_ESTIMATE)
    n2 = _frame_ok(b, n1 + ng + nv, n, MSG_ID_HIL_SENSOR, _CRC_EXTRA_HIL_SENSOR)
    if n2 == 0 or n1 + ng + nv + n2 != n:
        return bad
    p1, l1 = 10, min(int(b[1]), 64)
    p2, l2 = n1 + ng + nv + 10, min(int(b[n1 + ng + nv + 1]), 65)
    t1 = _get_uint(b, p1, l1, 0, 8)
    t2 = _get_uint(b, p2, l2, 0, 8)
    tg = _get_uint(b, n1 + 10, min(int(b[n1 + 1]), 39), 0, 8) if ng else 0
    pv, lv = n1 + ng + 10, min(int(b[n1 + ng + 1]), 117)
    tv = _get_uint(b, pv, lv, 0, 8) if nv else 0
    if t1 < 0 or t2 < 0 or tg < 0 or tv < 0 or t2 <= last_t_usec:  # (>= 2**63: general way)
        return bad
    v = LOCKSTEP_VISION
    if nv:
        for k in range(3):
            out[v + k] = _get_f32(b, pv, lv, 8 + 4 * k)
        out[v + 3] = _get_f32(b, pv, lv, 28)
        out[v + 4] = float(tv)
        unknown = math.isnan(_get_f32(b, pv, lv, 32))
        for k in range(4):
            out[v + 5 + k] = (math.nan if unknown
                              else _get_f32(b, pv, lv, 32 + 4 * VISION_COV_INDEX[k]))
        out[v + 9] = 1.0
    else:
        out[v + 9] = 0.0
    if ng:
        pg, lg = n1 + 10, min(int(b[n1 + 1]), 39)
        lat = units.dege7_to_deg(_get_int(b, pg, lg, 8, 4))
        lon = units.dege7_to_deg(_get_int(b, pg, lg, 12, 4))
        alt = units.mm_to_m(_get_int(b, pg, lg, 16, 4))
        g = LOCKSTEP_GPS
        out[g] = (lat - home[0]) * _RAD_PER_DEG_K * _EARTH_RADIUS_K
        out[g + 1] = (lon - home[1]) * _RAD_PER_DEG_K * home[3]
        out[g + 2] = home[2] - alt
        for k in range(3):
            out[g + 3 + k] = units.cm_s_to_m_s(_get_int(b, pg, lg, 26 + 2 * k, 2))
        out[g + 6] = _get_uint(b, pg, lg, 20, 2) * 1.0e-2
        out[g + 7] = _get_uint(b, pg, lg, 22, 2) * 1.0e-2
        out[g + 8] = float(tg)
        out[g + 9] = float(_get_uint(b, pg, lg, 34, 1))
        out[g + 10] = 1.0
        out[g + 11] = float(_get_uint(b, pg, lg, 35, 1))
    else:
        out[LOCKSTEP_GPS + 10] = 0.0
    for k in range(7):  # q, rates
        out[k] = _get_f32(b, p1, l1, 8 + 4 * k)
    lat = units.dege7_to_deg(_get_int(b, p1, l1, 36, 4))
    lon = units.dege7_to_deg(_get_int(b, p1, l1, 40, 4))
    alt = units.mm_to_m(_get_int(b, p1, l1, 44, 4))
    out[7] = (lat - home[0]) * _RAD_PER_DEG_K * _EARTH_RADIUS_K
    out[8] = (lon - home[1]) * _RAD_PER_DEG_K * home[3]
    out[9] = home[2] - alt
    for k in range(3):
        out[10 + k] = units.cm_s_to_m_s(_get_int(b, p1, l1, 48 + 2 * k, 2))
        out[13 + k] = units.mg_to_m_s2(_get_int(b, p1, l1, 58 + 2 * k, 2))
    ias = units.cm_s_to_m_s(_get_uint(b, p1, l1, 54, 2))
    tas = units.cm_s_to_m_s(_get_uint(b, p1, l1, 56, 2))
    for k in range(9):
        out[16 + k] = _get_f32(b, p2, l2, 8 + 4 * k)
    abs_p = units.hpa_to_pa(_get_f32(b, p2, l2, 44))
    diff_p = units.hpa_to_pa(_get_f32(b, p2, l2, 48))
    palt = _get_f32(b, p2, l2, 52)
    temp = _get_f32(b, p2, l2, 56)
    fu = _get_uint(b, p2, l2, 60, 4)
    sid = _get_uint(b, p2, l2, 64, 1)
    return True, t1, t2, fu, sid, abs_p, diff_p, palt, temp, ias, tas


@njit(cache=True)
def hil_actuator_controls_encode_kernel(b: Any, seq: int, sysid: int, compid: int, t_usec: int,
                                        rotor: Any, mode: int, flags: int) -> int:
    """``MavCodec.hil_actuator_controls(t_usec, rotor (then zeros to 16), mode, flags)`` at
    ``b[0:]``; its length, or WIRE_BAD (a value ``struct.pack('f')`` refuses)."""
    p = 10
    _put_uint(b, p, t_usec, 8)
    _put_uint(b, p + 8, flags, 8)
    for k in range(16):
        if not _put_f32(b, p + 16 + 4 * k, rotor[k] if k < rotor.shape[0] else 0.0):
            return WIRE_BAD
    b[p + 80] = mode
    return frame_kernel(b, 0, 81, MSG_ID_HIL_ACTUATOR_CONTROLS, _CRC_EXTRA_HIL_ACTUATOR_CONTROLS,
                        seq, sysid, compid)


# --- numba wire kernels: the autopilot's telemetry streams (autopilot.telemetry) ---------------
#
# One encoder per frequent stream, the same bytes as ``MavCodec.pack`` of the message class with
# the same field values (hence as pymavlink's ``cls(...).pack(mav)``): values in the generated
# ``fieldnames`` order, written in wire order at ``b[o:]``, framed by ``frame_kernel`` (CRC with
# crc_extra, trailing zeros truncated). They return the frame's length and never refuse a
# value: a float beyond float32 is sent as +-inf, an integer outside its field saturated to it
# (a telemetry value must not take the autopilot down). NaN and infinities pass through as
# ``struct.pack('f')`` writes them. tests/test_telemetry_fast.py checks each against pymavlink.

MSG_ID_ATTITUDE: int = dialect.MAVLINK_MSG_ID_ATTITUDE
MSG_ID_ATTITUDE_QUATERNION: int = dialect.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
MSG_ID_HIGHRES_IMU: int = dialect.MAVLINK_MSG_ID_HIGHRES_IMU
MSG_ID_LOCAL_POSITION_NED: int = dialect.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_ID_GLOBAL_POSITION_INT: int = dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_ID_POSITION_TARGET_LOCAL_NED: int = dialect.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
MSG_ID_ATTITUDE_TARGET: int = dialect.MAVLINK_MSG_ID_ATTITUDE_TARGET
MSG_ID_SERVO_OUTPUT_RAW: int = dialect.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
MSG_ID_ACTUATOR_OUTPUT_STATUS: int = dialect.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
MSG_ID_EULERFL_CONTROL: int = dialect.MAVLINK_MSG_ID_EULERFL_CONTROL

_TEL_CLASSES = {
    MSG_ID_ATTITUDE: (dialect.MAVLink_attitude_message, "<Iffffff"),
    MSG_ID_ATTITUDE_QUATERNION: (dialect.MAVLink_attitude_quaternion_message, "<Ifffffff4f"),
    MSG_ID_HIGHRES_IMU: (dialect.MAVLink_highres_imu_message, "<QfffffffffffffHB"),
    MSG_ID_LOCAL_POSITION_NED: (dialect.MAVLink_local_position_ned_message, "<Iffffff"),
    MSG_ID_POSITION_TARGET_LOCAL_NED: (dialect.MAVLink_position_target_local_ned_message,
                                       "<IfffffffffffHB"),
    MSG_ID_ATTITUDE_TARGET: (dialect.MAVLink_attitude_target_message, "<I4fffffB"),
    MSG_ID_SERVO_OUTPUT_RAW: (dialect.MAVLink_servo_output_raw_message, "<IHHHHHHHHBHHHHHHHH"),
    MSG_ID_ACTUATOR_OUTPUT_STATUS: (dialect.MAVLink_actuator_output_status_message, "<QI32f"),
    MSG_ID_WIND_MOMENT_ESTIMATE: (dialect.MAVLink_wind_moment_estimate_message, "<Q3f3f"),
    MSG_ID_EULERFL_CONTROL: (dialect.MAVLink_eulerfl_control_message, "<Q3ff3f3f4f3f"),
}
for _cls_t, _fmt_t in _TEL_CLASSES.values():
    if _cls_t.unpacker.format != _fmt_t:
        raise ImportError(f"protocols.mavlink: layout of {_cls_t.msgname} disagrees with dialect")
_CRC_EXTRA_ATTITUDE: int = dialect.MAVLink_attitude_message.crc_extra
_CRC_EXTRA_ATTITUDE_QUATERNION: int = dialect.MAVLink_attitude_quaternion_message.crc_extra
_CRC_EXTRA_HIGHRES_IMU: int = dialect.MAVLink_highres_imu_message.crc_extra
_CRC_EXTRA_LOCAL_POSITION_NED: int = dialect.MAVLink_local_position_ned_message.crc_extra
_CRC_EXTRA_GLOBAL_POSITION_INT: int = dialect.MAVLink_global_position_int_message.crc_extra
_CRC_EXTRA_POSITION_TARGET_LOCAL_NED: int = (
    dialect.MAVLink_position_target_local_ned_message.crc_extra)
_CRC_EXTRA_ATTITUDE_TARGET: int = dialect.MAVLink_attitude_target_message.crc_extra
_CRC_EXTRA_SERVO_OUTPUT_RAW: int = dialect.MAVLink_servo_output_raw_message.crc_extra
_CRC_EXTRA_ACTUATOR_OUTPUT_STATUS: int = dialect.MAVLink_actuator_output_status_message.crc_extra
_CRC_EXTRA_WIND_MOMENT_ESTIMATE: int = dialect.MAVLink_wind_moment_estimate_message.crc_extra
_CRC_EXTRA_EULERFL_CONTROL: int = dialect.MAVLink_eulerfl_control_message.crc_extra
_U32_MAX = 0xFFFFFFFF
_U16_MAX = 0xFFFF
_U64_MAX = 2**63 - 1  # (the int64 range: the kernels' integers)


def _crc_table() -> np.ndarray:
    """CRC-16/MCRF4XX of each byte value from 0 (``crc_x25_kernel`` a byte at a time)."""
    t = np.zeros(256, dtype=np.int64)
    for v in range(256):
        crc = 0
        for bit in range(8):
            crc = (crc >> 1) ^ 0x8408 if (crc ^ (v >> bit)) & 1 else crc >> 1
        t[v] = crc
    return t


_CRC_TABLE = _crc_table()


@intrinsic
def _float32_bits(typingctx: Any, x: Any) -> Any:
    """The bits of ``x`` rounded to float32 (``fptrunc``, as storing into a float32 array, then a
    bit cast)."""
    if not isinstance(x, nbtypes.Float):
        return None

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        v = args[0]
        if x.bitwidth != 32:
            v = builder.fptrunc(v, llir.FloatType())
        return builder.bitcast(v, llir.IntType(32))

    return nbtypes.uint32(x), codegen


@intrinsic
def _f32_from_bits(typingctx: Any, u: Any) -> Any:
    """The float32 whose bits are the low 32 bits of the integer ``u`` (a bit cast)."""
    if not isinstance(u, nbtypes.Integer):
        return None

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        v = args[0]
        if u.bitwidth != 32:  # type: ignore[attr-defined]
            v = builder.trunc(v, llir.IntType(32))
        return builder.bitcast(v, llir.FloatType())

    return nbtypes.float32(u), codegen


@njit(cache=True)
def _put_f32(b: Any, o: int, x: float) -> bool:
    """float32 little endian at ``o`` (rounded as ``struct.pack('f')``); False where
    ``struct.pack('f')`` raises (a finite value beyond float32)."""
    u: int = _float32_bits(x)  # type: ignore[call-arg]  # (numba supplies typingctx)
    if (u & 0x7FFFFFFF) == 0x7F800000 and not math.isinf(x):
        return False
    b[o] = u & 0xFF
    b[o + 1] = (u >> 8) & 0xFF
    b[o + 2] = (u >> 16) & 0xFF
    b[o + 3] = (u >> 24) & 0xFF
    return True


@njit(cache=True)
def _put_f32s(b: Any, o: int, x: Any, n: int) -> bool:
    """``n`` float32 at ``b[o:]`` from ``x[:n]``, zeros past ``len(x)``; False as ``_put_f32``."""
    ok = True
    for k in range(n):
        ok &= _put_f32(b, o + 4 * k, x[k] if k < x.shape[0] else 0.0)
    return ok


@njit(cache=True)
def _put_f32_sat(b: Any, o: int, x: float) -> None:
    """float32 little endian at ``o``, rounded as ``struct.pack('f')``; a finite value beyond
    float32 is +-inf (the rounding's own result: a telemetry value never fails the frame)."""
    u: int = _float32_bits(x)  # type: ignore[call-arg]  # (numba supplies typingctx)
    b[o] = u & 0xFF
    b[o + 1] = (u >> 8) & 0xFF
    b[o + 2] = (u >> 16) & 0xFF
    b[o + 3] = (u >> 24) & 0xFF


@njit(cache=True)
def _put_f32s_sat(b: Any, o: int, x: Any, n: int) -> None:
    """``n`` float32 at ``b[o:]`` from ``x[:n]``, zeros past ``len(x)``, as ``_put_f32_sat``."""
    for k in range(n):
        _put_f32_sat(b, o + 4 * k, x[k] if k < x.shape[0] else 0.0)


@njit(cache=True)
def attitude_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                           time_boot_ms: int, roll: float, pitch: float, yaw: float,
                           rollspeed: float, pitchspeed: float, yawspeed: float) -> int:
    """ATTITUDE at ``b[o:]``; its length."""
    time_boot_ms = _sat(time_boot_ms, 0, _U32_MAX)
    p = o + 10
    _put_uint(b, p, time_boot_ms, 4)
    _put_f32_sat(b, p + 4, roll)
    _put_f32_sat(b, p + 8, pitch)
    _put_f32_sat(b, p + 12, yaw)
    _put_f32_sat(b, p + 16, rollspeed)
    _put_f32_sat(b, p + 20, pitchspeed)
    _put_f32_sat(b, p + 24, yawspeed)
    return frame_kernel(b, o, 28, MSG_ID_ATTITUDE, _CRC_EXTRA_ATTITUDE, seq, sysid, compid)


@njit(cache=True)
def attitude_quaternion_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                      time_boot_ms: int, q: Any, rollspeed: float,
                                      pitchspeed: float, yawspeed: float,
                                      repr_offset_q: Any) -> int:
    """ATTITUDE_QUATERNION (``q`` = q1..q4, ``repr_offset_q`` 4, fewer are zero-padded) at
    ``b[o:]``; its length."""
    time_boot_ms = _sat(time_boot_ms, 0, _U32_MAX)
    p = o + 10
    _put_uint(b, p, time_boot_ms, 4)
    _put_f32s_sat(b, p + 4, q, 4)
    _put_f32_sat(b, p + 20, rollspeed)
    _put_f32_sat(b, p + 24, pitchspeed)
    _put_f32_sat(b, p + 28, yawspeed)
    _put_f32s_sat(b, p + 32, repr_offset_q, 4)
    return frame_kernel(b, o, 48, MSG_ID_ATTITUDE_QUATERNION, _CRC_EXTRA_ATTITUDE_QUATERNION,
                      seq, sysid, compid)


@njit(cache=True)
def highres_imu_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                              time_usec: int, acc: Any, gyro: Any, mag: Any,
                              abs_pressure: float, diff_pressure: float, pressure_alt: float,
                              temperature: float, fields_updated: int, sensor_id: int) -> int:
    """HIGHRES_IMU (``acc``, ``gyro``, ``mag`` x, y, z; pressures in hPa, as on the wire) at
    ``b[o:]``; its length."""
    time_usec = _sat(time_usec, 0, _U64_MAX)
    fields_updated = _sat(fields_updated, 0, _U16_MAX)
    sensor_id = _sat(sensor_id, 0, 0xFF)
    p = o + 10
    _put_uint(b, p, time_usec, 8)
    _put_f32s_sat(b, p + 8, acc, 3)
    _put_f32s_sat(b, p + 20, gyro, 3)
    _put_f32s_sat(b, p + 32, mag, 3)
    _put_f32_sat(b, p + 44, abs_pressure)
    _put_f32_sat(b, p + 48, diff_pressure)
    _put_f32_sat(b, p + 52, pressure_alt)
    _put_f32_sat(b, p + 56, temperature)
    _put_uint(b, p + 60, fields_updated, 2)
    b[p + 62] = sensor_id
    return frame_kernel(b, o, 63, MSG_ID_HIGHRES_IMU, _CRC_EXTRA_HIGHRES_IMU, seq, sysid, compid)


@njit(cache=True)
def local_position_ned_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                     time_boot_ms: int, x: float, y: float, z: float,
                                     vx: float, vy: float, vz: float) -> int:
    """LOCAL_POSITION_NED at ``b[o:]``; its length."""
    time_boot_ms = _sat(time_boot_ms, 0, _U32_MAX)
    p = o + 10
    _put_uint(b, p, time_boot_ms, 4)
    _put_f32_sat(b, p + 4, x)
    _put_f32_sat(b, p + 8, y)
    _put_f32_sat(b, p + 12, z)
    _put_f32_sat(b, p + 16, vx)
    _put_f32_sat(b, p + 20, vy)
    _put_f32_sat(b, p + 24, vz)
    return frame_kernel(b, o, 28, MSG_ID_LOCAL_POSITION_NED, _CRC_EXTRA_LOCAL_POSITION_NED,
                      seq, sysid, compid)


@njit(cache=True)
def _put_int_sat(b: Any, o: int, v: float, limit: int, n: int) -> None:
    """``round(v)`` saturated to +-``limit`` (NaN: 0) as an ``n``-byte signed integer."""
    k = 0
    if v >= limit:
        k = limit
    elif v <= -limit:
        k = -limit
    elif v == v:
        k = round(v)
    _put_uint(b, o, k, n)


@njit(cache=True)
def global_position_int_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                      time_boot_ms: int, p_ned: Any, v_ned: Any,
                                      home_z_ned: float, yaw_rad: float, origin: Any) -> int:
    """GLOBAL_POSITION_INT of the local NED position ``p_ned`` and velocity ``v_ned`` (m,
    m/s) about ``origin`` (lat deg, lon deg, alt m AMSL, m per rad of longitude: the
    flat-earth model of ``protocols.units``), relative altitude above ``home_z_ned``, heading
    from ``yaw_rad`` at ``b[o:]``; its length. Values a field cannot hold saturate."""
    lat = (origin[0] + p_ned[0] * _DEG_PER_RAD_K / _EARTH_RADIUS_K) * 1.0e7
    lon = (origin[1] + p_ned[1] * _DEG_PER_RAD_K / origin[3]) * 1.0e7
    alt = (origin[2] - p_ned[2]) * 1000.0
    rel = (home_z_ned - p_ned[2]) * 1000.0
    p = o + 10
    _put_uint(b, p, _sat(time_boot_ms, 0, _U32_MAX), 4)
    _put_int_sat(b, p + 4, lat, 2147483647, 4)
    _put_int_sat(b, p + 8, lon, 2147483647, 4)
    _put_int_sat(b, p + 12, alt, 2147483647, 4)
    _put_int_sat(b, p + 16, rel, 2147483647, 4)
    for k in range(3):
        _put_int_sat(b, p + 20 + 2 * k, v_ned[k] * 100.0, 32767, 2)
    hdg = 65535
    if math.isfinite(yaw_rad):
        hdg = round(yaw_rad * (18000.0 / math.pi)) % 36000  # (units.rad_to_cdeg)
    _put_uint(b, p + 26, hdg, 2)
    return frame_kernel(b, o, 28, MSG_ID_GLOBAL_POSITION_INT, _CRC_EXTRA_GLOBAL_POSITION_INT,
                        seq, sysid, compid)


@njit(cache=True)
def position_target_local_ned_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                            time_boot_ms: int, coordinate_frame: int,
                                            type_mask: int, pva: Any, yaw: float,
                                            yaw_rate: float) -> int:
    """POSITION_TARGET_LOCAL_NED (``pva`` = x, y, z, vx, vy, vz, afx, afy, afz) at ``b[o:]``;
    its length."""
    time_boot_ms = _sat(time_boot_ms, 0, _U32_MAX)
    type_mask = _sat(type_mask, 0, _U16_MAX)
    coordinate_frame = _sat(coordinate_frame, 0, 0xFF)
    p = o + 10
    _put_uint(b, p, time_boot_ms, 4)
    _put_f32s_sat(b, p + 4, pva, 9)
    _put_f32_sat(b, p + 40, yaw)
    _put_f32_sat(b, p + 44, yaw_rate)
    _put_uint(b, p + 48, type_mask, 2)
    b[p + 50] = coordinate_frame
    return frame_kernel(b, o, 51, MSG_ID_POSITION_TARGET_LOCAL_NED,
                      _CRC_EXTRA_POSITION_TARGET_LOCAL_NED, seq, sysid, compid)


@njit(cache=True)
def attitude_target_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                  time_boot_ms: int, type_mask: int, q: Any,
                                  body_roll_rate: float, body_pitch_rate: float,
                                  body_yaw_rate: float, thrust: float) -> int:
    """ATTITUDE_TARGET at ``b[o:]``; its length."""
    time_boot_ms = _sat(time_boot_ms, 0, _U32_MAX)
    type_mask = _sat(type_mask, 0, 0xFF)
    p = o + 10
    _put_uint(b, p, time_boot_ms, 4)
    _put_f32s_sat(b, p + 4, q, 4)
    _put_f32_sat(b, p + 20, body_roll_rate)
    _put_f32_sat(b, p + 24, body_pitch_rate)
    _put_f32_sat(b, p + 28, body_yaw_rate)
    _put_f32_sat(b, p + 32, thrust)
    b[p + 36] = type_mask
    return frame_kernel(b, o, 37, MSG_ID_ATTITUDE_TARGET, _CRC_EXTRA_ATTITUDE_TARGET, seq,
                      sysid, compid)


@njit(cache=True)
def servo_output_raw_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                   time_usec: int, port: int, servo: Any) -> int:
    """SERVO_OUTPUT_RAW (``servo`` = servo1_raw.., zero-padded to 16) at ``b[o:]``; its
    length."""
    time_usec = _sat(time_usec, 0, _U32_MAX)
    port = _sat(port, 0, 0xFF)
    p = o + 10
    _put_uint(b, p, time_usec, 4)
    for k in range(16):
        # wire order: servo1..8, port, servo9..16
        q = p + 4 + 2 * k + (1 if k >= 8 else 0)
        _put_uint(b, q, _sat(servo[k], 0, _U16_MAX) if k < servo.shape[0] else 0, 2)
    b[p + 20] = port
    return frame_kernel(b, o, 37, MSG_ID_SERVO_OUTPUT_RAW, _CRC_EXTRA_SERVO_OUTPUT_RAW, seq,
                      sysid, compid)


@njit(cache=True)
def actuator_output_status_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                         time_usec: int, active: int, actuator: Any) -> int:
    """ACTUATOR_OUTPUT_STATUS (``actuator`` zero-padded to 32) at ``b[o:]``; its length."""
    time_usec = _sat(time_usec, 0, _U64_MAX)
    active = _sat(active, 0, _U32_MAX)
    p = o + 10
    _put_uint(b, p, time_usec, 8)
    _put_uint(b, p + 8, active, 4)
    _put_f32s_sat(b, p + 12, actuator, 32)
    return frame_kernel(b, o, 140, MSG_ID_ACTUATOR_OUTPUT_STATUS,
                      _CRC_EXTRA_ACTUATOR_OUTPUT_STATUS, seq, sysid, compid)


@njit(cache=True)
def wind_moment_estimate_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                       time_usec: int, estimate: Any, truth: Any) -> int:
    """WIND_MOMENT_ESTIMATE at ``b[o:]``; its length."""
    time_usec = _sat(time_usec, 0, _U64_MAX)
    p = o + 10
    _put_uint(b, p, time_usec, 8)
    _put_f32s_sat(b, p + 8, estimate, 3)
    _put_f32s_sat(b, p + 20, truth, 3)
    return frame_kernel(b, o, 32, MSG_ID_WIND_MOMENT_ESTIMATE, _CRC_EXTRA_WIND_MOMENT_ESTIMATE,
                      seq, sysid, compid)


@njit(cache=True)
def eulerfl_control_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                  time_usec: int, ref_p_ned: Any, ref_yaw: float,
                                  ypr_desired: Any, s: Any, u: Any, p_obs_ned: Any) -> int:
    """EULERFL_CONTROL at ``b[o:]``; its length."""
    time_usec = _sat(time_usec, 0, _U64_MAX)
    p = o + 10
    _put_uint(b, p, time_usec, 8)
    _put_f32s_sat(b, p + 8, ref_p_ned, 3)
    _put_f32_sat(b, p + 20, ref_yaw)
    _put_f32s_sat(b, p + 24, ypr_desired, 3)
    _put_f32s_sat(b, p + 36, s, 3)
    _put_f32s_sat(b, p + 48, u, 4)
    _put_f32s_sat(b, p + 64, p_obs_ned, 3)
    return frame_kernel(b, o, 76, MSG_ID_EULERFL_CONTROL, _CRC_EXTRA_EULERFL_CONTROL, seq, sysid,
                      compid)


def decode_hil_sensor(msg: MavMessage) -> HilSensor:
    """HIL_SENSOR message to SI (hPa -> Pa)."""
    return _hil_sensor_si([getattr(msg, name) for name in _N_HIL_SENSOR])


def decode_hil_state_quaternion(msg: MavMessage, home: Home = DEFAULT_HOME) -> HilStateQuaternion:
    """HIL_STATE_QUATERNION message to SI; position as local NED about ``home``."""
    m = msg
    t = (
        m.time_usec, *m.attitude_quaternion, m.rollspeed, m.pitchspeed, m.yawspeed, m.lat, m.lon,
        m.alt, m.vx, m.vy, m.vz, m.ind_airspeed, m.true_airspeed, m.xacc, m.yacc, m.zacc,
    )  # fmt: skip
    return _hil_state_quaternion_si(t, home)


def decode_hil_gps(msg: MavMessage, home: Home = DEFAULT_HOME) -> HilGps:
    """HIL_GPS message to SI; position as local NED about ``home``; yaw None if 0 (unknown)."""
    return _hil_gps_si([getattr(msg, name) for name in _N_HIL_GPS], home)


def decode_hil_actuator_controls(msg: MavMessage) -> HilActuatorControls:
    """HIL_ACTUATOR_CONTROLS message to a dataclass (controls as a float64 array of 16)."""
    return _hil_actuator_controls_si((msg.time_usec, msg.flags, *msg.controls, msg.mode))


def decode_wind_moment_estimate(msg: MavMessage) -> WindMomentEstimate:
    """WIND_MOMENT_ESTIMATE message to a dataclass (N m, body FRD; truth NaN if unknown)."""
    return _wind_moment_estimate_si((msg.time_usec, *msg.estimate, *msg.truth))


__all__ = [
    "HilActuatorControls",
    "HilGps",
    "HilSensor",
    "HilStateQuaternion",
    "MavCodec",
    "MavMessage",
    "ParseStats",
    "WindMomentEstimate",
    "decode_hil_actuator_controls",
    "decode_hil_gps",
    "decode_hil_sensor",
    "decode_hil_state_quaternion",
    "decode_wind_moment_estimate",
]


# --- the simulator's truth link: its per-frame pair (HIL_STATE_QUATERNION re-framed, ODOMETRY) ---

MSG_ID_ODOMETRY: int = dialect.MAVLINK_MSG_ID_ODOMETRY
_CRC_EXTRA_ODOMETRY: int = dialect.MAVLink_odometry_message.crc_extra
if dialect.MAVLink_odometry_message.unpacker.format != "<Qfff4fffffff21f21fBBBBb":
    raise ImportError("protocols.mavlink: layout of ODOMETRY disagrees with dialect")
_MAV_FRAME_LOCAL_NED_K: int = dialect.MAV_FRAME_LOCAL_NED
_MAV_ESTIMATOR_TYPE_UNKNOWN_K: int = dialect.MAV_ESTIMATOR_TYPE_UNKNOWN


@njit(cache=True)
def reframe_kernel(b: Any, o: int, src: Any, s: int, seq: int, sysid: int, compid: int) -> int:
    """``MavCodec.reframe`` of the unsigned MAVLink 2 HIL_STATE_QUATERNION frame at
    ``src[s:]`` (with ``seq``, ``sysid``, ``compid``; the CRC recomputed) written at ``b[o:]``
    (``b`` may be ``src``, not overlapping); its length, or WIRE_BAD (not an unsigned MAVLink 2
    HIL_STATE_QUATERNION)."""
    msgid = src[s + 7] | (src[s + 8] << 8) | (src[s + 9] << 16)
    if (src[s] != _STX_V2 or src[s + 2] & _IFLAG_SIGNED
            or msgid != MSG_ID_HIL_STATE_QUATERNION):
        return WIRE_BAD
    plen = src[s + 1]
    for i in range(plen):
        b[o + 10 + i] = src[s + 10 + i]
    return frame_kernel(b, o, plen, MSG_ID_HIL_STATE_QUATERNION, _CRC_EXTRA_HIL_STATE_QUATERNION,
                      seq, sysid, compid)


MSG_ID_ESTIMATOR_STATUS: int = dialect.MAVLINK_MSG_ID_ESTIMATOR_STATUS
_CRC_EXTRA_ESTIMATOR_STATUS: int = dialect.MAVLink_estimator_status_message.crc_extra


@njit(cache=True)
def odometry_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int, time_usec: int,
                           frame_id: int, child_frame_id: int, p_ned: Any, q_wxyz: Any,
                           v_ned: Any, omega_frd: Any, pose_cov: Any, vel_cov: Any,
                           reset_counter: int, estimator_type: int, quality: int) -> int:
    """ODOMETRY of an estimate: its frames (MAV_FRAME_*), position ``p_ned`` (m), ``q_wxyz``,
    velocity ``v_ned`` (m/s), ``omega_frd`` (rad/s), ``pose_cov`` and ``vel_cov`` (21 each: the
    upper triangle, row-major, of the 6 x 6 covariances), reset counter, MAV_ESTIMATOR_TYPE,
    quality (%) at ``b[o:]``; its length. Integers outside their field are saturated."""
    p = o + 10
    _put_uint(b, p, max(time_usec, 0), 8)
    _put_f32s_sat(b, p + 8, p_ned, 3)
    _put_f32s_sat(b, p + 20, q_wxyz, 4)
    _put_f32s_sat(b, p + 36, v_ned, 3)
    _put_f32s_sat(b, p + 48, omega_frd, 3)
    _put_f32s_sat(b, p + 60, pose_cov, 21)
    _put_f32s_sat(b, p + 144, vel_cov, 21)
    b[p + 228] = _sat(frame_id, 0, 255)
    b[p + 229] = _sat(child_frame_id, 0, 255)
    b[p + 230] = _sat(reset_counter, 0, 255)
    b[p + 231] = _sat(estimator_type, 0, 255)
    b[p + 232] = _sat(quality, 0, 127)
    return frame_kernel(b, o, 233, MSG_ID_ODOMETRY, _CRC_EXTRA_ODOMETRY, seq, sysid, compid)


@njit(cache=True)
def estimator_status_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                   time_usec: int, ratios: Any, pos_horiz_accuracy_m: float,
                                   pos_vert_accuracy_m: float, flags: int) -> int:
    """ESTIMATOR_STATUS: ``ratios`` = (vel, pos_horiz, pos_vert, mag, hagl, tas) test
    ratios, the 1-sigma accuracies (m) and the ESTIMATOR_STATUS_FLAGS at ``b[o:]``; its
    length. Integers outside their field are saturated."""
    p = o + 10
    _put_uint(b, p, max(time_usec, 0), 8)
    _put_f32s_sat(b, p + 8, ratios, 6)
    _put_f32_sat(b, p + 32, pos_horiz_accuracy_m)
    _put_f32_sat(b, p + 36, pos_vert_accuracy_m)
    _put_uint(b, p + 40, _sat(flags, 0, 65535), 2)
    return frame_kernel(b, o, 42, MSG_ID_ESTIMATOR_STATUS, _CRC_EXTRA_ESTIMATOR_STATUS, seq,
                        sysid, compid)


MSG_ID_EXTENDED_SYS_STATE: int = dialect.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
_CRC_EXTRA_EXTENDED_SYS_STATE: int = dialect.MAVLink_extended_sys_state_message.crc_extra
if dialect.MAVLink_extended_sys_state_message.unpacker.format != "<BB":
    raise ImportError("protocols.mavlink: layout of EXTENDED_SYS_STATE disagrees with dialect")


@njit(cache=True)
def extended_sys_state_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                     vtol_state: int, landed_state: int) -> int:
    """EXTENDED_SYS_STATE (MAV_VTOL_STATE, MAV_LANDED_STATE) at ``b[o:]``; its length."""
    p = o + 10
    b[p] = _sat(vtol_state, 0, 255)
    b[p + 1] = _sat(landed_state, 0, 255)
    return frame_kernel(b, o, 2, MSG_ID_EXTENDED_SYS_STATE, _CRC_EXTRA_EXTENDED_SYS_STATE, seq,
                        sysid, compid)


@njit(cache=True)
def odometry_truth_encode_kernel(b: Any, o: int, seq: int, sysid: int, compid: int,
                                 time_usec: int, x: Any) -> int:
    """ODOMETRY as the simulator's truth link packs it (``SimulatorCore._odometry``: frame and
    child frame MAV_FRAME_LOCAL_NED, ``x`` the plant state: position ``x[0:3]``, velocity
    ``x[3:6]``, quaternion ``x[6:10]``, rates ``x[10:13]``; NaN covariances, reset counter 0,
    MAV_ESTIMATOR_TYPE_UNKNOWN, quality 100) at ``b[o:]``; its length, or WIRE_BAD."""
    if time_usec < 0:
        return WIRE_BAD
    p = o + 10
    _put_uint(b, p, time_usec, 8)
    ok = _put_f32s(b, p + 8, x[0:3], 3)
    ok &= _put_f32s(b, p + 20, x[6:10], 4)
    ok &= _put_f32s(b, p + 36, x[3:6], 3)
    ok &= _put_f32s(b, p + 48, x[10:13], 3)
    if not ok:
        return WIRE_BAD
    for k in range(42):
        _put_f32(b, p + 60 + 4 * k, math.nan)
    b[p + 228] = _MAV_FRAME_LOCAL_NED_K
    b[p + 229] = _MAV_FRAME_LOCAL_NED_K
    b[p + 230] = 0
    b[p + 231] = _MAV_ESTIMATOR_TYPE_UNKNOWN_K
    b[p + 232] = 100
    return frame_kernel(b, o, 233, MSG_ID_ODOMETRY, _CRC_EXTRA_ODOMETRY, seq, sysid, compid)

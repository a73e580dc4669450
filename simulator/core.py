"""The simulator process's pure core: plant + sensors + frame counter + codecs, no sockets.

Rules kept here (docs/PROTOCOL.md, "Simulator <-> autopilot" and "Simulator -> ground station"):

- Frame ``k`` has ``time_usec = k * dt_usec`` with ``dt_usec = round(1e6 / imu_rate_hz)``; the
  plant integrates exactly ``dt_usec * 1e-6`` s per frame, so sim time never drifts off the grid.
- ``next_frame()`` returns the current frame's messages in wire order: HIL_STATE_QUATERNION
  (truth), HIL_GPS when enabled and fresh (the sensor suite's 10 Hz grid), HIL_SENSOR with
  ``fields_updated`` from the suite's fresh bits (accel + gyro always, mag, baro = abs_pressure +
  pressure_alt + temperature). The sensors are sampled once per frame: calling it again before
  the frame advances returns the same bytes (the lockstep resend is "frame t unchanged").
- Lockstep: ``apply_actuators(msg)`` advances the plant by one frame with ``controls[0..3]`` and
  ``armed = mode & MAV_MODE_FLAG_SAFETY_ARMED`` only when ``msg.time_usec`` is the current frame's
  and that frame was produced; any other reply (stale, duplicate, early) changes nothing.
- Real time: ``hold_actuators(msg)`` keeps the newest controls, ``advance()`` integrates one
  frame with them (never waiting for a reply).
- ``truth_messages(time_usec)`` is what is due on the truth link at that sim time:
  STATUSTEXT for queued events ("simulator started", "takeoff", "touchdown", "crash: ..."),
  HIL_STATE_QUATERNION at ``truth_rate_hz`` and WIND_MOMENT_ESTIMATE (estimate NaN, truth = the
  plant's constant disturbance moment) at 1 Hz, each on its grid of sim time. The truth link has
  its own codec (its own sequence numbers).

The acceleration in HIL_STATE_QUATERNION is the specific force ``R^T (a_ned - g e3)`` (FRD, what
an ideal accelerometer reads), the same quantity HIL_SENSOR carries.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from protocols.dialect import eulerfl as dialect
from protocols.mavlink import (
    HIL_SENSOR_UPDATED_BARO,
    HIL_SENSOR_UPDATED_IMU,
    HIL_SENSOR_UPDATED_MAG,
    MAV_MODE_FLAG_SAFETY_ARMED,
    HilActuatorControls,
    MavCodec,
)
from protocols.units import DEFAULT_HOME, Home
from protocols.vehicle import VehicleParams
from simulator.plant import Plant, PlantConfig
from simulator.sensors import Fresh, SensorConfig, SensorSuite

SYSTEM_ID = 1
COMPONENT_ID = dialect.MAV_COMP_ID_USER1  # 25
MAX_IMU_RATE_HZ = 1000.0
STATUSTEXT_CHUNK = 50  # bytes of text per STATUSTEXT (longer texts are chunked, MAVLink 2)

_FRESH_MAG = int(Fresh.MAG)
_FRESH_BARO = int(Fresh.BARO)
_FRESH_GPS = int(Fresh.GPS)


class SimulatorCore:
    """One simulated vehicle behind the HIL link. Pure: no sockets, clocks or threads.

    ``vehicle``/``plant_config`` build the ``Plant``; ``sensor_config`` (default realistic) the
    ``SensorSuite`` driven by ``rng`` (default ``default_rng(0)``); ``gps`` adds HIL_GPS frames.
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        plant_config: PlantConfig = PlantConfig(),  # noqa: B008 (frozen, immutable default)
        sensor_config: SensorConfig | None = None,
        *,
        imu_rate_hz: float = 250.0,
        truth_rate_hz: float = 100.0,
        gps: bool = False,
        rng: np.random.Generator | None = None,
        home: Home = DEFAULT_HOME,
    ) -> None:
        if not (math.isfinite(imu_rate_hz) and 0.0 < imu_rate_hz <= MAX_IMU_RATE_HZ):
            raise ValueError(f"imu rate must be in (0, {MAX_IMU_RATE_HZ:g}] Hz, got {imu_rate_hz}")
        if not (math.isfinite(truth_rate_hz) and truth_rate_hz > 0.0):
            raise ValueError(f"truth rate must be positive and finite, got {truth_rate_hz}")
        self.dt_usec = round(1e6 / imu_rate_hz)
        self.dt_s = self.dt_usec * 1e-6
        self.truth_period_usec = max(1, round(1e6 / truth_rate_hz))
        self.gps = gps
        self.home = home
        self.plant = Plant(vehicle, plant_config)
        base = SensorConfig() if sensor_config is None else sensor_config
        self.sensors = SensorSuite(
            replace(base, imu_rate_hz=imu_rate_hz),
            np.random.default_rng(0) if rng is None else rng,
        )
        self.codec = MavCodec(SYSTEM_ID, COMPONENT_ID, home=home)
        self.truth_codec = MavCodec(SYSTEM_ID, COMPONENT_ID, home=home)
        self._disturbance = [float(v) for v in plant_config.disturbance_moment_frd_nm]
        self._nan3 = [math.nan] * 3
        self._k = 0  # index of the current frame
        self._frame: list[bytes] | None = None  # the current frame, once produced
        self._cmd = np.zeros(4)
        self._armed = False
        self._on_ground = self.plant.on_ground
        self._crashed = self.plant.crashed
        self._truth_tick = -1
        self._wind_tick = -1
        self._events: list[tuple[int, str]] = []
        self._text_id = 0
        # counters
        self.stale_replies = 0
        self.bad_controls = 0
        self.post_event(
            f"simulator started: {vehicle.name}, {imu_rate_hz:g} Hz", dialect.MAV_SEVERITY_INFO
        )

    # -- time -------------------------------------------------------------------------------------

    @property
    def frame_index(self) -> int:
        """Index ``k`` of the current frame (= frames integrated so far)."""
        return self._k

    @property
    def time_usec(self) -> int:
        """Sim time of the current frame, us (the plant's state is at this time)."""
        return self._k * self.dt_usec

    @property
    def t_s(self) -> float:
        return self._k * self.dt_usec * 1e-6

    # -- HIL link ---------------------------------------------------------------------------------

    def next_frame(self) -> list[bytes]:
        """The current frame's messages (HIL_STATE_QUATERNION, [HIL_GPS], HIL_SENSOR), each one
        MAVLink 2 frame. Sampled on the first call per frame; later calls return the same list."""
        frame = self._frame
        if frame is not None:
            return frame
        t_usec = self._k * self.dt_usec
        pl = self.plant
        x = pl.state  # one copy: the sensor kernel reads views of it
        f_frd = pl.specific_force_frd
        s = self.sensors.sample(t_usec * 1e-6, x[0:3], x[3:6], x[6:10], x[10:13], f_frd)
        xl = x.tolist()  # the encoders convert Python floats fastest
        codec = self.codec
        frame = [codec.hil_state_quaternion(t_usec, xl[6:10], xl[10:13], xl[0:3], xl[3:6],
                                            f_frd.tolist(), self.home)]
        fresh = s.fresh
        if self.gps and fresh & _FRESH_GPS:
            frame.append(codec.hil_gps(t_usec, s.gps_p_ned_m.tolist(), s.gps_v_ned_m_s.tolist(),
                                       self.home))
        fields = HIL_SENSOR_UPDATED_IMU
        if fresh & _FRESH_MAG:
            fields |= HIL_SENSOR_UPDATED_MAG
        if fresh & _FRESH_BARO:
            fields |= HIL_SENSOR_UPDATED_BARO
        frame.append(codec.hil_sensor(
            t_usec, s.accel_frd_m_s2.tolist(), s.gyro_frd_rad_s.tolist(),
            s.mag_frd_gauss.tolist(), s.abs_pressure_pa,
            s.pressure_alt_m, s.temperature_degc, fields,
        ))  # fmt: skip
        self._frame = frame
        return frame

    def apply_actuators(self, msg: HilActuatorControls) -> bool:
        """Lockstep reply. True when ``msg`` answers the current (produced) frame: the plant then
        advanced one frame with its controls. Otherwise nothing changes (stale/duplicate)."""
        if self._frame is None or msg.time_usec != self._k * self.dt_usec:
            self.stale_replies += 1
            return False
        self.hold_actuators(msg)
        self.advance()
        return True

    def hold_actuators(self, msg: HilActuatorControls) -> None:
        """Keep ``controls[0..3]`` and the armed flag of ``msg`` for the next ``advance``."""
        self._cmd[:] = msg.controls[:4]
        self._armed = bool(msg.mode & MAV_MODE_FLAG_SAFETY_ARMED)

    def advance(self) -> None:
        """Integrate ``[t, t + dt)`` with the held controls and move to the next frame.
        Non-finite commands are taken as 0 (motor off) and counted in ``bad_controls``."""
        pl = self.plant
        try:
            pl.step(self._cmd, self.dt_s, self._armed)
        except ValueError:  # the kernel rejects non-finite commands before touching anything
            self.bad_controls += 1
            self._cmd[~np.isfinite(self._cmd)] = 0.0
            pl.step(self._cmd, self.dt_s, self._armed)
        self._k += 1
        self._frame = None
        on_ground = pl.on_ground
        if on_ground != self._on_ground:
            self._on_ground = on_ground
            if pl.crashed and not self._crashed:
                self._crashed = True
                self.post_event(f"crash: {pl.crash_reason}", dialect.MAV_SEVERITY_CRITICAL)
            elif not self._crashed:
                self.post_event("touchdown" if on_ground else "takeoff",
                                dialect.MAV_SEVERITY_INFO)

    @property
    def controls(self) -> tuple[np.ndarray, bool]:
        """The held rotor commands (copy) and armed flag."""
        return self._cmd.copy(), self._armed

    # -- truth link -------------------------------------------------------------------------------

    def post_event(self, text: str, severity: int = dialect.MAV_SEVERITY_INFO) -> None:
        """Queue a STATUSTEXT for the truth link (sent by the next ``truth_messages``)."""
        self._events.append((severity, text))

    def truth_messages(self, time_usec: int) -> list[bytes]:
        """Truth-link frames due at sim time ``time_usec`` (call once per frame with the
        current frame's time: the state sent is the plant's current state)."""
        out: list[bytes] = []
        if self._events:
            for severity, text in self._events:
                out.extend(self._statustext(severity, text))
            self._events.clear()
        tick = time_usec // self.truth_period_usec
        if tick != self._truth_tick:
            self._truth_tick = tick
            x = self.plant.state.tolist()
            out.append(self.truth_codec.hil_state_quaternion(
                time_usec, x[6:10], x[10:13], x[0:3], x[3:6],
                self.plant.specific_force_frd.tolist(), self.home,
            ))  # fmt: skip
        wtick = time_usec // 1_000_000
        if wtick != self._wind_tick:
            self._wind_tick = wtick
            out.append(self.truth_codec.wind_moment_estimate(time_usec, self._nan3,
                                                             self._disturbance))
        return out

    def _statustext(self, severity: int, text: str) -> list[bytes]:
        raw = text.encode("utf-8", "replace")
        if len(raw) <= STATUSTEXT_CHUNK:
            return [self.truth_codec.encode(self.truth_codec.mav.statustext_encode(severity, raw))]
        # MAVLink 2 chunking: same nonzero id, chunk_seq 0, 1, ...; a chunk shorter than 50
        # bytes (possibly empty) ends the text.
        self._text_id = self._text_id % 65535 + 1
        chunks = [raw[i : i + STATUSTEXT_CHUNK] for i in range(0, len(raw), STATUSTEXT_CHUNK)]
        if len(chunks[-1]) == STATUSTEXT_CHUNK:
            chunks.append(b"")
        mav = self.truth_codec.mav
        return [
            self.truth_codec.encode(mav.statustext_encode(severity, c, self._text_id, i))
            for i, c in enumerate(chunks)
        ]

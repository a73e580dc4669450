"""The simulator process's pure core: plant + sensors + frame counter + codecs, no sockets.

Every frame is ``simulator.frame.run_frame`` (the reply read, the plant stepped, the sensors
sampled, the frame and the truth link's per-frame messages encoded; its rules are listed
there); this class holds its state record and buffers and does what the frame returns as an
event: a STATUSTEXT on the truth link ("simulator started", "on a stand: ...", "stand
released: ...", "takeoff", "touchdown", "crash: ..."), a refill of the sensor suite's random
normals, a frame the wire cannot carry (``FrameEncodeError``).

- Frame ``k`` has ``time_usec = k * dt_usec`` with ``dt_usec = round(1e6 / imu_rate_hz)``.
- ``datagram()`` is the current frame (sampled once per frame: calling it again before the
  frame advances returns the same bytes, the lockstep resend is "frame t unchanged").
- Lockstep: ``lockstep_reply(n)`` (a datagram received into ``rx_buffer``) or
  ``apply_actuators(msg)`` advance the plant by one frame with the reply for the current frame;
  any other reply (stale, duplicate, early) changes nothing.
- Real time: ``hold_reply(n)`` / ``hold_actuators(msg)`` keep the newest controls,
  ``advance()`` integrates one frame with them.
- Test stand (``hold_until_armed``, default with no ground plane): until the first frame
  integrated with the armed flag held, the plant stays at its initial pose, at rest (sensors
  read ``-g`` along body z); ``stand_release="liftoff"`` releases it instead when armed thrust
  first lifts it.
- ``truth_messages(time_usec)`` (the current frame's time) is what is due on the truth link:
  queued STATUSTEXTs, then HIL_STATE_QUATERNION (the frame's own, re-framed) + ODOMETRY at
  ``truth_rate_hz`` and WIND_MOMENT_ESTIMATE at 1 Hz, each on its grid of sim time. The truth
  link has its own sequence numbers.

The acceleration in HIL_STATE_QUATERNION is the specific force ``R^T (a_ned - g e3)`` (FRD, what
an ideal accelerometer reads), the same quantity HIL_SENSOR carries.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from protocols.dialect import eulerfl as dialect
from protocols.kinematics import R_ned_frd_from_quat_wxyz
from protocols.mavlink import HilActuatorControls, MavCodec
from protocols.units import DEFAULT_HOME, Home
from protocols.vehicle import GRAVITY_M_S2, VehicleParams
from simulator import frame as fr
from simulator.plant import (
    MODE_ON_GROUND,
    OUT_ACCEL_NED,
    OUT_SPECIFIC_FORCE,
    OUT_YPR_RATE,
    Plant,
    PlantConfig,
)
from simulator.sensors import SensorConfig, SensorSuite

SYSTEM_ID = 1
COMPONENT_ID = dialect.MAV_COMP_ID_USER1  # 25
MAX_IMU_RATE_HZ = 1000.0
MIN_IMU_RATE_HZ = 1.0
MAX_TRUTH_RATE_HZ = 1.0e6
STAND_RELEASES = ("armed", "liftoff")  # when the hold-until-armed stand lets the vehicle go
STATUSTEXT_CHUNK = 50  # bytes of text per STATUSTEXT (longer texts are chunked, MAVLink 2)


# The record's integer fields as an int64 view, for Python's reads on every frame (an item of a
# structured array costs ~1 us to read, an int64 array's ~0.2 us); the kernels use the names.
_FIELDS: Mapping[str, tuple[Any, ...]] = fr.FRAME.fields or {}
_INT_FIELD = {name: _FIELDS[name][1] // 8 for name in ("k", "produced", "frame_len", "truth_len")
              if fr.FRAME[name] == np.int64}
_K, _PRODUCED = _INT_FIELD["k"], _INT_FIELD["produced"]
_FRAME_LEN, _TRUTH_LEN = _INT_FIELD["frame_len"], _INT_FIELD["truth_len"]


class FrameEncodeError(RuntimeError):
    """The plant's state holds a value the wire cannot carry (non-finite, beyond its range)."""


class SimulatorCore:
    """One simulated vehicle behind the HIL link. Pure: no sockets, clocks or threads.

    ``vehicle``/``plant_config`` build the ``Plant``; ``sensor_config`` (default realistic) the
    ``SensorSuite`` driven by ``rng`` (default ``default_rng(0)``); ``gps`` adds HIL_GPS frames.

    ``hold_until_armed`` (default: when ``plant_config`` has no ground plane) is a test stand:
    the plant stays at its initial pose with zero velocity and rates, its sensors reading a
    vehicle at rest (specific force ``R^T (-g e3)``), frame after frame, until the first frame
    integrated with the armed flag held (lockstep: the frame whose reply first carries
    MAV_MODE_FLAG_SAFETY_ARMED). That frame and every later one integrate normally (a disarm
    later does not hold it again); the release is a STATUSTEXT on the truth link.
    ``stand_release="liftoff"``: the stand is released instead in the first physics substep in
    which the vehicle is armed and its net vertical force points up (the plant's
    resting-on-the-ground rule, without a ground afterwards), so an autopilot that idles its
    rotors while armed on the ground is not dropped.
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
        hold_until_armed: bool | None = None,
        stand_release: str = "armed",
    ) -> None:
        if not (math.isfinite(imu_rate_hz) and MIN_IMU_RATE_HZ <= imu_rate_hz <= MAX_IMU_RATE_HZ):
            raise ValueError(f"imu rate must be in [{MIN_IMU_RATE_HZ:g}, {MAX_IMU_RATE_HZ:g}] Hz, "
                             f"got {imu_rate_hz}")
        if not (math.isfinite(truth_rate_hz) and 0.0 < truth_rate_hz <= MAX_TRUTH_RATE_HZ):
            raise ValueError(f"truth rate must be in (0, {MAX_TRUTH_RATE_HZ:g}] Hz, got "
                             f"{truth_rate_hz}")
        if stand_release not in STAND_RELEASES:
            raise ValueError(f"stand_release must be one of {STAND_RELEASES}, got "
                             f"{stand_release!r}")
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
        self._buf, self._prm = self.plant.kernel_arrays()
        self._sw = self.sensors.workspace
        self._u8 = np.zeros(fr.U8_BYTES, dtype=np.uint8)
        self.record = np.zeros(1, dtype=fr.FRAME)
        """The frame's state (``simulator.frame.FRAME``, one element)."""
        s = self.record[0]
        s["dt_usec"], s["dt_s"] = self.dt_usec, self.dt_s
        s["sys"], s["comp"] = SYSTEM_ID, COMPONENT_ID
        s["gps"] = int(gps)
        s["truth_period"] = self.truth_period_usec
        s["truth_lo"], s["truth_hi"] = -self.truth_period_usec, 0
        s["wind_lo"], s["wind_hi"] = -1_000_000, 0
        s["home"] = (home.lat_deg, home.lon_deg, home.alt_m, home.m_per_rad_lon)
        s["disturbance"] = plant_config.disturbance_moment_frd_nm
        s["nan3"] = math.nan
        self._s = s
        self._ints = self.record.view(np.int64)
        self.hold_until_armed = (not plant_config.ground if hold_until_armed is None
                                 else bool(hold_until_armed))
        self.release_time_usec: int | None = None
        """Sim time of the frame that released the stand (integrated armed), once released."""
        self.crash_time_usec: int | None = None
        """Sim time of the frame on which the vehicle crashed (``plant.crash_reason``)."""
        self._liftoff_stand = self.hold_until_armed and stand_release == "liftoff"
        if self._liftoff_stand:
            self._buf[MODE_ON_GROUND] = 1.0  # rests (on the stand) until it lifts off
            self._at_rest_outputs()
        elif self.hold_until_armed:
            s["held"] = 1
            self._at_rest_outputs()
        mv = memoryview(self._u8)  # type: ignore[arg-type]
        self._tx = mv[:fr.TX_BYTES]
        self._truth_tx = mv[fr.TRUTH_AT:fr.TRUTH_AT + fr.TRUTH_BYTES]
        self.rx_buffer = mv[fr.RX_AT:]
        """Where ``lockstep_reply``/``hold_reply`` read a received datagram."""
        self._on_ground = self.plant.on_ground
        self._crashed = self.plant.crashed
        self._events: list[tuple[int, str]] = []
        self._text_id = 0
        self._truth_done = 0  # R_TRUTH_DONE | R_TRUTH of the current frame, not yet taken
        self.post_event(
            f"simulator started: {vehicle.name}, {imu_rate_hz:g} Hz", dialect.MAV_SEVERITY_INFO
        )
        if self._liftoff_stand:
            self.post_event("on a stand: held at rest until lift-off", dialect.MAV_SEVERITY_INFO)
        elif self.hold_until_armed:
            self.post_event("on a stand: held at rest until armed", dialect.MAV_SEVERITY_INFO)

    def _at_rest_outputs(self) -> None:
        """The plant's step outputs of a vehicle held at rest: velocity and rates zero,
        acceleration zero, specific force ``R^T (-g e3)`` (FRD)."""
        buf = self._buf
        buf[3:6] = 0.0
        buf[10:13] = 0.0
        buf[OUT_ACCEL_NED:OUT_ACCEL_NED + 3] = 0.0
        R = R_ned_frd_from_quat_wxyz(buf[6:10])
        buf[OUT_SPECIFIC_FORCE:OUT_SPECIFIC_FORCE + 3] = -GRAVITY_M_S2 * R[2, :]
        buf[OUT_YPR_RATE:OUT_YPR_RATE + 3] = 0.0

    @property
    def held(self) -> bool:
        """True while the stand holds the vehicle (``hold_until_armed``, not yet released)."""
        if self._liftoff_stand:
            return self.release_time_usec is None
        return bool(self._s["held"])

    @property
    def stale_replies(self) -> int:
        """Replies that answered no produced current frame (stale, duplicate, early)."""
        return int(self._s["stale"])

    @property
    def bad_controls(self) -> int:
        """Integrations whose commands held a non-finite value (taken as 0: motor off)."""
        return int(self._s["bad_controls"])

    def warm_up(self) -> None:
        """Run the frame and the codecs once on throwaway copies, so that their first call
        (numba loads the cached kernels: ~10 ms) is not a real-time frame. Nothing of this core
        changes (state, sensors, sequence numbers, random numbers)."""
        rec = self.record.copy()
        rec[0]["armed"] = 1
        rec[0]["held"] = 0
        fr.run_frame(rec, fr.OP_STEP | fr.OP_PRODUCE | fr.OP_TRUTH, 0, self._u8.copy(),
                     self._buf.copy(), self._prm.copy(), self._sw.copy())
        codec = MavCodec(SYSTEM_ID, COMPONENT_ID, home=self.home)
        codec.parse_si(MavCodec(SYSTEM_ID, 1).hil_actuator_controls(0, [0.0] * 16, 0, 0))
        codec.encode(codec.mav.statustext_encode(dialect.MAV_SEVERITY_INFO, b"warm-up"))

    def kernel_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``run_frame``'s arguments after ``op, n_rx``: the record, the byte buffer, the
        plant's ``buf``/``prm``, the sensor workspace (for ``simulator.sim_io``)."""
        return self.record, self._u8, self._buf, self._prm, self._sw

    # -- time -------------------------------------------------------------------------------------

    @property
    def frame_index(self) -> int:
        """Index ``k`` of the current frame (= frames integrated so far)."""
        return int(self._ints[_K])

    @property
    def time_usec(self) -> int:
        """Sim time of the current frame, us (the plant's state is at this time)."""
        return int(self._ints[_K]) * self.dt_usec

    @property
    def t_s(self) -> float:
        return self.time_usec * 1e-6

    # -- the frame --------------------------------------------------------------------------------

    def _run(self, op: int, n_rx: int = 0) -> int:
        """``run_frame(op)`` and what its result asks of Python."""
        r: int = fr.run_frame(self.record, op, n_rx, self._u8, self._buf, self._prm, self._sw)
        self.after_frames(r, 1 if r & fr.R_STEPPED else 0)
        if r & fr.R_TRUTH_DONE:
            self._truth_done = r & (fr.R_TRUTH_DONE | fr.R_TRUTH)
        return r

    def after_frames(self, r: int, frames: int) -> None:
        """Python's part of ``frames`` integrated frames whose last ``run_frame`` result was
        ``r`` (the earlier ones returned no event): sim time, events, normals, errors."""
        if frames:
            self._truth_done = 0  # a new frame: its truth not yet computed
            pl = self.plant
            t, dt = pl.t_s, self.dt_s
            for _ in range(frames):
                t += dt  # frame by frame, as Plant.step counts it
            pl.t_s = t
            if r & (fr.R_RELEASED | fr.R_GROUND_CHANGED):
                self._stepped(r)
        if r & fr.R_REFILL:
            self.sensors.ensure_normals()
        if r & fr.R_WIRE_BAD:
            pl = self.plant
            raise FrameEncodeError(
                f"frame at t = {self.t_s:.3f} s: the plant's state cannot be sent (p_ned "
                f"{pl.p_ned.tolist()}, v_ned {pl.v_ned.tolist()})")

    def _stepped(self, r: int) -> None:
        """Events of the frame just integrated (it was frame ``k - 1``)."""
        t_usec = (int(self._ints[_K]) - 1) * self.dt_usec
        pl = self.plant
        if r & fr.R_RELEASED:
            self.release_time_usec = t_usec
            self.post_event(f"stand released: armed at {t_usec * 1e-6:.3f} s",
                            dialect.MAV_SEVERITY_INFO)
        if not r & fr.R_GROUND_CHANGED:
            return
        if self._liftoff_stand and self.release_time_usec is None:
            self._on_ground = pl.on_ground  # False: lifted off the stand (no ground to land on)
            self.release_time_usec = t_usec
            self.post_event(f"stand released: lift-off at {t_usec * 1e-6:.3f} s",
                            dialect.MAV_SEVERITY_INFO)
            return
        on_ground = pl.on_ground
        if on_ground == self._on_ground:
            return
        self._on_ground = on_ground
        if pl.crashed and not self._crashed:
            self._crashed = True
            self.crash_time_usec = t_usec
            self.post_event(f"crash: {pl.crash_reason}", dialect.MAV_SEVERITY_CRITICAL)
        elif not self._crashed:
            self.post_event("touchdown" if on_ground else "takeoff", dialect.MAV_SEVERITY_INFO)

    def datagram(self) -> memoryview:
        """The current frame as one datagram (HIL_STATE_QUATERNION, [HIL_GPS], HIL_SENSOR;
        produced on the first call per frame): a view of the core's buffer, valid until the
        frame advances."""
        if not self._ints[_PRODUCED]:
            self._run(fr.OP_PRODUCE)
        return self._tx[: int(self._ints[_FRAME_LEN])]

    def next_frame(self) -> list[bytes]:
        """The current frame's messages, each one MAVLink 2 frame."""
        dg = bytes(self.datagram())
        out, i = [], 0
        while i < len(dg):
            n = 12 + dg[i + 1]
            out.append(dg[i:i + n])
            i += n
        return out

    def lockstep_reply(self, nbytes: int) -> int:
        """A datagram of ``nbytes`` received into ``rx_buffer``: 1 when a reply in it answered
        the current frame (the plant advanced one frame and the next frame is produced), 0 when
        its replies were all stale, -1 when it holds no HIL_ACTUATOR_CONTROLS."""
        op = fr.OP_REPLY | fr.OP_PRODUCE
        if not self._events:  # the truth's messages too (truth_messages sends them)
            op |= fr.OP_TRUTH
        r = self._run(op, nbytes)
        return 1 if r & fr.R_ADVANCED else (0 if r & fr.R_STALE else -1)

    def hold_reply(self, nbytes: int) -> bool:
        """Real time: hold the newest controls of the datagram in ``rx_buffer[:nbytes]``; True
        when it held any."""
        return not self._run(fr.OP_HOLD, nbytes) & fr.R_NO_REPLY

    def apply_actuators(self, msg: HilActuatorControls) -> bool:
        """Lockstep reply, decoded. True when ``msg`` answers the current (produced) frame: the
        plant then advanced one frame with its controls. Otherwise nothing changes."""
        self._load(msg)
        return bool(self._run(fr.OP_APPLY) & fr.R_ADVANCED)

    def hold_actuators(self, msg: HilActuatorControls) -> None:
        """Real time: keep ``controls[0..3]`` and the armed flag of ``msg`` for ``advance``."""
        self._load(msg)
        self._run(fr.OP_APPLY | fr.OP_HOLD)

    def _load(self, msg: HilActuatorControls) -> None:
        s = self._s
        s["ctl"] = msg.controls[:16]
        s["reply_t"], s["reply_mode"] = msg.time_usec, msg.mode

    def advance(self) -> None:
        """Integrate ``[t, t + dt)`` with the held controls and move to the next frame."""
        self._run(fr.OP_STEP)

    @property
    def controls(self) -> tuple[np.ndarray, bool]:
        """The held rotor commands (copy) and armed flag."""
        return self._s["cmd"].copy(), bool(self._s["armed"])

    # -- truth link -------------------------------------------------------------------------------

    def post_event(self, text: str, severity: int = dialect.MAV_SEVERITY_INFO) -> None:
        """Queue a STATUSTEXT for the truth link (sent by the next ``truth_messages``)."""
        self._events.append((severity, text))

    @property
    def events_pending(self) -> bool:
        """STATUSTEXTs wait for the truth link (only ``truth_messages`` sends them)."""
        return bool(self._events)

    def truth_messages(self, time_usec: int) -> list[bytes]:
        """Truth-link frames due at the current frame's sim time ``time_usec``: queued
        STATUSTEXTs, then what ``run_frame``'s truth step encodes."""
        if time_usec != self.time_usec:
            raise ValueError(f"truth_messages({time_usec}): the current frame is at "
                             f"{self.time_usec} us")
        out: list[bytes] = []
        if self._events:
            self.truth_codec.mav.seq = int(self._s["truth_seq"])
            for severity, text in self._events:
                out.extend(self._statustext(severity, text))
            self._events.clear()
            self._s["truth_seq"] = self.truth_codec.mav.seq
        done = self._truth_done  # (computed with the frame by lockstep_reply)
        if not done & fr.R_TRUTH_DONE:
            done = self._run(fr.OP_PRODUCE | fr.OP_TRUTH)
        self._truth_done = 0
        if done & fr.R_TRUTH:
            out.append(bytes(self._truth_tx[: int(self._ints[_TRUTH_LEN])]))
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

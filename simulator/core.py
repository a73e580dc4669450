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
- Test stand (``hold_until_armed``, default with no ground plane): until the first frame
  integrated with the armed flag held, the plant stays at its initial pose, at rest (sensors read
  ``-g`` along body z, as on a stand); frames and sim time go on. Lockstep: released on the frame
  whose reply first carries MAV_MODE_FLAG_SAFETY_ARMED, integrated with that reply's controls;
  STATUSTEXT "stand released: armed at T s" on the truth link.
- ``truth_messages(time_usec)`` is what is due on the truth link at that sim time:
  STATUSTEXT for queued events ("simulator started", "on a stand: ...", "stand released: ...",
  "takeoff", "touchdown", "crash: ..."),
  HIL_STATE_QUATERNION at ``truth_rate_hz`` and WIND_MOMENT_ESTIMATE (estimate NaN, truth = the
  plant's constant disturbance moment) at 1 Hz, each on its grid of sim time. The truth link has
  its own codec (its own sequence numbers).

The acceleration in HIL_STATE_QUATERNION is the specific force ``R^T (a_ned - g e3)`` (FRD, what
an ideal accelerometer reads), the same quantity HIL_SENSOR carries.

Fast path (without ``gps``): one numba kernel per frame, ``_frame_kernel``, parses the reply
(``lockstep_reply``: one HIL_ACTUATOR_CONTROLS datagram), steps the plant, samples the sensors
and encodes the next frame into a preallocated byte buffer (``datagram``), with the kernels of
``simulator.plant``, ``simulator.sensors`` and ``protocols.mavlink``. It gives the same bytes
and the same plant state as the Python path (``fast=False``: the codec's encoders and
``SensorSuite.sample``; tests/test_fast_paths_sim.py runs both side by side). The truth link's
HIL_STATE_QUATERNION is the frame's own payload re-framed with the truth codec's header.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from numba import njit

from protocols.dialect import eulerfl as dialect
from protocols.kinematics import R_ned_frd_from_quat_wxyz
from protocols.mavlink import (
    HIL_SENSOR_UPDATED_BARO,
    HIL_SENSOR_UPDATED_IMU,
    HIL_SENSOR_UPDATED_MAG,
    MAV_MODE_FLAG_SAFETY_ARMED,
    HilActuatorControls,
    MavCodec,
    hil_actuator_controls_kernel,
    hil_sensor_kernel,
    hil_state_quaternion_kernel,
)
from protocols.types import F64Array
from protocols.units import DEFAULT_HOME, Home
from protocols.vehicle import GRAVITY_M_S2, VehicleParams
from simulator.plant import (
    BAD_COMMAND,
    MODE_ON_GROUND,
    OUT_ACCEL_NED,
    OUT_SPECIFIC_FORCE,
    OUT_YPR_RATE,
    STATE_SIZE,
    Plant,
    PlantConfig,
    step_kernel,
)
from simulator.sensors import (
    O_PRESSURE,
    W_OUT,
    Fresh,
    SensorConfig,
    SensorSuite,
    normals_left,
    sample_kernel,
)

SYSTEM_ID = 1
COMPONENT_ID = dialect.MAV_COMP_ID_USER1  # 25
MAX_IMU_RATE_HZ = 1000.0
STAND_RELEASES = ("armed", "liftoff")  # when the hold-until-armed stand lets the vehicle go
STATUSTEXT_CHUNK = 50  # bytes of text per STATUSTEXT (longer texts are chunked, MAVLink 2)

_FRESH_MAG = int(Fresh.MAG)
_FRESH_BARO = int(Fresh.BARO)
_FRESH_GPS = int(Fresh.GPS)

# --- the fused frame kernel ----------------------------------------------------------------------
# Integer state: frame index, dt in us, next sequence number of the HIL codec, armed, frame
# produced, lengths of the two messages in the byte buffer, system and component id, the
# ``Fresh`` bits of the last sample, held on the stand (``hold_until_armed``, not yet released).
(_I_K, _I_DT_USEC, _I_SEQ, _I_ARMED, _I_PRODUCED, _I_HSQ_LEN, _I_SENSOR_LEN, _I_SYS, _I_COMP,
 _I_FRESH, _I_HELD) = range(11)
_NI = 11
# Float state: held rotor commands, dt in s, home (lat deg, lon deg, alt m, m per rad lon), the
# 16 controls of the last parsed reply.
_F_CMD, _F_DT, _F_HOME, _F_CTL = 0, 4, 5, 9
_NF = 25
TX_BYTES = 512  # the frame (two messages, <= 79 + 77 bytes) at the start of the byte buffer
RX_BYTES = 65536  # then the receive buffer: a whole UDP datagram fits
# Operations of one call, and result bits.
OP_REPLY, OP_STEP, OP_PRODUCE = 1, 2, 4
R_ADVANCED, R_STALE, R_NOT_FAST, R_PRODUCED = 1, 2, 4, 8
R_GROUND_CHANGED, R_BAD_CONTROLS, R_WIRE_BAD, R_REFILL, R_RELEASED = 16, 32, 64, 128, 256


@njit(cache=True)
def _frame_kernel(op: int, n_rx: int, u8: np.ndarray, buf: F64Array, prm: F64Array,
                  sw: F64Array, ist: np.ndarray, fst: F64Array, f32: np.ndarray) -> int:
    """One lockstep frame, in place. ``OP_REPLY``: ``u8[TX_BYTES:TX_BYTES + n_rx]`` must be one
    HIL_ACTUATOR_CONTROLS (else R_NOT_FAST, nothing changed) for the produced current frame
    (else R_STALE); its controls and armed flag are held. ``OP_STEP`` (implied by a matching
    reply): integrate one frame (``SimulatorCore.advance``); while held on the stand the state
    stays put unless the held armed flag is set, which releases it (R_RELEASED) and this frame
    is integrated. ``OP_PRODUCE``: sample the sensors
    and encode HIL_STATE_QUATERNION + HIL_SENSOR of the current frame into ``u8[:TX_BYTES]``."""
    r = 0
    if op & OP_REPLY:
        ok, t, mode, _ = hil_actuator_controls_kernel(u8[TX_BYTES:], n_rx,
                                                      fst[_F_CTL:_F_CTL + 16], f32)
        if not ok:
            return R_NOT_FAST
        if ist[_I_PRODUCED] == 0 or t != ist[_I_K] * ist[_I_DT_USEC]:
            return R_STALE
        for i in range(4):
            fst[_F_CMD + i] = fst[_F_CTL + i]
        ist[_I_ARMED] = 1 if mode & MAV_MODE_FLAG_SAFETY_ARMED else 0
        r |= R_ADVANCED
        op |= OP_STEP
    if op & OP_STEP:
        armed = ist[_I_ARMED] != 0
        if ist[_I_HELD] != 0 and armed:
            ist[_I_HELD] = 0
            r |= R_RELEASED
        if ist[_I_HELD] == 0:
            ground0 = buf[MODE_ON_GROUND]
            cmd = fst[_F_CMD:_F_CMD + 4]
            if step_kernel(buf, cmd, fst[_F_DT], armed, prm) == BAD_COMMAND:
                r |= R_BAD_CONTROLS
                for i in range(4):
                    if not math.isfinite(cmd[i]):
                        cmd[i] = 0.0
                step_kernel(buf, cmd, fst[_F_DT], armed, prm)
            if buf[MODE_ON_GROUND] != ground0:
                r |= R_GROUND_CHANGED
        ist[_I_K] += 1
        ist[_I_PRODUCED] = 0
    if op & OP_PRODUCE:
        t_usec = ist[_I_K] * ist[_I_DT_USEC]
        x = buf[:STATE_SIZE]
        f_frd = buf[OUT_SPECIFIC_FORCE:OUT_SPECIFIC_FORCE + 3]
        fresh = sample_kernel(t_usec * 1e-6, x[0:3], x[3:6], x[6:10], x[10:13], f_frd, sw)
        if normals_left(sw) < 27:
            r |= R_REFILL
        ist[_I_PRODUCED] = 1
        ist[_I_FRESH] = fresh
        fields = HIL_SENSOR_UPDATED_IMU
        if fresh & _FRESH_MAG:
            fields |= HIL_SENSOR_UPDATED_MAG
        if fresh & _FRESH_BARO:
            fields |= HIL_SENSOR_UPDATED_BARO
        seq = ist[_I_SEQ]
        n1 = hil_state_quaternion_kernel(u8, 0, seq, ist[_I_SYS], ist[_I_COMP], t_usec, x, f_frd,
                                         fst[_F_HOME:_F_HOME + 4], f32)
        if n1 < 0:
            return r | R_WIRE_BAD
        out = sw[W_OUT:W_OUT + O_PRESSURE + 3]
        n2 = hil_sensor_kernel(u8, n1, seq + 1, ist[_I_SYS], ist[_I_COMP], t_usec, out,
                               out[O_PRESSURE], out[O_PRESSURE + 1], out[O_PRESSURE + 2],
                               fields, f32)
        if n2 < 0:
            return r | R_WIRE_BAD
        ist[_I_SEQ] = (seq + 2) & 0xFF
        ist[_I_HSQ_LEN] = n1
        ist[_I_SENSOR_LEN] = n2
        r |= R_PRODUCED
    return r


_NAN21 = [math.nan] * 21  # ODOMETRY covariances: unknown

class SimulatorCore:
    """One simulated vehicle behind the HIL link. Pure: no sockets, clocks or threads.

    ``vehicle``/``plant_config`` build the ``Plant``; ``sensor_config`` (default realistic) the
    ``SensorSuite`` driven by ``rng`` (default ``default_rng(0)``); ``gps`` adds HIL_GPS frames.
    ``fast`` (default, not with ``gps``) runs each frame in ``_frame_kernel``; ``fast=False``
    takes the Python path (same bytes: the reference the fast path is tested against).

    ``hold_until_armed`` (default: when ``plant_config`` has no ground plane) is a test stand:
    the plant stays at its initial pose with zero velocity and rates, its sensors reading a
    vehicle at rest (specific force ``R^T (-g e3)``), frame after frame, until the first frame
    integrated with the armed flag held (lockstep: the frame whose reply first carries
    MAV_MODE_FLAG_SAFETY_ARMED). That frame and every later one integrate normally (a disarm
    later does not hold it again); the release is a STATUSTEXT on the truth link. Without it a
    vehicle with no ground under it free-falls from the first frame, while the autopilot is
    still disarmed. ``stand_release="liftoff"``: the stand is released instead in the first
    physics substep in which the vehicle is armed and its net vertical force points up (a stand
    supports, it does not pull down: the plant's resting-on-the-ground rule, without a ground
    afterwards), so an autopilot that idles its rotors while armed on the ground (before its
    first climb setpoint) is not dropped.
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
        fast: bool = True,
        hold_until_armed: bool | None = None,
        stand_release: str = "armed",
    ) -> None:
        if not (math.isfinite(imu_rate_hz) and 0.0 < imu_rate_hz <= MAX_IMU_RATE_HZ):
            raise ValueError(f"imu rate must be in (0, {MAX_IMU_RATE_HZ:g}] Hz, got {imu_rate_hz}")
        if not (math.isfinite(truth_rate_hz) and truth_rate_hz > 0.0):
            raise ValueError(f"truth rate must be positive and finite, got {truth_rate_hz}")
        self.dt_usec = round(1e6 / imu_rate_hz)
        self.dt_s = self.dt_usec * 1e-6
        self.truth_period_usec = max(1, round(1e6 / truth_rate_hz))
        self.gps = gps
        self.fast = fast and not gps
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
        # Kernel state (the fast path's; the Python path keeps k, cmd and armed here too).
        self._ist = np.zeros(_NI, dtype=np.int64)
        self._fst = np.zeros(_NF)
        self._f32 = np.zeros(1, dtype=np.float32)
        self._u8 = np.zeros(TX_BYTES + RX_BYTES, dtype=np.uint8)
        self._ist[_I_DT_USEC] = self.dt_usec
        self._ist[_I_SYS], self._ist[_I_COMP] = SYSTEM_ID, COMPONENT_ID
        self._fst[_F_DT] = self.dt_s
        self._fst[_F_HOME:_F_HOME + 4] = (home.lat_deg, home.lon_deg, home.alt_m,
                                          home.m_per_rad_lon)
        self._buf, self._prm = self.plant.kernel_arrays()
        self.hold_until_armed = (not plant_config.ground if hold_until_armed is None
                                 else bool(hold_until_armed))
        self.release_time_usec: int | None = None
        """Sim time of the frame that released the stand (integrated armed), once released."""
        self.crash_time_usec: int | None = None
        """Sim time of the frame on which the vehicle crashed (``plant.crash_reason``)."""
        if stand_release not in STAND_RELEASES:
            raise ValueError(f"stand_release must be one of {STAND_RELEASES}, got "
                             f"{stand_release!r}")
        self._liftoff_stand = self.hold_until_armed and stand_release == "liftoff"
        if self._liftoff_stand:
            self._buf[MODE_ON_GROUND] = 1.0  # rests (on the stand) until it lifts off
            self._at_rest_outputs()
        elif self.hold_until_armed:
            self._ist[_I_HELD] = 1
            self._at_rest_outputs()
        self._sw = self.sensors.workspace
        mv = memoryview(self._u8)  # type: ignore[arg-type]
        self._tx = mv[:TX_BYTES]
        self.rx_buffer = mv[TX_BYTES:]
        """Where ``lockstep_reply`` reads a received datagram (``socket.recv_into`` it)."""
        self._k = 0  # index of the current frame
        self._frame: list[bytes] | None = None  # the current frame's messages, once built
        self._datagram: bytes | memoryview | None = None  # the same, concatenated
        self._cmd = self._fst[_F_CMD:_F_CMD + 4]
        self._armed = False
        self._on_ground = self.plant.on_ground
        self._crashed = self.plant.crashed
        # Truth schedule: a message is due when t leaves [lo, hi) of its last grid cell.
        self._truth_lo, self._truth_hi = -self.truth_period_usec, 0
        self._wind_lo, self._wind_hi = -1_000_000, 0
        self._events: list[tuple[int, str]] = []
        self._text_id = 0
        # counters
        self.stale_replies = 0
        self.bad_controls = 0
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
        return bool(self._ist[_I_HELD])

    def warm_up(self) -> None:
        """Run the frame kernel and the codecs once on throwaway copies, so that their first
        call (numba loads the cached kernel: ~10 ms) is not a real-time frame. Nothing of this
        core changes (state, sensors, sequence numbers, random numbers)."""
        if self.fast:
            _frame_kernel(OP_STEP | OP_PRODUCE, 0, self._u8.copy(), self._buf.copy(),
                          self._prm.copy(), self._sw.copy(), self._ist.copy(), self._fst.copy(),
                          self._f32.copy())
        codec = MavCodec(SYSTEM_ID, COMPONENT_ID, home=self.home)
        autopilot = MavCodec(SYSTEM_ID, 1, home=self.home)
        codec.parse_si(autopilot.hil_actuator_controls(0, [0.0] * 16, 0, 0))
        x = self.plant.state.tolist()
        hsq = codec.hil_state_quaternion(0, x[6:10], x[10:13], x[0:3], x[3:6], [0.0] * 3,
                                         self.home)
        codec.reframe(hsq)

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
        if not self.fast:
            frame = self._frame = self._python_frame()
            self._datagram = b"".join(frame)
            return frame
        dg = self.datagram()
        n1 = int(self._ist[_I_HSQ_LEN])
        frame = self._frame = [bytes(dg[:n1]), bytes(dg[n1:])]
        return frame

    def datagram(self) -> bytes | memoryview:
        """The current frame as one datagram (its messages concatenated; produced on the first
        call per frame). The fast path's is a view of the core's buffer: send it before the
        next ``lockstep_reply``/``advance``."""
        dg = self._datagram
        if dg is not None:
            return dg
        if not self.fast:
            self.next_frame()
            return self._datagram  # type: ignore[return-value]
        self._ist[_I_SEQ] = self.codec.mav.seq
        r = _frame_kernel(OP_PRODUCE, 0, self._u8, self._buf, self._prm, self._sw, self._ist,
                          self._fst, self._f32)
        return self._produced(r)

    def _produced(self, r: int) -> bytes | memoryview:
        if r & R_REFILL:
            self.sensors.ensure_normals()
        if r & R_WIRE_BAD:  # a value the kernel does not encode: the codec's own encoders
            self._ist[_I_PRODUCED] = 1
            frame = self._frame = self._encode_sample(int(self._ist[_I_FRESH]))
            dg: bytes | memoryview = b"".join(frame)
        else:
            self.codec.mav.seq = int(self._ist[_I_SEQ])
            dg = self._tx[: int(self._ist[_I_HSQ_LEN] + self._ist[_I_SENSOR_LEN])]
        self._datagram = dg
        return dg

    def lockstep_reply(self, nbytes: int) -> int:
        """Lockstep fast path for a datagram of ``nbytes`` received into ``rx_buffer``.

        One HIL_ACTUATOR_CONTROLS for the current frame: the plant advances (as
        ``apply_actuators``) and the next frame is produced in the same kernel call; returns 1.
        A well-formed reply for another frame: counted as stale, returns 0. Anything else
        (several messages, other messages, MAVLink 1, a bad CRC): returns -1 and changes
        nothing; parse it with ``codec.parse_si`` and use ``apply_actuators``.
        """
        if not self.fast:
            return -1
        self._ist[_I_SEQ] = self.codec.mav.seq
        r = _frame_kernel(OP_REPLY | OP_PRODUCE, nbytes, self._u8, self._buf, self._prm,
                          self._sw, self._ist, self._fst, self._f32)
        return self.lockstep_replied(r)

    def kernel_arrays(self) -> tuple[np.ndarray, F64Array, F64Array, F64Array, np.ndarray,
                                     F64Array, np.ndarray]:
        """``_frame_kernel``'s arrays (``u8, buf, prm, sw, ist, fst, f32``), for a loop that
        calls it from its own IO kernel (``simulator.sim_io``; fast path only). The kernel's
        integer state needs the codec's next sequence number (``ist[_I_SEQ] =
        codec.mav.seq``) before an ``OP_PRODUCE``; ``lockstep_replied`` does the rest."""
        return self._u8, self._buf, self._prm, self._sw, self._ist, self._fst, self._f32

    def lockstep_replied(self, r: int) -> int:
        """What ``lockstep_reply`` does after its kernel call, for a caller that made the call
        ``_frame_kernel(OP_REPLY | OP_PRODUCE, ...)`` on ``kernel_arrays`` itself and got
        ``r``: the same counters, events and next frame, the same return value."""
        if r & R_NOT_FAST:
            return -1
        self.codec.stats.packets += 1
        if r & R_STALE:
            self.stale_replies += 1
            return 0
        self._armed = bool(self._ist[_I_ARMED])
        self._stepped(r)
        self._produced(r)
        return 1

    def lockstep_burst_done(self, frames: int) -> None:
        """What ``lockstep_replied`` does for ``frames`` plain results in a row (advanced and
        produced, nothing else: no event, refill, bad controls), for a caller whose kernel ran
        ``_frame_kernel(OP_REPLY | OP_PRODUCE, ...)`` on ``kernel_arrays`` that many times
        (``simulator.sim_io.receive_step_burst``): the same counters, frame, sim time (added
        frame by frame, as the plant counts it) and next frame."""
        if frames <= 0:
            return
        self.codec.stats.packets += frames
        self._armed = bool(self._ist[_I_ARMED])
        self._k += frames
        self._frame = None
        pl = self.plant
        t, dt = pl.t_s, self.dt_s
        for _ in range(frames):
            t += dt
        pl.t_s = t
        self._produced(R_ADVANCED | R_PRODUCED)

    def truth_schedule(self) -> tuple[int, int, int, int, int, int] | None:
        """The truth link's schedule for a kernel that sends its per-frame pair itself
        (``simulator.sim_io.receive_step_burst``): the truth cell ``[lo, hi)``, its period, the
        wind cell ``[lo, hi)`` and the truth codec's next sequence number; None while events
        wait (only ``truth_messages`` sends those)."""
        if self._events:
            return None
        return (self._truth_lo, self._truth_hi, self.truth_period_usec, self._wind_lo,
                self._wind_hi, self.truth_codec.mav.seq)

    def set_truth_schedule(self, lo: int, hi: int, seq: int) -> None:
        """After such a kernel: the truth cell it moved to and the codec's next sequence
        number (as ``truth_messages`` leaves them after the same pairs)."""
        self._truth_lo, self._truth_hi = lo, hi
        self.truth_codec.mav.seq = seq

    def apply_actuators(self, msg: HilActuatorControls) -> bool:
        """Lockstep reply. True when ``msg`` answers the current (produced) frame: the plant then
        advanced one frame with its controls. Otherwise nothing changes (stale/duplicate)."""
        if self._datagram is None or msg.time_usec != self._k * self.dt_usec:
            self.stale_replies += 1
            return False
        self.hold_actuators(msg)
        self.advance()
        return True

    def hold_actuators(self, msg: HilActuatorControls) -> None:
        """Keep ``controls[0..3]`` and the armed flag of ``msg`` for the next ``advance``."""
        self._cmd[:] = msg.controls[:4]
        self._armed = bool(msg.mode & MAV_MODE_FLAG_SAFETY_ARMED)
        self._ist[_I_ARMED] = self._armed

    def advance(self) -> None:
        """Integrate ``[t, t + dt)`` with the held controls and move to the next frame.
        Non-finite commands are taken as 0 (motor off) and counted in ``bad_controls``."""
        if self.fast:
            r = _frame_kernel(OP_STEP, 0, self._u8, self._buf, self._prm, self._sw, self._ist,
                              self._fst, self._f32)
            self._stepped(r)
            return
        pl = self.plant
        released = 0
        if self._ist[_I_HELD] and self._armed:
            self._ist[_I_HELD] = 0
            released = R_RELEASED
        if self._ist[_I_HELD]:
            pl.t_s += self.dt_s  # time passes on the stand
        else:
            try:
                pl.step(self._cmd, self.dt_s, self._armed)
            except ValueError:  # the kernel rejects non-finite commands before touching anything
                self.bad_controls += 1
                self._cmd[~np.isfinite(self._cmd)] = 0.0
                pl.step(self._cmd, self.dt_s, self._armed)
        self._ist[_I_K] += 1
        self._stepped((R_GROUND_CHANGED if pl.on_ground != self._on_ground else 0) | released,
                      python=True)

    def _stepped(self, r: int, python: bool = False) -> None:
        """Bookkeeping after one integrated frame (``r``: the kernel's result bits)."""
        if r & R_RELEASED:
            self.release_time_usec = self._k * self.dt_usec
            self.post_event(f"stand released: armed at {self._k * self.dt_usec * 1e-6:.3f} s",
                            dialect.MAV_SEVERITY_INFO)
        self._k += 1
        self._frame = None
        self._datagram = None
        pl = self.plant
        if not python:
            pl.t_s += self.dt_s  # as Plant.step counts it
            if r & R_BAD_CONTROLS:
                self.bad_controls += 1
        if r & R_GROUND_CHANGED and self._liftoff_stand and self.release_time_usec is None:
            self._on_ground = pl.on_ground  # False: lifted off the stand (no ground to land on)
            self.release_time_usec = (self._k - 1) * self.dt_usec
            self.post_event(f"stand released: lift-off at {self.release_time_usec * 1e-6:.3f} s",
                            dialect.MAV_SEVERITY_INFO)
        elif r & R_GROUND_CHANGED:
            on_ground = pl.on_ground
            if on_ground != self._on_ground:
                self._on_ground = on_ground
                if pl.crashed and not self._crashed:
                    self._crashed = True
                    self.crash_time_usec = (self._k - 1) * self.dt_usec
                    self.post_event(f"crash: {pl.crash_reason}", dialect.MAV_SEVERITY_CRITICAL)
                elif not self._crashed:
                    self.post_event("touchdown" if on_ground else "takeoff",
                                    dialect.MAV_SEVERITY_INFO)

    @property
    def controls(self) -> tuple[np.ndarray, bool]:
        """The held rotor commands (copy) and armed flag."""
        return self._cmd.copy(), self._armed

    # -- the Python path (reference of the fast path; with --gps) ---------------------------------

    def _python_frame(self) -> list[bytes]:
        t_usec = self._k * self.dt_usec
        pl = self.plant
        x = pl.state  # one copy: the sensor kernel reads views of it
        s = self.sensors.sample(t_usec * 1e-6, x[0:3], x[3:6], x[6:10], x[10:13],
                                pl.specific_force_frd)
        return self._encode_sample(s.fresh)

    def _encode_sample(self, fresh: int) -> list[bytes]:
        """The frame's messages from the plant and the sensor suite's held outputs, with the
        codec's Python encoders."""
        t_usec = self._k * self.dt_usec
        pl = self.plant
        xl = pl.state.tolist()  # the encoders convert Python floats fastest
        f_frd = pl.specific_force_frd.tolist()
        o = self._sw[W_OUT:W_OUT + O_PRESSURE + 3].tolist()
        codec = self.codec
        frame = [codec.hil_state_quaternion(t_usec, xl[6:10], xl[10:13], xl[0:3], xl[3:6],
                                            f_frd, self.home)]
        if self.gps and fresh & _FRESH_GPS:
            frame.append(codec.hil_gps(t_usec, o[9:12], o[12:15], self.home))
        fields = HIL_SENSOR_UPDATED_IMU
        if fresh & _FRESH_MAG:
            fields |= HIL_SENSOR_UPDATED_MAG
        if fresh & _FRESH_BARO:
            fields |= HIL_SENSOR_UPDATED_BARO
        frame.append(codec.hil_sensor(t_usec, o[0:3], o[3:6], o[6:9], o[O_PRESSURE],
                                      o[O_PRESSURE + 1], o[O_PRESSURE + 2], fields))
        return frame

    # -- truth link -------------------------------------------------------------------------------

    def post_event(self, text: str, severity: int = dialect.MAV_SEVERITY_INFO) -> None:
        """Queue a STATUSTEXT for the truth link (sent by the next ``truth_messages``)."""
        self._events.append((severity, text))

    def truth_messages(self, time_usec: int) -> list[bytes]:
        """Truth-link frames due at sim time ``time_usec`` (call once per frame with the
        current frame's time: the state sent is the plant's current state)."""
        if (self._truth_lo <= time_usec < self._truth_hi
                and self._wind_lo <= time_usec < self._wind_hi and not self._events):
            return []
        out: list[bytes] = []
        if self._events:
            for severity, text in self._events:
                out.extend(self._statustext(severity, text))
            self._events.clear()
        if not self._truth_lo <= time_usec < self._truth_hi:
            tick = time_usec // self.truth_period_usec
            self._truth_lo = tick * self.truth_period_usec
            self._truth_hi = self._truth_lo + self.truth_period_usec
            frame = self._frame
            if time_usec == self._k * self.dt_usec and (frame is not None
                                                       or self._datagram is not None):
                # the frame's own HIL_STATE_QUATERNION, with the truth codec's header
                hsq = frame[0] if frame is not None else self._tx[: int(self._ist[_I_HSQ_LEN])]
                out.append(self.truth_codec.reframe(hsq))
            else:
                x = self.plant.state.tolist()
                out.append(self.truth_codec.hil_state_quaternion(
                    time_usec, x[6:10], x[10:13], x[0:3], x[3:6],
                    self.plant.specific_force_frd.tolist(), self.home,
                ))  # fmt: skip
            out.append(self._odometry(time_usec))
        if not self._wind_lo <= time_usec < self._wind_hi:
            self._wind_lo = time_usec // 1_000_000 * 1_000_000
            self._wind_hi = self._wind_lo + 1_000_000
            out.append(self.truth_codec.wind_moment_estimate(time_usec, self._nan3,
                                                             self._disturbance))
        return out

    def _odometry(self, time_usec: int) -> bytes:
        """ODOMETRY of the truth with float32 position and velocity (NED), beside the
        HIL_STATE_QUATERNION whose degE7/mm/cm/s fields quantize them (PROTOCOL.md)."""
        x = self.plant.state.tolist()
        ned = dialect.MAV_FRAME_LOCAL_NED
        return self.truth_codec.pack(
            dialect.MAVLink_odometry_message, time_usec, ned, ned, x[0], x[1], x[2], x[6:10],
            x[3], x[4], x[5], x[10], x[11], x[12], _NAN21, _NAN21, 0,
            dialect.MAV_ESTIMATOR_TYPE_UNKNOWN, 100,
        )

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

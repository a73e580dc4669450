"""The parameter protocol core: parameters declared once, set/get/list, storage.

Pure: the only file IO is in ``ParamStore.save`` and ``ParamStore.load``, each given a path.

Wire encoding: ``protocols.param_wire``.

- PARAM_SET: a value that is NaN/inf, out of [min, max], of the wrong type, read-only or for an
  unknown name is refused and nothing changes. For a known name the reply is the *current*
  value (MAVLink: "the recipient should broadcast the current value"); for an unknown name there
  is no value to send and the reply is None.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from protocols.param_wire import (
    INT32,
    PARAM_ID_LEN,
    REAL32,
    SNAN_INT32_RANGES,
    ParamValueT,
    decode_param_id,
    encode_param_id,
    f32,
    value_from_wire,
    wire_float,
)
from protocols.vehicle import VehicleParams

FLT_MAX = 3.4028234663852886e38
FILE_FORMAT = "eulerfl-params"
FILE_VERSION = 1


class ParamError(ValueError):
    """A parameter set or declaration was refused; the message says why."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter, declared once: name, MAV_PARAM_TYPE, unit, range, default, meaning."""

    name: str
    param_type: int  # REAL32 or INT32
    default: ParamValueT
    min: ParamValueT
    max: ParamValueT
    unit: str
    description: str
    read_only: bool = False
    bits: int = 0
    """An INT32 bitmask's allowed bits (0: not a bitmask): a value with another bit is refused."""
    choices: tuple[int, ...] = ()
    """An INT32's allowed values within its range (empty: every one)."""

    def __post_init__(self) -> None:
        n = self.name
        if not (
            0 < len(n) <= PARAM_ID_LEN and all(c.isupper() or c.isdigit() or c == "_" for c in n)
        ):
            raise ParamError(f"param name {n!r}: 1-16 chars of A-Z, 0-9, _")
        if self.param_type not in (REAL32, INT32):
            raise ParamError(f"{n}: type must be REAL32 or INT32")
        if not all(math.isfinite(v) for v in (self.default, self.min, self.max)):
            raise ParamError(f"{n}: default/min/max must be finite")
        if not self.min <= self.default <= self.max:
            raise ParamError(f"{n}: default {self.default} outside [{self.min}, {self.max}]")
        if self.param_type == INT32:
            for v in (self.default, self.min, self.max):
                if v != int(v) or not -(2**31) <= v < 2**31:
                    raise ParamError(f"{n}: INT32 bounds and default must be int32")
            if any(int(self.min) <= hi and lo <= int(self.max) for lo, hi in SNAN_INT32_RANGES):
                raise ParamError(f"{n}: INT32 range reaches signalling-NaN bit patterns")

    def check(self, value: ParamValueT) -> ParamValueT:
        """The value as stored (f32-rounded / int), or ParamError saying why it is refused."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParamError(f"{self.name}: value {value!r} is not a number")
        # (an int is finite; compared exactly with FLT_MAX: one beyond the float range would
        # not convert for math.isfinite; a float32 cannot hold it; every range is far inside)
        if isinstance(value, float) and not math.isfinite(value):
            raise ParamError(f"{self.name}: value {value} is not finite")
        if abs(value) > FLT_MAX:
            raise ParamError(f"{self.name}: value {value} outside [{self.min}, {self.max}] "
                             f"{self.unit}".rstrip())
        if self.param_type == INT32:
            if value != int(value):
                raise ParamError(f"{self.name}: INT32 parameter, got non-integer {value}")
            v: ParamValueT = int(value)
            if self.choices and int(v) not in self.choices:
                raise ParamError(f"{self.name}: value {int(v)} not supported (one of "
                                 f"{', '.join(str(c) for c in self.choices)})")
            if self.bits and int(v) & ~self.bits:
                raise ParamError(f"{self.name}: bits {int(v) & ~self.bits} not supported "
                                 f"(allowed: {self.bits})")
        else:
            v = f32(float(value))
        # (a REAL32 bound is compared as the float32 it is stored as: 0.01 is 0.00999999977)
        lo, hi = (self.min, self.max) if self.param_type == INT32 else (f32(self.min),
                                                                        f32(self.max))
        if not lo <= v <= hi:
            raise ParamError(
                f"{self.name}: value {value} outside [{self.min}, {self.max}] {self.unit}".rstrip()
            )
        return v


@dataclass(frozen=True)
class ParamValue:
    """Contents of one PARAM_VALUE message."""

    param_id: str
    value: ParamValueT  # the parameter's value (int for INT32)
    param_type: int
    param_count: int
    param_index: int

    @property
    def param_id_bytes(self) -> bytes:
        return encode_param_id(self.param_id)

    @property
    def param_value(self) -> float:
        """The float for the wire field (bytewise for INT32)."""
        return wire_float(self.value, self.param_type)


@dataclass(frozen=True)
class SetOutcome:
    """Result of a PARAM_SET: whether it changed the value, what to reply, and why not."""

    accepted: bool
    reply: ParamValue | None  # PARAM_VALUE to broadcast (current value); None: unknown name
    error: str = ""


@dataclass(frozen=True)
class LoadReport:
    applied: tuple[str, ...] = ()
    unknown: tuple[str, ...] = ()  # names in the file we do not have: ignored
    rejected: tuple[str, ...] = ()  # one clear message per refused value: old value kept


ChangeCallback = Callable[[str, ParamValueT], None]


def _c(name: str, default: float, lo: float, hi: float, unit: str, desc: str) -> ParamSpec:
    return ParamSpec(name, REAL32, default, lo, hi, unit, desc)


def _i(
    name: str, default: int, lo: int, hi: int, unit: str, desc: str, ro: bool = False
) -> ParamSpec:
    return ParamSpec(name, INT32, default, lo, hi, unit, desc, ro)


def default_specs(vehicle: VehicleParams | None = None, sys_id: int = 1) -> tuple[ParamSpec, ...]:
    """The autopilot's parameters. MDL_* defaults come from ``vehicle`` (the controller's model)
    when given, else the paper's vehicle (m = 2 kg, I = 1.2416 kg m^2, d = 0.1 m)."""
    m, (ix, iy, iz), d = (2.0, (1.2416, 1.2416, 1.2416), 0.1)
    if vehicle is not None:
        m, (ix, iy, iz), d = vehicle.mass, vehicle.inertia, vehicle.arm_length
    return (
        _c("EFL_LAMBDA_V", 16.0, 0.0, 1000.0, "1/s", "Altitude/angle PD: velocity gain (lambda_v)"),
        _c(
            "EFL_LAMBDA_P",
            64.0,
            0.0,
            10000.0,
            "1/s^2",
            "Altitude/angle PD: position gain (lambda_p)",
        ),
        _c("EFL_LAM", 8.0, 0.0, 1000.0, "1/s", "Adaptive law: sliding surface s = e_dot + lam e"),
        _c("EFL_KV", 8.0, 0.0, 1000.0, "1/s", "Adaptive law: gain Kv on s"),
        _c("EFL_GAMMA_P", 1.0, 0.0, 1000.0, "", "Adaptation gain Gamma, roll moment A_p"),
        _c("EFL_GAMMA_Q", 1.0, 0.0, 1000.0, "", "Adaptation gain Gamma, pitch moment A_q"),
        _c("EFL_GAMMA_R", 1.0, 0.0, 1000.0, "", "Adaptation gain Gamma, yaw moment A_r"),
        _i(
            "EFL_ADAPTIVE", 1, 0, 1, "", "1: adaptive moment estimator on, 0: plain linearizing law"
        ),
        _c("EFL_MOM_BOUND", 1.0, 0.0, 100.0, "N m", "Bound on each estimated aerodynamic moment"),
        _i("EFL_XY_LOOP", 0, 0, 1, "",
           "0: x/y open loop (the paper), 1: outer x/y loop closed on the navigation estimate; "
           "set only while landed"),
        _c("EFL_XY_KP", 4.0, 0.0, 100.0, "1/s^2",
           "Outer x/y loop: position gain k_p (4 with EFL_XY_KV 4: double pole at -2 rad/s)"),
        _c("EFL_XY_KV", 4.0, 0.0, 100.0, "1/s", "Outer x/y loop: velocity gain k_v"),
        _c("EFL_XY_TILT", 0.6, 0.05, 1.2, "rad", "Outer x/y loop: tilt limit of its acceleration"),
        _c("EFL_XY_KI", 0.0, 0.0, 100.0, "1/s^2",
           "Outer x/y loop: integral gain on the velocity error e' + (KP/KV) e (PX4: "
           "MPC_XY_VEL_I_ACC), 0 (the default) disables; 1 with EFL_XY_KP, EFL_XY_KV 4, 4: "
           "poles -0.25, -1.88 +- 0.75j rad/s (removes a steady wind's offset on x500; on "
           "the paper vehicle, whose rotors saturate, it made one of 9 RTK flights unstable)"),
        _c("EFL_XY_I_MAX", 2.0, 0.01, 20.0, "m/s^2", "Outer x/y loop: bound of its integral"),
        _c("EFL_Z_KI", 16.0, 0.0, 10000.0, "1/s^2",
           "Closed loop: altitude integral gain on e_z' + (LAMBDA_P/LAMBDA_V) e_z into the "
           "altitude law (PX4: MPC_Z_VEL_I_ACC), 0 disables; 16 with EFL_LAMBDA_V, _P 16, 64: "
           "poles -0.98, -7.5 +- 3.0j rad/s"),
        _c("EFL_Z_I_MAX", 3.0, 0.01, 20.0, "m/s^2", "Closed loop: bound of the altitude integral"),
        _c("MDL_MASS", m, 0.01, 1000.0, "kg", "Controller model: mass"),
        _c("MDL_IXX", ix, 1e-6, 100.0, "kg m^2", "Controller model: inertia about body x (FRD)"),
        _c("MDL_IYY", iy, 1e-6, 100.0, "kg m^2", "Controller model: inertia about body y (FRD)"),
        _c("MDL_IZZ", iz, 1e-6, 100.0, "kg m^2", "Controller model: inertia about body z (FRD)"),
        _c("MDL_ARM", d, 0.01, 10.0, "m", "Controller model: arm length d"),
        _c("COM_SENS_TO", 0.5, 0.01, 10.0, "s", "Sensor data older than this: sensor failsafe"),
        _c("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "Offboard setpoints older than this: hold"),
        _i("EFL_SP_STAMPED", 0, 0, 1, "",
           "1: a setpoint stamped (time_boot_ms) ahead of the autopilot's clock waits for that "
           "time (timestamped trajectories); 0: every setpoint applies on receipt (PX4)"),
        _c("COM_OBL_HOLD_T", 5.0, 0.0, 300.0, "s", "Hold this long after offboard loss, then land"),
        _c("EKF_GPS_DELAY", 0.15, 0.0, 0.5, "s",
           "EKF: GPS measurement delay (time of validity = HIL_GPS time_usec - this)"),
        _c("EKF_GPS_P_GATE", 5.0, 1.0, 100.0, "SD", "EKF: GPS position innovation gate"),
        _c("EKF_GPS_V_GATE", 5.0, 1.0, 100.0, "SD", "EKF: GPS velocity innovation gate"),
        _c("EKF_BARO_GATE", 5.0, 1.0, 100.0, "SD", "EKF: barometer height innovation gate"),
        _c("EKF_HDG_GATE", 5.0, 1.0, 100.0, "SD", "EKF: magnetometer heading innovation gate"),
        _c("EKF_GPS_P_NOISE", 0.5, 0.01, 100.0, "m",
           "EKF: GPS position noise, lower bound of the reported eph"),
        _c("EKF_GPS_V_NOISE", 0.1, 0.01, 10.0, "m/s", "EKF: GPS velocity noise"),
        _i("EKF_GPS_HGT", 1, 0, 1, "",
           "EKF: 1 fuses the GPS height (EKF2_GPS_CTRL bit 1; the barometer stays the reference "
           "and its drift is estimated), noise max(epv, 1.5 EKF_GPS_P_NOISE); 0 not"),
        _c("EKF_GPS_TOUT", 5.0, 0.1, 60.0, "s",
           "EKF: GPS lost or rejected this long in flight: land"),
        _c("EKF_DIV_T", 5.0, 0.1, 60.0, "s",
           "EKF: innovations beyond the gate this long without a pass: diverged, land"),
        ParamSpec("EKF2_EV_CTRL", INT32, 9, 0, 11, "",
                  "EKF: external vision fusion, bitmask: 1 horizontal position, 2 vertical "
                  "position, 8 yaw (PX4's bits; 4, velocity, is not supported); 0: ignored",
                  bits=11),
        ParamSpec("EKF2_MAG_TYPE", INT32, 1, 0, 6, "",
                  "EKF: magnetometer: 0 heading correcting every state (the tilt too), 1 heading "
                  "correcting the yaw only, "
                  "6 initial yaw only (PX4's values; the others are not supported)",
                  choices=(0, 1, 6)),
        _c("EKF2_EV_DELAY", 50.0, 0.0, 300.0, "ms",
           "EKF: vision measurement delay (time of validity = the sample's stamp - this)"),
        _c("EKF2_EVP_NOISE", 0.1, 0.01, 10.0, "m",
           "EKF: vision position noise, lower bound of the reported variance's sigma"),
        _c("EKF2_TAU_POS", 0.25, 0.0, 1.0, "s",
           "EKF: output predictor, time constant of the horizontal position the x/y loop flies "
           "on toward the filter's (0: the filter's own)"),
        _c("EKF2_TAU_VEL", 0.25, 0.0, 1.0, "s",
           "EKF: output predictor, time constant of the horizontal velocity (0: the filter's)"),
        _c("MIS_TAKEOFF_ALT", 2.5, 0.1, 100.0, "m", "Takeoff altitude above home"),
        _c("EFL_SP_MAX_HOR", 1000.0, 1.0, 100000.0, "m",
           "Offboard: farthest position setpoint from home, horizontally; beyond: refused"),
        _c("EFL_SP_MAX_UP", 1000.0, 1.0, 100000.0, "m",
           "Offboard: highest position setpoint above home; higher: refused"),
        _c("EFL_SP_MAX_DOWN", 10.0, 0.0, 10000.0, "m",
           "Offboard: lowest position setpoint below home; lower: refused"),
        _c("EFL_SP_MAX_VEL", 20.0, 0.1, 1000.0, "m/s",
           "Offboard: largest setpoint speed (norm of the used velocity); faster: refused"),
        _c("EFL_SP_MAX_ACC", 50.0, 0.1, 1000.0, "m/s^2",
           "Offboard: largest setpoint acceleration (norm of the used ones); larger: refused"),
        _c("EFL_SP_MAX_YAWR", 10.0, 0.1, 100.0, "rad/s",
           "Offboard: largest setpoint yaw rate; faster: refused"),
        _c("EFL_SP_MAX_TILT", 1.2, 0.1, 1.5, "rad",
           "Offboard: largest attitude-setpoint tilt from level; more: refused"),
        _i("MAV_SYS_ID", sys_id, 1, 250, "", "MAVLink system id of this vehicle", ro=True),
        _c("NAV_ACC_RAD", 2.0, 0.05, 200.0, "m",
           "Mission/RTL: a target is reached within this horizontal distance (a waypoint's "
           "own acceptance radius, param2 > 0, overrides it)"),
        _c("RTL_RETURN_ALT", 5.0, 0.0, 1000.0, "m",
           "RTL: climb to this height above home before flying home (if below it)"),
        _c("MPC_XY_CRUISE", 2.0, 0.1, 50.0, "m/s",
           "Mission, RTL, reposition: horizontal speed along a leg (DO_CHANGE_SPEED sets it "
           "for the rest of a mission)"),
        _c("MPC_Z_V_AUTO_UP", 1.0, 0.1, 20.0, "m/s", "Mission, RTL: climb speed along a leg"),
        _c("MPC_Z_V_AUTO_DN", 0.7, 0.1, 20.0, "m/s", "Mission, RTL: descent speed along a leg"),
        _c("COM_RC_LOSS_T", 0.5, 0.1, 35.0, "s",
           "Position mode: MANUAL_CONTROL silent this long: manual control lost, hold"),
        _c("MPC_VEL_MANUAL", 5.0, 0.5, 20.0, "m/s",
           "Position mode: horizontal velocity at full stick (x forward, y right)"),
        _c("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "Position mode: climb rate at full stick"),
        _c("MPC_Z_VEL_MAX_DN", 1.0, 0.5, 4.0, "m/s", "Position mode: descent rate at full stick"),
        _c("MPC_MAN_Y_MAX", 150.0, 0.0, 400.0, "deg/s", "Position mode: yaw rate at full stick"),
    )


@dataclass
class ParamStore:
    """Parameter values keyed by name, in declaration order (index = declaration index)."""

    specs: Sequence[ParamSpec] = field(default_factory=default_specs)
    values: dict[str, ParamValueT] = field(init=False)
    version: int = field(init=False, default=0)  # +1 on every change: poll to pick up gains
    _index: dict[str, int] = field(init=False, repr=False)
    _callbacks: list[ChangeCallback] = field(init=False, default_factory=list, repr=False)

    def __post_init__(self) -> None:
        self.specs = tuple(self.specs)
        self._index = {s.name: i for i, s in enumerate(self.specs)}
        if len(self._index) != len(self.specs):
            raise ParamError("duplicate parameter names")
        self.values = {s.name: s.check(s.default) for s in self.specs}

    # ---- reading
    @property
    def count(self) -> int:
        return len(self.specs)

    def spec(self, key: str | int) -> ParamSpec:
        """Spec by name or index; KeyError if there is none."""
        if isinstance(key, int):
            if not 0 <= key < len(self.specs):
                raise KeyError(key)
            return self.specs[key]
        return self.specs[self._index[key]]

    def get(self, key: str | int) -> ParamValueT:
        return self.values[self.spec(key).name]

    def value_message(self, key: str | int) -> ParamValue:
        s = self.spec(key)
        return ParamValue(
            s.name, self.values[s.name], s.param_type, self.count, self._index[s.name]
        )

    def list_values(self) -> list[ParamValue]:
        """PARAM_VALUE for every parameter, in index order (answer to PARAM_REQUEST_LIST)."""
        return [self.value_message(i) for i in range(self.count)]

    def request_read(self, param_id: bytes | str, param_index: int) -> ParamValue | None:
        """PARAM_REQUEST_READ: by index unless it is -1, then by id; None if unknown."""
        try:
            if param_index >= 0:
                return self.value_message(param_index)
            return self.value_message(decode_param_id(param_id))
        except KeyError:
            return None

    # ---- changing
    def on_change(self, callback: ChangeCallback) -> None:
        """Call ``callback(name, value)`` after each change."""
        self._callbacks.append(callback)

    def set(self, name: str, value: ParamValueT, *, allow_read_only: bool = False) -> bool:
        """Set ``name`` (Python value); ParamError if refused. True if the value changed."""
        if name not in self._index:
            raise ParamError(f"unknown parameter {name!r}")
        s = self.spec(name)
        if s.read_only and not allow_read_only:
            raise ParamError(f"{name} is read-only")
        v = s.check(value)
        if v == self.values[name]:
            return False
        self.values[name] = v
        self.version += 1
        for cb in self._callbacks:
            cb(name, v)
        return True

    def handle_param_set(
        self, param_id: bytes | str, param_value: float | bytes, param_type: int
    ) -> SetOutcome:
        """A PARAM_SET from the wire: refused sets change nothing; reply is the current value."""
        name = decode_param_id(param_id)
        if name not in self._index:
            return SetOutcome(False, None, f"unknown parameter {name!r}")
        s = self.spec(name)
        try:
            if param_type != s.param_type:
                raise ParamError(f"{name}: type {param_type} sent, parameter is {s.param_type}")
            self.set(name, value_from_wire(param_value, param_type))
        except ParamError as e:
            return SetOutcome(False, self.value_message(name), str(e))
        return SetOutcome(True, self.value_message(name))

    # ---- persistence
    def to_dict(self) -> dict[str, ParamValueT]:
        return dict(self.values)

    def save(self, path: str | Path, *, _before_replace: Callable[[], None] | None = None) -> None:
        """Write all writable values to ``path`` atomically: temp file in the same directory, fsync,
        os.replace, fsync of the directory. A crash at any point leaves the old file or the new
        one, never a mix. ``_before_replace`` is a test hook run between fsync and replace."""
        path = Path(path)
        # Read-only parameters come from the configuration, not from the file.
        stored = {s.name: self.values[s.name] for s in self.specs if not s.read_only}
        doc = {"format": FILE_FORMAT, "version": FILE_VERSION, "params": stored}
        data = (json.dumps(doc, indent=1, allow_nan=False) + "\n").encode()
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            if _before_replace is not None:
                _before_replace()
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
        try:
            dfd = os.open(path.parent, os.O_RDONLY)
        except OSError:
            return  # platforms without directory fds
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)

    def load(self, path: str | Path) -> LoadReport:
        """Apply the values in ``path``. Unknown names are ignored, read-only and out-of-range
        or mistyped values are rejected (old value kept), each with a message in the report.
        A file that is not a parameter file raises ParamError and changes nothing."""
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, ValueError, RecursionError) as e:  # (RecursionError: nested deeply)
            raise ParamError(f"{path}: cannot read parameter file: {e}") from e
        if not isinstance(doc, dict) or doc.get("format") != FILE_FORMAT:
            raise ParamError(f"{path}: not a {FILE_FORMAT} file")
        params = doc.get("params")
        if not isinstance(params, dict):
            raise ParamError(f"{path}: 'params' must be a table of name -> value")
        return self.apply(params.items(), source=str(path))

    def apply(self, items: Iterable[tuple[str, object]], source: str = "") -> LoadReport:
        applied: list[str] = []
        unknown: list[str] = []
        rejected: list[str] = []
        where = f"{source}: " if source else ""
        for name, value in items:
            if name not in self._index:
                unknown.append(name)
                continue
            if self.spec(name).read_only:
                rejected.append(f"{where}{name} is read-only, kept {self.values[name]}")
                continue
            try:
                self.set(name, value)  # type: ignore[arg-type]  # check() validates the type
            except ParamError as e:
                rejected.append(f"{where}{e}; kept {self.values[name]}")
                continue
            applied.append(name)
        return LoadReport(tuple(applied), tuple(unknown), tuple(rejected))

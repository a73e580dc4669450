"""The one vehicle-parameter type, SI units, loaded from TOML presets and validated on load.

The simulator's plant and the controller's model are two instances of this type, so model error
is a choice of parameters (``VehicleParams.scaled``), never a fork of code.

Preset keys (SI; see ``protocols/presets/*.toml``)::

    name = "paper"            # free text
    source = "..."            # where the numbers come from
    mass = 2.0                # kg
    inertia = [Ix, Iy, Iz]    # kg m^2, principal moments about body x, y, z (FRD)
    arm_length = 0.1          # m, centre of mass to each rotor axis
    layout = "plus"           # "plus" or "x" (see protocols.layout)
    [rotor]
    thrust_coefficient = ...  # N/(rad/s)^2: thrust = k_f * omega^2
    torque_coefficient = ...  # N m/(rad/s)^2: reaction torque = k_m * omega^2
    max_speed = ...           # rad/s, speed at command 1.0
    min_speed = 0.0           # rad/s, lowest speed while armed
    time_constant = 0.0       # s, first-order motor lag; 0 means none
    drag_coefficient = 0.0    # kg/rad (N per m/s per rad/s): rotor drag, see RotorParams
    [aero]
    air_density = 1.225       # kg/m^3
    force_coefficients = [Cx, Cy, Cz]   # m^2: A_i = -1/2 rho C_i |W| W_i (world axes)
    moment_coefficients = [Cp, Cq, Cr]  # m^3: A_j = 1/2 rho C_j |W|^2 (body axes)
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

PRESET_DIR = Path(__file__).parent / "presets"
GRAVITY_M_S2 = 9.81
"""Gravity used everywhere, as in the paper (g = 9.81 m/s^2)."""

LAYOUTS = ("plus", "x")


class VehicleConfigError(ValueError):
    """A vehicle preset is missing, malformed or physically impossible."""


MODEL_SCALE_NAMES = ("m", "Ix", "Iy", "Iz", "d")
"""The model parameters a model scale multiplies, in the order of ``VehicleParams.scaled_each``."""


@dataclass(frozen=True)
class RotorParams:
    thrust_coefficient: float  # N/(rad/s)^2
    torque_coefficient: float  # N m/(rad/s)^2
    max_speed: float  # rad/s
    min_speed: float = 0.0  # rad/s
    time_constant: float = 0.0  # s; 0 = no motor lag
    drag_coefficient: float = 0.0
    """k_d, kg/rad = N/(m/s)/(rad/s): the induced and blade-flapping drag of one rotor,
    linear in the air-relative velocity in its plane, ``F_i = -k_d w_i P v_rel_frd`` with
    ``P = I - e3 e3^T`` (FRD). 0 = none (the paper's model)."""

    @property
    def max_thrust_n(self) -> float:
        """Thrust of one rotor at full speed, N."""
        return self.thrust_coefficient * self.max_speed**2

    @property
    def torque_per_thrust_m(self) -> float:
        """Reaction torque per newton of thrust, m (k_m / k_f)."""
        return self.torque_coefficient / self.thrust_coefficient


@dataclass(frozen=True)
class AeroParams:
    air_density: float = 1.225  # kg/m^3
    force_coefficients: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m^2
    moment_coefficients: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m^3


@dataclass(frozen=True)
class VehicleParams:
    name: str
    mass: float  # kg
    inertia: tuple[float, float, float]  # kg m^2 (Ix, Iy, Iz), body FRD principal axes
    arm_length: float  # m
    layout: str  # "plus" | "x"
    rotor: RotorParams
    aero: AeroParams = field(default_factory=AeroParams)
    source: str = ""

    def __post_init__(self) -> None:
        validate(self)

    @property
    def hover_thrust_n(self) -> float:
        """Total thrust that holds the vehicle still: m g."""
        return self.mass * GRAVITY_M_S2

    def scaled(self, k: float) -> VehicleParams:
        """The controller's model with mass, inertias and arm length scaled by ``k``.

        The paper's parametric-uncertainty case is ``k = 0.8`` (-20 % on m, Ix, Iy, Iz, d).
        """
        return self.scaled_each((k, k, k, k, k), name=f"{self.name} (model x{k:g})")

    def with_rotor_drag(self, drag_coefficient: float) -> VehicleParams:
        """The same vehicle with the rotor drag coefficient k_d (kg/rad) set, validated; the
        paper's own flights take the paper preset with 0 (the paper's model has none)."""
        return replace(self, rotor=replace(self.rotor, drag_coefficient=drag_coefficient))

    def scaled_each(self, k: tuple[float, float, float, float, float],
                    name: str | None = None) -> VehicleParams:
        """The controller's model with each of m, Ix, Iy, Iz, d scaled by its own factor
        (``MODEL_SCALE_NAMES`` order): the model error of one Monte Carlo draw."""
        if len(k) != len(MODEL_SCALE_NAMES) or not all(
                _is_number(v) and v > 0.0 for v in k):
            raise VehicleConfigError("model scales must be five positive finite numbers "
                                     f"({', '.join(MODEL_SCALE_NAMES)}), got {k!r}")
        return replace(
            self,
            name=name if name is not None else
            f"{self.name} (model x{','.join(f'{v:g}' for v in k)})",
            mass=self.mass * k[0],
            inertia=(self.inertia[0] * k[1], self.inertia[1] * k[2], self.inertia[2] * k[3]),
            arm_length=self.arm_length * k[4],
        )


def _is_number(value: object) -> bool:
    """A finite int or float; not a bool (TOML ``true`` is no mass of 1 kg)."""
    return (isinstance(value, int | float) and not isinstance(value, bool)
            and math.isfinite(value))


def _positive(name: str, value: float) -> None:
    if not (_is_number(value) and value > 0.0):
        raise VehicleConfigError(f"{name} must be a positive finite number, got {value!r}")


def _non_negative(name: str, value: float) -> None:
    if not (_is_number(value) and value >= 0.0):
        raise VehicleConfigError(f"{name} must be a finite number >= 0, got {value!r}")


def validate(p: VehicleParams) -> None:
    """Raise ``VehicleConfigError`` naming the first field that is wrong."""
    _positive("mass", p.mass)
    if len(p.inertia) != 3:
        raise VehicleConfigError(f"inertia must have 3 entries [Ix, Iy, Iz], got {p.inertia!r}")
    for axis, value in zip("xyz", p.inertia, strict=True):
        _positive(f"inertia I{axis}", value)
    ix, iy, iz = p.inertia
    if ix + iy < iz or iy + iz < ix or iz + ix < iy:
        raise VehicleConfigError(f"inertia {p.inertia!r} violates the triangle inequality")
    _positive("arm_length", p.arm_length)
    if not isinstance(p.name, str) or not isinstance(p.source, str):
        raise VehicleConfigError("name and source must be strings")
    if p.layout not in LAYOUTS:
        raise VehicleConfigError(f"layout must be one of {LAYOUTS}, got {p.layout!r}")
    r = p.rotor
    _positive("rotor.thrust_coefficient", r.thrust_coefficient)
    _positive("rotor.torque_coefficient", r.torque_coefficient)
    _positive("rotor.max_speed", r.max_speed)
    _non_negative("rotor.min_speed", r.min_speed)
    _non_negative("rotor.time_constant", r.time_constant)
    _non_negative("rotor.drag_coefficient", r.drag_coefficient)
    if r.min_speed >= r.max_speed:
        raise VehicleConfigError("rotor.min_speed must be below rotor.max_speed")
    try:
        max_thrust_n = r.max_thrust_n
    except OverflowError:  # (float ** raises where * would give inf)
        max_thrust_n = math.inf
    if not math.isfinite(4.0 * max_thrust_n):
        raise VehicleConfigError(
            f"rotor.thrust_coefficient * rotor.max_speed^2 must be finite, got "
            f"{r.thrust_coefficient!r} * {r.max_speed!r}^2")
    if 4.0 * r.max_thrust_n <= p.mass * GRAVITY_M_S2:
        raise VehicleConfigError(
            f"rotors cannot lift the vehicle: 4 x {r.max_thrust_n:.3f} N <= m g = "
            f"{p.mass * GRAVITY_M_S2:.3f} N"
        )
    a = p.aero
    _positive("aero.air_density", a.air_density)
    for name, vec in (
        ("aero.force_coefficients", a.force_coefficients),
        ("aero.moment_coefficients", a.moment_coefficients),
    ):
        if len(vec) != 3 or not all(_is_number(v) for v in vec):
            raise VehicleConfigError(f"{name} must be 3 finite numbers, got {vec!r}")


_TOP_KEYS = {"name", "source", "mass", "inertia", "arm_length", "layout", "rotor", "aero"}
_ROTOR_KEYS = {
    "thrust_coefficient", "torque_coefficient", "max_speed", "min_speed", "time_constant",
    "drag_coefficient",
}
_AERO_KEYS = {"air_density", "force_coefficients", "moment_coefficients"}


def _check_keys(where: str, table: dict[str, object], allowed: set[str]) -> None:
    unknown = set(table) - allowed
    if unknown:
        raise VehicleConfigError(f"unknown key(s) in {where}: {sorted(unknown)}")


def vehicle_from_dict(data: dict[str, object], default_name: str = "vehicle") -> VehicleParams:
    """Build and validate ``VehicleParams`` from a parsed preset table."""
    _check_keys("vehicle preset", data, _TOP_KEYS)
    try:
        rotor_t = data["rotor"]
        if not isinstance(rotor_t, dict):
            raise VehicleConfigError("[rotor] must be a table")
        _check_keys("[rotor]", rotor_t, _ROTOR_KEYS)
        aero_t = data.get("aero", {})
        if not isinstance(aero_t, dict):
            raise VehicleConfigError("[aero] must be a table")
        _check_keys("[aero]", aero_t, _AERO_KEYS)
        rotor = RotorParams(
            thrust_coefficient=rotor_t["thrust_coefficient"],
            torque_coefficient=rotor_t["torque_coefficient"],
            max_speed=rotor_t["max_speed"],
            min_speed=rotor_t.get("min_speed", 0.0),
            time_constant=rotor_t.get("time_constant", 0.0),
            drag_coefficient=rotor_t.get("drag_coefficient", 0.0),
        )
        aero = AeroParams(
            air_density=aero_t.get("air_density", 1.225),
            force_coefficients=tuple(aero_t.get("force_coefficients", (0.0, 0.0, 0.0))),
            moment_coefficients=tuple(aero_t.get("moment_coefficients", (0.0, 0.0, 0.0))),
        )
        inertia = data["inertia"]
        if not isinstance(inertia, list | tuple):
            raise VehicleConfigError(f"inertia must be a list [Ix, Iy, Iz], got {inertia!r}")
        return VehicleParams(
            name=data.get("name", default_name),  # type: ignore[arg-type]
            source=data.get("source", ""),  # type: ignore[arg-type]
            mass=data["mass"],  # type: ignore[arg-type]
            inertia=tuple(inertia),
            arm_length=data["arm_length"],  # type: ignore[arg-type]
            layout=data.get("layout", "plus"),  # type: ignore[arg-type]
            rotor=rotor,
            aero=aero,
        )
    except KeyError as exc:
        raise VehicleConfigError(f"missing key {exc.args[0]!r} in vehicle preset") from exc
    except TypeError as exc:
        raise VehicleConfigError(f"malformed vehicle preset: {exc}") from exc


def load_vehicle(path_or_name: str | Path) -> VehicleParams:
    """Load a preset by file path, or by name from ``protocols/presets`` (``"paper"``)."""
    path = Path(path_or_name)
    if not path.suffix and not path.exists():
        path = PRESET_DIR / f"{path_or_name}.toml"
    if not path.is_file():
        names = sorted(p.stem for p in PRESET_DIR.glob("*.toml"))
        raise VehicleConfigError(f"no vehicle file {str(path_or_name)!r} (presets: {names})")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, RecursionError) as exc:  # (RecursionError: nested deeply)
        raise VehicleConfigError(f"{path}: not valid TOML: {exc}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise VehicleConfigError(f"{path}: cannot read: {exc}") from exc
    try:
        return vehicle_from_dict(data, default_name=path.stem)
    except VehicleConfigError as exc:
        raise VehicleConfigError(f"{path}: {exc}") from exc

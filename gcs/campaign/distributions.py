"""What a campaign draws: the distributions of its runs, and run i's flight from its own seed.

A distribution is read from a TOML table (``load_toml``) and from command-line settings
(``parse_setting``: ``NAME=LO:HI`` or ``NAME=VALUE``), both into the same nested dict and
validated once (``distribution_from_dict``). Every drawn quantity is uniform in a closed range
``[lo, hi]`` (lo = hi: fixed); ``trajectory`` and ``adaptive`` are choices, each equally
likely.

Run i's seed is the i-th child of the campaign seed (``numpy.random.SeedSequence`` with spawn
key (i,)), and run i's parameters are drawn from a Generator on that seed alone, in the fixed
order of ``PARAMETERS``: run i is the same on any machine, in any chunk, in a campaign of any
size.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.lab.measurement_noise import SENSOR_NOISE_NAMES
from gcs.lab.scenarios import FlightSpec
from gcs.lab.trajectories import NAMED
from protocols.vehicle import MODEL_SCALE_NAMES

RANGED: dict[str, tuple[str, ...]] = {
    "model_scale": MODEL_SCALE_NAMES,  # the controller's model / the plant, per parameter
    "wind_moment_frd_nm": ("p", "q", "r"),  # true constant disturbance moment, N m, FRD
    "wind_ned_m_s": ("n", "e", "d"),  # steady translational wind, m/s, NED
    "initial_p_ned_m": ("n", "e", "d"),  # the plant's position at t = 0, m, NED
    "initial_ypr_rad": ("yaw", "pitch", "roll"),  # the plant's attitude at t = 0, rad
    "sensor_noise": SENSOR_NOISE_NAMES,  # white measurement noise's standard deviations
}
"""The drawn groups and their components: each component a uniform range."""

DRAWN_LAST = ("sensor_noise",)
"""Groups drawn after the choices (``adaptive``, ``trajectory``), so that a distribution
without them draws every run as before they existed."""

FIXED: dict[str, tuple[float, float, float]] = {
    # name -> (default, least, greatest): the same for every run
    "duration_s": (10.0, 1e-3, 86_400.0),
    "control_rate_hz": (500.0, 1.0, 10_000.0),
    "physics_rate_hz": (1000.0, 1.0, 100_000.0),
    "log_rate_hz": (100.0, 1e-3, 10_000.0),
}

DEFAULT_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "model_scale": {k: (1.0, 1.0) for k in MODEL_SCALE_NAMES},
    "wind_moment_frd_nm": {k: (0.0, 0.0) for k in RANGED["wind_moment_frd_nm"]},
    "wind_ned_m_s": {k: (0.0, 0.0) for k in RANGED["wind_ned_m_s"]},
    "initial_p_ned_m": {k: (0.0, 0.0) for k in RANGED["initial_p_ned_m"]},
    "initial_ypr_rad": {k: (0.0, 0.0) for k in RANGED["initial_ypr_rad"]},
    "sensor_noise": {k: (0.0, 0.0) for k in RANGED["sensor_noise"]},
}

LIMITS: dict[str, tuple[float, float]] = {
    # group -> the range a component's bounds must lie in (a model scale is positive)
    "model_scale": (0.01, 100.0),
    "wind_moment_frd_nm": (-10.0, 10.0),
    "wind_ned_m_s": (-50.0, 50.0),
    "initial_p_ned_m": (-1000.0, 1000.0),
    "initial_ypr_rad": (-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3),
    "sensor_noise": (0.0, 10.0),
}

PARAMETERS: tuple[str, ...] = (
    *(f"{g}.{c}" for g, comps in RANGED.items() if g not in DRAWN_LAST for c in comps),
    "adaptive",  # 1.0: the adaptive wind-moment estimator runs
    "trajectory",  # a name of ``NAMED``
    *(f"{g}.{c}" for g in DRAWN_LAST for c in RANGED[g]),
)
"""A run's drawn parameters (the campaign table's columns), in the order they are drawn."""


class DistributionError(ValueError):
    """A campaign's distribution (TOML or setting) is malformed or out of range."""


@dataclass(frozen=True)
class Distribution:
    """The campaign's distributions (see the module docstring)."""

    ranges: dict[str, dict[str, tuple[float, float]]]
    """group -> component -> (lo, hi): ``RANGED``."""
    trajectories: tuple[str, ...] = ("paper-helix",)
    adaptive: tuple[bool, ...] = (False,)
    duration_s: float = 10.0
    control_rate_hz: float = 500.0
    physics_rate_hz: float = 1000.0
    log_rate_hz: float = 100.0
    ground: bool = False  # the paper has no ground plane (``reproduce``'s default)

    def as_dict(self) -> dict[str, Any]:
        """The TOML/JSON form, which ``distribution_from_dict`` reads back."""
        out: dict[str, Any] = {g: {c: list(r) for c, r in comps.items()}
                               for g, comps in self.ranges.items()}
        out.update(trajectory=list(self.trajectories), adaptive=list(self.adaptive),
                   duration_s=self.duration_s, control_rate_hz=self.control_rate_hz,
                   physics_rate_hz=self.physics_rate_hz, log_rate_hz=self.log_rate_hz,
                   ground=self.ground)
        return out


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise DistributionError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _range(where: str, value: Any, limits: tuple[float, float]) -> tuple[float, float]:
    if isinstance(value, list | tuple):
        if len(value) != 2:
            raise DistributionError(f"{where}: expected [lo, hi], got {value!r}")
        lo, hi = _number(where, value[0]), _number(where, value[1])
    else:
        lo = hi = _number(where, value)
    if lo > hi:
        raise DistributionError(f"{where}: lo {lo:g} is above hi {hi:g}")
    if lo < limits[0] or hi > limits[1]:
        raise DistributionError(f"{where}: [{lo:g}, {hi:g}] is outside "
                                f"[{limits[0]:g}, {limits[1]:g}]")
    return lo, hi


def _choices(where: str, value: Any, kind: type, allowed: tuple[Any, ...]) -> tuple[Any, ...]:
    items = value if isinstance(value, list | tuple) else [value]
    if not items:
        raise DistributionError(f"{where}: expected at least one choice")
    for item in items:
        if not isinstance(item, kind) or item not in allowed:
            raise DistributionError(f"{where}: {item!r} is not one of "
                                    + ", ".join(str(a).lower() for a in allowed))
    return tuple(dict.fromkeys(items))  # (each once, in the order given)


def distribution_from_dict(d: dict[str, Any]) -> Distribution:
    """Validate ``d`` (the TOML form; missing keys take their defaults)."""
    known = set(RANGED) | set(FIXED) | {"trajectory", "adaptive", "ground"}
    for key in d:
        if key not in known:
            raise DistributionError(f"unknown key {key!r} (known: {', '.join(sorted(known))})")
    ranges = {g: dict(comps) for g, comps in DEFAULT_RANGES.items()}
    for group, comps in RANGED.items():
        given = d.get(group, {})
        if not isinstance(given, dict):
            raise DistributionError(f"{group}: expected a table of {', '.join(comps)}")
        for comp, value in given.items():
            if comp not in comps:
                raise DistributionError(f"{group}.{comp}: unknown (known: {', '.join(comps)})")
            ranges[group][comp] = _range(f"{group}.{comp}", value, LIMITS[group])
    fixed = {}
    for name, (default, lo, hi) in FIXED.items():
        value = _number(name, d.get(name, default))
        if not lo <= value <= hi:
            raise DistributionError(f"{name}: {value:g} is outside [{lo:g}, {hi:g}]")
        fixed[name] = value
    if fixed["physics_rate_hz"] < fixed["control_rate_hz"]:
        raise DistributionError(f"physics_rate_hz {fixed['physics_rate_hz']:g} is below "
                                f"control_rate_hz {fixed['control_rate_hz']:g}")
    ground = d.get("ground", False)
    if not isinstance(ground, bool):
        raise DistributionError(f"ground: expected true or false, got {ground!r}")
    return Distribution(
        ranges=ranges,
        trajectories=_choices("trajectory", d.get("trajectory", ["paper-helix"]), str, NAMED),
        adaptive=_choices("adaptive", d.get("adaptive", [False]), bool, (False, True)),
        ground=ground, **fixed)


def load_toml(path: str | Path) -> dict[str, Any]:
    """The campaign table of a TOML file (not yet validated)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise DistributionError(f"{path}: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DistributionError(f"{path}: {exc}") from None


def parse_setting(text: str) -> tuple[str, Any]:
    """``GROUP.COMP=LO:HI`` (a range), ``GROUP=LO:HI`` (every component of the group),
    ``trajectory=a,b``, ``adaptive=on|off|both``, ``NAME=VALUE``: (dotted name, TOML value)."""
    name, sep, value = text.partition("=")
    name, value = name.strip(), value.strip()
    if not sep or not name or not value:
        raise DistributionError(f"expected NAME=VALUE, got {text!r}")
    if name == "trajectory":
        return name, [v.strip() for v in value.split(",")]
    if name == "adaptive":
        choice = {"on": [True], "off": [False], "both": [False, True]}.get(value)
        if choice is None:
            raise DistributionError(f"adaptive: expected on, off or both, got {value!r}")
        return name, choice
    if name == "ground":
        if value not in ("true", "false"):
            raise DistributionError(f"ground: expected true or false, got {value!r}")
        return name, value == "true"
    try:
        numbers = [float(v) for v in value.split(":")]
    except ValueError:
        raise DistributionError(f"{name}: expected a number or LO:HI, got {value!r}") from None
    if len(numbers) > 2:
        raise DistributionError(f"{name}: expected a number or LO:HI, got {value!r}")
    return name, numbers if len(numbers) == 2 else numbers[0]


def apply_settings(d: dict[str, Any], settings: list[str]) -> dict[str, Any]:
    """``d`` (the TOML form) with each of ``settings`` (``parse_setting``) put over it."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()}
    for text in settings:
        name, value = parse_setting(text)
        group, _, comp = name.partition(".")
        if group in RANGED:
            table = out.setdefault(group, {})
            if not isinstance(table, dict):
                raise DistributionError(f"{group}: expected a table")
            for c in ([comp] if comp else RANGED[group]):
                table[c] = value
        elif comp:
            raise DistributionError(f"{name}: unknown (ranged groups: {', '.join(RANGED)})")
        else:
            out[name] = value
    return out


def run_seed(campaign_seed: int, run: int) -> int:
    """Run ``run``'s seed: its spawn child of the campaign seed, as a 63-bit integer."""
    child = np.random.SeedSequence(campaign_seed, spawn_key=(run,))
    return int(child.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def draw(dist: Distribution, seed: int) -> dict[str, Any]:
    """One run's parameters (``PARAMETERS``) from a Generator on ``seed`` alone."""
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {}
    for name in PARAMETERS:
        if name == "adaptive":
            out[name] = float(dist.adaptive[int(rng.integers(len(dist.adaptive)))])
        elif name == "trajectory":
            out[name] = dist.trajectories[int(rng.integers(len(dist.trajectories)))]
        else:
            group, _, comp = name.partition(".")
            lo, hi = dist.ranges[group][comp]
            out[name] = float(rng.uniform(lo, hi))
    return out


def spec_of(dist: Distribution, params: dict[str, Any], seed: int) -> FlightSpec:
    """The flight of one run's drawn ``params`` (measurements from the truth with the drawn
    white noise, x/y open: the paper's); its noise is keyed by ``seed``."""
    def vec(group: str) -> tuple[float, ...]:
        return tuple(float(params[f"{group}.{c}"]) for c in RANGED[group])

    m, ix, iy, iz, dd = vec("model_scale")
    a, b, c = vec("wind_moment_frd_nm")
    wn, we, wd = vec("wind_ned_m_s")
    pn, pe, pd = vec("initial_p_ned_m")
    yaw, pitch, roll = vec("initial_ypr_rad")
    s_angle, s_rate, s_z, s_vz = vec("sensor_noise")
    return FlightSpec(scenario="campaign", duration_s=dist.duration_s,
                      control_rate_hz=dist.control_rate_hz,
                      physics_rate_hz=dist.physics_rate_hz, log_rate_hz=dist.log_rate_hz,
                      model_scales=(m, ix, iy, iz, dd), wind_moment_frd_nm=(a, b, c),
                      adaptive=bool(params["adaptive"]), trajectory=str(params["trajectory"]),
                      seed=seed, ground=dist.ground, wind_ned_m_s=(wn, we, wd),
                      initial_p_ned_m=(pn, pe, pd), initial_ypr_rad=(yaw, pitch, roll),
                      sensor_noise=(s_angle, s_rate, s_z, s_vz), xy_loop="open")


@dataclass(frozen=True)
class Run:
    """Run ``index`` of a campaign: its seed, drawn parameters and flight."""

    index: int
    seed: int
    params: dict[str, Any]
    spec: FlightSpec


def campaign_run(dist: Distribution, campaign_seed: int, index: int) -> Run:
    """Run ``index`` of the campaign on ``campaign_seed`` (a pure function of the three)."""
    seed = run_seed(campaign_seed, index)
    params = draw(dist, seed)
    return Run(index, seed, params, spec_of(dist, params, seed))

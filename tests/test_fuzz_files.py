"""Fuzzing the file loaders: the parameter file (``ParamStore.load``), the vehicle TOML
(``load_vehicle``) and the trajectory CSV (``CsvTrajectory.load``).

Inputs: random bytes; documents of the right shape with arbitrary values (any JSON / TOML
value where a number belongs: huge integers, floats beyond float32, strings, booleans,
tables); CSV rows of arbitrary numbers and text. Properties:

- the loader raises its own error (``ParamError``, ``VehicleConfigError``, ``TrajectoryError``:
  the one-line message a CLI prints with exit 2) and nothing else;
- a refused parameter file changes no value, a refused value in a good file keeps the old one;
- what is accepted is in its documented envelope: every parameter within its declared range;
  a vehicle with positive finite mass, inertias, arm, rotor constants and a finite maximum
  thrust that lifts it; a trajectory whose setpoints are finite at every time.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from fuzzing import fuzz, tried
from hypothesis import example, given
from hypothesis import strategies as st

from autopilot.params import ParamError
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from gcs.lab.trajectories import CsvTrajectory, TrajectoryError
from protocols.vehicle import GRAVITY_M_S2, PRESET_DIR, VehicleConfigError, load_vehicle

VEHICLE = load_vehicle("paper")
PARAMS = AutopilotCore(AutopilotConfig(VEHICLE)).params
SPECS = list(PARAMS.specs)
TMP = Path(tempfile.mkdtemp(prefix="fuzz-files-"))

numbers = st.one_of(
    st.floats(), st.integers(), st.sampled_from([10**400, -(10**400), 2**63, 1e308, 3.5e38,
                                                 -3.5e38, 0, -0.0, 1e-320]),
    st.integers(-(2**64), 2**64))
anything = st.recursive(st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=10)),
                        lambda c: st.one_of(st.lists(c, max_size=3),
                                            st.dictionaries(st.text(max_size=5), c, max_size=3)),
                        max_leaves=6)


def _write(name: str, data: bytes | str) -> Path:
    p = TMP / name
    p.write_bytes(data.encode() if isinstance(data, str) else data)
    return p


# --- the parameter file -------------------------------------------------------------------------

@st.composite
def param_docs(draw: st.DrawFn) -> str:
    params: dict[str, Any] = {}
    for spec in draw(st.lists(st.sampled_from(SPECS), max_size=5)):
        params[spec.name] = draw(st.one_of(numbers, anything,
                                           st.floats(spec.min, spec.max),
                                           st.integers(int(spec.min), int(spec.max))))
    if draw(st.booleans()):
        params[draw(st.text(max_size=8))] = draw(anything)
    doc: Any = {"format": "eulerfl-params", "version": 1, "params": params}
    if draw(st.integers(0, 5)) == 0:
        doc = draw(anything)
    text = json.dumps(doc)  # (Python's json writes NaN and Infinity, as a hand edit might)
    if draw(st.integers(0, 4)) == 0 and text:
        text = text[:draw(st.integers(0, len(text) - 1))]
    return text


@fuzz(200)
@given(st.one_of(param_docs(), st.binary(max_size=200).map(lambda b: b.decode("latin-1"))))
@example('{"format": "eulerfl-params", "version": 1, "params": {"EFL_KV": 1' + "0" * 400 + "}}")
@example('{"format": "eulerfl-params", "version": 1, "params": {"EFL_KV": ' + "1" * 5000 + "}}")
@example("[" * 100_000)
def test_params_file_loads_or_is_refused_with_param_error(text: str) -> None:
    tried()
    store = AutopilotCore(AutopilotConfig(VEHICLE)).params
    before = dict(store.values)
    path = _write("params.json", text.encode("utf-8", "surrogatepass"))
    try:
        rep = store.load(path)
    except ParamError as e:
        assert "\n" not in str(e)
        assert store.values == before  # a refused file changes nothing
        return
    for msg in rep.rejected:
        assert "\n" not in msg
    for spec in SPECS:
        v = store.values[spec.name]
        assert math.isfinite(v) and (float(np.float32(spec.min)) <= v
                                       <= float(np.float32(spec.max))), (spec.name, v)
        if spec.name not in rep.applied:
            assert v == before[spec.name]


# --- the vehicle TOML ---------------------------------------------------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return '""'


toml_numbers = st.one_of(st.floats(), st.integers(-(2**63), 2**63 - 1),
                         st.sampled_from([1e200, 1e308, 1e-300, 0.0, -1.0, 2.0, 0.0012, 1e154]))
toml_values = st.one_of(toml_numbers, st.booleans(), st.text(max_size=6),
                        st.lists(toml_numbers, max_size=4))


@st.composite
def vehicle_docs(draw: st.DrawFn) -> str:
    """The paper preset with some values replaced by anything."""
    base = (PRESET_DIR / "paper.toml").read_text().splitlines()
    out = []
    for line in base:
        key = line.split("=", 1)[0].strip()
        if "=" in line and not line.lstrip().startswith("#") and draw(st.integers(0, 3)) == 0:
            choice = draw(st.integers(0, 2))
            if choice == 0:
                continue  # a key missing
            value = draw(toml_numbers if choice == 1 else toml_values)
            out.append(f"{key} = {_toml_value(value)}")
        else:
            out.append(line)
    text = "\n".join(out) + "\n"
    if draw(st.integers(0, 6)) == 0:
        text = text[:draw(st.integers(0, len(text)))]
    return text


@fuzz(200)
@given(st.one_of(vehicle_docs(), st.binary(max_size=200).map(lambda b: b.decode("latin-1"))))
@example((PRESET_DIR / "paper.toml").read_text().replace("max_speed = ", "max_speed = 1e200 #"))
@example("a = " + "[" * 5000 + "]" * 5000)
def test_vehicle_toml_loads_or_is_refused_with_vehicle_config_error(text: str) -> None:
    tried()
    path = _write("vehicle.toml", text.encode("utf-8", "surrogatepass"))
    try:
        v = load_vehicle(path)
    except VehicleConfigError as e:
        assert "\n" not in str(e).strip() or "TOML" in str(e)
        return
    for x in (v.mass, *v.inertia, v.arm_length, v.rotor.thrust_coefficient,
              v.rotor.torque_coefficient, v.rotor.max_speed, v.aero.air_density):
        assert isinstance(x, int | float) and not isinstance(x, bool)
        assert math.isfinite(x) and x > 0.0
    assert math.isfinite(v.rotor.max_thrust_n) and 4.0 * v.rotor.max_thrust_n > v.hover_thrust_n
    assert math.isfinite(v.mass * GRAVITY_M_S2)


# --- the trajectory CSV -------------------------------------------------------------------------

csv_numbers = st.one_of(st.floats(), st.floats(-100.0, 100.0),
                        st.sampled_from([1e308, -1e308, 1e-300, 5e-324, 0.0]))


@st.composite
def csv_docs(draw: st.DrawFn) -> str:
    n = draw(st.integers(0, 6))
    t0 = draw(st.one_of(st.just(0.0), csv_numbers))
    rows = []
    t = t0
    for _ in range(n):
        t = t + draw(st.one_of(st.floats(1e-3, 10.0), csv_numbers))
        cells = [repr(t)] + [repr(draw(csv_numbers)) for _ in range(4)]
        if draw(st.integers(0, 8)) == 0:
            cells[draw(st.integers(0, 4))] = draw(st.text(max_size=5))
        if draw(st.integers(0, 8)) == 0:
            cells = cells[:draw(st.integers(0, 5))]
        rows.append(",".join(cells))
    header = "t,x,y,z,yaw" if draw(st.integers(0, 8)) else draw(st.text(max_size=10))
    return "\n".join([header, *rows]) + "\n"


@fuzz(200)
@given(st.one_of(csv_docs(), st.binary(max_size=200).map(lambda b: b.decode("latin-1"))))
@example("t,x,y,z,yaw\n0,-1e308,0,0,0\n1,1e308,0,0,0\n")  # a segment of 2e308 m
@example("t,x,y,z,yaw\n0,0,0,0,0\n1e-300,1e10,0,0,0\n")  # a slope beyond float64
def test_trajectory_csv_loads_or_is_refused_with_trajectory_error(text: str) -> None:
    tried()
    path = _write("traj.csv", text.encode("utf-8", "surrogatepass"))
    try:
        traj = CsvTrajectory.load(path)
    except TrajectoryError as e:
        assert "\n" not in str(e)
        return
    tab = traj.table
    ts = list(tab[:, 0]) + [tab[0, 0] - 1.0, tab[-1, 0] + 1.0]
    ts += [0.5 * (a + b) for a, b in zip(tab[:-1, 0], tab[1:, 0], strict=True)]
    for t in ts:
        sp = traj(float(t))
        assert np.isfinite(sp.p_ned).all() and np.isfinite(sp.v_ned).all(), (t, sp)
        assert math.isfinite(sp.yaw) and math.isfinite(sp.yaw_rate)

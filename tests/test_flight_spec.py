"""A flight's model error per parameter and its initial state (the fields a Monte Carlo draw
sets): hand-checkable values."""

from __future__ import annotations

import pytest

import gcs.lab.reproduce
from gcs.cli import build_parser
from gcs.lab.commands import cmd_reproduce
from gcs.lab.reproduce import run_inprocess
from gcs.lab.scenarios import PAPER_DRAG_COEFFICIENT, FlightSpec, spec_from_args
from protocols.vehicle import MODEL_SCALE_NAMES, VehicleConfigError, load_vehicle


def test_scaled_each_multiplies_each_parameter_by_its_own_factor() -> None:
    v = load_vehicle("paper")
    m = v.scaled_each((0.5, 2.0, 3.0, 4.0, 0.25))
    assert m.mass == pytest.approx(v.mass * 0.5)
    assert m.inertia == pytest.approx((v.inertia[0] * 2.0, v.inertia[1] * 3.0,
                                       v.inertia[2] * 4.0))
    assert m.arm_length == pytest.approx(v.arm_length * 0.25)
    assert MODEL_SCALE_NAMES == ("m", "Ix", "Iy", "Iz", "d")


def test_scaled_is_scaled_each_with_one_factor() -> None:
    v = load_vehicle("paper")
    a, b = v.scaled(0.8), v.scaled_each((0.8,) * 5)
    assert (a.mass, a.inertia, a.arm_length) == (b.mass, b.inertia, b.arm_length)


@pytest.mark.parametrize("bad", [(1.0,) * 4, (1.0, 1.0, 0.0, 1.0, 1.0),
                                 (1.0, float("nan"), 1.0, 1.0, 1.0), (True, 1, 1, 1, 1)])
def test_scaled_each_refuses_bad_factors(bad: tuple) -> None:
    with pytest.raises(VehicleConfigError, match="five positive finite"):
        load_vehicle("paper").scaled_each(bad)


def test_spec_model_scales_override_the_single_scale() -> None:
    spec = FlightSpec(model_scale=0.8, model_scales=(1.0, 1.0, 1.0, 1.1, 1.0))
    m, v = spec.model_vehicle(), spec.plant_vehicle()
    assert m.mass == v.mass and m.inertia[2] == pytest.approx(1.1 * v.inertia[2])


def test_inprocess_flight_starts_at_the_initial_state() -> None:
    spec = FlightSpec(duration_s=0.02, trajectory="hover", ground=False,
                      initial_p_ned_m=(1.0, -2.0, -3.0), initial_ypr_rad=(0.1, 0.0, 0.0))
    log = run_inprocess(spec).log
    assert log["p_true_ned"][0] == pytest.approx([1.0, -2.0, -3.0])
    assert log["ypr_true"][0][0] == pytest.approx(0.1)


class _FlownError(Exception):
    """The spec ``gcs reproduce`` handed to the in-process runner."""


def test_reproduce_flies_the_paper_without_rotor_drag(monkeypatch: pytest.MonkeyPatch) -> None:
    assert load_vehicle("paper").rotor.drag_coefficient > 0.0  # (the preset has some)

    def runner(spec: FlightSpec) -> None:
        raise _FlownError(spec)

    monkeypatch.setattr(gcs.lab.reproduce, "run_inprocess", runner)
    for scenario in ("nominal", "uncertain", "wind"):
        args = build_parser().parse_args(["reproduce", "--out", "x", "--scenario", scenario])
        with pytest.raises(_FlownError) as flown:
            cmd_reproduce(args)
        spec = flown.value.args[0]
        assert spec.drag_coefficient == PAPER_DRAG_COEFFICIENT == 0.0
        assert spec.plant_vehicle().rotor.drag_coefficient == 0.0
    args = build_parser().parse_args(["reproduce", "--out", "x", "--vehicle", "x500"])
    with pytest.raises(_FlownError) as flown:
        cmd_reproduce(args)
    assert flown.value.args[0].plant_vehicle() == load_vehicle("x500")  # (its own drag)


def test_the_paper_flights_default_to_no_drag_the_sitl_flights_to_the_preset() -> None:
    paper = load_vehicle("paper")
    assert FlightSpec().plant_vehicle().rotor.drag_coefficient == 0.0  # (campaigns: the paper)
    assert FlightSpec().plant_vehicle() == paper.with_rotor_drag(0.0)
    demo = spec_from_args(build_parser().parse_args(["demo", "--out", "x"]), 250.0)
    assert demo.drag_coefficient is None
    assert demo.plant_vehicle() == paper  # what the simulator process loads
    assert FlightSpec(drag_coefficient=1e-4).plant_vehicle().rotor.drag_coefficient == 1e-4

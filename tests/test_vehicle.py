"""Vehicle parameters, presets and the shared motor layout: hand values and clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from protocols.layout import (
    allocation_matrix,
    paper_input_matrix,
    rotor_command_from_speed,
    rotor_positions_frd,
    rotor_speed_from_command,
)
from protocols.vehicle import GRAVITY_M_S2, VehicleConfigError, load_vehicle

PAPER = """
name = "t"
mass = 2.0
inertia = [1.0, 1.0, 1.0]
arm_length = 0.1
layout = "plus"
[rotor]
thrust_coefficient = 1.2e-5
torque_coefficient = 6.0e-7
max_speed = 1000.0
"""


def test_paper_preset_matches_the_paper() -> None:
    v = load_vehicle("paper")
    assert v.mass == 2.0
    assert v.inertia == (1.2416, 1.2416, 1.2416)
    assert v.arm_length == 0.1
    assert v.layout == "plus"
    assert v.hover_thrust_n == pytest.approx(2.0 * 9.81)
    assert GRAVITY_M_S2 == 9.81


def test_x500_preset_has_unequal_inertia_and_cites_a_source() -> None:
    v = load_vehicle("x500")
    assert v.inertia[2] > v.inertia[0]
    assert "PX4" in v.source
    assert v.rotor.torque_per_thrust_m == pytest.approx(0.016)


def test_rotor_drag_coefficients_of_the_presets() -> None:
    x500, paper = load_vehicle("x500"), load_vehicle("paper")
    assert x500.rotor.drag_coefficient == 8.06428e-5  # PX4 gz x500 model.sdf
    # paper: x500's scaled by k_d = c k_f / R, R in proportion to the arm (paper.toml)
    scaled = (x500.rotor.drag_coefficient * paper.rotor.thrust_coefficient
              / x500.rotor.thrust_coefficient * x500.arm_length / paper.arm_length)
    assert paper.rotor.drag_coefficient == pytest.approx(scaled, rel=1e-4)
    assert paper.rotor.drag_coefficient == 2.8017e-4
    # lumped at hover, 4 k_d w_h / m (1/s): 0.36 for the paper's, 0.12 for x500
    w_h = np.sqrt(paper.hover_thrust_n / 4.0 / paper.rotor.thrust_coefficient)
    assert 4.0 * paper.rotor.drag_coefficient * w_h / paper.mass == pytest.approx(0.358,
                                                                                  abs=1e-3)


def test_with_rotor_drag_sets_only_the_drag_and_validates() -> None:
    paper = load_vehicle("paper")
    v = paper.with_rotor_drag(0.0)
    assert v.rotor.drag_coefficient == 0.0
    assert v.with_rotor_drag(paper.rotor.drag_coefficient) == paper
    with pytest.raises(VehicleConfigError, match="rotor.drag_coefficient"):
        paper.with_rotor_drag(-1e-4)


def test_scaled_model() -> None:
    v = load_vehicle("paper").scaled(0.8)
    assert v.mass == pytest.approx(1.6)
    assert v.inertia[1] == pytest.approx(0.8 * 1.2416)
    assert v.arm_length == pytest.approx(0.08)
    with pytest.raises(VehicleConfigError):
        load_vehicle("paper").scaled(float("nan"))


@pytest.mark.parametrize(
    "edit, message",
    [
        (("mass = 2.0", "mass = -2.0"), "mass"),
        (("mass = 2.0", "mass = nan"), "mass"),
        (("inertia = [1.0, 1.0, 1.0]", "inertia = [1.0, 1.0, 3.0]"), "triangle"),
        (("inertia = [1.0, 1.0, 1.0]", "inertia = [1.0, 1.0]"), "3 entries"),
        (("layout = \"plus\"", "layout = \"hexa\""), "layout"),
        (("max_speed = 1000.0", "max_speed = 100.0"), "cannot lift"),
        (("mass = 2.0", "mass = 2.0\ncolour = 3"), "unknown key"),
        (("arm_length = 0.1\n", ""), "missing key 'arm_length'"),
        (("mass = 2.0", "mass = = 2"), "not valid TOML"),
        (("mass = 2.0", "mass = true"), "mass must be a positive finite number, got True"),
        (("mass = 2.0", "mass = \"2\""), "mass must be"),
        (("inertia = [1.0, 1.0, 1.0]", "inertia = [true, 1.0, 1.0]"), "inertia Ix"),
        (("max_speed = 1000.0", "max_speed = false"), "rotor.max_speed"),
        (("layout = \"plus\"", "layout = 1"), "layout"),
        (("name = \"t\"", "name = 3"), "name and source must be strings"),
        (("max_speed = 1000.0", "max_speed = 1000.0\ndrag_coefficient = true"),
         "rotor.drag_coefficient"),
        (("max_speed = 1000.0", "max_speed = 1000.0\ndrag_coefficient = -1e-4"),
         "rotor.drag_coefficient must be a finite number >= 0"),
        (("max_speed = 1000.0", "max_speed = 1000.0\ndrag_coefficient = nan"),
         "rotor.drag_coefficient"),
        (("max_speed = 1000.0", "max_speed = 1000.0\ndrag_coefficient = \"1e-4\""),
         "rotor.drag_coefficient"),
    ],
)
def test_bad_presets_are_refused_clearly(tmp_path: Path, edit: tuple[str, str],
                                         message: str) -> None:
    f = tmp_path / "v.toml"
    f.write_text(PAPER.replace(*edit))
    with pytest.raises(VehicleConfigError, match=message):
        load_vehicle(f)


def test_unreadable_file_is_a_clear_error(tmp_path: Path) -> None:
    f = tmp_path / "v.toml"
    f.write_bytes(b"mass = \xff\xfe 2.0\n")  # not UTF-8 (was: UnicodeDecodeError)
    with pytest.raises(VehicleConfigError, match="cannot read"):
        load_vehicle(f)


def test_missing_file_is_a_clear_error() -> None:
    with pytest.raises(VehicleConfigError, match="no vehicle file"):
        load_vehicle("/nonexistent/v.toml")
    with pytest.raises(VehicleConfigError, match="presets"):
        load_vehicle("nosuchpreset")


def test_plus_layout_torques_by_hand() -> None:
    v = load_vehicle("paper")
    B = allocation_matrix(v)
    d = v.arm_length
    # one newton on each rotor in turn: right, left, front, rear (PX4 order)
    np.testing.assert_allclose(B @ [1, 0, 0, 0], [1, -d, 0, 0.05], atol=1e-15)
    np.testing.assert_allclose(B @ [0, 1, 0, 0], [1, d, 0, 0.05], atol=1e-15)
    np.testing.assert_allclose(B @ [0, 0, 1, 0], [1, 0, d, -0.05], atol=1e-15)
    np.testing.assert_allclose(B @ [0, 0, 0, 1], [1, 0, -d, -0.05], atol=1e-15)
    # paper inputs: u2 = left - right, u3 = front - back, no d
    np.testing.assert_allclose(paper_input_matrix(v) @ [1, 3, 5, 2], [11, 2, 3, -0.15], atol=1e-14)


def test_x_layout_positions_and_inverse() -> None:
    v = load_vehicle("x500")
    pos = rotor_positions_frd("x", v.arm_length)
    np.testing.assert_allclose(pos[0, :2], [0.175, 0.175], atol=1e-4)  # front right
    np.testing.assert_allclose(pos[1, :2], [-0.175, -0.175], atol=1e-4)  # rear left
    B = allocation_matrix(v)
    assert np.linalg.cond(B) < 1e3


def test_rotor_command_contract_round_trips_and_clips() -> None:
    v = load_vehicle("x500")
    speeds = np.array([0.0, 250.0, 640.0, 1000.0])
    np.testing.assert_allclose(rotor_speed_from_command(rotor_command_from_speed(speeds, v), v),
                               speeds)
    np.testing.assert_allclose(rotor_speed_from_command(np.array([-1.0, 2.0, 0.5, 0.0]), v),
                               [0.0, 1000.0, 500.0, 0.0])

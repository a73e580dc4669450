"""Setpoint streams: values by hand, feedforward = derivative, CSV loading and its errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gcs.lab.trajectories import NAMED, CsvTrajectory, TrajectoryError, get_trajectory, paper_helix


def test_paper_helix_values_by_hand() -> None:
    sp = paper_helix(0.0)
    np.testing.assert_allclose(sp.p_ned, [0.5, 0.0, -1.0])
    assert sp.yaw == pytest.approx(math.pi / 3)
    sp = paper_helix(math.pi)  # t/2 = pi/2
    np.testing.assert_allclose(sp.p_ned, [0.0, 0.5, -1.0 - math.pi / 10], atol=1e-15)


@pytest.mark.parametrize("name", NAMED)
def test_feedforward_is_the_derivative(name: str) -> None:
    traj = get_trajectory(name)
    h = 1e-6
    for t in (0.3, 3.7, 12.1, 25.0):
        if name == "step" and abs(t - 10.0) < 1.0:
            continue
        fd = (traj(t + h).p_ned - traj(t - h).p_ned) / (2 * h)
        np.testing.assert_allclose(traj(t).v_ned, fd, atol=1e-6)


def test_csv_interpolates_and_holds(tmp_path: Path) -> None:
    f = tmp_path / "traj.csv"
    f.write_text("t,x,y,z,yaw\n0,0,0,-1,0\n2,2,0,-1,1\n4,2,2,-3,1\n")
    traj = CsvTrajectory.load(f)
    sp = traj(1.0)
    np.testing.assert_allclose(sp.p_ned, [1.0, 0.0, -1.0])
    np.testing.assert_allclose(sp.v_ned, [1.0, 0.0, 0.0])
    assert sp.yaw == pytest.approx(0.5)
    assert sp.yaw_rate == pytest.approx(0.5)
    np.testing.assert_allclose(traj(3.0).v_ned, [0.0, 1.0, -1.0])
    np.testing.assert_allclose(traj(10.0).p_ned, [2.0, 2.0, -3.0])
    np.testing.assert_allclose(traj(10.0).v_ned, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(traj(-1.0).p_ned, [0.0, 0.0, -1.0])


@pytest.mark.parametrize(
    "text, message",
    [
        ("a,b\n1,2\n", "header"),
        ("t,x,y,z,yaw\n0,0,0,0\n", "5 finite"),
        ("t,x,y,z,yaw\n0,0,0,0,nan\n", "5 finite"),
        ("t,x,y,z,yaw\n0,0,0,0,zero\n", "not a number"),
        ("t,x,y,z,yaw\n1,0,0,0,0\n1,0,0,0,0\n", "increasing"),
        ("t,x,y,z,yaw\n", "no rows"),
    ],
)
def test_csv_errors_are_clear(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(TrajectoryError, match=message):
        CsvTrajectory.load(f)


def test_unknown_trajectory_and_missing_file() -> None:
    with pytest.raises(TrajectoryError, match="unknown trajectory"):
        get_trajectory("spiral")
    with pytest.raises(TrajectoryError, match="no trajectory file"):
        get_trajectory("/nonexistent/path.csv")


@pytest.mark.parametrize("line,message", [
    ("0," + "1" * 200_000 + ",0,0,0", "not a trajectory CSV: field larger than field limit"),
    ("0,1,2,3," + "x" * 200, r"not a number: .*\.\.\. \(\d+ characters\)"),
])
def test_csv_huge_line_is_a_one_line_error(tmp_path: Path, line: str, message: str) -> None:
    """Issue 10: a line over csv's 128 kB field limit raised ``_csv.Error``; messages quote a
    long row shortened."""
    path = tmp_path / "huge.csv"
    path.write_text("t,x,y,z,yaw\n" + line + "\n")
    with pytest.raises(TrajectoryError, match=message) as exc:
        get_trajectory(str(path))
    assert "\n" not in str(exc.value) and len(str(exc.value)) < 300


def test_csv_huge_line_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from gcs import cli

    path = tmp_path / "huge.csv"
    path.write_text("t,x,y,z,yaw\n0," + "1" * 200_000 + ",0,0,0\n")
    assert cli.main(["reproduce", "--trajectory", str(path), "--duration", "0.1",
                     "--no-figures", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1

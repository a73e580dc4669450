"""``gcs fly`` flies a running pair as it was started: the options that set up the processes
(vehicle, sensors, estimator, disturbance, model) are refused with a line that says whose they
are, before anything is opened (exit code 2); a ``--scenario`` that the running pair does not
fly (its truth link's wind moment, its EFL_ADAPTIVE) is refused before arming."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from test_gcs_client import FakeAutopilot

from gcs import cli
from gcs.lab.scenarios import scenario_disagreements
from protocols import ports
from protocols.dialect import eulerfl as mav


def test_process_options_are_those_fly_cannot_apply() -> None:
    theirs = cli.process_options()
    for option in ("--wind-moment", "--model-scale", "--sensors", "--estimator", "--vehicle",
                   "--adaptive", "--no-adaptive", "--gamma", "--seed", "--wind-ned",
                   "--gps-loss", "--gps-receiver", "--physics-rate", "--controller"):
        assert option in theirs
    for option in ("--scenario", "--duration", "--rate", "--trajectory", "--xy-loop"):
        assert option not in theirs


def test_fly_says_the_options_belong_to_the_processes(
        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["fly", "--wind-moment", "0.02,0.03,0.04", "--model-scale=0.8"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "--wind-moment, --model-scale" in err and "python -m simulator" in err


def test_an_unknown_option_is_still_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["fly", "--bogus", "1"], ["arm", "--wind-moment", "1,2,3"]):
        with pytest.raises(SystemExit) as exc:
            cli.main(argv)
        assert exc.value.code == 2
        assert "unrecognized arguments" in capsys.readouterr().err


def test_scenario_disagreements_name_what_the_pair_flies_otherwise() -> None:
    assert scenario_disagreements("nominal", (0.0, 0.0, 0.0), False) == []
    assert scenario_disagreements("wind", np.float32([0.02, 0.03, 0.04]), True) == []
    assert scenario_disagreements("nominal", (math.nan,) * 3, False) == []  # (unknown)
    wrong = scenario_disagreements("wind", (0.0, 0.0, 0.0), False)
    assert wrong == ["the simulator's true wind moment is (0, 0, 0) N m, wind's is "
                     "(0.02, 0.03, 0.04)", "the autopilot's EFL_ADAPTIVE is 0, wind's is 1"]


@pytest.mark.parametrize("scenario,wind", [("wind", (0.0, 0.0, 0.0)),
                                           ("nominal", (0.02, 0.03, 0.04))])
def test_fly_refuses_a_scenario_the_pair_does_not_fly(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], scenario: str,
        wind: tuple[float, float, float]) -> None:
    """A windless pair flown as ``--scenario wind`` (or a windy one as nominal): exit 2
    before anything is changed (no arming, no x/y loop set), and no summary that names it."""
    n = ports.find_free_instance(330)
    ap = FakeAutopilot(n, wind=wind)
    ap.start()
    try:
        code = cli.main(["fly", "--instance", str(n), "--scenario", scenario, "--duration", "2",
                         "--xy-loop", "closed", "--no-figures", "--out", str(tmp_path)])
    finally:
        ap.stop()
    assert code == 2
    err = capsys.readouterr().err
    assert f"--scenario {scenario}: the running pair does not fly it" in err
    assert "true wind moment" in err
    assert not (tmp_path / "summary.json").exists()
    assert not ap.armed and mav.MAV_CMD_COMPONENT_ARM_DISARM not in [c for c, _ in ap.commands]
    assert ap.params.get("EFL_XY_LOOP") == 0  # (--xy-loop closed not applied: nothing changed)

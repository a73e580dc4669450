"""``gcs fly`` flies a running pair as it was started: the options that set up the processes
(vehicle, sensors, estimator, disturbance, model) are refused with a line that says whose they
are, before anything is opened (exit code 2)."""

from __future__ import annotations

import pytest

from gcs import cli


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

"""``gcs fly --stall-timeout S`` (``FlyOptions.stall_timeout_s``) and the simulator's
``--controls-timeout S`` (``LoopOptions.controls_timeout_s``): taken through, and a bad value
is an error naming the option, exit 2."""

from __future__ import annotations

import pytest

from gcs import cli
from gcs.lab import commands
from simulator import __main__ as sim_main
from simulator.loop import CONTROLS_TIMEOUT_S


def test_stall_timeout_reaches_the_flight_options() -> None:
    args = cli.build_parser().parse_args(["fly", "--stall-timeout", "3.5"])
    assert commands._fly_options(args, None).stall_timeout_s == 3.5
    args = cli.build_parser().parse_args(["fly"])
    assert commands._fly_options(args, None).stall_timeout_s == 10.0


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "x"])
def test_bad_stall_timeout_exits_2(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["fly", "--stall-timeout", value])
    last = capsys.readouterr().err.splitlines()[-1]  # (argparse's usage, then the error)
    assert exc.value.code == 2 and "error: argument --stall-timeout" in last


def test_controls_timeout_option() -> None:
    p = sim_main.build_parser()
    assert p.parse_args([]).controls_timeout == CONTROLS_TIMEOUT_S
    assert p.parse_args(["--controls-timeout", "0.2"]).controls_timeout == 0.2


@pytest.mark.parametrize("value", ["0", "-0.5", "nan", "1e308", "x"])
def test_bad_controls_timeout_exits_2(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        sim_main.build_parser().parse_args(["--controls-timeout", value])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--controls-timeout" in err and err.count("\n") == 1

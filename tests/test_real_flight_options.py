"""What benchmarks/real_flight.py asks of ``gcs demo``: no Rerun recording (``--no-rrd``), the
autopilot's parameter file at start (``--params``), and its receiver parameters in the file
format the autopilot loads. No process is started."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

from autopilot.params import ParamStore, default_specs
from gcs.cli import build_parser
from gcs.lab.commands import _paths, cmd_demo
from gcs.lab.processes import autopilot_argv
from gcs.lab.scenarios import FlightSpec
from protocols.vehicle import load_vehicle

ROOT = Path(__file__).resolve().parents[1]


def _real_flight() -> ModuleType:
    spec = importlib.util.spec_from_file_location("real_flight",
                                                  ROOT / "benchmarks" / "real_flight.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("real_flight", mod)
    spec.loader.exec_module(mod)
    return mod


def test_no_rrd_leaves_out_the_recording() -> None:
    p = build_parser()
    assert _paths(p.parse_args(["demo", "--out", "o"])).rrd == Path("o/flight.rrd")
    assert _paths(p.parse_args(["demo", "--out", "o", "--no-rrd"])).rrd is None
    assert _paths(p.parse_args(["fly", "--out", "o", "--no-rrd"])).rrd is None


def test_params_file_goes_to_the_autopilot(tmp_path: Path) -> None:
    f = tmp_path / "p.json"
    assert "--params" not in autopilot_argv(FlightSpec(), 3, realtime=False)
    ap = autopilot_argv(FlightSpec(), 3, realtime=False, params=f)
    assert ap[ap.index("--params") + 1] == str(f)


def test_demo_refuses_a_missing_params_file_before_starting_anything(tmp_path: Path) -> None:
    out = tmp_path / "out"
    args = build_parser().parse_args(["demo", "--out", str(out), "--params",
                                      str(tmp_path / "none.json")])
    with pytest.raises(ValueError, match="--params: no such parameter file"):
        cmd_demo(args)
    assert not out.exists()


def test_rtk_parameters_are_written_as_the_autopilot_loads_them(tmp_path: Path) -> None:
    rf = _real_flight()
    want = rf.receiver_params("rtk", "paper")
    assert want["EKF_GPS_P_NOISE"] < 0.05  # below the receiver's centimetre eph floor
    assert rf.receiver_params("m9n", "paper") == {}
    f = tmp_path / "p.json"
    rf.write_params(f, want)
    store = ParamStore(default_specs(load_vehicle("paper")))
    rep = store.load(f)
    assert rep.applied == tuple(want) and not rep.rejected and not rep.unknown
    assert store.get("EKF_GPS_P_NOISE") == pytest.approx(want["EKF_GPS_P_NOISE"])


def test_receiver_parameters_are_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    rf = _real_flight()
    monkeypatch.setitem(rf.RECEIVER_PARAMS, "rtk", {"EKF_NO_SUCH": 1.0})
    with pytest.raises(ValueError, match="unknown parameter EKF_NO_SUCH"):
        rf.receiver_params("rtk", "paper")
    monkeypatch.setitem(rf.RECEIVER_PARAMS, "rtk", {"EKF_GPS_P_NOISE": 0.0})
    with pytest.raises(ValueError, match="EKF_GPS_P_NOISE"):
        rf.receiver_params("rtk", "paper")

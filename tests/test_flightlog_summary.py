"""The summary streamed a chunk at a time (gcs.flightlog.SUMMARY_QUANTITIES): values derivable
by hand, and the same summary whatever the chunk."""

from __future__ import annotations

import math

import numpy as np
import pytest

import gcs.flightlog as fl
from gcs.flightlog import FlightLog, observer_vs_truth, summarize


def _log(n: int = 1001) -> FlightLog:
    """20 s at 50 Hz: x error 0.01 m, a y error growing 1 mm/s, a wind estimate within 5 %
    of the truth from t = 12 s."""
    log = FlightLog.allocate(n)
    t = np.linspace(0.0, 20.0, n)
    d = log.data
    d["t"][:, 0] = t
    d["p_true_ned"][:] = 0.0
    d["ref_p_ned"][:] = 0.0
    d["ref_p_ned"][:, 0] = 0.01
    d["p_obs_ned"][:] = 0.0
    d["p_obs_ned"][:, 1] = 1e-3 * t
    d["ypr_true"][:] = 0.0
    d["ypr_desired"][:] = 0.0
    d["ypr_desired"][:, 0] = math.pi - 1e-3  # wrapped: the error is near pi, not -pi
    d["wind_true_frd"][:] = 0.02
    d["wind_est_frd"][:] = np.where(t[:, None] >= 12.0, 0.0201, 0.0)
    log.n = n
    return log


def test_summary_values_by_hand() -> None:
    log = _log()
    s = summarize(log, scenario="s", mode="m", control_rate_hz=50.0, wall_time_s=2.0)
    assert s["duration_s"] == 20.0 and s["real_time_factor"] == 10.0
    assert s["errors"]["x"] == {"rms": pytest.approx(0.01), "max_final_10s": pytest.approx(0.01)}
    assert s["errors"]["psi"]["rms"] == pytest.approx(math.pi - 1e-3)
    assert s["observer"]["y"]["final"] == pytest.approx(0.02)
    assert s["observer"]["y"]["max"] == pytest.approx(0.02)
    assert s["wind_moment"]["settled_5pct_s"] == pytest.approx(12.0)
    o = observer_vs_truth(log)
    assert o["samples"] == 1001
    assert o["y"]["drift_m_s"] == pytest.approx(1e-3)
    assert o["horizontal"]["max"] == pytest.approx(0.02)


def test_the_summary_does_not_depend_on_the_chunk(monkeypatch: pytest.MonkeyPatch) -> None:
    log = _log()
    whole = summarize(log, scenario="s", mode="m", control_rate_hz=50.0, wall_time_s=2.0)
    obs_whole = observer_vs_truth(log)
    for chunk in (7, 600):  # the settling edge inside a chunk and on a chunk's last row
        monkeypatch.setattr(fl, "CHUNK_ROWS", chunk)
        parts = summarize(log, scenario="s", mode="m", control_rate_hz=50.0, wall_time_s=2.0)
        assert parts["wind_moment"] == whole["wind_moment"]
        for block in ("errors", "observer"):
            for name, stats in whole[block].items():
                assert parts[block][name] == pytest.approx(stats, rel=1e-12), (block, name)
        assert observer_vs_truth(log)["y"] == pytest.approx(obs_whole["y"], rel=1e-9)


def test_settling_never_or_on_a_zero_truth_is_none() -> None:
    log = _log()
    log.data["wind_est_frd"][-1] = 0.0  # leaves the band on the last row
    s = summarize(log, scenario="s", mode="m", control_rate_hz=50.0, wall_time_s=1.0)
    assert s["wind_moment"]["settled_5pct_s"] is None
    log = _log()
    log.data["wind_true_frd"][:, 2] = 0.0
    s = summarize(log, scenario="s", mode="m", control_rate_hz=50.0, wall_time_s=1.0)
    assert s["wind_moment"]["settled_5pct_s"] is None

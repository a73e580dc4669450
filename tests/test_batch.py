"""The batched flight against the single flight: run i of a batch is ``run_inprocess`` of its
spec (metrics and traces), whatever its neighbours; crashed and non-finite runs are flagged and
stop alone; specs the batch cannot fly are refused before anything flies."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from gcs.campaign.batch import MAX_THREADS, build_fleet, fly_batch, metrics_of, new_tally, tel_index
from gcs.campaign.batch_kernels import TRACE_CHANNELS, TRACE_COLUMNS, Trace, fly_fleet
from gcs.campaign.metrics import METRICS, metrics_from_summary
from gcs.flightlog import CHANNELS
from gcs.lab.reproduce import run_inprocess
from gcs.lab.scenarios import SCENARIOS, FlightSpec

RMS_RTOL = 1e-12
"""The rms values: the same squares summed in another order (module docstring of batch)."""


def _paper(scenario: str, duration_s: float = 2.0) -> FlightSpec:
    scale, moment, adaptive = SCENARIOS[scenario]
    return FlightSpec(scenario=scenario, duration_s=duration_s, model_scale=scale,
                      wind_moment_frd_nm=moment, adaptive=adaptive, ground=False)


DRAW = replace(_paper("wind", 12.0), model_scales=(0.9, 1.2, 0.8, 1.1, 0.95),
               initial_p_ned_m=(0.3, -0.2, -0.5), initial_ypr_rad=(0.2, 0.05, -0.05),
               wind_ned_m_s=(1.0, -0.5, 0.0), trajectory="figure8")
"""A Monte Carlo draw: per-parameter model error, an initial offset, steady wind, 12 s (the
last-10-s window is a part of the flight)."""
CRASH = FlightSpec(duration_s=25.0, ground=True, initial_p_ned_m=(0.0, 0.0, -600.0),
                   wind_moment_frd_nm=(2.0, 0.0, 0.0), trajectory="hover")
"""A roll moment beyond the rotors' authority, 600 m up: it tumbles and lands hard after about
11 s, before its planned last-10-s window (15..25 s) opens."""


def _assert_metrics(got: dict[str, float], want: dict[str, float]) -> None:
    for name in METRICS:
        if name.endswith(".rms"):
            assert got[name] == pytest.approx(want[name], rel=RMS_RTOL, abs=0.0), name
        else:
            assert got[name] == want[name] or (math.isnan(got[name]) and math.isnan(want[name])), (
                name, got[name], want[name])


def _solo(spec: FlightSpec) -> dict[str, float]:
    return metrics_from_summary(run_inprocess(spec).summary)


def test_trace_columns_are_the_log_channels() -> None:
    assert tuple(CHANNELS) == TRACE_CHANNELS
    assert sum(w for w, _ in CHANNELS.values()) == TRACE_COLUMNS


@pytest.mark.parametrize("spec", [_paper("nominal"), _paper("uncertain"), _paper("wind"), DRAW],
                         ids=["nominal", "uncertain", "wind", "draw"])
def test_a_batch_of_one_is_the_single_flight(spec: FlightSpec) -> None:
    ref = run_inprocess(spec)
    res = fly_batch([spec], trace_runs=[0], trace_rate_hz=spec.log_rate_hz)
    _assert_metrics(res.run(0), metrics_from_summary(ref.summary))
    log = res.traces[0]
    assert log.n == ref.log.n
    for name in CHANNELS:  # the whole log, bit for bit
        np.testing.assert_array_equal(log[name], ref.log[name], err_msg=name)
    assert res.vehicle_steps == round(spec.duration_s * spec.control_rate_hz)


def test_each_run_is_its_own_flight_whatever_its_neighbours() -> None:
    specs = [_paper("wind"), replace(_paper("uncertain"), trajectory="circle"),
             replace(_paper("nominal", 1.0), control_rate_hz=250.0, xy_loop="closed"),
             replace(_paper("nominal"), model_scales=(1.3, 0.7, 0.7, 1.3, 1.0), ground=True,
                     trajectory="step")]
    batch = fly_batch(specs, threads=min(2, MAX_THREADS))
    alone = [fly_batch([s], threads=1).run(0) for s in specs]
    for i in range(len(specs)):
        assert batch.run(i) == alone[i]
    flipped = fly_batch(specs[::-1])
    for i in range(len(specs)):
        assert flipped.run(len(specs) - 1 - i) == alone[i]
    _assert_metrics(alone[2], _solo(specs[2]))  # (a 250 Hz run with the x/y loop closed)


def test_a_crash_in_the_middle_stops_alone() -> None:
    good = _paper("wind")
    res = fly_batch([good, CRASH, good], trace_runs=[1])
    crash = res.run(1)
    assert crash["crashed"] == 1.0 and crash["nonfinite"] == 0.0
    assert crash["t_end_s"] < CRASH.duration_s
    ref = run_inprocess(CRASH)
    _assert_metrics(crash, metrics_from_summary(ref.summary))  # (its window ends at its crash)
    assert res.traces[1].n == ref.log.n
    np.testing.assert_array_equal(res.traces[1]["p_true_ned"], ref.log["p_true_ned"])
    want = _solo(good)
    _assert_metrics(res.run(0), want)
    _assert_metrics(res.run(2), want)
    assert res.run(0)["crashed"] == 0.0 and res.run(0)["t_end_s"] == good.duration_s


def test_a_nonfinite_vehicle_in_the_middle_is_flagged_and_stops_alone() -> None:
    specs = [_paper("nominal"), _paper("nominal"), _paper("uncertain")]
    fleet = build_fleet(specs)
    fleet.plant_prm[1, 2] = math.nan  # (the plant's Ix: its state goes NaN in the first step)
    tally = new_tally(3)
    fly_fleet(fleet, tally, Trace(np.zeros((0, TRACE_COLUMNS)), np.full(3, -1), np.ones(3, int)),
              tel_index())
    m = metrics_of(tally)
    assert m["nonfinite"].tolist() == [0.0, 1.0, 0.0]
    assert m["crashed"].tolist() == [0.0, 0.0, 0.0]
    assert m["t_end_s"][1] < 0.1 and tally.ticks[1] <= 1
    for i in (0, 2):
        _assert_metrics({k: float(v[i]) for k, v in m.items()}, _solo(specs[i]))


@pytest.mark.parametrize(("change", "message"), [
    ({"sensors": "realistic"}, "measures from truth"),
    ({"estimator": "ekf"}, "measures from truth"),
    ({"gps_loss": (1.0, 1.0)}, "no GPS"),
    ({"controller": "pid"}, "paper's controller"),
    ({"trajectory": "path.csv"}, "named trajectories"),
    ({"duration_s": math.nan}, "duration_s"),
    ({"control_rate_hz": 0.0}, "control_rate_hz"),
    ({"model_scales": (1.0, 1.0, -1.0, 1.0, 1.0)}, "model scales"),
    ({"wind_ned_m_s": (math.inf, 0.0, 0.0)}, "wind_ned_m_s"),
    ({"initial_p_ned_m": (0.0, 0.0, 1.0), "ground": True}, "below the ground"),
])
def test_a_spec_the_batch_cannot_fly_is_refused(change: dict[str, object], message: str) -> None:
    bad = replace(_paper("nominal", 0.1), **change)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=f"run 1: .*{message}"):
        fly_batch([_paper("nominal", 0.1), bad])


def test_bad_options_are_refused() -> None:
    spec = _paper("nominal", 0.1)
    with pytest.raises(ValueError, match="no runs"):
        fly_batch([])
    with pytest.raises(ValueError, match="trace_runs"):
        fly_batch([spec], trace_runs=[1])
    with pytest.raises(ValueError, match="trace_rate_hz"):
        fly_batch([spec], trace_runs=[0], trace_rate_hz=0.0)
    with pytest.raises(ValueError, match="threads"):
        fly_batch([spec], threads=0)

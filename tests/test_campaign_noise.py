"""The campaign's sensor noise: the counter-based generator's statistics, a noisy run flown the
same alone (``run_inprocess``) and in a batch of any size and order, zero noise the flight from
the truth, the draws of a distribution without noise unchanged, and replay."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.campaign import campaign as cp
from gcs.campaign.batch import fly_batch
from gcs.campaign.distributions import (
    PARAMETERS,
    RANGED,
    DistributionError,
    apply_settings,
    campaign_run,
    distribution_from_dict,
    draw,
)
from gcs.campaign.metrics import metrics_from_summary
from gcs.cli import main
from gcs.flightlog import CHANNELS
from gcs.lab.measurement_noise import CHANNELS as NOISE_CHANNELS
from gcs.lab.measurement_noise import draws, measure, noise_key, sigmas
from gcs.lab.reproduce import run_inprocess
from gcs.lab.scenarios import SCENARIOS, FlightSpec
from tests.test_batch import _assert_metrics

SIGMA = (0.004, 0.02, 0.01, 0.03)
"""angle rad, rate rad/s, z m, vz m/s: a few times an MEMS IMU's and a baro's white noise."""


def _wind(duration_s: float = 2.0, **kw: object) -> FlightSpec:
    _, moment, adaptive = SCENARIOS["wind"]
    return replace(FlightSpec(scenario="wind", duration_s=duration_s, wind_moment_frd_nm=moment,
                              adaptive=adaptive, ground=False), **kw)


def test_the_normals_have_mean_0_std_1_and_no_correlation() -> None:
    n = 200_000
    for seed, c in ((0, 0), (12345, 3), (2**62 + 7, 7)):
        x = np.empty(n)
        draws(noise_key(seed), 0, n, c, x)
        assert abs(x.mean()) < 0.01, (seed, c)
        assert abs(x.std() - 1.0) < 0.01, (seed, c)
        assert abs(np.corrcoef(x[:-1], x[1:])[0, 1]) < 0.01  # white: no lag-1 correlation
        assert abs(np.mean(np.abs(x) > 3.0) - 0.0027) < 0.0005  # Gaussian tails
        y = np.empty(n)
        draws(noise_key(seed), 0, n, (c + 1) % NOISE_CHANNELS, y)
        assert abs(np.corrcoef(x, y)[0, 1]) < 0.01  # channels independent
        z = np.empty(n)
        draws(noise_key(seed + 1), 0, n, c, z)
        assert abs(np.corrcoef(x, z)[0, 1]) < 0.01  # runs independent


def test_a_draw_is_a_function_of_key_tick_and_channel_alone() -> None:
    key = noise_key(99)
    whole = np.empty(50)
    draws(key, 0, 50, 2, whole)
    part = np.empty(10)
    draws(key, 30, 10, 2, part)
    np.testing.assert_array_equal(part, whole[30:40])
    out = np.empty(NOISE_CHANNELS)
    sigma = np.array([1.0, 1.0, 1.0, 1.0])
    zero3 = np.zeros(3)
    measure(key, 33, sigma, zero3, zero3, 0.0, 0.0, out)
    assert out[2] == whole[33]


def test_zero_sigma_passes_the_truth_through_unchanged() -> None:
    out = np.full(NOISE_CHANNELS, np.nan)
    ypr, rate = np.array([-0.0, 0.1, -3.0]), np.array([1e-300, -0.0, 5.0])
    measure(noise_key(1), 7, np.zeros(4), ypr, rate, -0.0, 2.5, out)
    np.testing.assert_array_equal(out, [*ypr, *rate, -0.0, 2.5])
    assert math.copysign(1.0, out[0]) == -1.0 and math.copysign(1.0, out[6]) == -1.0


def test_zero_noise_is_the_flight_from_the_truth_whatever_the_seed() -> None:
    a = run_inprocess(_wind(seed=0))
    b = run_inprocess(_wind(seed=123456789))
    for name in CHANNELS:
        np.testing.assert_array_equal(a.log[name], b.log[name], err_msg=name)
    np.testing.assert_array_equal(a.log["ypr_est"], a.log["ypr_true"])


def test_noise_reaches_the_controller_with_its_standard_deviation() -> None:
    clean = run_inprocess(_wind(seed=4))
    noisy = run_inprocess(_wind(seed=4, sensor_noise=SIGMA))
    err = noisy.log["ypr_est"] - noisy.log["ypr_true"]
    assert err.std() == pytest.approx(SIGMA[0], rel=0.1)  # (600 draws: 3 % std error)
    assert abs(err.mean()) < 0.2 * SIGMA[0]
    assert noisy.summary["errors"]["psi"]["rms"] != clean.summary["errors"]["psi"]["rms"]
    again = run_inprocess(_wind(seed=4, sensor_noise=SIGMA))
    np.testing.assert_array_equal(again.log["u"], noisy.log["u"])
    other = run_inprocess(_wind(seed=5, sensor_noise=SIGMA))
    assert not np.array_equal(other.log["u"], noisy.log["u"])


def test_a_noisy_run_is_the_same_alone_and_in_a_batch_of_any_order() -> None:
    sigmas_ = [SIGMA, (0.0, 0.05, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (0.01, 0.0, 0.02, 0.1)]
    specs = [_wind(seed=10 + i, sensor_noise=s) for i, s in enumerate(sigmas_)]
    ref = run_inprocess(specs[0])
    res = fly_batch(specs, trace_runs=[0], trace_rate_hz=specs[0].log_rate_hz)
    _assert_metrics(res.run(0), metrics_from_summary(ref.summary))
    for name in CHANNELS:  # the whole log, bit for bit
        np.testing.assert_array_equal(res.traces[0][name], ref.log[name], err_msg=name)
    flipped = fly_batch(specs[::-1], threads=1)
    for i in range(len(specs)):
        assert flipped.run(len(specs) - 1 - i) == res.run(i)
    assert fly_batch([specs[3]]).run(0) == res.run(3)


def test_a_bad_sigma_is_refused_before_flying() -> None:
    for bad in ((-0.1, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)):
        with pytest.raises(ValueError, match="sensor_noise"):
            sigmas(bad)
        with pytest.raises(ValueError, match="run 1: sensor_noise"):
            fly_batch([_wind(), _wind(sensor_noise=bad)])  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="sensor_noise"):
            run_inprocess(_wind(sensor_noise=bad))  # type: ignore[arg-type]


def test_distribution_of_sensor_noise_and_the_draws_without_it_unchanged() -> None:
    d = apply_settings({}, ["sensor_noise.angle_rad=0:0.01", "sensor_noise.vz_m_s=0.05"])
    dist = distribution_from_dict(d)
    assert dist.ranges["sensor_noise"]["angle_rad"] == (0.0, 0.01)
    run = campaign_run(dist, 3, 4)
    s = run.spec.sensor_noise
    assert 0.0 <= s[0] <= 0.01 and s[1] == 0.0 and s[2] == 0.0 and s[3] == 0.05
    assert PARAMETERS[-4:] == tuple(f"sensor_noise.{c}" for c in RANGED["sensor_noise"])
    with pytest.raises(DistributionError, match="sensor_noise.z_m"):
        distribution_from_dict({"sensor_noise": {"z_m": [-1.0, 0.0]}})
    # a distribution without noise draws every other parameter as before noise was drawn:
    # the groups in order, then the two choices, each from the run's Generator
    wide = distribution_from_dict({"model_scale": {"m": [0.7, 1.3]}, "adaptive": [False, True],
                                   "trajectory": ["paper-helix", "hover"]})
    got = draw(wide, 77)
    rng = np.random.default_rng(77)
    for g in ("model_scale", "wind_moment_frd_nm", "wind_ned_m_s", "initial_p_ned_m",
              "initial_ypr_rad"):
        for c in RANGED[g]:
            lo, hi = wide.ranges[g][c]
            assert got[f"{g}.{c}"] == float(rng.uniform(lo, hi))
    assert got["adaptive"] == float(wide.adaptive[int(rng.integers(2))])
    assert got["trajectory"] == wide.trajectories[int(rng.integers(2))]


def test_a_noisy_campaign_run_replays_in_process_and_refuses_sitl(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "camp"
    assert main(["campaign", "--runs", "2", "--duration", "1", "--seed", "8", "--out", str(out),
                 "--workers", "0", "--no-figures", "--no-rrd", "--worst", "0",
                 "--set", "sensor_noise.angle_rad=0.002:0.01",
                 "--set", "sensor_noise.z_m=0.01"]) == 0
    doc = json.loads((out / "campaign.json").read_text())
    assert 0.002 <= doc["runs"][1]["params"]["sensor_noise.angle_rad"] <= 0.01
    capsys.readouterr()
    assert main(["campaign", "replay", str(out), "1", "--no-figures"]) == 0
    assert "the same" in capsys.readouterr().out
    assert main(["campaign", "replay", str(out), "1", "--sitl"]) == 2
    assert "white noise" in capsys.readouterr().err
    spec = cp.replay_run(doc, 1).spec
    assert cp.sitl_refusal(replace(spec, sensor_noise=(0.0, 0.0, 0.0, 0.0))) is None

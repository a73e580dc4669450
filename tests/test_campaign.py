"""Campaigns: the draws (reproducible, chunking-independent), the distribution's validation,
the results' schema and percentiles on a tiny campaign, and replay."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from gcs.campaign import campaign as cp
from gcs.campaign.distributions import (
    PARAMETERS,
    DistributionError,
    apply_settings,
    campaign_run,
    distribution_from_dict,
    draw,
    run_seed,
)
from gcs.campaign.metrics import METRICS
from gcs.campaign.results import FailureCriterion, percentiles, rank_correlations
from gcs.campaign.run import Chunk, Collector, chunks, fly_chunk, run_campaign
from gcs.cli import main

WIDE = {"model_scale": {"m": [0.7, 1.3], "Ix": [0.7, 1.3], "Iy": [0.7, 1.3],
                        "Iz": [0.7, 1.3], "d": [0.7, 1.3]},
        "wind_moment_frd_nm": {"p": [0.0, 0.04], "q": [0.0, 0.06], "r": [0.0, 0.08]},
        "initial_ypr_rad": {"roll": [-0.05, 0.05]},
        "adaptive": [False, True], "trajectory": ["paper-helix", "hover"]}


def test_run_seed_is_the_spawn_child_of_the_campaign_seed() -> None:
    children = np.random.SeedSequence(7).spawn(5)
    for i, child in enumerate(children):
        want = int(child.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))
        assert run_seed(7, i) == want
    assert len({run_seed(7, i) for i in range(1000)}) == 1000


def test_draws_are_a_pure_function_of_distribution_and_seed() -> None:
    dist = distribution_from_dict(WIDE)
    a = [campaign_run(dist, 3, i) for i in range(20)]
    b = [campaign_run(dist, 3, i) for i in reversed(range(20))][::-1]
    assert [r.params for r in a] == [r.params for r in b]
    assert [r.spec for r in a] == [r.spec for r in b]
    assert campaign_run(dist, 4, 0).params != a[0].params
    for r in a:
        for g, c in (("model_scale", "m"), ("wind_moment_frd_nm", "r")):
            lo, hi = WIDE[g][c]  # type: ignore[index]
            assert lo <= r.params[f"{g}.{c}"] <= hi
        assert r.spec.model_scales == tuple(r.params[f"model_scale.{k}"]
                                            for k in ("m", "Ix", "Iy", "Iz", "d"))
        assert r.params["initial_ypr_rad.yaw"] == 0.0  # (a default: fixed at 0)
    assert {r.params["trajectory"] for r in a} == {"paper-helix", "hover"}
    assert list(a[0].params) == list(PARAMETERS)


def test_chunking_does_not_change_a_run() -> None:
    dist = distribution_from_dict({**WIDE, "duration_s": 0.2})
    one = fly_chunk(dist, 11, Chunk(0, 0, 4))
    parts = [fly_chunk(dist, 11, c) for c in chunks(4, 3)]
    assert [c.stop - c.start for c in chunks(4, 3)] == [3, 1]
    seeds = [s for p in parts for s in p.seeds]
    assert seeds == one.seeds
    for m in METRICS:
        np.testing.assert_array_equal(np.concatenate([p.metrics[m] for p in parts]),
                                      one.metrics[m])


def test_collector_takes_each_chunk_once() -> None:
    dist = distribution_from_dict({"duration_s": 0.1})
    col = Collector(dist, 0, 2)
    r = fly_chunk(dist, 0, Chunk(0, 0, 2))
    assert col.add(r)
    steps = col.result.vehicle_steps
    assert not col.add(r)
    assert col.duplicates == 1 and col.result.vehicle_steps == steps == 2 * 50


@pytest.mark.parametrize("d, says", [
    ({"model_scale": {"m": [1.3, 0.7]}}, "lo 1.3 is above hi 0.7"),
    ({"model_scale": {"m": [0.0, 1.0]}}, "outside"),
    ({"model_scale": {"mass": 1.0}}, "unknown"),
    ({"wind_moment_frd_nm": {"p": [0, "x"]}}, "finite number"),
    ({"wind_ned_m_s": {"n": [1, 2, 3]}}, "[lo, hi]"),
    ({"trajectory": ["paper-helix", "moon"]}, "'moon' is not one of"),
    ({"adaptive": ["yes"]}, "adaptive"),
    ({"duration_s": -1.0}, "duration_s"),
    ({"control_rate_hz": 500.0, "physics_rate_hz": 100.0}, "below"),
    ({"wind": 1}, "unknown key"),
])
def test_bad_distribution_is_refused(d: dict, says: str) -> None:
    with pytest.raises(DistributionError, match=None) as exc:
        distribution_from_dict(d)
    assert says in str(exc.value)


def test_settings_over_the_toml_form() -> None:
    d = apply_settings({"model_scale": {"m": 0.9}},
                       ["model_scale=0.7:1.3", "wind_moment_frd_nm.q=0:0.06",
                        "adaptive=both", "trajectory=hover,circle", "duration_s=2"])
    dist = distribution_from_dict(d)
    assert all(r == (0.7, 1.3) for r in dist.ranges["model_scale"].values())
    assert dist.ranges["wind_moment_frd_nm"]["q"] == (0.0, 0.06)
    assert dist.adaptive == (False, True) and dist.trajectories == ("hover", "circle")
    assert dist.duration_s == 2.0
    assert distribution_from_dict(dist.as_dict()) == dist
    with pytest.raises(DistributionError, match="NAME=VALUE"):
        apply_settings({}, ["model_scale"])
    with pytest.raises(DistributionError, match="LO:HI"):
        apply_settings({}, ["model_scale=0.7:0.8:0.9"])


def test_bad_config_file_is_one_line_exit_2(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[model_scale]\nm = [0.7, \n")
    out = tmp_path / "out"
    for argv in (["--config", str(bad)], ["--config", str(tmp_path / "none.toml")],
                 ["--set", "model_scale.m=2:1"]):
        assert main(["campaign", "--runs", "2", "--out", str(out), "--workers", "0",
                     *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1, err
    assert not out.exists()


def test_percentiles_and_failure_by_hand() -> None:
    v = np.array([4.0, 1.0, np.nan, 3.0, 2.0, 5.0])
    p = percentiles(v)
    assert p["finite"] == 5 and p["max"] == 5.0 and p["p50"] == 3.0
    assert p["p5"] == pytest.approx(1.0 + 0.05 * 4) and p["p95"] == pytest.approx(4.8)
    crit = FailureCriterion(angle_rad=0.1, xy_m=0.5, z_m=0.2)
    m = {name: np.zeros(3) for name in METRICS}
    m["errors.x.max_final_10s"][1] = 0.6  # beyond xy
    m["crashed"][2] = 1.0
    assert crit.failed(m).tolist() == [False, True, True]
    assert crit.score(m)[1] == pytest.approx(1.2)


def test_rank_correlation_names_the_driving_parameter() -> None:
    dist = distribution_from_dict({"model_scale": {"m": [0.5, 1.5], "d": [0.5, 1.5]}})
    n = 5
    col = Collector(dist, 0, n)
    col.result.params["model_scale.m"][:] = [0.6, 0.9, 1.0, 1.2, 1.4]
    col.result.params["model_scale.d"][:] = [1.0, 0.6, 1.4, 0.9, 1.2]
    for m in METRICS:
        col.result.metrics[m][:] = 0.0
    col.result.metrics["errors.x.max_final_10s"][:] = [0.01, 0.02, 0.03, 0.3, 0.9]
    col.result.metrics["crashed"][4] = 1.0
    rc = rank_correlations(col.result, FailureCriterion())
    assert rc["failure_score"]["model_scale.m"] == pytest.approx(1.0)
    assert rc["x_max_final_10s"]["model_scale.m"] == pytest.approx(1.0)
    # d's ranks 3 1 5 2 4 against 1 2 3 4 5: Spearman 1 - 6 * (4 + 1 + 4 + 4 + 1) / 120
    assert rc["x_max_final_10s"]["model_scale.d"] == pytest.approx(1 - 6 * 14 / 120)
    assert "model_scale.Ix" not in rc["failure_score"]  # (fixed: not drawn)
    assert rc["z_max_final_10s"]["model_scale.m"] is None  # (z does not vary)


def _tiny(tmp_path: Path, *extra: str) -> tuple[Path, dict]:
    cfg = tmp_path / "c.toml"
    cfg.write_text('trajectory = ["paper-helix"]\nadaptive = [false, true]\n'
                   "[model_scale]\nm = [0.8, 1.2]\nd = [0.8, 1.2]\n"
                   "[wind_moment_frd_nm]\nr = [0.0, 0.04]\n")
    out = tmp_path / "camp"
    assert main(["campaign", "--runs", "3", "--duration", "1", "--seed", "5", "--out", str(out),
                 "--config", str(cfg), "--workers", "0", *extra]) == 0
    return out, json.loads((out / "campaign.json").read_text())


def test_campaign_files_schema_and_percentiles(tmp_path: Path) -> None:
    out, doc = _tiny(tmp_path)
    assert doc["n_runs"] == 3 and len(doc["runs"]) == 3 and doc["campaign_seed"] == 5
    dist = distribution_from_dict(doc["distribution"])
    for i, r in enumerate(doc["runs"]):
        assert r["run"] == i and r["seed"] == run_seed(5, i)
        assert r["params"] == draw(dist, r["seed"])
        assert set(r["metrics"]) == set(METRICS)
        assert r["metrics"]["t_end_s"] == pytest.approx(1.0)
    for m in METRICS:
        v = np.array([r["metrics"][m] for r in doc["runs"]], dtype=float)
        p = doc["percentiles"][m]
        assert p["max"] == pytest.approx(np.nanmax(v))
        assert p["p50"] == pytest.approx(np.nanmedian(v))
    fr = doc["failure_rate"]
    assert "crashed" in fr["criterion"] and fr["thresholds"]["xy_m"] == 0.5
    assert fr["rate"] == pytest.approx(sum(r["failed"] for r in doc["runs"]) / 3)
    assert doc["vehicle_steps"] == 3 * 500 and doc["vehicle_steps_per_s"] > 0
    assert doc["wall_time_s"] > 0
    table = pq.read_table(out / "runs.parquet").to_pydict()
    assert table["seed"] == [r["seed"] for r in doc["runs"]]
    for name in (*PARAMETERS, *METRICS):
        col = table[name]
        want = [r["params"][name] if name in PARAMETERS else r["metrics"][name]
                for r in doc["runs"]]
        assert col == want or all(
            (a is None or math.isnan(a)) and (b is None or math.isnan(b)) or a == b
            for a, b in zip(col, want, strict=True)), name
    for f in ("histograms.png", "cdfs.png", "worst_runs.png"):
        assert (out / f).stat().st_size > 1000
    assert len(doc["worst_runs"]) == 3
    assert set(doc["rank_correlations"]["failure_score"]) == {
        "model_scale.m", "model_scale.d", "wind_moment_frd_nm.r", "adaptive"}
    assert all((out / "worst" / f"run-{i}.rrd").is_file() for i in doc["worst_runs"])


def test_replay_in_process_is_equal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, doc = _tiny(tmp_path, "--no-figures", "--no-rrd", "--worst", "0")
    assert not (out / "histograms.png").exists()
    capsys.readouterr()
    assert main(["campaign", "replay", str(out), "2", "--no-figures"]) == 0
    text = capsys.readouterr().out
    assert "the same" in text and "errors.x.rms" in text
    assert (out / "replay-2" / "summary.json").is_file()
    # an edited stored metric is caught
    doc["runs"][2]["metrics"]["errors.x.rms"] *= 1.001
    (out / "campaign.json").write_text(json.dumps(doc))
    assert main(["campaign", "replay", str(out), "2", "--no-figures"]) == 1
    assert "differs" in capsys.readouterr().out
    assert main(["campaign", "replay", str(out), "3"]) == 2
    assert main(["campaign", "replay", str(out), "2", "--sitl"]) == 2
    assert "model scales differ per parameter" in capsys.readouterr().err


def test_in_process_equals_run_campaign_api() -> None:
    dist = distribution_from_dict({**WIDE, "duration_s": 0.2})
    a = run_campaign(dist, 9, 3, workers=0, chunk_runs=1)
    b = run_campaign(dist, 9, 3, workers=0, chunk_runs=3)
    assert a.execution["chunks"] == 3 and b.execution["chunks"] == 1
    for m in METRICS:
        np.testing.assert_array_equal(a.metrics[m], b.metrics[m])
    assert cp.IN_PROCESS_TOLERANCE.differences(
        {m: float(a.metrics[m][0]) for m in METRICS},
        {m: float(b.metrics[m][0]) for m in METRICS}) == []

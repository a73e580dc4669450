"""Realistic flight through the two processes: the EKF with the x/y loop closed against the
paper's open-loop observer, over seeds, with and without a steady wind, and a GPS outage.

Each case is ``python -m gcs demo`` (simulator + autopilot in lockstep, realistic sensors) on
the paper's helix; the table gives, per case, over the seeds: the horizontal tracking error of
the truth (rms and max), the altitude error rms, the EKF's horizontal error against truth and
its mean NEES, the open-loop observer's final drift, crashes, and the lockstep speed.

    python benchmarks/real_flight.py [--seeds 3] [--duration 60] [--receiver m9n|rtk]
        [--vehicle paper] [--out out/real_flight]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

CASES: dict[str, list[str]] = {
    "ekf, closed": ["--estimator", "ekf", "--xy-loop", "closed"],
    "ekf, closed, wind 5 m/s N": ["--estimator", "ekf", "--xy-loop", "closed",
                                  "--wind-ned", "5,0,0"],
    "onboard, open (the paper's observer)": ["--estimator", "onboard", "--xy-loop", "open"],
    "ekf, closed, GPS lost 10 s at 20 s": ["--estimator", "ekf", "--xy-loop", "closed",
                                           "--gps-loss", "20,10"],
}


def fly(case: list[str], seed: int, args: argparse.Namespace, out: Path) -> dict[str, object]:
    cmd = [sys.executable, "-m", "gcs", "demo", "--sensors", "realistic", "--vehicle",
           args.vehicle, "--duration", str(args.duration), "--seed", str(seed), "--ground",
           "--no-figures", "--out", str(out), *case]
    if "ekf" in case:
        cmd += ["--gps-receiver", args.receiver]
    t0 = time.monotonic()
    (out / "summary.json").unlink(missing_ok=True)
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.monotonic() - t0
    summary_path = out / "summary.json"
    if r.returncode not in (0, 1) or not summary_path.exists():
        return {"failed": r.stderr.strip().splitlines()[-1:] or ["no summary"], "wall_s": wall}
    s = json.loads(summary_path.read_text())
    c = s["comparison"]
    est = c.get("estimate_vs_truth", {})
    return {
        "rc": r.returncode,
        "crashed": bool(s.get("crashed", False)),
        "h_rms": c["tracking"]["horizontal"]["rms"],
        "h_max": c["tracking"]["horizontal"]["max_abs"],
        "z_rms": c["tracking"]["z"]["rms"],
        "est_h_rms": est.get("horizontal", {}).get("rms"),
        "nees": est.get("nees_position_mean"),
        "obs_final": c["observer_vs_truth"]["horizontal"]["final"],
        "speed": s.get("real_time_factor"),
        "problems": s.get("problems", []),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--receiver", default="m9n")
    ap.add_argument("--vehicle", default="paper")
    ap.add_argument("--out", default="out/real_flight")
    args = ap.parse_args()
    print(f"{args.seeds} seeds x {args.duration:g} s, vehicle {args.vehicle}, GPS "
          f"{args.receiver}; errors in m (truth against the reference; EKF against truth)")
    print("case | h rms (mean / worst) | h max (worst) | z rms (worst) | EKF h rms | NEES | "
          "observer final (mean) | crashed | failed")
    for c, (name, case) in enumerate(CASES.items()):
        rows = [fly(case, seed, args, Path(args.out) / f"case{c}-seed{seed}")
                for seed in range(args.seeds)]
        ok = [r for r in rows if "failed" not in r]

        def col(key: str, rows: list[dict[str, object]] = ok) -> np.ndarray:
            return np.array([float(r[key]) for r in rows if r.get(key) is not None])

        if not ok:
            print(f"{name} | all {len(rows)} failed: {rows[0]['failed']}")
            continue
        h, hm, z, e, n, o = (col(k) for k in ("h_rms", "h_max", "z_rms", "est_h_rms", "nees",
                                               "obs_final"))
        fmt = lambda a, f: f(a) if len(a) else float("nan")  # noqa: E731
        print(f"{name} | {fmt(h, np.mean):.3f} / {fmt(h, np.max):.3f} | {fmt(hm, np.max):.3f} | "
              f"{fmt(z, np.max):.3f} | {fmt(e, np.mean):.3f} | {fmt(n, np.mean):.2f} | "
              f"{fmt(o, np.mean):.1f} | {sum(bool(r['crashed']) for r in ok)} | "
              f"{len(rows) - len(ok)}")


if __name__ == "__main__":
    main()

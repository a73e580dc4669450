"""Lockstep determinism under CPU load (a script that measures and prints, not a test).

Run: ``.venv/bin/python benchmarks/check_determinism.py [--case ideal|realistic|both]
[--scenario wind] [--duration 20] [--hogs 2]``.

For each case flies the same ``gcs demo`` three times: once on a quiet machine, then twice
while ``--hogs`` processes spin on the CPU (on a 2-core machine the ground station, the
simulator and the autopilot then fight for time, and the wall-clock latency of arming, the
offboard ACK and the first setpoints grows). ``ideal``: ideal sensors and the true state (the
paper's setting); ``realistic``: realistic IMU, magnetometer, barometer and GPS, the EKF and
the x/y loop closed on it, whose noise is drawn along the simulator's clock, so the flight is
the same only when the ground station set it up at the same simulator time (it holds the
clock meanwhile: gcs.lab.flight). Prints, per run, the sim time of the held clock at which
the vehicle armed, t0 and the flight's figures, then whether the summaries agree exactly.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = ("errors", "observer", "wind_moment", "observer_vs_truth", "rows", "t0_s")
CASES = {"ideal": ("ideal", "truth"), "realistic": ("realistic", "ekf")}  # sensors, estimator


def demo(out: Path, a: argparse.Namespace, case: str) -> dict[str, object]:
    sensors, estimator = CASES[case]
    cmd = [sys.executable, "-m", "gcs", "demo", "--out", str(out), "--scenario", a.scenario,
           "--duration", f"{a.duration:g}", "--sensors", sensors, "--estimator", estimator,
           "--no-figures", "--no-progress"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise SystemExit(f"demo failed ({r.returncode}): {r.stderr[-2000:]}")
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    return summary


def fly_case(case: str, a: argparse.Namespace, tmp: Path) -> bool:
    """Three demos of ``case`` (quiet, then two beside the hogs); prints them; True when
    their summaries agree exactly."""
    runs: dict[str, dict[str, object]] = {"quiet": demo(tmp / case / "quiet", a, case)}
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
            for _ in range(a.hogs)]
    try:
        for name in ("loaded 1", "loaded 2"):
            runs[name] = demo(tmp / case / name.replace(" ", ""), a, case)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    sensors, estimator = CASES[case]
    print(f"{case}: gcs demo --scenario {a.scenario} --duration {a.duration:g} --sensors "
          f"{sensors} --estimator {estimator}; loaded runs beside {a.hogs} CPU hogs")
    for name, s in runs.items():
        timing = s["timing"]
        errors = s["errors"]
        assert isinstance(timing, dict) and isinstance(errors, dict)
        held = timing.get("clock_held_s")
        held_txt = "not held" if held is None else f"{held:7.3f} s"
        print(f"  {name:9s} armed at {held_txt} sim, t0 {s['t0_s']:7.3f} s, "
              f"{s['real_time_factor']:5.1f}x real time, theta rms "
              f"{errors['theta']['rms']:.9e}, x rms {errors['x']['rms']:.9e}")
    same = {b: runs["quiet"].get(b) == runs["loaded 1"].get(b) == runs["loaded 2"].get(b)
            for b in BLOCKS}
    print("  identical summaries:",
          ", ".join(f"{b} {'yes' if v else 'NO'}" for b, v in same.items()))
    return all(same.values())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", choices=(*CASES, "both"), default="both")
    ap.add_argument("--scenario", default="wind")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--hogs", type=int, default=2, help="CPU-spinning processes while loaded")
    a = ap.parse_args()
    cases = list(CASES) if a.case == "both" else [a.case]
    with tempfile.TemporaryDirectory() as tmp:
        ok = [fly_case(case, a, Path(tmp)) for case in cases]
    return 0 if all(ok) else 1


if __name__ == "__main__":
    sys.exit(main())

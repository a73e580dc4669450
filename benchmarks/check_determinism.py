"""Lockstep determinism under CPU load (a script that measures and prints, not a test).

Run: ``.venv/bin/python benchmarks/check_determinism.py [--scenario wind] [--duration 20]
[--hogs 2] [--sensors ideal] [--estimator truth]``.

Flies the same ``gcs demo`` three times: once on a quiet machine, then twice while ``--hogs``
processes spin on the CPU (on a 2-core machine the ground station, the simulator and the
autopilot then fight for time, and the wall-clock moments of arming, the offboard ACK and t0
move). Prints, per run, the sim time of t0 and the hold before it (both depend on wall-clock
latency) and the flight's figures, then whether the summaries agree exactly.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = ("errors", "observer", "wind_moment", "observer_vs_truth", "rows")


def demo(out: Path, a: argparse.Namespace) -> dict[str, object]:
    cmd = [sys.executable, "-m", "gcs", "demo", "--out", str(out), "--scenario", a.scenario,
           "--duration", f"{a.duration:g}", "--sensors", a.sensors, "--estimator", a.estimator]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise SystemExit(f"demo failed ({r.returncode}): {r.stderr[-2000:]}")
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    return summary


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="wind")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--hogs", type=int, default=2, help="CPU-spinning processes while loaded")
    ap.add_argument("--sensors", default="ideal")
    ap.add_argument("--estimator", default="truth")
    a = ap.parse_args()
    runs: dict[str, dict[str, object]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        runs["quiet"] = demo(Path(tmp) / "quiet", a)
        hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                for _ in range(a.hogs)]
        try:
            for name in ("loaded 1", "loaded 2"):
                runs[name] = demo(Path(tmp) / name.replace(" ", ""), a)
        finally:
            for h in hogs:
                h.kill()
                h.wait()
    print(f"gcs demo --scenario {a.scenario} --duration {a.duration:g} --sensors {a.sensors} "
          f"--estimator {a.estimator}; loaded runs beside {a.hogs} CPU hogs")
    for name, s in runs.items():
        timing = s["timing"]
        errors = s["errors"]
        assert isinstance(timing, dict) and isinstance(errors, dict)
        print(f"{name:9s} t0 {s['t0_s']:7.3f} s sim, hold {timing['hold_s']:6.3f} s, "
              f"{s['real_time_factor']:5.1f}x real time, theta rms {errors['theta']['rms']:.9e}, "
              f"x rms {errors['x']['rms']:.9e}")
    same = {b: runs["quiet"][b] == runs["loaded 1"][b] == runs["loaded 2"][b] for b in BLOCKS}
    print("identical summaries:", ", ".join(f"{b} {'yes' if v else 'NO'}" for b, v in same.items()))
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())

"""Real-time mode: wake-up lateness of the autopilot's control loop (a script, not a test).

Starts ``python -m simulator --realtime`` and ``python -m autopilot --realtime`` on a free
instance at the given rate for ``--seconds`` of wall time, then prints the autopilot's loop
statistics (--stats-out): ticks, overruns (missed deadlines), lateness p50/p99/max.

    .venv/bin/python benchmarks/bench_realtime.py --rate 500 --seconds 60
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from protocols.ports import find_free_instance


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--sensors", default="realistic")
    ap.add_argument("--estimator", default="onboard")
    args = ap.parse_args()
    inst = find_free_instance(start=700 + random.randrange(200))
    out = Path(tempfile.mkdtemp(prefix="bench_rt_"))
    stats = out / "autopilot_stats.json"
    sim = subprocess.Popen([sys.executable, "-m", "simulator", "--instance", str(inst),
                            "--realtime", "--imu-rate", str(args.rate), "--sensors", args.sensors,
                            "--duration", str(args.seconds + 2.0)],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    aut = subprocess.Popen([sys.executable, "-m", "autopilot", "--instance", str(inst),
                            "--realtime", "--rate", str(args.rate), "--estimator", args.estimator,
                            "--stats-out", str(stats)],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(args.seconds + 3.0)  # imports take ~1.5 s before the loops start
    finally:
        aut.send_signal(signal.SIGINT)
        aut.wait(timeout=10)
        sim.send_signal(signal.SIGINT)
        sim_out, _ = sim.communicate(timeout=10)
    print(f"instance {inst}, rate {args.rate:g} Hz, {args.seconds:g} s wall")
    print("simulator:", sim_out.strip().splitlines()[-1] if sim_out.strip() else "(no output)")
    if not stats.exists():
        print("autopilot wrote no statistics", file=sys.stderr)
        return 1
    st = json.loads(stats.read_text())
    print(json.dumps({k: st[k] for k in st if k in ("control_ticks", "overruns", "lateness_us",
                                                       "worst_ticks", "frames")}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

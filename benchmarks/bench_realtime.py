"""Real-time mode: wake-up lateness of the autopilot's control loop (a script, not a test).

Starts ``python -m simulator --realtime`` and ``python -m autopilot --realtime`` on a free
instance at the given rate, flies the paper helix through them for ``--seconds`` of wall time
(this script arms, uploads the trajectory, enters offboard and hangs up, as
``bench_lockstep.py`` does; ``--ground-only``: no flight), then prints the simulator's summary
and the autopilot's loop statistics (--stats-out): ticks, overruns (missed deadlines), lateness
p50/p99/max, the five latest ticks (seconds since the first sensor frame, lateness us) and how
many ticks the controller flew.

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

from bench_lockstep import take_off  # the same setup as the lockstep benchmark

from protocols.ports import find_free_instance

SETUP_S = 15.0  # longest setup (imports, warm-up, estimator settling, arming) in wall seconds


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--sensors", default="realistic")
    ap.add_argument("--estimator", default="onboard")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="SCHED_FIFO priority for both processes (0: normal scheduling)")
    ap.add_argument("--ground-only", action="store_true",
                    help="no flight: the vehicle stays disarmed on the ground")
    args = ap.parse_args()
    inst = find_free_instance(start=700 + random.randrange(200))
    out = Path(tempfile.mkdtemp(prefix="bench_rt_"))
    stats = out / "autopilot_stats.json"
    sim = subprocess.Popen([sys.executable, "-m", "simulator", "--instance", str(inst),
                            "--realtime", "--imu-rate", str(args.rate), "--sensors", args.sensors,
                            "--rt-priority", str(args.rt_priority),
                            "--duration", str(args.seconds + (SETUP_S + 10.0
                                                              if not args.ground_only
                                                              else 2.0))],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    aut = subprocess.Popen([sys.executable, "-m", "autopilot", "--instance", str(inst),
                            "--realtime", "--rate", str(args.rate), "--estimator", args.estimator,
                            "--rt-priority", str(args.rt_priority),
                            "--stats-out", str(stats)],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        if args.ground_only:
            time.sleep(args.seconds + 3.0)  # imports take ~1.5 s before the loops start
        else:  # the estimator settles in 3 s of sim time before the vehicle may arm
            take_off(inst, SETUP_S + args.seconds + 5.0)
            time.sleep(args.seconds)
    finally:
        aut.send_signal(signal.SIGINT)
        aut.wait(timeout=10)
        sim.send_signal(signal.SIGINT)
        sim_out, _ = sim.communicate(timeout=10)
    what = "on the ground" if args.ground_only else "flying the paper helix"
    print(f"instance {inst}, rate {args.rate:g} Hz, {args.seconds:g} s wall {what}, "
          f"rt-priority {args.rt_priority}")
    print("simulator:", sim_out.strip().splitlines()[-1] if sim_out.strip() else "(no output)")
    if not stats.exists():
        print("autopilot wrote no statistics", file=sys.stderr)
        return 1
    st = json.loads(stats.read_text())
    print(json.dumps({k: st[k] for k in st if k in ("control_ticks", "overruns", "lateness_us",
                                                       "worst_ticks", "frames", "flown_ticks")},
                     indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

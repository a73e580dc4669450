"""How soon a starting autopilot talks, and how soon it answers.

Starts ``python -m autopilot`` (no simulator) ``--repeats`` times and prints, for each start,
the wall time from the spawn to its first HEARTBEAT (the boot announcer's, MAV_STATE_BOOT), to
its first heartbeat with a mode (the loop runs and answers), and the longest gap between two
heartbeats meanwhile. With a warm numba cache the loop is up in seconds; on a machine's first
run (or with ``--cold``: a fresh NUMBA_CACHE_DIR) the kernels compile first.

    python benchmarks/bench_boot.py [--repeats 3] [--cold]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocols import ports  # noqa: E402
from protocols.mavlink import MavCodec  # noqa: E402

CUSTOM_MODE_ENABLED = 1


def one_start(instance: int, env: dict[str, str]) -> tuple[float, float, float]:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind((ports.LOCALHOST, ports.gcs_remote_port(instance)))
    rx.settimeout(600.0)
    codec = MavCodec(255, 190)
    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "autopilot", "--instance", str(instance)],
                         cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = up = None
    last = t0
    gap = 0.0
    try:
        while up is None:
            data = rx.recv(4096)
            now = time.monotonic()
            for m in codec.parse(data):
                if m.get_type() != "HEARTBEAT":
                    continue
                if first is None:
                    first = now - t0
                else:
                    gap = max(gap, now - last)
                last = now
                if m.base_mode & CUSTOM_MODE_ENABLED:
                    up = now - t0
    finally:
        p.terminate()
        p.wait()
        rx.close()
    assert first is not None
    return first, up, gap


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cold", action="store_true", help="a fresh numba cache for each start")
    args = ap.parse_args()
    n = ports.find_free_instance(700)
    print(f"autopilot start, {'cold' if args.cold else 'warm'} cache, instance {n}")
    print("  first HEARTBEAT s | loop up s | longest heartbeat gap s")
    for _ in range(args.repeats):
        env = dict(os.environ)
        with tempfile.TemporaryDirectory() as cache:
            if args.cold:
                env["NUMBA_CACHE_DIR"] = cache
            first, up, gap = one_start(n, env)
        print(f"  {first:17.2f} | {up:9.2f} | {gap:.2f}")


if __name__ == "__main__":
    main()

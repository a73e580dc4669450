"""The cost of MAVLink 2 signing on the autopilot's telemetry, signed against unsigned in one run.

Run: ``.venv/bin/python benchmarks/bench_signing.py [--frames 20000] [--rounds 3]
[--lockstep-sim-s 60]``.

Two ground links on two cores resting at the origin (truth estimator), one without a key and
one with (``protocols.signing.Signing``), each polled once per frame at 250 Hz of sim time with
the default stream rates, as the lockstep loop polls it. Printed: telemetry messages per second
of CPU time through ``GcsLink.poll`` each way and their ratio, and the signing step alone (us a
message). The streams are encoded by the numba telemetry kernels either way; with a key each
frame is then signed in Python (``Signing.sign_pairs``: CRC with fastcrc, SHA-256 with hashlib)
and the lockstep IO kernel leaves its telemetry to Python (``Loop.burst_targets``). CPU time
(``time.process_time``): the machine is shared. Rounds alternate the two, the best of each is
printed. Sockets are not included.

``--lockstep-sim-s S`` also runs the two real processes in lockstep, the vehicle on the ground
(disarmed: the controller idle, the default streams to the default ports), S sim seconds
without a key, then with one, and prints the simulator's real-time factor of each: the whole
cost in the loop, the IO kernel's own telemetry sending off included.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from autopilot.gcs_link import GcsLink
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.mavlink import HilSensor, HilStateQuaternion
from protocols.ports import find_free_instance
from protocols.signing import Signing
from protocols.vehicle import load_vehicle

KEY = bytes(range(32))
DT_US = 4000


def link(signed: bool) -> tuple[AutopilotCore, GcsLink]:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
    return core, GcsLink(core, signing=Signing(KEY, time.time) if signed else None)


def fly(core: AutopilotCore, gcs: GcsLink, n: int, t0_us: int) -> tuple[int, float]:
    """``n`` frames; (telemetry messages, CPU s spent in ``poll``)."""
    z = np.zeros(3)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    g = np.array([0.0, 0.0, -9.81])
    msgs = 0
    cpu = 0.0
    clock = time.process_time
    for k in range(n):
        t = t0_us + k * DT_US
        core.on_truth(HilStateQuaternion(t, q, z, z, z, z))
        core.on_sensor(HilSensor(t, g, z, z, 95000.0, 488.0, 15.0, 0x1FFF))
        c0 = clock()
        out = gcs.poll()
        cpu += clock() - c0
        msgs += len(out)
    return msgs, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--lockstep-sim-s", type=float, default=0.0)
    args = ap.parse_args()
    pairs = {False: link(False), True: link(True)}
    for core, gcs in pairs.values():
        fly(core, gcs, 500, 0)  # warm-up: kernels loaded, streams running
    best: dict[bool, float] = {False: 0.0, True: 0.0}
    t0 = 500 * DT_US
    for _ in range(args.rounds):
        for signed, (core, gcs) in pairs.items():
            msgs, cpu = fly(core, gcs, args.frames, t0)
            best[signed] = max(best[signed], msgs / cpu)
        t0 += args.frames * DT_US
    # the signing step alone, on one poll's worth of real telemetry frames
    core, gcs = pairs[False]
    out: list[tuple[object, bytes]] = []
    while len(out) < 200:
        out += fly_once(core, gcs, t0)
        t0 += DT_US
    s = Signing(KEY, time.time)
    reps = 200
    c0 = time.process_time()
    for _ in range(reps):
        s.sign_pairs(out)
    sign_us = (time.process_time() - c0) / (reps * len(out)) * 1e6
    print(f"telemetry through GcsLink.poll, {args.frames} frames x {args.rounds} rounds "
          f"(best of each, CPU time):")
    print(f"  unsigned: {best[False]:10.0f} messages/s")
    print(f"  signed:   {best[True]:10.0f} messages/s")
    print(f"  signed / unsigned: {best[True] / best[False]:.2f}")
    print(f"  signing alone: {sign_us:.2f} us a message ({len(out)} telemetry frames, "
          f"{sum(len(b) for _, b in out) / len(out):.0f} bytes on average)")
    if args.lockstep_sim_s > 0:
        plain = lockstep_factor(args.lockstep_sim_s, signed=False)
        signed = lockstep_factor(args.lockstep_sim_s, signed=True)
        print(f"lockstep, on the ground, {args.lockstep_sim_s:g} sim s (real-time factor):")
        print(f"  unsigned: {plain:.1f}x  signed: {signed:.1f}x  "
              f"signed / unsigned: {signed / plain:.2f}")


_SUMMARY = re.compile(r"simulator: (?P<sim>[\d.]+) s sim, .*?(?P<wall>[\d.]+) s wall")


def lockstep_factor(sim_s: float, signed: bool) -> float:
    """Sim s per wall s of a simulator + autopilot pair (the simulator's summary line)."""
    py = sys.executable
    n = find_free_instance()
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        key = Path(tmp) / "key"
        key.write_text(KEY.hex())
        sim = subprocess.Popen([py, "-m", "simulator", "--instance", str(n), "--sensors",
                                "ideal", "--duration", f"{sim_s:g}"], cwd=root,
                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        ap = subprocess.Popen([py, "-m", "autopilot", "--instance", str(n), "--estimator",
                               "truth", *(["--signing-key", str(key)] if signed else [])],
                              cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            out, _ = sim.communicate(timeout=600 + 10 * sim_s)
        finally:
            ap.terminate()
            ap.wait(10)
    m = _SUMMARY.search(out)
    if m is None:
        raise RuntimeError(f"no simulator summary: {out[-500:]}")
    return float(m["sim"]) / float(m["wall"])


def fly_once(core: AutopilotCore, gcs: GcsLink, t_us: int) -> list[tuple[object, bytes]]:
    z = np.zeros(3)
    core.on_truth(HilStateQuaternion(t_us, np.array([1.0, 0, 0, 0]), z, z, z, z))
    core.on_sensor(HilSensor(t_us, np.array([0, 0, -9.81]), z, z, 95000.0, 488.0, 15.0, 0x1FFF))
    return list(gcs.poll())


if __name__ == "__main__":
    main()

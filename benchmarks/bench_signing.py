"""The cost of MAVLink 2 signing on the autopilot's telemetry, signed against unsigned in one run.

Run: ``.venv/bin/python benchmarks/bench_signing.py [--frames 20000] [--rounds 3]``.

Two ground links on two cores resting at the origin (truth estimator), one without a key and
one with (``protocols.signing.Signing``), each polled once per frame at 250 Hz of sim time with
the default stream rates, as the lockstep loop polls it. Printed: telemetry messages per second
of CPU time through ``GcsLink.poll`` each way and their ratio, and the signing step alone (us a
message). The streams are encoded by the numba telemetry kernels either way; with a key each
frame is then signed in Python (``Signing.sign_pairs``: CRC with fastcrc, SHA-256 with hashlib)
and the lockstep IO kernel leaves its telemetry to Python (``Loop.burst_targets``). CPU time
(``time.process_time``): the machine is shared. Rounds alternate the two, the best of each is
printed. Sockets are not included.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autopilot.gcs_link import GcsLink
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.mavlink import HilSensor, HilStateQuaternion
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


def fly_once(core: AutopilotCore, gcs: GcsLink, t_us: int) -> list[tuple[object, bytes]]:
    z = np.zeros(3)
    core.on_truth(HilStateQuaternion(t_us, np.array([1.0, 0, 0, 0]), z, z, z, z))
    core.on_sensor(HilSensor(t_us, np.array([0, 0, -9.81]), z, z, 95000.0, 488.0, 15.0, 0x1FFF))
    return list(gcs.poll())


if __name__ == "__main__":
    main()

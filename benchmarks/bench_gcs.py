"""The ground station against the two processes alone: ``gcs demo``'s real-time factor beside
bench_lockstep's processes-only figure, measured in the same run.

Run: ``.venv/bin/python benchmarks/bench_gcs.py [--rates 250 500] [--duration 60 30]
[--repeats 1]``.

For each rate, one after the other on the same machine:

- processes alone: ``bench_lockstep.run_once`` (simulator + autopilot, the paper helix uploaded
  at the start, nobody listening afterwards); its ``flight x`` is sim s per wall s over 40-95 %
  of the run from the autopilot's clock trace: the flight, none of the setup.
- ``python -m gcs demo --rate R --duration D --sensors ideal --estimator truth`` with its whole
  recording (.tlog, .rrd, summary.json, flight.npz, figures); its summary's
  ``real_time_factor`` is the flight's sim time over the wall time from t0 to the end of the
  flight (the setup and the outputs written after it are not in it).

Both sides fly with ideal sensors and the truth estimator (``make demo``'s flight). CPU
seconds, which mean something on a loaded machine too: the ground station's in its flight, the
pair's alone (simulator + autopilot, start to exit) and the whole demo's (all three, start to
exit: ``RUSAGE_CHILDREN``). The ratio
``demo / alone`` is what the ground station costs the pair: 1.0 means it keeps up completely.
The machine is shared: compare the two columns of one row, not rows of different runs.

``--receive N`` also measures the receive path alone, in this process: N control ticks of the
recorded streams (EULERFL_CONTROL, WIND_MOMENT_ESTIMATE, ACTUATOR_OUTPUT_STATUS on the API
port, ODOMETRY on the truth port, one datagram each) sent over loopback in bursts of 400
(``--burst``: 4 is one control tick's telemetry, what a wake-up per tick takes in) to a
``GcsClient`` with a .tlog and a ``TelemetryCollector``, and the CPU time (not wall) of its
``poll`` calls per datagram, after a warm-up: a run's fixed cost shows as the difference.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_lockstep import ROOT, run_once  # noqa: E402

RX_BURST = 400


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def demo_rtf(rate_hz: float, duration_s: float) -> tuple[float, float, float, float]:
    """(real-time factor of the flight, whole command's wall s, ground-station CPU s in the
    flight, CPU s of the whole command: the ground station, the simulator and the autopilot
    from start to exit) of one ``gcs demo`` with every output."""
    with tempfile.TemporaryDirectory() as tmp:
        cpu0 = _children_cpu_s()
        t = time.monotonic()
        proc = subprocess.run(
            [sys.executable, "-m", "gcs", "demo", "--rate", f"{rate_hz:g}",
             "--duration", f"{duration_s:g}", "--sensors", "ideal", "--estimator", "truth",
             "--out", tmp],
            cwd=ROOT, capture_output=True, text=True, check=False,
        )  # fmt: skip
        wall = time.monotonic() - t
        cpu = _children_cpu_s() - cpu0
        summary_path = Path(tmp) / "summary.json"
        if proc.returncode != 0 or not summary_path.is_file():
            raise RuntimeError(f"gcs demo failed ({proc.returncode}): {proc.stderr[-2000:]}")
        s = json.loads(summary_path.read_text())
        return float(s["real_time_factor"]), wall, float(s["gcs_cpu_s"]), cpu


def receive_cpu_us(ticks: int, burst: int = RX_BURST) -> float:
    """CPU us per datagram of ``GcsClient.poll`` taking in the recorded streams (module doc)."""
    from gcs.client import GcsClient
    from gcs.telemetry_log import TelemetryCollector
    from gcs.tlog import TlogWriter
    from protocols import ports
    from protocols.dialect import eulerfl as mav
    from protocols.mavlink import MavCodec

    ap, sim = MavCodec(1, 1), MavCodec(1, 25)
    frames: list[tuple[bytes, int]] = []
    for k in range(ticks):
        t_us = 1_000_000 + k * 4000
        frames += [
            (ap.pack(mav.MAVLink_eulerfl_control_message, t_us, [0.001 * k, 0.0, -1.0], 0.0,
                     [0.0] * 3, [0.0] * 3, [19.6, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0]), 0),
            (ap.encode(ap.mav.wind_moment_estimate_encode(t_us, [0.01, 0.0, 0.0],
                                                          [math.nan] * 3)), 0),
            (ap.encode(ap.mav.actuator_output_status_encode(t_us, 15, [0.5] * 4 + [0.0] * 28)),
             0),
            (sim.encode(sim.mav.odometry_encode(
                t_us, 1, 1, 0.001 * k, 0.0, -1.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0,
                0.0, [math.nan] * 21, [math.nan] * 21)), 1),
        ]
    inst = ports.find_free_instance(start=900)
    col = TelemetryCollector()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    warm = 800
    with tempfile.TemporaryDirectory() as tmp, TlogWriter(Path(tmp) / "r.tlog") as tlog, \
            GcsClient(inst, tlog=tlog, heartbeat_period_s=math.inf) as client:
        client.listeners.append(col.add)
        client.batch_listeners.append(col.add_batch)
        dst = [(ports.LOCALHOST, ports.api_remote_port(inst)),
               (ports.LOCALHOST, ports.truth_port(inst))]
        cpu = 0.0
        sent = 0
        for i in range(0, len(frames), burst):
            for f, link in frames[i:i + burst]:
                tx.sendto(f, dst[link])
            sent += len(frames[i:i + burst])
            c0 = time.process_time()
            while client.rx_messages < sent:
                client.poll(0.01)
            if i >= warm:
                cpu += time.process_time() - c0
    tx.close()
    col.close()
    return cpu / max(1, len(frames) - warm) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=float, nargs="*", default=[250.0, 500.0],
                    help="control rates flown (none: only --receive)")
    ap.add_argument("--duration", type=float, nargs="+", default=None,
                    help="sim seconds flown per rate (default 60 at 250 Hz, scaled by 250/rate)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each per rate (best kept)")
    ap.add_argument("--receive", type=int, default=0, metavar="N",
                    help="also the receive path alone: N control ticks (see above)")
    ap.add_argument("--burst", type=int, nargs="+", default=[RX_BURST], metavar="B",
                    help=f"--receive: datagrams per burst (default {RX_BURST})")
    a = ap.parse_args()
    for burst in a.burst if a.receive else []:
        print(f"receive path, bursts of {burst}: {receive_cpu_us(a.receive, burst):.2f} CPU us "
              f"per datagram ({4 * a.receive} datagrams)")
    durations = a.duration or [60.0 * 250.0 / r for r in a.rates]
    if len(durations) != len(a.rates):
        ap.error("--duration needs one value per rate")
    if not a.rates:
        return
    print(f"gcs demo against the processes alone, sensors ideal, estimator truth, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    print(f"{'rate':>5s} {'sim s':>6s} {'alone x':>8s} {'demo x':>7s} {'demo/alone':>10s} "
          f"{'demo wall s':>11s} {'gcs CPU s':>9s} {'pair CPU s':>10s} {'demo CPU s':>10s}")
    for rate, dur in zip(a.rates, durations, strict=True):
        alone_runs = [run_once(rate, dur + 10.0, "ideal", "truth") for _ in range(a.repeats)]
        best = max(alone_runs, key=lambda r: r.flight_x)
        runs = [demo_rtf(rate, dur) for _ in range(a.repeats)]
        demo, wall, cpu, demo_cpu = max(runs)
        print(f"{rate:5g} {dur:6g} {best.flight_x:8.1f} {demo:7.1f} {demo / best.flight_x:10.2f} "
              f"{wall:11.2f} {cpu:9.2f} {best.sim_cpu_s + best.ap_cpu_s:10.2f} {demo_cpu:10.2f}")
    print("alone x: bench_lockstep's flight x (40-95 % of the run); demo x: summary.json's "
          "real_time_factor (t0 to the end of the flight); demo wall s: the whole command "
          "(start-up, setup, flight, outputs); gcs CPU s: the ground station's in its flight "
          "(summary.json's gcs_cpu_s); pair CPU s: the simulator's and the autopilot's alone, "
          "start to exit, 10 s more sim than the demo's flight; demo CPU s: the whole "
          "command's three processes, start to exit.")


if __name__ == "__main__":
    main()

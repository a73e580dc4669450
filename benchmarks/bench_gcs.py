"""The ground station against the two processes alone: ``gcs demo``'s real-time factor beside
bench_lockstep's processes-only figure, measured in the same run.

Run: ``.venv/bin/python benchmarks/bench_gcs.py [--rates 250 500] [--duration 60 30]
[--repeats 1] [--cpu-layout auto free] [--receive N [--burst 40 400]]`` (Linux: it reads
``/proc``).

For each rate, one after the other on the same machine:

- processes alone: ``bench_lockstep.run_once`` (simulator + autopilot, the paper helix uploaded
  at the start, nobody listening afterwards); its ``flight x`` is sim s per wall s over 40-95 %
  of the run from the autopilot's clock trace: the flight, none of the setup.
- ``python -m gcs demo --rate R --duration D --sensors ideal --estimator truth`` with its whole
  recording (.tlog, .rrd, summary.json, flight.npz, figures); its summary's
  ``real_time_factor`` is the flight's sim time over the wall time from t0 to the end of the
  flight (the setup and the outputs written after it are not in it); once per
  ``--cpu-layout`` (``gcs demo --cpu-layout``: ``auto``, its default, puts the simulator and
  the autopilot on one CPU and itself on the other on a two-CPU machine; ``free`` leaves the
  three to the scheduler), the layouts alternating when ``--repeats`` > 1. ``demo x (40-95)``
  is the demo's speed over the same share of its flight as ``alone x`` (the autopilot's
  clock against the ground station's receive clock of the ``.tlog``).

Both sides fly with ideal sensors and the truth estimator (``make demo``'s flight). CPU
seconds: the ground station's in its flight, the pair's alone (simulator + autopilot, start to
exit) and the whole demo's (all three, start to exit: ``RUSAGE_CHILDREN``). The ratio
``demo / alone`` is what the ground station costs the pair: 1.0 means it keeps up completely.
The machine is shared: compare the two columns of one row, not rows of different runs.

A second table gives CPU ms per sim s of each process: the pair alone's from a long run minus
a ``SHORT_S`` run (the setup cancels), and each of the demo's three processes over its flight
(``CpuSampler`` reads ``/proc/<pid>/schedstat`` every 5 ms; the flight's wall window is where
the ground station recorded the EULERFL_CONTROL stamped t0 and the last one, from the
``.tlog``'s stamps), with the frames the simulator held back for the ground station (flow
control) and for how long. These figures do not depend on how much CPU the machine leaves the
processes, but they do depend on the speed: work done per pass of wall time (a receive run of
the ground station, the autopilot's housekeeping) costs more per sim s at a few x than at 100x.

``--receive N`` also measures the receive path alone, in this process: N control ticks of the
recorded streams (EULERFL_CONTROL, WIND_MOMENT_ESTIMATE, ACTUATOR_OUTPUT_STATUS on the API
port, ODOMETRY on the truth port) sent over loopback in bursts of 400 messages (``--burst``, a
multiple of 4: 4 is one control tick's telemetry, what a wake-up per tick takes in), one
datagram each and again with a tick's three autopilot messages in one datagram (as the
autopilot sends them), to a ``GcsClient`` with a .tlog and a ``TelemetryCollector``, and the
CPU time (not wall) of its ``poll`` calls per message, after a warm-up: a run's fixed cost
shows as the difference between the burst sizes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402
from bench_lockstep import ROOT, run_once  # noqa: E402

from gcs.lab.processes import CPU_LAYOUTS  # noqa: E402
from protocols.dialect import eulerfl as mav_ids  # noqa: E402

RX_BURST = 400
SHORT_S = 20.0  # sim s of the short processes-alone run (the marginal CPU per sim s)


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _cpu_ns(pid: int) -> int | None:
    """CPU time of ``pid`` so far, ns (``/proc/<pid>/schedstat``: every thread), None: gone."""
    try:
        return int(Path(f"/proc/{pid}/schedstat").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _role(pid: int) -> str | None:
    """"gcs", "simulator" or "autopilot" from the command line of ``pid`` (None: other)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    for i, a in enumerate(argv[:-1]):
        if a == b"-m" and argv[i + 1] in (b"gcs", b"simulator", b"autopilot"):
            return argv[i + 1].decode()
    return None


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


class CpuSampler:
    """Each process's CPU time, sampled every ``period_s`` of wall time (``time.time``) in a
    thread: the ground station (``root``) and the processes it starts, by role."""

    def __init__(self, root: int, period_s: float = 0.005) -> None:
        self.root = root
        self.period_s = period_s
        self.pids: dict[str, int] = {"gcs": root}
        self.samples: list[tuple[float, dict[str, int]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last_scan = -math.inf
        while not self._stop.is_set():
            now = time.monotonic()
            if len(self.pids) < 3 and now - last_scan > 0.05:
                last_scan = now
                for c in _children(self.root):
                    role = _role(c)
                    if role is not None and role != "gcs":
                        self.pids.setdefault(role, c)
            t = time.time()
            row = {role: ns for role, pid in list(self.pids.items())
                   if (ns := _cpu_ns(pid)) is not None}
            self.samples.append((t, row))
            self._stop.wait(self.period_s)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def cpu_s(self, role: str, t0_wall: float, t1_wall: float) -> float:
        """CPU s of ``role`` between the wall times (linear between samples); nan: unseen."""
        pts = [(t, row[role]) for t, row in self.samples if role in row]
        if len(pts) < 2 or not pts[0][0] <= t0_wall < t1_wall <= pts[-1][0]:
            return math.nan
        ts = np.array([t for t, _ in pts])
        ns = np.array([v for _, v in pts], dtype=np.float64)
        a, b = np.interp([t0_wall, t1_wall], ts, ns)
        return float(b - a) * 1e-9


def _control_stamps(tlog: Path) -> tuple[np.ndarray, np.ndarray]:
    """(sim s, wall s) of each EULERFL_CONTROL in ``tlog``: its time_usec and the .tlog
    record's stamp (``time.time`` when the ground station received it)."""
    from gcs.rxbatch import MSG_TABLE, tlog_records_kernel

    data = np.fromfile(tlog, dtype=np.uint8)
    dg = np.zeros((len(data) // 20 + 1, 3), dtype=np.int64)
    k, _ = tlog_records_kernel(data, len(data), True, MSG_TABLE, dg)
    j = dg[:k, 0]
    msgid = (data[j + 7].astype(np.int64) | (data[j + 8].astype(np.int64) << 8)
             | (data[j + 9].astype(np.int64) << 16))
    ctl = j[(msgid == mav_ids.MAVLINK_MSG_ID_EULERFL_CONTROL) & (dg[:k, 2] == 0)]
    if len(ctl) == 0:
        raise RuntimeError(f"{tlog}: no EULERFL_CONTROL")
    pay = ctl[:, None] + 10 + np.arange(8)
    t_us = data[pay].astype(np.uint64) @ (np.uint64(1) << (np.arange(8, dtype=np.uint64) * 8))
    stamp = (data[(ctl - 8)[:, None] + np.arange(8)].astype(np.uint64)
             @ (np.uint64(1) << (np.arange(7, -1, -1, dtype=np.uint64) * 8)))
    return t_us.astype(np.float64) * 1e-6, (stamp & ~np.uint64(3)).astype(np.float64) * 1e-6


def flight_wall_window(tlog: Path, t0_s: float, duration_s: float, lo: float = 0.0,
                       hi: float = 1.0) -> tuple[float, float]:
    """Wall times (``time.time`` s) at which the ground station recorded the EULERFL_CONTROL
    stamped t0 + lo * duration and the last one up to t0 + hi * duration (the .tlog's record
    stamps)."""
    t_s, w = _control_stamps(tlog)
    inside = np.flatnonzero((t_s >= t0_s + lo * duration_s - 1e-6)
                            & (t_s <= t0_s + hi * duration_s + 1e-6))
    if len(inside) < 2:
        raise RuntimeError(f"{tlog}: the flight window has no EULERFL_CONTROL")
    return float(w[inside[0]]), float(w[inside[-1]])


@dataclass
class DemoRun:
    rtf: float  # summary.json's real_time_factor (t0 to the end of the flight)
    wall_s: float  # the whole command
    gcs_cpu_s: float  # summary.json's gcs_cpu_s (heartbeat to landed)
    cpu_s: float  # the whole command's three processes, start to exit
    flight_cpu_s: dict[str, float]  # CPU s of each process over the flight's wall window
    flight_s: float  # sim s of the flight
    held_frames: int  # frames the simulator held back for the ground station
    held_s: float  # wall s it held them
    timing: dict[str, float]  # summary.json's timing (the ground station's receive path too)
    window_x: float  # sim s per wall s over 40-95 % of the flight (as bench_lockstep's)
    layout: str  # --cpu-layout


_HELD = re.compile(r"(\d+) frames held ([\d.]+) s for the ground station")


def demo_run(rate_hz: float, duration_s: float, layout: str = "auto") -> DemoRun:
    """One ``gcs demo`` with every output, its CPU time per process sampled (``CpuSampler``)."""
    with tempfile.TemporaryDirectory() as tmp:
        cpu0 = _children_cpu_s()
        t = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs", "demo", "--rate", f"{rate_hz:g}",
             "--duration", f"{duration_s:g}", "--sensors", "ideal", "--estimator", "truth",
             "--no-progress", "--cpu-layout", layout, "--out", tmp],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        sampler = CpuSampler(proc.pid)
        try:
            _, stderr = proc.communicate()
        finally:
            sampler.stop()
        wall = time.monotonic() - t
        cpu = _children_cpu_s() - cpu0
        summary_path = Path(tmp) / "summary.json"
        if proc.returncode != 0 or not summary_path.is_file():
            raise RuntimeError(f"gcs demo failed ({proc.returncode}): {stderr[-2000:]}")
        s = json.loads(summary_path.read_text())
        w0, w1 = flight_wall_window(Path(tmp) / "flight.tlog", float(s["t0_s"]), duration_s)
        v0, v1 = flight_wall_window(Path(tmp) / "flight.tlog", float(s["t0_s"]), duration_s,
                                    0.4, 0.95)
        held = _HELD.search((Path(tmp) / "simulator.log").read_text())
        return DemoRun(float(s["real_time_factor"]), wall, float(s["gcs_cpu_s"]), cpu,
                       {r: sampler.cpu_s(r, w0, w1) for r in ("gcs", "simulator", "autopilot")},
                       duration_s, int(held[1]) if held else 0,
                       float(held[2]) if held else 0.0,
                       {k: float(v) for k, v in s.get("timing", {}).items()
                        if isinstance(v, (int, float))},
                       0.55 * duration_s / (v1 - v0), layout)


def receive_cpu_us(ticks: int, burst: int = RX_BURST, packed: bool = False) -> float:
    """CPU us per message of ``GcsClient.poll`` taking in the recorded streams (module doc);
    ``packed``: a tick's three autopilot messages in one datagram, as the autopilot sends them
    to a ground station that talks to it."""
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
            part = frames[i:i + burst]
            if packed:  # (4 frames a tick: three autopilot messages, then the truth's)
                part = [(b"".join(f for f, _ in part[j:j + 3]), 0) if j % 4 == 0 else part[j]
                        for j in range(len(part)) if j % 4 in (0, 3)]
            for f, link in part:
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
    ap.add_argument("--cpu-layout", nargs="+", default=["auto", "free"], choices=CPU_LAYOUTS,
                    help="gcs demo --cpu-layout: a demo row for each (default auto free)")
    ap.add_argument("--receive", type=int, default=0, metavar="N",
                    help="also the receive path alone: N control ticks (see above)")
    ap.add_argument("--burst", type=int, nargs="+", default=[RX_BURST], metavar="B",
                    help=f"--receive: datagrams per burst (default {RX_BURST})")
    a = ap.parse_args()
    for burst in a.burst if a.receive else []:
        one = receive_cpu_us(a.receive, burst)
        packed = receive_cpu_us(a.receive, burst, packed=True)
        print(f"receive path, bursts of {burst} messages: {one:.2f} CPU us per message one "
              f"a datagram, {packed:.2f} with a tick's autopilot messages packed "
              f"({4 * a.receive} messages)")
    durations = a.duration or [60.0 * 250.0 / r for r in a.rates]
    if len(durations) != len(a.rates):
        ap.error("--duration needs one value per rate")
    if not a.rates:
        return
    print(f"gcs demo against the processes alone, sensors ideal, estimator truth, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    print(f"{'rate':>5s} {'sim s':>6s} {'layout':>6s} {'alone x':>8s} {'demo x':>7s} "
          f"{'demo/alone':>10s} {'x 40-95':>7s} {'/alone':>6s} "
          f"{'demo wall s':>11s} {'gcs CPU s':>9s} {'pair CPU s':>10s} {'demo CPU s':>10s}")
    per_sim: list[str] = []
    for rate, dur in zip(a.rates, durations, strict=True):
        alone_runs = [run_once(rate, dur + 10.0, "ideal", "truth") for _ in range(a.repeats)]
        best = max(alone_runs, key=lambda r: r.flight_x)
        short = run_once(rate, SHORT_S, "ideal", "truth")
        pair_marginal = ((best.sim_cpu_s - short.sim_cpu_s, best.ap_cpu_s - short.ap_cpu_s)
                         if best.sim_s > short.sim_s else (math.nan, math.nan))
        d_sim = best.sim_s - short.sim_s
        runs = [demo_run(rate, dur, layout) for _ in range(a.repeats)
                for layout in a.cpu_layout]  # (the layouts alternate)
        for layout in a.cpu_layout:
            run = max((r for r in runs if r.layout == layout), key=lambda r: r.rtf)
            print(f"{rate:5g} {dur:6g} {layout:>6s} {best.flight_x:8.1f} {run.rtf:7.1f} "
                  f"{run.rtf / best.flight_x:10.2f} {run.window_x:7.1f} "
                  f"{run.window_x / best.flight_x:6.2f} {run.wall_s:11.2f} "
                  f"{run.gcs_cpu_s:9.2f} {best.sim_cpu_s + best.ap_cpu_s:10.2f} "
                  f"{run.cpu_s:10.2f}")
            f = run.flight_cpu_s
            ms = [1e3 * pair_marginal[0] / d_sim, 1e3 * pair_marginal[1] / d_sim,
                  *(1e3 * f[r] / run.flight_s for r in ("simulator", "autopilot", "gcs"))]
            per_sim.append(f"{rate:5g} {layout:>6s} {ms[0]:9.2f} {ms[1]:8.2f} {ms[2]:9.2f} "
                           f"{ms[3]:8.2f} {ms[4]:8.2f} {run.held_frames:8d} {run.held_s:7.2f}")
    print("alone x: bench_lockstep's flight x (40-95 % of the run); demo x: summary.json's "
          "real_time_factor (t0 to the end of the flight); x 40-95: the demo over 40-95 % of "
          "its flight (as alone x); demo wall s: the whole command "
          "(start-up, setup, flight, outputs); gcs CPU s: the ground station's in its flight "
          "(summary.json's gcs_cpu_s); pair CPU s: the simulator's and the autopilot's alone, "
          "start to exit, 10 s more sim than the demo's flight; demo CPU s: the whole "
          "command's three processes, start to exit.")
    print()
    print("CPU ms per sim s (load-independent): the pair alone (long run minus a "
          f"{SHORT_S:g} s run), each process of the demo over its flight (sampled)")
    print(f"{'rate':>5s} {'layout':>6s} {'alone sim':>9s} {'alone ap':>8s} {'demo sim':>9s} "
          f"{'demo ap':>8s} "
          f"{'demo gcs':>8s} {'held':>8s} {'held s':>7s}")
    for line in per_sim:
        print(line)
    print("held: frames the simulator held back for the ground station in the demo (flow "
          "control), and the wall seconds it held them.")
    print(f"load at the end {os.getloadavg()[0]:.2f}")

if __name__ == "__main__":
    main()

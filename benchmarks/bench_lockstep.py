"""Lockstep real-time factor across the two real processes (simulator + autopilot over UDP).

Run: ``.venv/bin/python benchmarks/bench_lockstep.py [--rates 250 500] [--sim-s 200 100]
[--sensors realistic|ideal] [--estimator onboard|truth|ekf] [--ground-only] [--repeats 1]``.

For each rate it starts ``python -m simulator --imu-rate R --duration D`` and
``python -m autopilot --rate R`` on a free instance (``protocols.ports.find_free_instance``),
flies the paper flight through them, lets the simulator stop by itself, SIGINTs the autopilot,
and reads the simulator's one-line summary (sim s, frames, wall s, real-time factor) and both
processes' CPU time (``os.wait4``).

The paper flight: this script is the ground station only for the setup. It arms, uploads the
paper helix for the whole duration (stamped setpoints at 50 Hz, from 3 s of sim time after
arming), switches to offboard, and closes its sockets: from then on only the two processes run
(the autopilot keeps streaming its default telemetry to the standard ports, as PX4 does, with
nobody listening; for its first 3 s of wall time, ``HEARD_TIMEOUT_S``, it still counts the
ground station as listening and sends it one datagram per message). ``--ground-only`` skips
the setup: the vehicle stays disarmed on the ground, which is cheaper per frame (the controller
does not run).

Sensors: ideal by default, with the onboard estimator (``--estimator onboard``: its cost per
frame is in the figures). With ``--sensors realistic`` the estimator's tilt drifts, as
REPRODUCTION.md explains, and the vehicle crashes about 130 s into the flight: the 250 Hz long
run of 200 s would then measure a crashed vehicle for its last third. The simulator's summary
names a crash, and this script prints a line for each run that had one.

Each rate is run twice, with a short duration and the long one, and the difference of the two
gives the steady-state figures without the start-up (imports, numba cache loads, the first
frames): ``marginal x`` = extra sim s / extra wall s, and CPU us per frame of each process.
The raw factor of the long run (what the simulator prints) is shown too. The machine is
shared: compare figures from the same run window only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from gcs.client import GcsClient
from gcs.lab.trajectories import paper_helix
from protocols.ports import find_free_instance

SETPOINT_HZ = 50
START_AFTER_ARM_S = 3.0

ROOT = Path(__file__).resolve().parents[1]
_SUMMARY = re.compile(
    r"simulator: (?P<sim>[\d.]+) s sim, (?P<frames>\d+) frames, (?P<resends>\d+) resends, "
    r"(?P<stale>\d+) stale replies, (?P<wall>[\d.]+) s wall, [\d.]+x real time"
    r"(, step p50 (?P<step>[\d.]+) us)?"
)
_CRASH = re.compile(r"CRASHED at (?P<t>[\d.]+) s")


@dataclass
class Run:
    sim_s: float
    frames: int
    resends: int
    wall_s: float
    sim_cpu_s: float
    ap_cpu_s: float
    ap_frames: int
    ap_ticks: int  # control ticks the autopilot flew (the controller ran)
    sim_step_p50_us: float  # reply received -> next frame sent, in the simulator
    ap_turn_p50_us: float  # frame received -> reply sent, in the autopilot
    flight_x: float  # sim s per wall s from 40 % to 95 % of the run (the autopilot's clock)
    crash_s: float | None  # sim time of a crash the simulator reported

    @property
    def rtf(self) -> float:
        return self.sim_s / self.wall_s


def _wait(proc: subprocess.Popen[str], timeout_s: float) -> float:
    """Reap ``proc`` (at most ``timeout_s`` s, then SIGKILL); its user + system CPU s (NaN
    when ``poll`` reaped it already)."""
    if proc.returncode is not None:
        return math.nan
    deadline = time.monotonic() + timeout_s
    while True:
        pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return ru.ru_utime + ru.ru_stime
        if time.monotonic() > deadline:
            proc.kill()
            deadline = time.monotonic() + 5.0
        time.sleep(0.02)


def running(procs: dict[str, subprocess.Popen[str]]) -> Callable[[], None]:
    """A ``check`` for the client's waits: ``RuntimeError`` with the exit code and the last
    line on stderr of a process of ``procs`` that has ended (a crash while it boots is
    reported as itself, not as the heartbeats' silence)."""
    def check() -> None:
        for name, p in procs.items():
            if p.poll() is not None:
                lines = (p.stderr.read() if p.stderr else "").strip().splitlines()
                raise RuntimeError(f"the {name} exited with code {p.returncode}: "
                                   f"{lines[-1] if lines else '(nothing on stderr)'}")
    return check


def take_off(instance: int, sim_s: float, check: Callable[[], None] | None = None) -> None:
    """Arm, upload the paper helix up to ``sim_s`` of sim time, enter offboard; then hang up.
    ``check``: called while waiting for the autopilot (``running``)."""
    with GcsClient(instance, truth=False) as client:
        client.wait_heartbeat(20.0, check=check)
        client.enable_stamped_setpoints()
        st = client.state
        deadline = time.monotonic() + 30.0
        while True:  # the onboard estimator needs a few seconds of sim time before arming
            try:
                client.arm(True)
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                client.wait_until(lambda: False, 0.05)
        t0_ms = int((st.vehicle_time_s + START_AFTER_ARM_S) * 1000.0)
        grid_ms = 1000 // SETPOINT_HZ
        p0 = paper_helix(0.0)
        client.send_position_target(0, p0.p_ned, (0.0, 0.0, 0.0), p0.yaw, 0.0, hold=True)
        frames = []
        k = 0
        while t0_ms + k * grid_ms <= sim_s * 1000.0:
            sp = paper_helix(k / SETPOINT_HZ)
            frames.append(client.position_target_frame(t0_ms + k * grid_ms, sp.p_ned, sp.v_ned,
                                                       sp.yaw, sp.yaw_rate))
            k += 1
        for i in range(0, len(frames), 200):  # bursts the autopilot's socket buffer takes
            client.send_frames(frames[i:i + 200])
            client.poll(0.001)
        client.set_offboard()
        if not client.wait_until(lambda: st.armed and st.offboard, 5.0):
            texts = "; ".join(t[2] for t in st.statustexts[-8:])
            raise RuntimeError(f"not flying offboard after the setup (mode {st.mode_name}, "
                               f"armed {st.armed}; the autopilot said: {texts})")


def run_once(rate_hz: float, sim_s: float, sensors: str, estimator: str,
             fly: bool = True) -> Run:
    py = sys.executable
    inst = find_free_instance(start=500 + random.randrange(400))
    with tempfile.TemporaryDirectory() as tmp:
        stats_path = Path(tmp) / "ap.json"
        sim = subprocess.Popen(
            [py, "-m", "simulator", "--instance", str(inst), "--imu-rate", f"{rate_hz:g}",
             "--sensors", sensors, "--duration", f"{sim_s:g}",
             *(["--gps"] if estimator == "ekf" else [])],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        ap = subprocess.Popen(
            [py, "-m", "autopilot", "--instance", str(inst), "--rate", f"{rate_hz:g}",
             "--estimator", estimator, "--stats-out", str(stats_path)],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            if fly:
                take_off(inst, sim_s, running({"simulator": sim, "autopilot": ap}))
            sim_cpu = _wait(sim, timeout_s=60.0 + sim_s)
            out = sim.stdout.read() if sim.stdout else ""
            err = sim.stderr.read() if sim.stderr else ""
        finally:
            if ap.poll() is None:
                ap.send_signal(signal.SIGINT)
            ap_cpu = _wait(ap, timeout_s=10.0)
            if sim.poll() is None:
                sim.kill()
        m = _SUMMARY.search(out)
        crash = _CRASH.search(out)
        if sim.returncode != 0 or m is None:
            raise RuntimeError(f"simulator failed ({sim.returncode}): {out}{err}")
        try:
            ap_stats = json.loads(stats_path.read_text())
            ap_frames, ap_ticks = int(ap_stats["frames"]), int(ap_stats["control_ticks"])
            ap_turn = float(ap_stats["turnaround_us"]["p50"] or math.nan)
            flight_x = _flight_x(ap_stats["clock_trace"], sim_s)
        except (OSError, ValueError, KeyError, TypeError):
            ap_frames = ap_ticks = -1
            ap_turn = flight_x = math.nan
    return Run(float(m["sim"]), int(m["frames"]), int(m["resends"]), float(m["wall"]),
               sim_cpu, ap_cpu, ap_frames, ap_ticks,
               float(m["step"]) if m["step"] else math.nan, ap_turn, flight_x,
               float(crash["t"]) if crash else None)


def _flight_x(trace: list[list[float]], sim_s: float) -> float:
    """Sim seconds per wall second over the part of a run from 40 % to 95 % of its sim time, from
    the autopilot's clock trace ([wall s, sim s] every 10 ms of wall time): the flight alone, none
    of the setup (whose length in sim time varies from run to run)."""
    inside = [(w, t) for w, t in trace if 0.4 * sim_s <= t <= 0.95 * sim_s]
    if len(inside) < 2 or inside[-1][0] <= inside[0][0]:
        return math.nan
    (w0, t0), (w1, t1) = inside[0], inside[-1]
    return (t1 - t0) / (w1 - w0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=float, nargs="+", default=[250.0, 500.0])
    ap.add_argument("--sim-s", type=float, nargs="+", default=None,
                    help="sim seconds of the long run per rate (default 200 at 250 Hz, "
                         "i.e. ~4 s wall at 50x; scaled by 250/rate)")
    ap.add_argument("--short-s", type=float, default=None,
                    help="sim seconds of the short run (default a quarter of the long one, at "
                         "least 30)")
    ap.add_argument("--sensors", choices=("realistic", "ideal"), default="ideal",
                    help="the simulator's sensors (default ideal: with realistic ones the "
                         "onboard estimator's tilt drifts and the vehicle crashes after about "
                         "130 s, REPRODUCTION.md)")
    ap.add_argument("--estimator", choices=("onboard", "truth", "ekf"), default="onboard",
                    help="the autopilot's estimator (ekf: the simulator sends HIL_GPS)")
    ap.add_argument("--ground-only", action="store_true",
                    help="no flight: the vehicle stays disarmed on the ground")
    ap.add_argument("--repeats", type=int, default=1, help="pairs of runs per rate (best kept)")
    a = ap.parse_args()
    sim_s = a.sim_s or [200.0 * 250.0 / r for r in a.rates]
    if len(sim_s) != len(a.rates):
        ap.error("--sim-s needs one value per rate")
    what = "on the ground, disarmed" if a.ground_only else "flying the paper helix"
    print(f"lockstep, paper vehicle {what}, sensors {a.sensors}, estimator {a.estimator}, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    print(f"{'rate':>5s} {'sim s':>6s} {'frames':>7s} {'wall s':>7s} {'raw x':>6s} "
          f"{'marginal x':>10s} {'us/frame':>9s} {'sim CPU us':>10s} {'ap CPU us':>9s} "
          f"{'resends':>7s} {'flown':>6s} {'sim step':>8s} {'ap turn':>7s} {'flight x':>8s}")
    spread: list[str] = []
    crashes: list[str] = []
    for rate, long_s in zip(a.rates, sim_s, strict=True):
        # long enough for the setup (arming waits for the estimator, the upload) to end in it
        short_s = a.short_s or max(long_s / 4.0, 30.0)
        best: tuple[float, Run, Run] | None = None
        all_marginal = []
        all_flight = []
        for _ in range(a.repeats):
            short = run_once(rate, short_s, a.sensors, a.estimator, not a.ground_only)
            long = run_once(rate, long_s, a.sensors, a.estimator, not a.ground_only)
            marginal = (long.sim_s - short.sim_s) / max(1e-9, long.wall_s - short.wall_s)
            crashes += [f"{rate:g} Hz: the vehicle crashed at {r.crash_s:g} s of a {r.sim_s:g} s "
                        f"run: its figures include a crashed vehicle (another cost per frame)"
                        for r in (short, long) if r.crash_s is not None]
            all_marginal.append(marginal)
            all_flight.append(long.flight_x)
            if best is None or marginal > best[0]:
                best = (marginal, short, long)
        assert best is not None
        marginal, short, long = best
        if a.repeats > 1:
            spread.append(f"{rate:g} Hz: marginal x over {a.repeats} pairs: best "
                          f"{max(all_marginal):.1f}, median {statistics.median(all_marginal):.1f}"
                          f", worst {min(all_marginal):.1f}; flight x over {a.repeats} long "
                          f"runs: best {max(all_flight):.1f}, median "
                          f"{statistics.median(all_flight):.1f}, worst {min(all_flight):.1f}")
        df = max(1, long.frames - short.frames)
        wall_us = (long.wall_s - short.wall_s) / df * 1e6
        sim_cpu_us = (long.sim_cpu_s - short.sim_cpu_s) / df * 1e6
        ap_cpu_us = (long.ap_cpu_s - short.ap_cpu_s) / df * 1e6
        flown = (long.ap_ticks - short.ap_ticks) / df
        print(f"{rate:5g} {long.sim_s:6g} {long.frames:7d} {long.wall_s:7.2f} {long.rtf:6.1f} "
              f"{marginal:10.1f} {wall_us:9.1f} {sim_cpu_us:10.1f} {ap_cpu_us:9.1f} "
              f"{long.resends:7d} {flown:6.1%} {long.sim_step_p50_us:8.0f} "
              f"{long.ap_turn_p50_us:7.0f} {long.flight_x:8.1f}")
    print("raw x: the simulator's own summary (includes the setup and the first frames' "
          "warm-up); marginal x, us/frame, CPU us per frame and flown (the share of those frames "
          "on which the controller ran): long run minus short run. sim step, ap turn: p50 us of "
          "each process's share of a frame's round trip (long run); the rest of us/frame is the "
          "two UDP hops. flight x: sim s per wall s over 40-95 % of the long run, from the "
          "autopilot's clock (the flight alone, no setup). With --repeats, the row is the best "
          "pair.")
    for line in spread + crashes:
        print(line)


if __name__ == "__main__":
    main()

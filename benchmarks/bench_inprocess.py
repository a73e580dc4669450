"""Real-time factor of the in-process paper flight (``gcs reproduce``: 60 s at 500 Hz control,
1000 Hz physics), and microseconds per control tick.

Run: ``.venv/bin/python benchmarks/bench_inprocess.py [--repeats K] [--duration S]``. A script,
not a test. After a short warm-up flight (JIT caches), it flies, interleaved, K times each:

- ``nominal`` and ``wind`` (adaptive) along the paper's helix: the paper's flights;
- ``wind`` hovering instead: the same code on a different flight state.

Each run is ``gcs.lab.reproduce.run_inprocess``, the wall clock around its whole loop: setpoint,
plant, controller, mixer, observer and the 100 Hz log. The per-tick cost must not depend on the
flight state, so helix and hover should cost the same per tick (the last column). Figures are
the best of K (the machine is shared; the best is the least disturbed run), wall time and this
process's CPU time side by side.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from gcs.lab.reproduce import run_inprocess
from gcs.lab.scenarios import SCENARIOS, FlightSpec


def _spec(scenario: str, duration_s: float, trajectory: str = "paper-helix") -> FlightSpec:
    scale, moment, adaptive = SCENARIOS[scenario]
    return FlightSpec(scenario=scenario, duration_s=duration_s, model_scale=scale,
                      wind_moment_frd_nm=moment, adaptive=adaptive, trajectory=trajectory,
                      ground=False)  # as ``gcs reproduce`` flies it


def _fly(spec: FlightSpec) -> tuple[float, float]:
    """(wall us/tick, CPU us/tick) of one flight."""
    cpu0 = time.process_time()
    result = run_inprocess(spec)
    cpu = time.process_time() - cpu0
    ticks = round(spec.duration_s * spec.control_rate_hz)
    return result.summary["wall_time_s"] / ticks * 1e6, cpu / ticks * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0, help="flight time, s")
    args = ap.parse_args()

    cases = {
        "nominal helix": _spec("nominal", args.duration),
        "wind helix": _spec("wind", args.duration),
        "wind hover": _spec("wind", args.duration, "hover"),
    }
    for spec in cases.values():
        run_inprocess(replace(spec, duration_s=1.0))  # warm-up: load the compiled kernels
    best = {name: (float("inf"), float("inf")) for name in cases}
    for _ in range(args.repeats):
        for name, spec in cases.items():
            wall, cpu = _fly(spec)
            best[name] = (min(best[name][0], wall), min(best[name][1], cpu))

    rate = 500.0
    budget_us = 1e6 / rate / 100.0
    print(f"in-process flight, {args.duration:g} s at {rate:g} Hz control, 1000 Hz physics, "
          f"100 Hz log; best of {args.repeats}")
    print(f"{'flight':16s} {'wall us/tick':>12s} {'real time':>10s} {'cpu us/tick':>12s}")
    for name, (wall, cpu) in best.items():
        print(f"{name:16s} {wall:12.2f} {1e6 / rate / wall:9.0f}x {cpu:12.2f}")
    helix, hover = best["wind helix"][1], best["wind hover"][1]
    print(f"per-tick cost, hover / helix (cpu): {hover / helix:.3f} (flight-state independent "
          "if ~1)")
    print(f"target: >= 100x real time, i.e. <= {budget_us:.0f} us per tick")


if __name__ == "__main__":
    main()

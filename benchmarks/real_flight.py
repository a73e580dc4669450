"""Realistic flight through the two processes: the EKF with the x/y loop closed against the
paper's open-loop observer, over seeds, with and without a steady wind, and a GPS outage.

Each flight is ``python -m gcs demo`` (simulator + autopilot in lockstep, realistic sensors)
on the paper's helix. Cases (``--cases``, default all, in this order):

- ``closed``: EKF, x/y loop closed, the ``--vehicle`` preset (default the paper's, with its
  rotor drag: protocols/presets/paper.toml).
- ``wind``: the same with a steady 5 m/s wind from the south (``--wind-ned 5,0,0``), acting
  through the preset's rotor drag.
- ``gps-loss``: ``closed`` with the GPS lost for 10 s from 20 s after arming
  (``--gps-loss 20,10``: the simulator counts it from its first armed frame), flown
  ``--gps-loss-duration`` s (default 60).
- ``open``: the paper's onboard filter and open-loop observer (``--xy-loop open``), the
  ``--vehicle`` preset, the same sensors.
- ``open-wind``: the paper's open loop in the wind case's conditions (5 m/s).

``--jobs K`` flies K flights at once, each pair on its own SITL instance (``--instance-base``
+ its slot, + 100 while those ports are taken: instances 10, 30 or 40 apart share a port).
A flight writes only what the table reads: its tlog, summary.json and flight.npz (``gcs demo
--no-figures --no-rrd``). ``--receiver rtk`` flies an RTK-class receiver (the simulator's
``--gps-receiver rtk``) with the EKF set as a PX4 user sets it for RTK (``RECEIVER_PARAMS``,
written to the flight's autopilot parameter file, ``gcs demo --params``); the receiver and
those parameters are in each row.

Each flight's figures go to ``<out>/results.jsonl`` as soon as it ends (one JSON line: case,
seed, receiver, and the figures below), so a run cut short keeps what it flew; the flights are
started seed by seed (every case of seed 0, then of seed 1, ...). A run replaces the rows of
its receiver in ``results.jsonl`` and keeps the others' (the m9n and the rtk runs into one
``--out``). A flight that ends without a summary (it never flew: on a cold start the
autopilot compiles its kernels after its first heartbeat, and the ground station's first
commands can go unanswered) is flown once more, the first error kept in its row
(``retried_after``). ``--report`` prints the table of an existing ``results.jsonl`` without
flying, one block per receiver.

Per case, over the seeds: the truth's horizontal tracking error against the reference (rms:
mean and worst; max: worst), its altitude error rms (worst), crashes; the estimate against
truth: horizontal position rms, velocity rms (3D), attitude rms (the autopilot's ATTITUDE
against the truth's, all three angles, rad), the mean position NEES averaged over the seeds
against its 95 % chi-square interval (``chi2(0.025 / 0.975, 3 N) / N`` for N seeds: the time
mean of each flight taken as one draw), the open-loop observer's final drift, the GPS-loss
case's end (landed or not, the estimate's final error against truth), and the lockstep
real-time factor of the flight (the EKF flights against the onboard-filter flights of the same
run: the EKF's cost).

    python benchmarks/real_flight.py [--seeds 3] [--duration 60] [--receiver m9n|rtk]
        [--vehicle paper] [--cases closed wind gps-loss open open-wind] [--jobs 1]
        [--instance-base 200] [--gps-loss-duration 60] [--out out/real_flight]
        [--report]
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from autopilot.params import FILE_FORMAT, FILE_VERSION, ParamStore, default_specs  # noqa: E402
from protocols.ports import MAX_INSTANCE, instance_is_free  # noqa: E402
from protocols.vehicle import VehicleConfigError, load_vehicle  # noqa: E402

WIND = ["--wind-ned", "5,0,0"]

CASES: dict[str, tuple[str, list[str]]] = {
    # name: (vehicle, "" for --vehicle; arguments)
    "closed": ("", ["--estimator", "ekf", "--xy-loop", "closed"]),
    "wind": ("", ["--estimator", "ekf", "--xy-loop", "closed", *WIND]),
    "gps-loss": ("", ["--estimator", "ekf", "--xy-loop", "closed", "--gps-loss", "20,10"]),
    "open": ("", ["--estimator", "onboard", "--xy-loop", "open"]),
    "open-wind": ("", ["--estimator", "onboard", "--xy-loop", "open", *WIND]),
}
LABELS = {
    "closed": "EKF, closed",
    "wind": "EKF, closed, wind 5 m/s N",
    "gps-loss": "EKF, closed, GPS lost 10 s at 20 s",
    "open": "onboard filter, open (the paper)",
    "open-wind": "onboard filter, open, wind 5 m/s N",
}

RECEIVER_PARAMS: dict[str, dict[str, float]] = {
    # The autopilot's parameters a PX4 user changes for the receiver class. m9n: the defaults.
    # rtk: EKF_GPS_P_NOISE (PX4's EKF2_GPS_P_NOISE, a floor under the receiver's reported eph,
    # 0.5 m by default) down to 0.015 m, the RTK receiver's own 1-sigma per axis (1.4 cm:
    # simulator.sensors.GPS_RECEIVERS["rtk"]), so that the EKF fuses what the receiver reports
    # (PX4 user guide, RTK GPS: lower EKF2_GPS_P_NOISE for RTK). A name the autopilot does not
    # declare, or a value outside its range, is an error before anything flies.
    "m9n": {},
    "rtk": {"EKF_GPS_P_NOISE": 0.015},
}


CASE_PARAMS: dict[str, dict[str, float]] = {
    # The autopilot's parameters a case sets beside the receiver's: the wind case flies the
    # x/y integral (PX4's MPC_XY_VEL_I_ACC), off by default, that removes the steady offset the
    # wind's rotor drag leaves.
    "wind": {"EFL_XY_KI": 1.0},
}


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _attitude_rms(npz: Path) -> float | None:
    """rms over the flight of the autopilot's attitude estimate against truth (the three
    angles, rad), rows where both are finite."""
    with np.load(npz) as z:
        e = _wrap(z["ypr_est"] - z["ypr_true"])
    ok = np.all(np.isfinite(e), axis=1)
    return float(np.sqrt(np.mean(e[ok] ** 2) * 3.0)) if np.any(ok) else None


def receiver_params(receiver: str, vehicle: str) -> dict[str, float]:
    """``RECEIVER_PARAMS[receiver]``, checked against the autopilot's declared parameters
    (name, range, type) now: a ``ValueError`` naming the first one that is wrong."""
    want = RECEIVER_PARAMS[receiver]
    store = ParamStore(default_specs(load_vehicle(vehicle)))
    rep = store.apply(want.items(), source=f"RECEIVER_PARAMS[{receiver!r}]")
    if rep.unknown or rep.rejected:
        raise ValueError("; ".join([*(f"unknown parameter {n}" for n in rep.unknown),
                                    *rep.rejected]))
    return dict(want)


def write_params(path: Path, params: dict[str, float]) -> None:
    """An autopilot parameter file (``python -m autopilot --params``) holding ``params``."""
    path.write_text(json.dumps({"format": FILE_FORMAT, "version": FILE_VERSION,
                                "params": params}, indent=1) + "\n")


class Instances:
    """SITL instance numbers for the flights in flight: slot ``k`` of ``jobs`` flies on
    ``base + k``, or ``+ 100`` steps from there while that instance's ports are bound."""

    def __init__(self, base: int, jobs: int) -> None:
        self.base = base
        self.slots: queue.Queue[int] = queue.Queue()
        for k in range(jobs):
            self.slots.put(k)

    def take(self) -> tuple[int, int]:
        """(slot, a free instance of it)."""
        slot = self.slots.get()
        for n in range(self.base + slot, MAX_INSTANCE + 1, 100):
            if instance_is_free(n):
                return slot, n
        return slot, self.base + slot  # (all taken: demo reports the bind error)

    def give_back(self, slot: int) -> None:
        self.slots.put(slot)


def fly(case: str, seed: int, args: argparse.Namespace, out: Path,
        instances: Instances) -> dict[str, Any]:
    vehicle, extra = CASES[case]
    duration = args.gps_loss_duration if case == "gps-loss" else args.duration
    out.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "gcs", "demo", "--sensors", "realistic", "--vehicle",
           vehicle or args.vehicle, "--duration", str(duration), "--seed", str(seed),
           "--ground", "--no-figures", "--no-rrd", "--no-progress", "--out", str(out), *extra]
    params: dict[str, float] = {}
    if "ekf" in extra:
        cmd += ["--gps-receiver", args.receiver]
        params = {**RECEIVER_PARAMS[args.receiver], **CASE_PARAMS.get(case, {})}
        if params:
            write_params(out / "autopilot-params.json", params)
            cmd += ["--params", str(out / "autopilot-params.json")]
    (out / "summary.json").unlink(missing_ok=True)
    slot, instance = instances.take()
    cmd += ["--instance", str(instance)]
    try:
        t0 = time.monotonic()
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall_s = time.monotonic() - t0
    finally:
        instances.give_back(slot)
    row: dict[str, Any] = {"case": case, "seed": seed, "receiver": args.receiver,
                           "params": params, "instance": instance, "wall_s": wall_s,
                           "cmd": " ".join(cmd[1:])}
    summary_path = out / "summary.json"
    if r.returncode not in (0, 1) or not summary_path.exists():
        row["failed"] = (r.stderr.strip().splitlines()[-1:] or ["no summary"])[0]
        return row
    s = json.loads(summary_path.read_text())
    c = s["comparison"]
    est = c.get("estimate_vs_truth", {})
    vel = est.get("velocity", {})
    npz = out / "flight.npz"
    row.update({
        "rc": r.returncode,
        "crashed": bool(s.get("crashed", False)),
        "landed": bool(s.get("landed", False)),
        "h_rms": c["tracking"]["horizontal"]["rms"],
        "h_max": c["tracking"]["horizontal"]["max_abs"],
        "h_final": c["tracking"]["horizontal"]["final"],
        "z_rms": c["tracking"]["z"]["rms"],
        "est_h_rms": est.get("horizontal", {}).get("rms"),
        "est_h_max": est.get("horizontal", {}).get("max_abs"),
        "est_h_final": est.get("horizontal", {}).get("final"),
        "est_v_rms": (math.sqrt(sum(vel[a]["rms"] ** 2 for a in "xyz"))
                      if all(a in vel for a in "xyz") else None),
        "est_att_rms": _attitude_rms(npz) if npz.exists() else None,
        "nees": est.get("nees_position_mean"),
        "within_3sigma": est.get("within_3sigma"),
        "obs_final": c["observer_vs_truth"]["horizontal"]["final"],
        "speed": s.get("real_time_factor"),
        "t0_s": s.get("t0_s"),
        "problems": s.get("problems", []),
    })
    return row


def _col(rows: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([float(r[key]) for r in rows if r.get(key) is not None])


def report(rows: list[dict[str, Any]]) -> None:
    """The tables of ``rows`` (``fly``'s), one block per GPS receiver (rows before the
    receiver was recorded: m9n, the only one then)."""
    receivers = sorted({r.get("receiver", "m9n") for r in rows})
    for k, receiver in enumerate(receivers):
        rs = [r for r in rows if r.get("receiver", "m9n") == receiver]
        params: dict[str, float] = next((r["params"] for r in rs if r.get("params")), {})
        print(("\n" if k else "") + f"GPS receiver {receiver}"
              + (f" (autopilot {', '.join(f'{n}={v:g}' for n, v in params.items())})"
                 if params else "") + f": {len(rs)} flights")
        report_receiver(rs)


def report_receiver(rows: list[dict[str, Any]]) -> None:
    """The table of ``rows`` (``fly``'s, one receiver), one line per case, then the EKF
    figures."""
    from scipy.stats import chi2  # (seconds to import: only for the table)

    def f(a: np.ndarray, fn: Any, fmt: str = ".3f") -> str:
        return format(fn(a), fmt) if len(a) else "-"

    print("case | seeds | h rms mean / worst | h max worst | z rms worst | crashed | "
          "observer final mean | speed x (mean)")
    for case in CASES:
        rs = [r for r in rows if r["case"] == case]
        if not rs:
            continue
        ok = [r for r in rs if "failed" not in r]
        fail = f" ({len(rs) - len(ok)} failed: {rs[0].get('failed', '')})" if len(ok) < len(rs) \
            else ""
        if not ok:
            print(f"{LABELS[case]} | {len(rs)}{fail}")
            continue
        h, hm, z, o, sp = (_col(ok, k) for k in ("h_rms", "h_max", "z_rms", "obs_final",
                                                  "speed"))
        print(f"{LABELS[case]} | {len(ok)}{fail} | {f(h, np.mean)} / {f(h, np.max)} | "
              f"{f(hm, np.max)} | {f(z, np.max)} | {sum(bool(r['crashed']) for r in ok)} | "
              f"{f(o, np.mean, '.1f')} | {f(sp, np.mean, '.2f')}")
    print()
    print("case | EKF h rms mean (worst) | v rms mean | attitude rms mean (rad) | "
          "NEES mean over seeds [95 % interval] | within 3 sigma x, y, z | end")
    for case in CASES:
        ok = [r for r in rows if r["case"] == case and "failed" not in r]
        if not ok or CASES[case][1][1] != "ekf":
            continue
        e, v, a, n = (_col(ok, k) for k in ("est_h_rms", "est_v_rms", "est_att_rms", "nees"))
        m = len(n)
        iv = (f"[{chi2.ppf(0.025, 3 * m) / m:.2f}, {chi2.ppf(0.975, 3 * m) / m:.2f}]" if m
              else "")
        w3 = [r["within_3sigma"] for r in ok if r.get("within_3sigma")]
        w = ", ".join(f"{np.mean([x[k] for x in w3]):.3f}" for k in "xyz") if w3 else "-"
        end = ""
        if case == "gps-loss":
            ef = _col(ok, "est_h_final")
            hf = _col(ok, "h_final")
            end = (f"landed {sum(bool(r['landed']) for r in ok)} of {len(ok)}; EKF final "
                   f"{f(ef, np.mean)} m (worst {f(ef, np.max)}), EKF max "
                   f"{f(_col(ok, 'est_h_max'), np.max)} m; truth - reference final "
                   f"{f(hf, np.mean, '.1f')} m")
        print(f"{LABELS[case]} | {f(e, np.mean)} ({f(e, np.max)}) | {f(v, np.mean)} | "
              f"{f(a, np.mean, '.4f')} | {f(n, np.mean, '.2f')} {iv} | {w} | {end}")
    ekf_sp = _col([r for r in rows if "failed" not in r and CASES[r["case"]][1][1] == "ekf"],
                  "speed")
    onb_sp = _col([r for r in rows if "failed" not in r and CASES[r["case"]][1][1] != "ekf"],
                  "speed")
    if len(ekf_sp) and len(onb_sp):
        print(f"\nlockstep real-time factor of the flights: EKF {np.mean(ekf_sp):.2f} "
              f"(n={len(ekf_sp)}), onboard filter {np.mean(onb_sp):.2f} (n={len(onb_sp)}), "
              f"ratio {np.mean(ekf_sp) / np.mean(onb_sp):.2f}")


def _print_row(row: dict[str, Any]) -> None:
    print(f"  {row['case']} seed {row['seed']} ({row['receiver']}, instance {row['instance']}, "
          f"{row['wall_s']:.0f} s wall): " + (row.get("failed") or
          f"h rms {row['h_rms']:.3f} m, EKF {row['est_h_rms']}, NEES {row['nees']}, "
          f"crashed {row['crashed']}, x{row['speed']}"), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--gps-loss-duration", type=float, default=60.0)
    ap.add_argument("--receiver", default="m9n", choices=sorted(RECEIVER_PARAMS))
    ap.add_argument("--vehicle", default="paper")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--jobs", type=int, default=1, help="flights at once (default 1)")
    ap.add_argument("--instance-base", type=int, default=200,
                    help="SITL instance of the first job slot (default 200)")
    ap.add_argument("--out", default="out/real_flight")
    ap.add_argument("--report", action="store_true",
                    help="print the table of <out>/results.jsonl, fly nothing")
    args = ap.parse_args()
    out = Path(args.out)
    results = out / "results.jsonl"
    if args.report:
        if not results.exists():
            print(f"real_flight: no {results}", file=sys.stderr)
            raise SystemExit(2)
        try:
            done = [json.loads(line) for line in results.read_text().splitlines() if line]
        except ValueError as exc:
            print(f"real_flight: {results}: not JSON lines: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
        report(done)
        return
    if (args.seeds < 1 or not (args.duration > 0.0 and args.gps_loss_duration > 30.0)
            or not 1 <= args.jobs <= 10
            or not 0 <= args.instance_base <= MAX_INSTANCE - args.jobs):
        print("real_flight: --seeds must be >= 1, --duration > 0, --gps-loss-duration > 30, "
              f"--jobs 1-10, --instance-base 0-{MAX_INSTANCE - 10}", file=sys.stderr)
        raise SystemExit(2)
    try:
        receiver_params(args.receiver, args.vehicle)
    except (ValueError, VehicleConfigError) as exc:
        print(f"real_flight: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    out.mkdir(parents=True, exist_ok=True)
    if results.exists():  # (the other receivers' rows kept)
        kept = [line for line in results.read_text().splitlines()
                if line and json.loads(line).get("receiver", "m9n") != args.receiver]
        results.write_text("".join(line + "\n" for line in kept))
    print(f"{args.seeds} seeds x {args.duration:g} s, vehicle {args.vehicle}, GPS "
          f"{args.receiver}, {args.jobs} at once; errors in m (truth against the reference; the "
          "estimate against truth)", flush=True)
    instances = Instances(args.instance_base, args.jobs)
    lock = threading.Lock()
    rows: list[dict[str, Any]] = []

    def one(case: str, seed: int) -> None:
        where = out / f"{case}-{args.receiver}-seed{seed}"
        row = fly(case, seed, args, where, instances)
        if "failed" in row:  # (no summary: it did not fly; a cold start's compile is one cause)
            first = row["failed"]
            row = fly(case, seed, args, where, instances)
            row["retried_after"] = first
        with lock:
            rows.append(row)
            with results.open("a") as fh:
                fh.write(json.dumps(row) + "\n")
            _print_row(row)

    wall0 = time.monotonic()
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(one, case, seed) for seed in range(args.seeds)
                   for case in args.cases]
        for fut in futures:
            fut.result()
    print(f"\n{len(rows)} flights in {time.monotonic() - wall0:.0f} s of wall time "
          f"({args.jobs} at once)\n")
    report(rows)


if __name__ == "__main__":
    main()

"""Microseconds per encode and per parse of the lockstep HIL messages.

Run: ``.venv/bin/python benchmarks/bench_wire.py [--n 20000]``. Compares our fast path
(``protocols.mavlink.MavCodec``) with pymavlink's generic pack / ``parse_buffer`` on the same
dialect, and says whether fastcrc (used by both when importable) is installed.
"""

from __future__ import annotations

import argparse
import importlib.util
import timeit
from collections.abc import Callable

import numpy as np

from protocols.dialect import eulerfl as dialect
from protocols.mavlink import MavCodec


def _us(fn: Callable[[], object], n: int) -> float:
    return min(timeit.repeat(fn, number=n, repeat=7)) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=5000, help="calls per timing (best of 7)")
    n = ap.parse_args().n

    sim = MavCodec(1, 200)
    ap_codec = MavCodec(1, 1)
    ref = dialect.MAVLink(None, srcSystem=1, srcComponent=200)
    ref.robust_parsing = True
    rng = np.random.default_rng(0)
    accel = rng.normal(size=3)
    gyro = rng.normal(size=3)
    mag = rng.normal(size=3) * 0.3
    q = np.array([0.9, 0.1, -0.2, 0.3])
    q /= np.linalg.norm(q)
    p_ned = np.array([12.3, -4.5, -10.0])
    v_ned = np.array([1.2, -0.4, 0.3])
    controls = np.concatenate([rng.uniform(0, 1, 4), np.zeros(12)])

    cases = {
        "HIL_SENSOR": (
            lambda: sim.hil_sensor(1_000_000, accel, gyro, mag, 95_000.0, 488.0, 20.0, 0x1FFF),
            lambda: ref.hil_sensor_encode(
                1_000_000, *accel, *gyro, *mag, 950.0, 0.0, 488.0, 20.0, 0x1FFF
            ),
        ),
        "HIL_STATE_QUATERNION": (
            lambda: sim.hil_state_quaternion(1_000_000, q, gyro, p_ned, v_ned, accel),
            lambda: ref.hil_state_quaternion_encode(
                1_000_000,
                list(q),
                *gyro,
                473_977_420,
                85_455_940,
                498_000,
                120,
                -40,
                30,
                0,
                0,
                10,
                20,
                -1000,
            ),
        ),
        "HIL_ACTUATOR_CONTROLS": (
            lambda: ap_codec.hil_actuator_controls(1_000_000, controls, 128, 1),
            lambda: ref.hil_actuator_controls_encode(1_000_000, list(controls), 128, 1),
        ),
    }
    have_fastcrc = importlib.util.find_spec("fastcrc") is not None
    print(f"fastcrc installed: {have_fastcrc} (pymavlink and protocols.mavlink use it if so)")
    print(
        f"{'message':24s} {'bytes':>5s} {'encode':>8s} {'parse':>8s} {'parse_si':>10s}"
        f" | {'pymavlink pack':>14s} {'parse_buffer':>12s}"
    )
    for name, (enc, ref_msg) in cases.items():
        frame = enc()
        rx = MavCodec(255, 190)
        assert rx.parse(frame)[0].get_type() == name
        t_enc = _us(enc, n)
        t_parse = _us(lambda f=frame, r=rx: r.parse(f), n)
        t_si = _us(lambda f=frame, r=rx: r.parse_si(f), n)
        msg = ref_msg()
        t_ref_enc = _us(lambda mm=msg: mm.pack(ref), n)
        t_ref_parse = _us(lambda f=frame: ref.parse_buffer(f), n // 4)
        print(
            f"{name:24s} {len(frame):5d} {t_enc:8.2f} {t_parse:8.2f} {t_si:10.2f}"
            f" | {t_ref_enc:14.2f} {t_ref_parse:12.2f}"
        )
    print("us per call (best of 7); parse -> pymavlink objects, parse_si -> SI dataclasses.")


if __name__ == "__main__":
    main()

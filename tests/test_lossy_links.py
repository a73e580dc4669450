"""Lossy, duplicating and reordering links (issue 10, "Faults"): a relay (``tests/relay.py``)
between the ground station and the autopilot and between the autopilot and the simulator.

Rules checked (RELIABILITY.md, "Faults and lossy links"): the lockstep never deadlocks (the
flight reaches its end: ``gcs fly`` stops on a clock that stalls), the two clocks never
diverge (every frame the simulator advanced was answered by the autopilot's one consumption
of it, a repeated frame with the cached reply), the parameter list, a parameter set and the
flight's commands complete through the ground station's retries, and a ground station that
lost rows says so and exits 1. Verdicts are on counts (frames, rows, resends, the relay's
draws), never on how fast anything ran.
"""

from __future__ import annotations

import json
import select
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from relay import DOWN, UP, Relay, RelayedPair, sim_summary


def test_relay_counts_what_it_did_and_is_reproducible() -> None:
    """The relay's fault model on 2000 datagrams at 10 %: every datagram is dropped,
    duplicated, held or forwarded, what arrives matches its counts, and the same seed draws
    the same faults."""
    def run(seed: int) -> tuple[list[int], list[bytes]]:
        sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind(("127.0.0.1", 0))
        sink.settimeout(0.5)
        got: list[bytes] = []
        with Relay(sink.getsockname(), 0.1, np.random.default_rng(seed)) as r:
            src = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            for i in range(2000):
                src.sendto(i.to_bytes(4, "big"), ("127.0.0.1", r.port))
                if i % 20 == 19:  # within the socket buffers: each batch taken, then read
                    deadline = time.monotonic() + 10.0
                    while r.counts[UP].received <= i and time.monotonic() < deadline:
                        while select.select([sink], [], [], 0.001)[0]:
                            got.append(sink.recv(64))
            while True:
                try:
                    got.append(sink.recv(64))
                except TimeoutError:
                    break
            src.close()
        sink.close()
        c = r.counts[UP]
        assert c.received == 2000
        assert c.forwarded == len(got) == 2000 - c.dropped + c.duplicated
        assert 100 < c.dropped < 300 and 100 < c.duplicated < 300 and 50 < c.reordered < 300
        order = [int.from_bytes(b, "big") for b in got]
        assert order != sorted(order)  # (reordered)
        return [c.dropped, c.duplicated, c.reordered], got

    counts1, got1 = run(7)
    counts2, _ = run(7)
    counts3, _ = run(8)
    assert counts1 == counts2 != counts3


@pytest.fixture
def rig(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[RelayedPair]:
    rate = request.param
    # (a lost frame or reply costs one resend timeout of wall time: 10 ms, not 50)
    p = RelayedPair(tmp_path, ground_rate=rate, sim_rate=rate, seed=int(rate * 1000),
                    sim_args=["--resend-timeout", "0.01"])
    try:
        yield p
    finally:
        p.close()


# (rate, flight s): the 20 % case flies a shorter flight
CASES = [(0.01, 2.0), (0.05, 2.0), (0.20, 1.0)]


@pytest.mark.system
@pytest.mark.parametrize("rig,duration_s", CASES, indirect=["rig"],
                         ids=[f"{int(r * 100)}pct" for r, _ in CASES])
def test_lossy_links_parameters_commands_and_flight(rig: RelayedPair, duration_s: float,
                                                    tmp_path: Path) -> None:
    # the parameter list and a set, through the ground relay (the first call waits for the
    # autopilot's first HEARTBEAT: a cold cache compiles the kernels first)
    r = rig.gcs("param", "list", "--timeout", "300")
    assert r.returncode == 0, r.stderr
    names = [line.split()[0] for line in r.stdout.splitlines()]
    assert "COM_SENS_TO" in names and "EFL_KV" in names and len(names) == len(set(names))
    r = rig.gcs("param", "set", "EFL_KV", "7.5", "--timeout", "60")
    assert r.returncode == 0, r.stderr
    r = rig.gcs("param", "get", "EFL_KV", "--timeout", "60")
    assert r.returncode == 0 and "EFL_KV = 7.5" in r.stdout, r.stdout + r.stderr
    r2 = rig.gcs("param", "list", "--timeout", "60")
    assert r2.returncode == 0 and [ln.split()[0] for ln in r2.stdout.splitlines()] == names

    # a flight: arm, offboard, the trajectory, land (each command through its retries)
    out = tmp_path / "fly"
    r = rig.gcs("fly", "--duration", str(duration_s), "--trajectory", "hover", "--log-rate",
                "50", "--setpoint-lead", "1", "--timeout", "60", "--land-timeout", "120",
                "--no-figures", "--out", str(out))
    assert (out / "summary.json").exists(), r.stderr
    summary = json.loads((out / "summary.json").read_text())
    problems = summary["problems"]
    assert not summary["crashed"] and not summary["offboard_lost"], problems
    assert summary["landed"], r.stderr
    lost = summary["rows_expected"] - summary["rows"]
    assert lost >= 0
    # only telemetry may be missing, and then fly says so and exits 1 (the first setpoints
    # travel with the fence's command, resent until answered before t0: no late start)
    assert all("rows lost" in p or "record ends" in p for p in problems), problems
    assert summary["late_start_s"] == 0.0, problems
    assert (lost > 0) == any("rows lost" in p for p in problems)
    assert r.returncode == (1 if problems else 0), r.stderr
    for p in problems:
        assert f"error: {p}" in r.stderr

    sim_out, st = rig.stop()
    sim = sim_summary(sim_out)
    # the clocks: every frame the simulator advanced past was consumed once by the autopilot
    # (it may have stopped with the last frame sent and not yet answered)
    assert st["restarts"] == 0
    assert sim["frames"] - 1 <= st["frames"] <= sim["frames"], (sim, st["frames"])
    # the faults were there, and the lockstep went through them by resending
    sr, gr = rig.sim_relay.counts, rig.ground_relay.counts
    assert sr[UP].dropped + sr[DOWN].dropped > 0 and gr[UP].dropped + gr[DOWN].dropped > 0
    assert sim["resends"] >= 1 and st["duplicates"] >= sr[DOWN].duplicated
    print(f"sim relay: {rig.sim_relay.summary()}\nground relay: {rig.ground_relay.summary()}\n"
          f"{sim_out.strip()}\nautopilot frames {st['frames']}, duplicates {st['duplicates']}, "
          f"stale {st['stale_frames']}; rows {summary['rows']} of {summary['rows_expected']}")

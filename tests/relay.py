"""A lossy UDP relay for tests: a thread between a port it listens on and a target address,
that drops, duplicates and reorders datagrams at a given rate, each way, with a seeded RNG,
and counts what it did.

Rules (per direction, for each datagram in the order it arrives, one draw of the injected
``numpy.random.Generator`` each):

- with probability ``rate``: dropped;
- else with probability ``rate``: duplicated (sent twice at once);
- else with probability ``rate``: held back and sent after the next datagram of that
  direction (reordered), or after ``hold_s`` of wall time when none follows (so a held
  datagram is late, never lost);
- else forwarded.

The client side is whoever sent the latest datagram to the listening port; the target's
datagrams go back to it. ``tap(direction, data)``, when given, sees every datagram as it
arrived (before the faults), in the relay's thread. Each pass takes every datagram queued on
both sockets, so that the relay's own speed adds no losses to its draws (a relay that took
one datagram per wake-up fell behind the telemetry of a lockstep pair on a busy core, and the
kernel dropped what overflowed its socket: losses beyond the rate, ACKs among them).

``RelayedPair`` starts a real simulator and autopilot with a relay on the sim link and one
on the ground link, both served by one thread (``RelayGroup``) that takes everything queued on
the ground relay before it passes the next lockstep frame: the pair's clock cannot outrun the
ground link's relay however little CPU the relay gets (the medium is the test's, and it must
not starve the link in wall time while the vehicle's clock, which judges setpoint freshness,
runs on). It runs ``python -m gcs`` commands through the ground relay.
"""

from __future__ import annotations

import json
import random
import re
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from procs import ROOT, start, stop

from autopilot.params import FILE_FORMAT, FILE_VERSION
from protocols import ports

UP, DOWN = 0, 1  # client -> target, target -> client
HOLD_S = 0.05  # a held datagram goes out after this much wall time at the latest
_RCVBUF = 4 * 1024 * 1024  # (bursts of setpoints and telemetry)
_PASS_MAX = 4096  # datagrams taken from one socket in one pass, at most


@dataclass
class Counts:
    """What the relay did in one direction."""

    received: int = 0
    forwarded: int = 0  # datagrams sent (a duplicate counts twice)
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0


class Relay(threading.Thread):
    """Listens on ``host:listen_port`` (0: any free port, see ``port``) and relays to
    ``target`` with faults at ``rate`` (0 <= rate < 1/3) drawn from ``rng``."""

    def __init__(self, target: tuple[str, int], rate: float, rng: np.random.Generator,
                 listen_port: int = 0, host: str = "127.0.0.1", hold_s: float = HOLD_S,
                 tap: Callable[[int, bytes], None] | None = None) -> None:
        super().__init__(daemon=True)
        if not 0.0 <= rate < 1.0 / 3.0:
            raise ValueError(f"rate {rate} outside [0, 1/3)")
        self.target, self.rate, self.rng, self.hold_s, self.tap = target, rate, rng, hold_s, tap
        self.outer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.outer.bind((host, listen_port))
        self.inner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.inner.bind((host, 0))
        for sock in (self.outer, self.inner):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF)
            sock.setblocking(False)
        self.port = self.outer.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.counts = (Counts(), Counts())
        self._held: list[tuple[bytes, float] | None] = [None, None]
        self._done = threading.Event()

    # -- the fault model (pure but for the sends) ------------------------------------------------

    def _send(self, direction: int, data: bytes) -> None:
        try:
            if direction == UP:
                self.inner.sendto(data, self.target)
            elif self.client is not None:
                self.outer.sendto(data, self.client)
            else:
                return
        except OSError:  # nobody listening yet: as a lossy link
            return
        self.counts[direction].forwarded += 1

    def _release(self, direction: int) -> None:
        held = self._held[direction]
        if held is not None:
            self._held[direction] = None
            self._send(direction, held[0])

    def relay(self, direction: int, data: bytes) -> None:
        """One datagram arrived in ``direction``: the fault it draws, then what was held."""
        c = self.counts[direction]
        c.received += 1
        if self.tap is not None:
            self.tap(direction, data)
        u = float(self.rng.random())
        p = self.rate
        if u < p:
            c.dropped += 1
        elif u < 2 * p:
            c.duplicated += 1
            self._send(direction, data)
            self._send(direction, data)
        elif u < 3 * p and self._held[direction] is None:
            c.reordered += 1
            self._held[direction] = (data, time.monotonic())
            return  # (the one held before it, if any, goes after the next)
        else:
            self._send(direction, data)
        self._release(direction)

    # -- the thread ------------------------------------------------------------------------------

    @property
    def sockets(self) -> list[socket.socket]:
        return [self.outer, self.inner]

    def pump(self) -> int:
        """One pass: every datagram queued on both sockets through ``relay``, then the held
        ones that waited ``hold_s``. Returns the datagrams taken."""
        taken = 0
        for sock, direction in ((self.outer, UP), (self.inner, DOWN)):
            for _ in range(_PASS_MAX):
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # ICMP of an earlier send
                    continue
                if direction == UP:
                    self.client = addr
                self.relay(direction, data)
                taken += 1
        now = time.monotonic()
        for d in (UP, DOWN):
            held = self._held[d]
            if held is not None and now - held[1] >= self.hold_s:
                self._release(d)
        return taken

    def run(self) -> None:
        while not self._done.is_set():
            select.select(self.sockets, [], [], 0.01)
            self.pump()

    def close(self) -> None:
        self._done.set()
        if self.is_alive():
            self.join(5.0)
        self.outer.close()
        self.inner.close()

    def __enter__(self) -> Relay:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def summary(self) -> str:
        up, down = self.counts
        return (f"up {up.received} in, {up.dropped} dropped, {up.duplicated} duplicated, "
                f"{up.reordered} reordered; down {down.received} in, {down.dropped} dropped, "
                f"{down.duplicated} duplicated, {down.reordered} reordered")


class RelayGroup(threading.Thread):
    """One thread serving ``relays`` in priority order: each pass takes everything queued on
    the first (up to 8 of its passes), then the others' datagrams (module doc: the ground
    relay before the sim relay's lockstep frames)."""

    def __init__(self, relays: Sequence[Relay]) -> None:
        super().__init__(daemon=True)
        self.relays = list(relays)
        self._done = threading.Event()

    def run(self) -> None:
        socks = [s for r in self.relays for s in r.sockets]
        first, rest = self.relays[0], self.relays[1:]
        while not self._done.is_set():
            select.select(socks, [], [], 0.01)
            for _ in range(8):  # until it is empty (bounded: the others are served too)
                if not first.pump():
                    break
            for r in rest:
                r.pump()

    def close(self) -> None:
        self._done.set()
        if self.is_alive():
            self.join(5.0)
        for r in self.relays:
            r.outer.close()
            r.inner.close()


class RelayedPair:
    """A real simulator and autopilot with a relay on each of their links: the autopilot
    (instance ``a``) sends its frames' replies to ``sim_relay`` on the simulator port of its own
    instance, which relays to the simulator (instance ``s``); ground stations reach the
    autopilot's API link through ``ground_relay`` (``gcs_args``: ``--instance s --connect
    <relay>``, so their own and the truth ports are the simulator's instance, and the
    autopilot's default peers, on instance ``a``, have no listener). The truth link is direct.
    The autopilot's ``--params`` file sets ``COM_SENS_TO`` (``sens_to_s``) so that a relay
    starved of CPU on a loaded machine does not look like a dead simulator."""

    def __init__(self, tmp: Path, ground_rate: float, sim_rate: float, seed: int,
                 sens_to_s: float = 5.0, sim_args: Sequence[str] = (),
                 ap_args: Sequence[str] = ()) -> None:
        self.tmp = tmp
        self.s = ports.find_free_instance(random.randint(100, 400))
        self.a = ports.find_free_instance(self.s + 1)
        self.sim_relay = Relay(("127.0.0.1", ports.simulator_port(self.s)), sim_rate,
                               np.random.default_rng(seed),
                               listen_port=ports.simulator_port(self.a))
        self.ground_relay = Relay(("127.0.0.1", ports.api_local_port(self.a)), ground_rate,
                                  np.random.default_rng(seed + 1))
        self.params = tmp / "params.json"
        self.params.write_text(json.dumps({"format": FILE_FORMAT, "version": FILE_VERSION,
                                           "params": {"COM_SENS_TO": sens_to_s}}))
        self.stats = tmp / "ap-stats.json"
        self.sim_args, self.ap_args = list(sim_args), list(ap_args)
        self.relays = RelayGroup([self.ground_relay, self.sim_relay])
        self.relays.start()
        self.sim = self.start_simulator()
        self.ap = self.start_autopilot()

    def start_simulator(self) -> subprocess.Popen[bytes]:
        return start(["-m", "simulator", "--instance", str(self.s), "--sensors", "ideal",
                      *self.sim_args])

    def start_autopilot(self) -> subprocess.Popen[bytes]:
        return start(["-m", "autopilot", "--instance", str(self.a), "--estimator", "truth",
                      "--params", str(self.params), "--stats-out", str(self.stats),
                      *self.ap_args])

    def gcs_args(self) -> list[str]:
        return ["--instance", str(self.s), "--connect", f"127.0.0.1:{self.ground_relay.port}"]

    def gcs(self, *args: str, timeout_s: float = 600.0) -> subprocess.CompletedProcess[str]:
        """``python -m gcs <args> --instance s --connect <ground relay>``, run to its end."""
        return subprocess.run([sys.executable, "-m", "gcs", *args, *self.gcs_args()], cwd=ROOT,
                              capture_output=True, text=True, timeout=timeout_s)

    def stop(self) -> tuple[str, dict[str, Any]]:
        """Stop both processes: the simulator's summary line and the autopilot's statistics."""
        stop(self.ap)
        stop(self.sim)
        out = self.sim.stdout.read().decode() if self.sim.stdout else ""
        st = json.loads(self.stats.read_text()) if self.stats.exists() else {}
        return out, st

    def close(self) -> None:
        for p in (self.ap, self.sim):
            if p.poll() is None:
                p.kill()
                p.wait()
        self.relays.close()


def sim_summary(out: str) -> dict[str, float]:
    """The numbers of the simulator's summary line (``simulator.loop.LoopStats.summary``)."""
    m = re.search(r"simulator: ([0-9.]+) s sim, (\d+) frames, (\d+) resends, (\d+) stale", out)
    assert m is not None, f"no summary line in {out!r}"
    return {"sim_s": float(m[1]), "frames": int(m[2]), "resends": int(m[3]),
            "stale": int(m[4])}

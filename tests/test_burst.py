"""Steady frames flown in a row in one kernel call (``sim_io.fly_burst``) fly exactly the flight of
one frame at a time.

A simulator core in a thread answers the autopilot loop over a socket pair in lockstep, as the
simulator process does over UDP; the loop takes its frames with ``_take_frames`` (bursts). Every
datagram the simulator sent is then fed, in order, to a second loop that takes one frame per
call in memory (``_on_sim_fast``, the path tests/test_frame_path.py checks against the general
one). Every reply, the loops' counters and the estimator, controller and observer states must
agree bit for bit, and so must the telemetry each loop sent to a ground station it heard from
(one message per datagram) and to its silent default peers (packed), though the bursts encode
and send most of it in the kernel. The bursts must have flown most airborne frames and ended
for each of the reasons the flight gives them (a non-plain setpoint, a stream only Python
builds), and have activated most of the plain setpoints themselves (chained); a spin budget
at 0 must come back to its nominal spin through the bursts' own waits.
"""

from __future__ import annotations

import math
import socket
import threading

import numpy as np
import pytest

from autopilot.state_machine import Event
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols import udp_io
from protocols.realtime import SpinBudget
from protocols.vehicle import load_vehicle

pytestmark = pytest.mark.skipif(not udp_io.AVAILABLE, reason="the IO kernels are Linux only")
FRAMES = 2600
EVENTS_AT = 800


def _events(c: AutopilotCore) -> None:
    """Arm, offboard and a 3 s helix of stamped setpoints at 50 Hz; every tenth continues its
    yaw from the previous one (not a plain activation: Python takes that frame)."""
    t0_ms = c.t_us // 1000 + 8
    for i in range(150):
        ts = i * 0.02
        p = (0.5 * math.cos(ts), 0.5 * math.sin(ts), -1.0 - 0.2 * ts)
        v = (-0.5 * math.sin(ts), 0.5 * math.cos(ts), -0.2)
        c.queue.submit_local_ned(c.t_us, t0_ms + i * 20, 1, 1024 if i % 10 == 5 else 0, p, v,
                                 0.3, 0.0)
    for ev in (Event.SET_MODE_OFFBOARD, Event.ARM):
        c.apply_actions(c.supervisor.handle(ev, c.t_s, c.facts()).actions)


class _Listener:
    """Datagrams arriving at a UDP port, read by a thread (a flight's telemetry overflows a
    socket buffer that nobody reads)."""

    def __init__(self, port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.5)
        self.addr = self.sock.getsockname()
        self.datagrams: list[bytes] = []
        self.done = False
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self) -> None:
        while True:
            try:
                self.datagrams.append(self.sock.recv(65535))
            except TimeoutError:
                if self.done:
                    return
            except OSError:
                return

    def close(self) -> list[bytes]:
        """The datagrams, once none came for 0.5 s."""
        self.done = True
        self.th.join(30.0)
        self.sock.close()
        return self.datagrams


def _listen(loop: object) -> list[_Listener]:
    """A heard ground station (it "sent" to the GCS port) and the two silent default peers."""
    from autopilot.loop import GCS_LINK

    heard = _Listener()
    loop._learn(GCS_LINK, heard.addr)  # type: ignore[attr-defined]
    args = loop.args  # type: ignore[attr-defined]
    from protocols.ports import api_remote_port, gcs_remote_port

    return [heard, _Listener(gcs_remote_port(args.instance)),
            _Listener(api_remote_port(args.instance))]


def _comparable(stats: dict[str, object]) -> dict[str, object]:
    from autopilot.loop import PATH_COUNTERS

    # (send errors: the in-memory loop sends to a simulator port where nobody listens; the
    # turnaround: only a loop that receives times it)
    return {k: v for k, v in stats.items()
            if k not in PATH_COUNTERS and k not in ("send_errors", "turnaround_us")}


@pytest.mark.parametrize("estimator", ["onboard", "truth"])
def test_bursts_fly_the_one_frame_paths_flight_bit_for_bit(estimator: str) -> None:
    from autopilot.loop import Loop, build_parser
    from protocols.ports import find_free_instance
    from simulator.core import SimulatorCore
    from simulator.plant import PlantConfig
    from simulator.sensors import SensorConfig

    vehicle = load_vehicle("paper")
    loops = []
    for path in ("burst", "kernel"):
        args = build_parser().parse_args(["--instance", str(find_free_instance()),
                                          "--lockstep-path", path])
        core = AutopilotCore(AutopilotConfig(vehicle, estimator=estimator, adaptive=True))
        core.params.set("COM_OF_LOSS_T", 0.5)
        loops.append(Loop(args, core))
    burst, single = loops
    listeners = [_listen(lp) for lp in loops]
    # a spin budget that had dropped to 0 (the test's frames come with spin 0): the bursts'
    # waits count as quick against its nominal spin, so it comes back
    burst.spin_budget = SpinBudget(10.0)
    burst.spin_budget.current_s = 0.0
    budgets: set[float] = set()
    sim = SimulatorCore(vehicle, PlantConfig(), SensorConfig(), imu_rate_hz=250.0,
                        rng=np.random.default_rng(5))
    ap_end, sim_end = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    assert burst._blocking_sim_recv(ap_end)
    burst.sim_sock = ap_end  # the loop's own sends (the frames Python takes) go there too
    sim_end.settimeout(120.0)  # (a cold numba cache compiles the kernels on the first frames)
    datagrams: list[bytes] = []
    replies: list[bytes] = []
    failure: list[BaseException] = []

    def simulator() -> None:  # the simulator process's lockstep, on the other end of the pair
        try:
            while True:
                dg = bytes(sim.datagram())
                datagrams.append(dg)
                sim_end.send(dg)
                if len(datagrams) == FRAMES:
                    return
                r = sim_end.recv(4096)
                replies.append(r)
                sim.rx_buffer[:len(r)] = r
                assert sim.lockstep_reply(len(r)) == 1
        except BaseException as e:  # noqa: BLE001 (reported by the main thread)
            failure.append(e)

    th = threading.Thread(target=simulator, daemon=True)
    th.start()
    try:
        fd = ap_end.fileno()
        while burst.frames < FRAMES and not failure:
            if burst.frames == EVENTS_AT:
                _events(burst.core)
            burst.burst_max_frames = (EVENTS_AT - burst.frames if burst.frames < EVENTS_AT
                                      else 1000)  # (the events come before frame EVENTS_AT)
            burst._take_frames(fd, 0.0, math.inf)
            if 1000 <= burst.frames <= 1500:  # steady flight: bursts
                budgets.add(burst.spin_budget.current_s)
        assert not failure, failure
        assert burst.frames == FRAMES
        r = sim_end.recv(4096)  # the reply to the last frame
        replies.append(r)
        th.join(120.0)
        assert not failure, failure
        # the same datagrams, one frame at a time in memory
        single_replies = []
        for k, dg in enumerate(datagrams):
            if k == EVENTS_AT:
                _events(single.core)
            single._rx[:len(dg)] = np.frombuffer(dg, np.uint8)
            assert single._on_sim_fast(len(dg))
            single_replies.append(single.last_reply)
        assert replies == single_replies
        for lp in loops:
            lp._flush_silent()
        (b_heard, *b_silent), (s_heard, *s_silent) = ([x.close() for x in ls]
                                                      for ls in listeners)
        assert len(b_heard) > 1000 and b_heard == s_heard  # one message each, in order
        for b, s in zip(b_silent, s_silent, strict=True):
            assert len(b) > 50 and b"".join(b) == b"".join(s) == b"".join(b_heard)
        bc, sc = burst.core, single.core
        assert _comparable(burst.stats()) == _comparable(single.stats())
        assert bc.state is sc.state
        np.testing.assert_array_equal(bc.flight.observer.state_view,
                                      sc.flight.observer.state_view)
        for a, b in zip(bc.flight.steady_controller().kernel_arrays(),  # type: ignore[union-attr]
                        sc.flight.steady_controller().kernel_arrays(),  # type: ignore[union-attr]
                        strict=True):
            np.testing.assert_array_equal(a, b)
        if estimator == "onboard":
            np.testing.assert_array_equal(bc.estimator._S, sc.estimator._S)  # type: ignore[union-attr]
        assert (bc.z, bc.vz, bc.ctrl_ticks, bc.home_z, bc.t_us) == (sc.z, sc.vz, sc.ctrl_ticks,
                                                                  sc.home_z, sc.t_us)
        np.testing.assert_array_equal(bc._sp.p_ned, sc._sp.p_ned)
        assert bc.queue.queued == sc.queue.queued
        # the bursts flew most airborne frames, and ended for the flight's reasons
        st = burst.stats()
        assert st["turnaround_us"]["frames"] == FRAMES  # every frame's, timed in or out
        stops = st["burst_stops"]
        assert burst.steady_frames == single.steady_frames > 600
        flown_in_bursts = burst.steady_frames - burst.bursts  # (each burst's last: committed)
        assert flown_in_bursts > 300, (burst.bursts, stops)
        assert stops["not_flown"] >= 10 and stops["telemetry"] >= 1, stops
        assert st["burst_telemetry_ticks"] > 100, st  # telemetry ticks the kernel sent
        assert budgets == {10.0}, budgets
        # most plain activations inside the bursts (the next queued setpoints chained in turn)
        assert st["burst_chained"] > 50, (st["burst_chained"], stops)
    finally:
        for ls in listeners:
            for x in ls:
                x.close()
        for lp in loops:
            for sk in lp.socks.values():
                sk.close()
        ap_end.close()
        sim_end.close()

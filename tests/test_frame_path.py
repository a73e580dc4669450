"""The steady-flight frame kernel (autopilot.frame_path) flies exactly like the general path.

Two autopilot loops, each closing the loop with its own simulator core, take the same flight:
arm, offboard, a helix of stamped setpoints at 50 Hz (an activation every fifth frame, in the
kernel; every tenth setpoint continues its yaw from the previous one, through the queue), a
setpoint stream that ends (hold, then landing), realistic sensors. One loop takes the steady
kernel wherever it can, the other never does; every reply, the loops' counters, the estimator,
controller and plant states must agree bit for bit, and the steady kernel must have flown most
of the airborne frames.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot import frame_path as fp
from autopilot.state_machine import Event, State
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.vehicle import load_vehicle


def _comparable(stats: dict[str, object]) -> dict[str, object]:
    """Loop statistics without the counters of which path each frame took."""
    from autopilot.loop import PATH_COUNTERS

    return {k: v for k, v in stats.items() if k not in PATH_COUNTERS}


@pytest.mark.parametrize("estimator", ["onboard", "truth"])
def test_steady_kernel_flies_the_general_paths_flight_bit_for_bit(estimator: str) -> None:
    import socket

    from autopilot import sim_io
    from autopilot.loop import Loop, build_parser
    from protocols import udp_io
    from protocols.ports import find_free_instance
    from simulator.core import SimulatorCore
    from simulator.plant import PlantConfig
    from simulator.sensors import SensorConfig

    vehicle = load_vehicle("paper")
    sims, loops = [], []
    for _ in range(3):
        sims.append(SimulatorCore(vehicle, PlantConfig(), SensorConfig(), imu_rate_hz=250.0,
                                  rng=np.random.default_rng(5)))
        args = build_parser().parse_args(["--instance", str(find_free_instance())])
        core = AutopilotCore(AutopilotConfig(vehicle, estimator=estimator, adaptive=True))
        core.params.set("COM_OF_LOSS_T", 0.5)
        loops.append(Loop(args, core))
    fast, slow, fused = loops
    slow.core.steady_ready = lambda: False  # type: ignore[method-assign]
    # the third takes its frames through a socket pair and the loop's IO kernel (sim_io: the
    # wait, the steady kernel and the reply in one call) where the platform has it
    pair = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM) if udp_io.AVAILABLE else None
    fused_flown = 0
    lowest_z = 0.0
    codes: dict[int, int] = {}
    orig = fast.core.steady_frame

    def counting(*a: object) -> int:
        r = orig(*a)  # type: ignore[arg-type]
        codes[r] = codes.get(r, 0) + 1
        return r

    fast.core.steady_frame = counting  # type: ignore[method-assign]
    try:
        for k in range(2600):
            if k == 800:  # the onboard estimator has settled: arm, offboard, a helix
                for lp in loops:
                    c = lp.core
                    t0_ms = c.t_us // 1000 + 8
                    for i in range(150):  # 3 s at 50 Hz
                        ts = i * 0.02
                        p = (0.5 * math.cos(ts), 0.5 * math.sin(ts), -1.0 - 0.2 * ts)
                        v = (-0.5 * math.sin(ts), 0.5 * math.cos(ts), -0.2)
                        # every 10th ignores yaw (continued from the previous: the activation
                        # is not a plain assignment, the Python path takes that frame)
                        mask = 1024 if i % 10 == 5 else 0
                        c.queue.submit_local_ned(c.t_us, t0_ms + i * 20, 1, mask, p, v, 0.3,
                                                 0.0)
                    for ev in (Event.SET_MODE_OFFBOARD, Event.ARM):
                        c.apply_actions(c.supervisor.handle(ev, c.t_s, c.facts()).actions)
            dg = [bytes(s.datagram()) for s in sims]
            assert dg[0] == dg[1] == dg[2], k
            fast._rx[:len(dg[0])] = np.frombuffer(dg[0], np.uint8)
            assert fast._on_sim_fast(len(dg[0]))
            slow._rx[:len(dg[1])] = np.frombuffer(dg[1], np.uint8)
            assert slow._on_sim_fast(len(dg[1]))
            if pair is not None:
                pair[1].send(dg[2])
                n = fused._receive_frame(pair[0].fileno(), 0.0)
                assert n == len(dg[2])
                ran = int(fused._io[sim_io.IO_CODE])
                assert fused._on_sim_fast(n, ran)
                if ran == fp.FLOWN:  # the IO kernel sent the reply itself
                    fused_flown += 1
                    assert pair[1].recv(4096) == fused.last_reply, k
            else:
                fused._rx[:len(dg[2])] = np.frombuffer(dg[2], np.uint8)
                assert fused._on_sim_fast(len(dg[2]))
            assert fast.last_reply == slow.last_reply == fused.last_reply, k
            assert fast.core.state is slow.core.state is fused.core.state, k
            for s, lp in zip(sims, loops, strict=True):
                r = lp.last_reply
                s.rx_buffer[:len(r)] = r
                assert s.lockstep_reply(len(r)) == 1
            for lp in loops:  # telemetry from the same state
                lp.gcs.poll()
            lowest_z = min(lowest_z, float(sims[0].plant.p_ned[2]))
        fc, sc = fast.core, slow.core
        assert _comparable(fast.stats()) == _comparable(slow.stats())
        # (send errors aside: the other two send to a simulator port where nobody listens,
        # the fused loop's kernel sends its replies into the socket pair)
        fu, sl = _comparable(fused.stats()), _comparable(slow.stats())
        assert fu.pop("send_errors") <= sl.pop("send_errors")
        assert fu == sl
        assert fused.steady_frames == fast.steady_frames
        assert pair is None or fused_flown > 600
        np.testing.assert_array_equal(sims[2].plant.state, sims[1].plant.state)
        np.testing.assert_array_equal(sims[0].plant.state, sims[1].plant.state)
        np.testing.assert_array_equal(fc.flight.observer.state_view, sc.flight.observer.state_view)
        ctrl_f, ctrl_s = fc.flight.steady_controller(), sc.flight.steady_controller()
        assert ctrl_f is not None and ctrl_s is not None
        for a, b in zip(ctrl_f.kernel_arrays(), ctrl_s.kernel_arrays(), strict=True):
            np.testing.assert_array_equal(a, b)
        if estimator == "onboard":
            assert fc.estimator is not None and sc.estimator is not None
            np.testing.assert_array_equal(fc.estimator._S, sc.estimator._S)
        assert (fc.z, fc.vz, fc.ctrl_ticks, fc.home_z) == (sc.z, sc.vz, sc.ctrl_ticks, sc.home_z)
        np.testing.assert_array_equal(fc._sp.p_ned, sc._sp.p_ned)
        assert (fc._sp.yaw, fc._sp.yaw_rate) == (sc._sp.yaw, sc._sp.yaw_rate)
        assert lowest_z < -0.5  # it took off and flew the helix
        # the flight went through offboard into hold or landing once the stream ended
        assert sc.state in (State.OFFBOARD_LOST, State.LANDING, State.ARMED_IDLE,
                            State.DISARMED), sc.state
        # most airborne frames flew in the kernel; activations and the ends took the others
        assert slow.steady_frames == 0
        assert fast.steady_frames > 600, codes
        # the plain activations in the kernel, the continued ones (15) through the queue
        assert 15 <= codes.get(fp.DECODED, 0) <= 20, codes
    finally:
        for lp in loops:
            for sk in lp.socks.values():
                sk.close()
        if pair is not None:
            pair[0].close()
            pair[1].close()

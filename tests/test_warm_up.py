"""The real-time warm-up flies its throwaway core through what the real loop will meet."""

from __future__ import annotations

import pytest

from autopilot.loop import warm_up
from autopilot.state_machine import State
from autopilot.vehicle import AutopilotConfig
from protocols.vehicle import load_vehicle


@pytest.mark.parametrize("estimator", ["onboard", "truth"])
def test_warm_up_arms_flies_offboard_and_lands_through_the_gcs_link(estimator: str) -> None:
    core = warm_up(AutopilotConfig(load_vehicle("paper"), rate_hz=500, estimator=estimator))
    # arm + offboard (position, then attitude setpoints) + land went through the commands:
    # the controller ran on every tick from offboard on (40 offboard + 20 landing)
    assert core.state is State.LANDING and core.armed
    assert core.ctrl_ticks == 60
    assert core.queue.active is not None and core.queue.active.attitude_ypr is not None


@pytest.mark.parametrize("estimator", ["onboard", "truth"])
def test_lockstep_warm_up_flies_the_steady_kernel_and_leaves_the_loop_as_new(
        estimator: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from autopilot import frame_path as fp
    from autopilot.loop import Loop, build_parser
    from autopilot.vehicle import AutopilotCore
    from protocols.ports import find_free_instance

    codes: list[int] = []
    kernel = fp.steady_frame_kernel

    def counting(*a: object) -> int:
        r: int = kernel(*a)
        codes.append(r)
        return r

    monkeypatch.setattr(fp, "steady_frame_kernel", counting)
    from autopilot import sim_io
    from autopilot.loop import Loop as _Loop
    from protocols import udp_io

    fused_codes: list[int] = []
    receive = _Loop._receive_frame

    def counting_fused(self: _Loop, fd: int, spin_s: float) -> int:  # one frame in the IO kernel
        n = receive(self, fd, spin_s)
        fused_codes.append(int(self._io[sim_io.IO_CODE]))
        return n

    monkeypatch.setattr(_Loop, "_receive_frame", counting_fused)
    burst = sim_io.fly_burst

    def counting_burst(*a: object) -> int:  # frames in a row (in the warm-up: one per call)
        n: int = burst(*a)
        fused_codes.extend([fp.FLOWN] * int(a[7][sim_io.BK_FLOWN]))  # type: ignore[index]
        return n

    monkeypatch.setattr(sim_io, "fly_burst", counting_burst)
    args = build_parser().parse_args(["--instance", str(find_free_instance())])
    lp = Loop(args, AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator=estimator)))
    try:
        core, gcs = lp.core, lp.gcs
        lp._warm_up_lockstep()
        # the steady kernel flew (loaded, or compiled): inside the IO kernel where the platform
        # has it (the loop's lockstep path then), from Python otherwise
        assert (fused_codes if udp_io.AVAILABLE else codes).count(fp.FLOWN) >= 10
        assert lp.core is core and lp.gcs is gcs
        assert core.t_us == -1 and core.state is State.DISARMED and core.ctrl_ticks == 0
        assert (lp.frames, lp.fast_frames, lp.steady_frames, lp.last_reply) == (0, 0, 0, b"")
        assert lp.sim_codec.mav.seq == 0 and lp.sim_codec.stats.packets == 0
        assert lp._send_sim.__func__ is Loop._send_sim  # type: ignore[attr-defined]
    finally:
        for s in lp.socks.values():
            s.close()

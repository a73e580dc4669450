"""Lockstep flow control, the simulator's side: a ground station's SIM_CLOCK_CONSUMED on the
truth link holds frames stamped past ``time_usec + lead_usec`` (each for at most FLOW_HOLD_S of
wall time), ``lead_usec = 0`` releases them at once, and so does the sender's silence (after
FLOW_SILENCE_S). A fake autopilot thread answers every frame; a fake ground station reports
once before the run and releases after the simulator has counted ``HOLDS`` holds (its own
``stats``), by lead 0 or by silence (the flow control's clock moved past FLOW_SILENCE_S). No
verdict depends on the machine's speed: what is counted is driven by the simulator's counters,
and the one wall-clock check is a lower bound (a held frame waits FLOW_HOLD_S at least).
Both lockstep paths (the IO kernel and Python)."""

from __future__ import annotations

import random
import socket
import threading
import time

import numpy as np
import pytest
from procs import AnsweringAutopilot

from protocols.dialect import eulerfl as dialect
from protocols.mavlink import MavCodec
from protocols.ports import find_free_instance, simulator_port, truth_port
from protocols.vehicle import load_vehicle
from simulator import loop as sim_loop
from simulator.core import SimulatorCore
from simulator.loop import LoopOptions, SimulatorLoop
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig

N_FRAMES = 250  # 1 s of sim time at 250 Hz
LIMIT_US = 200_000 + 100_000  # consumed 0.2 s, lead 0.1 s
HOLDS = 4  # holds the simulator counts before the ground station releases
SILENCE_S = 60.0  # FLOW_SILENCE_S here: the one report stays fresh until the test moves the clock


class _GroundStation(threading.Thread):
    """Bound to the truth port; reports consumed 0.2 s, lead 0.1 s once (before the run), then
    waits until the simulator has counted ``HOLDS`` holds and releases: ``lead 0`` sends lead 0,
    ``silence`` moves the flow control's clock past FLOW_SILENCE_S. Keeps the simulator's hold
    count read before the release (``holds_before``), the monotonic time after that read and
    before the release (``released_at``) and the hold count after it (``holds_after``)."""

    def __init__(self, lp: SimulatorLoop, release: str, inst: int) -> None:
        super().__init__(daemon=True)
        self.lp, self.release = lp, release
        self.offset_s = 0.0  # added to the flow control's wall clock
        lp.flow.clock = lambda: time.monotonic() + self.offset_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", truth_port(inst)))
        self.codec = MavCodec(255, 190)
        self.peer = lp.truth_sock.getsockname()
        self._report(100_000)
        self.stop = threading.Event()
        self.holds_before: int | None = None
        self.released_at: float | None = None
        self.holds_after: int | None = None

    def _report(self, lead_usec: int) -> None:
        self.sock.sendto(self.codec.pack(dialect.MAVLink_sim_clock_consumed_message, 200_000,
                                         lead_usec), self.peer)

    def run(self) -> None:
        while self.lp.stats.flow_holds < HOLDS:
            if self.stop.wait(0.002):
                return
        self.holds_before = self.lp.stats.flow_holds
        self.released_at = time.monotonic()
        if self.release == "lead 0":
            self._report(0)
        else:
            self.offset_s = SILENCE_S + 1.0
        self.holds_after = self.lp.stats.flow_holds


@pytest.mark.parametrize("kernel_io", [True, False], ids=["kernel", "python-sockets"])
@pytest.mark.parametrize("release", ["lead 0", "silence"])
def test_frames_past_the_ground_stations_lead_are_held_then_released(
        kernel_io: bool, release: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sim_loop, "FLOW_SILENCE_S", SILENCE_S)
    inst = find_free_instance(start=40 + random.randrange(400))
    core = SimulatorCore(load_vehicle("paper"), PlantConfig(), SensorConfig(),
                         rng=np.random.default_rng(1))
    lp = SimulatorLoop(core, LoopOptions(instance=inst, duration_s=N_FRAMES * core.dt_s))
    lp.kernel_io = kernel_io and lp.kernel_io
    ap = AnsweringAutopilot(("127.0.0.1", simulator_port(inst)),
                            lambda codec, t: codec.hil_actuator_controls(t, [0.0] * 4, 0, 1))
    gs = _GroundStation(lp, release, inst)
    gs.start()
    ap.start()
    try:
        lp.run()
    finally:
        gs.stop.set()
        ap.done.set()
        ap.join(2.0)
        gs.join(2.0)
        gs.sock.close()
        lp.close()
    stamps = [t for _, t in ap.frames]
    assert stamps == [k * core.dt_usec for k in range(N_FRAMES)]  # every frame, once, in order
    assert gs.holds_before is not None and gs.released_at is not None, lp.stats.flow_holds
    assert gs.holds_after is not None
    # held: the frames past the limit answered before the release each went out after a hold
    # of FLOW_HOLD_S (a frame's hold starts after the autopilot answered the one before: the
    # gap is a lower bound, whatever the machine's speed), one hold a frame: hold k began after
    # frame k - 1 was answered, and no frame went out unheld before the release
    walls = [w for w, t in ap.frames if t >= LIMIT_US]  # the last allowed frame, then the held
    held = [w for w in walls if w < gs.released_at]
    n_held = len(held) - 1
    assert gs.holds_before - 1 <= n_held <= gs.holds_after, (n_held, gs.holds_before,
                                                              gs.holds_after)
    gaps = np.diff(held)
    assert (gaps >= sim_loop.FLOW_HOLD_S - 1e-3).all(), gaps
    assert "held" in lp.stats.summary(core, False)
    # released at once: the frames past the limit after the release waited no hold (but the
    # one in progress then)
    assert len(walls) - len(held) > 50
    assert lp.stats.flow_holds <= gs.holds_after + 1, (lp.stats.flow_holds, gs.holds_after)

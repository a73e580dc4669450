"""Lockstep flow control, the simulator's side: a ground station's SIM_CLOCK_CONSUMED on the
truth link holds frames stamped past ``time_usec + lead_usec`` (each for at most FLOW_HOLD_S of
wall time), ``lead_usec = 0`` releases them at once, and so does the sender's silence (after
FLOW_SILENCE_S). A fake autopilot thread answers every frame; a fake ground station thread
reports on the truth link. Both lockstep paths (the IO kernel and Python)."""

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


def _ground_station(inst: int, lead_usec_after: int | None, hold_s: float,
                    stop: threading.Event) -> threading.Thread:
    """Reports consumed 0.2 s, lead 0.1 s (every 20 ms, for ``hold_s``), then either sends
    ``lead_usec_after`` (0: off) or falls silent (None)."""

    def run() -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", truth_port(inst)))
        s.settimeout(5.0)
        try:
            _, peer = s.recvfrom(65535)  # the simulator's truth link: where reports go
            codec = MavCodec(255, 190)
            end = time.monotonic() + hold_s
            while time.monotonic() < end and not stop.is_set():
                s.sendto(codec.pack(dialect.MAVLink_sim_clock_consumed_message, 200_000,
                                    100_000), peer)
                time.sleep(0.02)
            if lead_usec_after is not None:
                s.sendto(codec.pack(dialect.MAVLink_sim_clock_consumed_message, 200_000,
                                    lead_usec_after), peer)
        finally:
            s.close()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


@pytest.mark.parametrize("kernel_io", [True, False], ids=["kernel", "python-sockets"])
@pytest.mark.parametrize("release", ["lead 0", "silence"])
def test_frames_past_the_ground_stations_lead_are_held_then_released(
        kernel_io: bool, release: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sim_loop, "FLOW_SILENCE_S", 0.3)
    inst = find_free_instance(start=40 + random.randrange(400))
    core = SimulatorCore(load_vehicle("paper"), PlantConfig(), SensorConfig(),
                         rng=np.random.default_rng(1))
    lp = SimulatorLoop(core, LoopOptions(instance=inst, duration_s=N_FRAMES * core.dt_s))
    lp.kernel_io = kernel_io and lp.kernel_io
    ap = AnsweringAutopilot(("127.0.0.1", simulator_port(inst)),
                            lambda codec, t: codec.hil_actuator_controls(t, [0.0] * 4, 0, 1))
    stop = threading.Event()
    hold_s = 0.6
    gs = _ground_station(inst, 0 if release == "lead 0" else None, hold_s, stop)
    ap.start()
    try:
        lp.run()
    finally:
        stop.set()
        ap.done.set()
        ap.join(2.0)
        gs.join(2.0)
        lp.close()
    stamps = [t for _, t in ap.frames]
    assert stamps == [k * core.dt_usec for k in range(N_FRAMES)]  # every frame, once, in order
    # held: past the limit, at most one frame per FLOW_HOLD_S while the reports came
    t_first_past = next(w for w, t in ap.frames if t > LIMIT_US)
    held = [t for w, t in ap.frames if t > LIMIT_US and w < t_first_past + 0.4]
    assert len(held) <= 0.4 / sim_loop.FLOW_HOLD_S + 2, held
    assert lp.stats.flow_holds >= 2
    assert "held" in lp.stats.summary(core, False)
    # released: the rest of the run did not wait a hold per frame (that would be one a frame)
    assert lp.stats.flow_holds < 30

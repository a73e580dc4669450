"""``--gps-loss START,DURATION`` counted from the first frame integrated armed (the
simulator sees the armed flag of HIL_ACTUATOR_CONTROLS): however long the vehicle waits on the
ground, the loss falls START s into the flight. In process, simulator time."""

from __future__ import annotations

import numpy as np

from protocols.mavlink import MAV_MODE_FLAG_SAFETY_ARMED, HilGps, MavCodec
from protocols.units import DEFAULT_HOME
from protocols.vehicle import load_vehicle
from simulator.core import SimulatorCore
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig


def _fix_types(arm_at_frame: int, n: int, **window: float | bool) -> list[tuple[float, int]]:
    """(time s, fix type) of every HIL_GPS of ``n`` 250 Hz lockstep frames, the replies armed
    from frame ``arm_at_frame`` on (rotors at 0: the vehicle stays on the ground)."""
    sensors = SensorConfig.ideal(**window)
    core = SimulatorCore(load_vehicle("paper"), PlantConfig(), sensors, imu_rate_hz=250.0,
                         gps=True, rng=np.random.default_rng(0))
    codec = MavCodec(1, 1, home=DEFAULT_HOME)
    ap = MavCodec(1, 1)
    out = []
    for k in range(n):
        out += [(g.time_usec * 1e-6, g.fix_type) for g in codec.parse_si(bytes(core.datagram()))
                if isinstance(g, HilGps)]
        mode = MAV_MODE_FLAG_SAFETY_ARMED if k >= arm_at_frame else 0
        reply = ap.hil_actuator_controls(core.time_usec, [0.0] * 4, mode, 0)
        assert core.apply_actuators(codec.parse_si(reply)[0])
    return out


def test_the_loss_window_counts_from_arming() -> None:
    """Armed from 0.6 s (frame 150), loss 0.3 s after for 0.2 s: no fix in [0.9, 1.1) s."""
    seen = _fix_types(150, 400, gps_loss_start_s=0.3, gps_loss_duration_s=0.2,
                      gps_loss_after_arming=True)
    lost = [round(t, 6) for t, fix in seen if fix == 0]
    assert lost == [0.9, 1.0]
    assert all(fix == 3 for t, fix in seen if round(t, 6) < 0.9 or round(t, 6) >= 1.1)


def test_never_armed_never_lost_and_sim_time_as_before() -> None:
    seen = _fix_types(10**6, 300, gps_loss_start_s=0.3, gps_loss_duration_s=0.2,
                      gps_loss_after_arming=True)
    assert all(fix == 3 for _, fix in seen)
    seen = _fix_types(150, 300, gps_loss_start_s=0.3, gps_loss_duration_s=0.2)
    assert [round(t, 6) for t, fix in seen if fix == 0] == [0.3, 0.4]


def test_the_simulator_option_counts_from_arming_unless_told() -> None:
    from simulator.__main__ import build_parser, sensor_config

    cfg = sensor_config(build_parser().parse_args(["--gps-loss", "20,10"]))
    assert cfg.gps_loss_after_arming and (cfg.gps_loss_start_s, cfg.gps_loss_duration_s) == (
        20.0, 10.0)
    cfg = sensor_config(build_parser().parse_args(["--gps-loss", "20,10", "--gps-loss-from",
                                                   "start"]))
    assert not cfg.gps_loss_after_arming

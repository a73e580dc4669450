"""Fuzzing the simulator's reply handling: ``SimulatorCore.lockstep_reply`` and ``hold_reply``
(what the loop and its IO kernel call with every datagram from the autopilot's address), and
the flow-control reader of the truth socket (``FlowControl.read``).

Inputs: datagrams of HIL_ACTUATOR_CONTROLS with any values (stamped with the current frame's
time or any other, controls NaN, infinite, float32 extremes, any mode and flags) among other
frames and garbage, several in a row. Properties:

- nothing raises;
- a datagram that does not answer the current frame (no controls, or only stale ones) leaves
  the plant's state and the frame where they were;
- an answer advances exactly one frame and the plant's state stays finite, whatever the
  controls (non-finite commands are counted and flown as 0);
- SIM_CLOCK_CONSUMED with any values sets a limit within [0, NO_FLOW_LIMIT].
"""

from __future__ import annotations

import socket

import numpy as np
from fuzzing import f32s, fuzz, ints_of, tried
from hypothesis import given
from hypothesis import strategies as st
from test_fuzz_wire import controls_payloads, crc_extra, frame_v2, frames, garbage

from protocols import mavlink as ml
from protocols.dialect import eulerfl as dialect
from protocols.vehicle import load_vehicle
from simulator.core import SimulatorCore
from simulator.loop import NO_FLOW_LIMIT, FlowControl, LoopStats
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig

VEHICLE = load_vehicle("paper")
HAC = ml.MSG_ID_HIL_ACTUATOR_CONTROLS


def _core() -> SimulatorCore:
    return SimulatorCore(VEHICLE, PlantConfig(), SensorConfig.ideal(),
                         rng=np.random.default_rng(1))


@st.composite
def replies(draw: st.DrawFn, now_usec: int) -> bytes:
    """One datagram: controls stamped now (mostly) or any time, any values, among others."""
    parts = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.integers(0, 3))
        if kind == 0:
            parts.append(draw(st.one_of(garbage, frames(v1=False))))
            continue
        t = draw(st.one_of(st.just(now_usec), st.just(max(0, now_usec - 4000)),
                           ints_of("uint64_t")))
        ctl = draw(st.one_of(st.lists(f32s(), min_size=16, max_size=16),
                             st.lists(st.floats(0.0, 1.0, width=32), min_size=16,
                                      max_size=16)))
        mode = draw(st.one_of(st.sampled_from([0, 128, 129]), ints_of("uint8_t")))
        flags = draw(st.one_of(st.just(1), ints_of("uint64_t")))
        payload = ml._S_HIL_ACTUATOR_CONTROLS.pack(t, flags, *ctl, mode)
        if kind == 3:
            payload = draw(controls_payloads())
        parts.append(frame_v2(HAC, crc_extra(HAC), payload.rstrip(b"\x00") or b"\x00",
                              signed=draw(st.integers(0, 5)) == 0))
    return b"".join(parts)


def _in_envelope(core: SimulatorCore) -> None:
    """A finite state, rotor speeds within [0, max_speed] (the plant saturates commands) and
    finite held commands (non-finite ones are held as 0)."""
    x = core.plant.state
    assert np.isfinite(x).all()
    w = x[13:17]
    assert ((w >= 0.0) & (w <= VEHICLE.rotor.max_speed * (1 + 1e-12))).all(), w
    assert np.isfinite(core.controls[0]).all()


@fuzz(150)
@given(st.data())
def test_lockstep_replies_with_any_values(data: st.DataObject) -> None:
    tried()
    core = _core()
    core.datagram()
    for _ in range(data.draw(st.integers(1, 5))):
        d = data.draw(replies(core.time_usec))
        k, state = core.frame_index, core.plant.state.copy()
        core.rx_buffer[:len(d)] = d
        r = core.lockstep_reply(len(d))
        if r == 1:
            assert core.frame_index == k + 1
        else:
            assert core.frame_index == k
            assert state.tobytes() == core.plant.state.tobytes()
        _in_envelope(core)


@fuzz(100)
@given(st.data())
def test_realtime_held_replies_with_any_values(data: st.DataObject) -> None:
    tried()
    core = _core()
    core.datagram()
    for _ in range(data.draw(st.integers(1, 5))):
        d = data.draw(replies(core.time_usec))
        core.rx_buffer[:len(d)] = d
        core.hold_reply(len(d))
        core.advance()
        _in_envelope(core)


@fuzz(100)
@given(st.lists(st.tuples(ints_of("uint64_t"), ints_of("uint32_t")),
                min_size=1, max_size=4), st.binary(max_size=40))
def test_flow_control_reports_with_any_values(reports: list[tuple[int, int]],
                                              junk: bytes) -> None:
    tried()
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        b.setblocking(False)
        codec = ml.MavCodec(255, 190)
        cls = dialect.MAVLink_sim_clock_consumed_message
        for t, lead in reports:
            a.send(junk + codec.encode(cls(*_args(cls, t, lead))))
        flow = FlowControl(b, ml.MavCodec(1, 25), LoopStats())
        flow.read(now=True)
        t, lead = reports[-1]
        assert flow.until_usec == (min(t + lead, NO_FLOW_LIMIT) if lead else NO_FLOW_LIMIT)
    finally:
        a.close()
        b.close()


def _args(cls: object, t: int, lead: int) -> list[object]:
    """SIM_CLOCK_CONSUMED's fields in constructor order, ``time_usec`` and ``lead_usec`` given,
    any other field zero."""
    out: list[object] = []
    for name in cls.fieldnames:  # type: ignore[attr-defined]
        lo_hi = {"uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
                 "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1)}
        ctype = cls.fieldtypes[cls.fieldnames.index(name)]  # type: ignore[attr-defined]
        lo, hi = lo_hi.get(ctype, (0, 255))
        v = t if name == "time_usec" else lead if name == "lead_usec" else 0
        out.append(min(max(v, lo), hi))
    return out

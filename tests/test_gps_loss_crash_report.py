"""A crash the simulator announces while the vehicle lands (a GPS-loss failsafe's landing that
tips over: issue 11) is the flight's outcome: ``gcs.lab.flight.fly`` reports it crashed, not
landed, whether the crash STATUSTEXT arrives while landing or only in the simulator's answer to
the state request after it. The flight phases before the landing are replaced; the landing
(``_land``) and the outcome are the real ones, against a client that plays the vehicle."""

from __future__ import annotations

import math
from typing import Any

import pytest

from gcs.client import VehicleState
from gcs.lab import flight as flight_mod
from gcs.lab.flight import FlyOptions, fly
from gcs.lab.scenarios import FlightSpec
from gcs.tlog import LINK_TRUTH
from protocols import px4_modes
from protocols.dialect import eulerfl as mav

TIP_OVER = "crash: tipped over: touchdown at 66.8 deg"


class _LandingClient:
    """Answers the land command; its vehicle is down and disarmed after a few polls, the
    simulator's crash said on the truth link while it lands (``crash_while_landing``) and in
    its answer to a state request."""

    truth_sock = object()

    def __init__(self, crash_while_landing: bool, crashed: bool = True) -> None:
        self.state = VehicleState(heartbeat_wall_s=0.0)
        self.state.base_mode = int(mav.MAV_MODE_FLAG_SAFETY_ARMED)
        self.state.custom_mode = px4_modes.encode_custom_mode(px4_modes.MainMode.AUTO,
                                                              px4_modes.AutoSubMode.LAND)
        self.state.landed_state = int(mav.MAV_LANDED_STATE_IN_AIR)
        self.listeners: list[Any] = []
        self.batch_listeners: list[Any] = []
        self.flow_lead_s = 0.0  # flow control off: no credit, no cover (GcsClient's answers)
        self.flow_cover_s = math.inf
        self.clock_hold_s: float | None = None  # no clock held (GcsClient.clock_hold_s)
        self.pump: Any = None
        self.rx_messages = self.times_rejected = self.truth_foreign = 0
        self.crash_while_landing, self.crashed = crash_while_landing, crashed
        self.polls = 0
        self.state_requests = 0

    def _say(self, text: str) -> None:
        msg = mav.MAVLink_statustext_message(mav.MAV_SEVERITY_CRITICAL, text.encode())
        for listener in list(self.listeners):
            listener(msg, LINK_TRUTH)

    def land(self, **_: Any) -> int:
        return 0

    def poll(self, _timeout_s: float) -> None:
        self.polls += 1
        if self.polls == 3:  # touchdown
            if self.crashed and self.crash_while_landing:
                self._say(TIP_OVER)
            self.state.base_mode = 0
            self.state.landed_state = int(mav.MAV_LANDED_STATE_ON_GROUND)

    def request_simulator_state(self, _timeout_s: float, _check: Any = None) -> bool:
        self.state_requests += 1
        if self.crashed:
            self._say("crashed at 48.123 s: tipped over: touchdown at 66.8 deg")
        return True

    def end_flow_control(self) -> None:
        pass

    def flow_lead_now_s(self) -> float:
        return 0.0


@pytest.fixture
def no_flight_phases(monkeypatch: pytest.MonkeyPatch) -> None:
    """The phases before the landing do nothing: the failsafe took the vehicle out of
    offboard, and it is landing when the flight's time is up."""
    for name in ("wait_ready", "arm_and_hold", "start_trajectory", "fly_to_end"):
        monkeypatch.setattr(flight_mod._Flight, name, lambda self: None)
    monkeypatch.setattr(flight_mod._Flight, "fence", lambda self: 0.0)


SPEC = FlightSpec(trajectory="hover", duration_s=1.0, ground=True)


@pytest.mark.usefixtures("no_flight_phases")
@pytest.mark.parametrize("while_landing", [True, False], ids=["said-landing", "state-answer"])
def test_a_crash_at_the_touchdown_is_the_outcome(while_landing: bool) -> None:
    client = _LandingClient(crash_while_landing=while_landing)
    out = fly(client, SPEC, FlyOptions(land_timeout_s=30.0))  # type: ignore[arg-type]
    assert out.crashed and "tipped over" in out.crash_reason
    assert not out.landed and not out.offboard_lost


@pytest.mark.usefixtures("no_flight_phases")
def test_a_landing_without_a_crash_is_landed() -> None:
    client = _LandingClient(crash_while_landing=False, crashed=False)
    out = fly(client, SPEC, FlyOptions(land_timeout_s=30.0))  # type: ignore[arg-type]
    assert out.landed and not out.crashed and out.crash_reason == ""
    assert client.state_requests == 1

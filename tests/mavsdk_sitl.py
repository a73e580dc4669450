"""MAVSDK system tests' shared pieces: a simulator and an autopilot started as a user starts PX4
SITL, MAVSDK connected to the autopilot's API port as a ground station, and the waits the
tests use (generous: none depends on how fast the machine is)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from procs import start, stop

from protocols.ports import api_remote_port

FIRST_AUTOPILOT_S = 300.0  # (its boot heartbeats come within a second of its start)
ARMABLE_S = 600.0  # a cold numba cache compiles the kernels first: minutes on a loaded machine


def until(cond: Callable[[], bool], timeout_s: float) -> bool:
    """Poll ``cond`` every 0.1 s until it holds (True) or ``timeout_s`` wall seconds pass."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.1)
    return cond()


def try_arm(act: Any) -> bool:
    """``Action.arm`` once; False (after half a second) when the autopilot refused."""
    from mavsdk.plugins.action import ActionError

    try:
        act.arm()
    except ActionError:
        time.sleep(0.5)
        return False
    return True


@contextlib.contextmanager
def mavsdk_vehicle(n: int, sim_args: Sequence[str], ap_args: Sequence[str],
                   armable: bool = True) -> Iterator[Any]:
    """``python -m simulator`` and ``python -m autopilot`` on instance ``n`` with their extra
    arguments, and MAVSDK's ``System`` of the autopilot (with ``armable``: once MAVSDK reads
    it ready to fly, SYS_STATUS's pre-arm health bit). Both processes must exit with code 0
    when stopped."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.telemetry import Telemetry

    sim = start(["-m", "simulator", "--instance", str(n), *sim_args])
    ap = start(["-m", "autopilot", "--instance", str(n), *ap_args])
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(m.add_any_connection(f"udpin://127.0.0.1:{api_remote_port(n)}")) == 0
        system = m.first_autopilot(FIRST_AUTOPILOT_S)
        assert system is not None, "MAVSDK found no autopilot"
        if armable:
            tel = Telemetry(system)
            assert until(lambda: tel.health().is_armable, ARMABLE_S), "never armable"
        yield system
    finally:
        assert stop(ap) == 0
        assert stop(sim) == 0

"""MAVSDK system tests' shared pieces: a simulator and an autopilot started as a user starts PX4
SITL, MAVSDK connected to the autopilot's API port as a ground station, and the waits the
tests use (generous: none depends on how fast the machine is).

A wait ends at the state it waits for; its wall-clock bound (``WAIT_S``) only bounds a dead
process, and a state the flight passes through is read by subscription (``flight_modes``),
not by a poll that a starved test thread may miss. MAVSDK's own wall-clock timeouts (a command,
a parameter, a mission transfer: 0.5 s a try by default) are ``MAVSDK_TIMEOUT_S``."""

from __future__ import annotations

import contextlib
import ctypes
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from procs import start, stop

from protocols.ports import api_remote_port

FIRST_AUTOPILOT_S = 300.0  # (its boot heartbeats come within a second of its start)
ARMABLE_S = 600.0  # a cold numba cache compiles the kernels first: minutes on a loaded machine
WAIT_S = 120.0  # a state a live pair reaches within seconds of its clock
MAVSDK_TIMEOUT_S = 5.0  # a try of MAVSDK's (a live pair answers within milliseconds)


def until(cond: Callable[[], bool], timeout_s: float = WAIT_S) -> bool:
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
def flight_modes(tel: Any) -> Iterator[list[Any]]:
    """Every flight mode MAVSDK reads while inside, in order (a subscription of ``tel``, the
    Telemetry plugin)."""
    seen: list[Any] = []
    sub = tel.subscribe_flight_mode(lambda mode, _: seen.append(mode))
    try:
        yield seen
    finally:
        tel.unsubscribe_flight_mode(sub)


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
    # (the binding has no method for it: the C library's ``mavsdk_set_timeout_s(mavsdk_t,
    # double)``, Mavsdk::set_timeout_s, on its handle)
    set_timeout_s = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_double)(
        ("mavsdk_set_timeout_s", m._lib))
    set_timeout_s(m._handle, MAVSDK_TIMEOUT_S)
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

"""UDP ports of every link, following PX4 SITL, offset by ``--instance N``.

| link                                   | PX4 SITL          | here                  |
|----------------------------------------|-------------------|-----------------------|
| simulator <-> autopilot (HIL messages) | 4560 + N          | simulator binds 4560+N |
| autopilot -> ground station            | 18570+N -> 14550  | binds 18570+N, sends to 14550+N |
| autopilot -> offboard API (MAVSDK)     | 14580+N -> 14540+N | binds 14580+N, sends to 14540+N |
| simulator ground truth -> ground station | (gz topics)     | sends to 24560+N      |

The autopilot also answers whoever talks to its bound ports (MAVProxy, a pymavlink script).
"""

from __future__ import annotations

import socket

LOCALHOST = "127.0.0.1"
MAX_INSTANCE = 999


def _check(instance: int) -> int:
    if not (isinstance(instance, int) and 0 <= instance <= MAX_INSTANCE):
        raise ValueError(f"instance must be an integer in [0, {MAX_INSTANCE}], got {instance!r}")
    return instance


def simulator_port(instance: int) -> int:
    return 4560 + _check(instance)


def gcs_remote_port(instance: int) -> int:
    return 14550 + _check(instance)


def gcs_local_port(instance: int) -> int:
    return 18570 + _check(instance)


def api_remote_port(instance: int) -> int:
    return 14540 + _check(instance)


def api_local_port(instance: int) -> int:
    return 14580 + _check(instance)


def truth_port(instance: int) -> int:
    return 24560 + _check(instance)


def instance_ports(instance: int) -> tuple[int, ...]:
    """Every UDP port an instance binds on this machine (simulator, autopilot, ground station)."""
    return (simulator_port(instance), gcs_local_port(instance), api_local_port(instance),
            gcs_remote_port(instance), api_remote_port(instance), truth_port(instance))


def instance_is_free(instance: int, host: str = LOCALHOST) -> bool:
    """True when none of the instance's ports is bound on ``host`` right now."""
    socks = []
    try:
        for port in instance_ports(instance):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


def find_free_instance(start: int = 0, host: str = LOCALHOST) -> int:
    """The first instance from ``start`` whose ports are all free (racy by nature: the
    processes bind them a moment later; callers retry on a bind failure)."""
    for n in range(_check(start), MAX_INSTANCE + 1):
        if instance_is_free(n, host):
            return n
    raise RuntimeError("no free SITL instance")

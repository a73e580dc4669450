"""Argument types shared by the command lines of the three processes: one check, one message.

Each raises ``argparse.ArgumentTypeError`` with a one-line reason, so a bad option is a clear
error (exit 2) before anything starts.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from protocols.ports import MAX_INSTANCE

if TYPE_CHECKING:  # (protocols.units imports numpy: kept off the boot announcer's path)
    from protocols.units import Home


def finite_number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def positive_number(text: str) -> float:
    value = finite_number(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return value


def number_in(lo: float, hi: float) -> Callable[[str], float]:
    """An argparse ``type``: a finite number in [lo, hi] (a control rate of 1e308 Hz would
    never finish its first period)."""
    def parse(text: str) -> float:
        value = finite_number(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo:g}, {hi:g}], got {text!r}")
        return value

    parse.__name__ = f"number in [{lo:g}, {hi:g}]"
    return parse


def non_negative_number(text: str) -> float:
    """A finite number >= 0 (argparse ``type``)."""
    x = finite_number(text)
    if x < 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return x


def instance_number(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= value <= MAX_INSTANCE:
        raise argparse.ArgumentTypeError(f"must be in [0, {MAX_INSTANCE}], got {text!r}")
    return value


def vector3(text: str) -> tuple[float, float, float]:
    """Three comma-separated finite numbers, e.g. ``0.02,0.03,0.04``."""
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers, got {text!r}")
    a, b, c = (finite_number(p) for p in parts)
    return (a, b, c)


def rt_priority(text: str) -> int:
    """``--rt-priority``: 0 (off) or a SCHED_FIFO priority in [1, 99]."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"must be 0 (off) or in [1, 99], got {text!r}")
    return value


HOME_HELP = ("home of the local NED frame, LAT,LON,ALT (deg, deg, m AMSL; a negative LAT as "
             "--home=-33.9,151.2,100); default: $PX4_HOME_LAT, $PX4_HOME_LON, $PX4_HOME_ALT "
             "where set, else PX4 SITL's (47.397742, 8.545594, 488). Simulator and autopilot "
             "need the same one")


def home_option(text: str) -> Home:
    """``--home LAT,LON,ALT`` (``protocols.units.parse_home``)."""
    from protocols.units import parse_home

    try:
        return parse_home(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None

"""Option types of the simulator's scenario settings, shared by ``python -m simulator`` and the
ground station's runners (``gcs.lab.scenarios``): one check, one message each.

Each raises ``argparse.ArgumentTypeError`` with a one-line reason (argparse makes it exit 2).
"""

from __future__ import annotations

import argparse
import math

from protocols.cli_args import vector3

MAX_WIND_M_S = 100.0
"""Largest steady wind component, m/s (NED)."""
MAX_SIM_TIME_S = 1.0e7
"""The simulator's longest run, s of sim time (116 days: frame times stay exact integers of us);
a GPS loss window ends by it."""


def wind_ned(text: str) -> tuple[float, float, float]:
    """``--wind-ned vn,ve,vd``: three finite numbers, m/s, each within +-MAX_WIND_M_S."""
    v = vector3(text)
    if any(abs(x) > MAX_WIND_M_S for x in v):
        raise argparse.ArgumentTypeError(
            f"each component must be in [-{MAX_WIND_M_S:g}, {MAX_WIND_M_S:g}] m/s, got {text!r}")
    return v


def gps_loss(text: str) -> tuple[float, float]:
    """``--gps-loss START,DURATION``: seconds (after arming, or of sim time: the simulator's
    ``--gps-loss-from``), START >= 0, DURATION > 0, the window ending by MAX_SIM_TIME_S."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected START,DURATION in s, got {text!r}")
    try:
        start, duration = (float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START,DURATION in s, got {text!r}") from None
    if not (math.isfinite(start) and math.isfinite(duration) and start >= 0.0
            and duration > 0.0 and start + duration <= MAX_SIM_TIME_S):
        raise argparse.ArgumentTypeError(
            f"START must be >= 0 and DURATION > 0 s, ending by {MAX_SIM_TIME_S:g} s, got "
            f"{text!r}")
    return start, duration

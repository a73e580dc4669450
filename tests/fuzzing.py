"""What the fuzz tests (tests/test_fuzz_*.py) share: Hypothesis profiles, the count of inputs
tried, CRC-valid MAVLink frames with arbitrary payloads, and strategies for wire values.

Profiles (Hypothesis's own): ``eulerfl-fuzz-ci`` (the default: 100-300 examples a test, about
30 s of CPU for the whole fuzz ring) and ``eulerfl-fuzz-long`` (``EULERFL_FUZZ=long``:
``LONG_FACTOR`` times as many). Both bound a run by its number of examples, never by a
deadline. Every fuzz test calls ``tried()`` once per input; ``tests/conftest.py`` prints the
counts at the end of the run.
"""

from __future__ import annotations

import math
import os
import struct
import sys
from collections import Counter

from fastcrc.crc16 import mcrf4xx
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

LONG = os.environ.get("EULERFL_FUZZ", "") == "long"
LONG_FACTOR = 20
"""``EULERFL_FUZZ=long`` runs this many times the examples of each test."""

_COMMON = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                      HealthCheck.data_too_large,
                                                      HealthCheck.filter_too_much])
# ci: the same inputs every run (a verdict a rerun reproduces); long: new ones each run, and
# a failure found is kept in Hypothesis's example database and tried first the next time
settings.register_profile("eulerfl-fuzz-ci", max_examples=300, derandomize=True,
                          **_COMMON)  # type: ignore[arg-type]
settings.register_profile("eulerfl-fuzz-long", max_examples=300 * LONG_FACTOR,
                          **_COMMON)  # type: ignore[arg-type]
PROFILE = "eulerfl-fuzz-long" if LONG else "eulerfl-fuzz-ci"


def fuzz(ci_examples: int = 300) -> settings:
    """The profile's settings with ``ci_examples`` examples (times ``LONG_FACTOR`` when long)."""
    n = ci_examples * LONG_FACTOR if LONG else ci_examples
    return settings(settings.get_profile(PROFILE), max_examples=n)


TRIED: Counter[str] = Counter()
"""Inputs tried per fuzz test (module::test), every call Hypothesis made (shrinking included)."""


def tried() -> None:
    """Count one input for the calling test."""
    f = sys._getframe(1)
    module = os.path.basename(f.f_code.co_filename)
    TRIED[f"{module}::{f.f_code.co_name}"] += 1


# --- frames ------------------------------------------------------------------------------------

def frame_v2(msgid: int, crc_extra: int, payload: bytes, *, seq: int = 0, sysid: int = 1,
             compid: int = 1, signed: bool = False, signature: bytes = bytes(13)) -> bytes:
    """A MAVLink 2 frame of ``payload`` (any length 0-255, taken as it is) with a good CRC."""
    flags = 1 if signed else 0
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), flags, 0, seq & 0xFF, sysid, compid,
                      msgid & 0xFFFF, msgid >> 16)
    body = hdr + payload
    crc = mcrf4xx(bytes((crc_extra,)), mcrf4xx(body[1:]))
    return body + struct.pack("<H", crc) + (signature if signed else b"")


def frame_v1(msgid: int, crc_extra: int, payload: bytes, *, seq: int = 0, sysid: int = 1,
             compid: int = 1) -> bytes:
    """A MAVLink 1 frame of ``payload`` with a good CRC."""
    body = struct.pack("<BBBBBB", 0xFE, len(payload), seq & 0xFF, sysid, compid, msgid & 0xFF)
    body += payload
    crc = mcrf4xx(bytes((crc_extra,)), mcrf4xx(body[1:]))
    return body + struct.pack("<H", crc)


# --- wire values -------------------------------------------------------------------------------

F32_MAX = 3.4028234663852886e38
EXTREMES = [0.0, -0.0, math.nan, math.inf, -math.inf, F32_MAX, -F32_MAX, 1e-45, 3e38, -3e38,
            1e9, -1e9, 1e6, 1.0, -1.0]


def f32s() -> st.SearchStrategy[float]:
    """Any float32 value (NaN and infinities too), with the extremes drawn often."""
    return st.one_of(st.sampled_from(EXTREMES), st.floats(width=32),
                     st.floats(-2000.0, 2000.0, width=32))


def f64s() -> st.SearchStrategy[float]:
    return st.one_of(st.sampled_from(EXTREMES + [1e308, -1e308]), st.floats(),
                     st.floats(-2000.0, 2000.0))


_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
    "uint8_t_mavlink_version": (0, 2**8 - 1),
}


def ints_of(ctype: str) -> st.SearchStrategy[int]:
    lo, hi = _INT_RANGES[ctype]
    return st.one_of(st.sampled_from(sorted({lo, hi, 0, 1, min(hi, 2), max(lo, -1)})),
                     st.integers(lo, hi))


def field_values(cls: object, overrides: dict[str, st.SearchStrategy[object]] | None = None
                 ) -> st.SearchStrategy[list[object]]:
    """Arbitrary values of every field of the pymavlink message class ``cls``, in its
    constructor's order (``fieldnames``); ``overrides`` replaces a field's strategy."""
    overrides = overrides or {}
    parts: list[st.SearchStrategy[object]] = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths,  # type: ignore[attr-defined]
                       strict=True))  # (array_lengths is in wire order)
    for name, ctype in zip(cls.fieldnames, cls.fieldtypes, strict=True):  # type: ignore[attr-defined]
        n = lengths[name]
        if name in overrides:
            parts.append(overrides[name])
            continue
        if ctype == "char":
            parts.append(st.binary(max_size=max(n, 1)))
            continue
        one: st.SearchStrategy[object] = (
            f32s() if ctype == "float" else f64s() if ctype == "double" else ints_of(ctype))
        parts.append(st.lists(one, min_size=n, max_size=n) if n else one)
    return st.tuples(*parts).map(list)

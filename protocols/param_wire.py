"""The parameter protocol's wire encoding, shared by the autopilot and the ground station.

MAVLink parameter protocol, https://mavlink.io/en/services/parameter.html:
- ``param_id``: 16 bytes, NUL-padded; a 16-character name has no terminating NUL.
- ``param_value`` is a 4-byte float field for every type. REAL32 parameters carry their value.
  INT32 parameters use the *bytewise* encoding PX4 uses and announces with
  MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE: the little-endian bytes of the int32 are put in
  the float field unchanged (int 1 travels as the float whose bit pattern is 0x00000001, a
  denormal), *not* C-cast to 1.0 (ArduPilot's MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST).
  ``wire_float`` gives the Python float to hand to pymavlink, ``wire_bytes`` the 4 bytes.
  Caveat: int32 bit patterns that are signalling NaNs (0x7F800001..0x7FBFFFFF and
  0xFF800001..0xFFBFFFFF) can be quieted by float conversion (``SNAN_INT32_RANGES``): every
  INT32 range the autopilot declares is far from them (its ``ParamSpec`` checks), so the float
  path is exact for its parameters.
"""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import common as mav

REAL32 = int(mav.MAV_PARAM_TYPE_REAL32)
INT32 = int(mav.MAV_PARAM_TYPE_INT32)
PARAM_ID_LEN = 16

ParamValueT = float | int


class ParamWireError(ValueError):
    """A parameter name or type that has no wire encoding; the message says why."""


def f32(x: float) -> float:
    """``x`` rounded to IEEE single precision (what a REAL32 parameter can hold)."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


SNAN_INT32_RANGES = ((-8388607, -4194305), (2139095041, 2143289343))
"""int32 values whose bit patterns are signalling NaNs as float32 (0xFF800001..0xFFBFFFFF and
0x7F800001..0x7FBFFFFF): a float round trip may quiet them, so no INT32 range may reach them."""


def encode_param_id(name: str) -> bytes:
    """16 bytes: the ASCII name, NUL-padded (no NUL when the name is exactly 16 chars)."""
    raw = name.encode("ascii")
    if len(raw) > PARAM_ID_LEN:
        raise ParamWireError(f"param id {name!r} is longer than {PARAM_ID_LEN} characters")
    return raw.ljust(PARAM_ID_LEN, b"\0")


def decode_param_id(raw: bytes | str) -> str:
    """The name in a received param_id (bytes or pymavlink's str), cut at the first NUL."""
    if isinstance(raw, str):
        raw = raw.encode("ascii", errors="replace")
    return raw[:PARAM_ID_LEN].split(b"\0", 1)[0].decode("ascii", errors="replace")


def wire_bytes(value: ParamValueT, param_type: int) -> bytes:
    """The 4 little-endian bytes of the param_value field; ParamWireError for a value the
    type cannot hold (NaN, infinite, beyond float32, a fraction or beyond int32 for INT32)."""
    if not math.isfinite(value):
        raise ParamWireError(f"value {value!r} is not a finite number")
    if param_type == INT32:
        if value != int(value) or not -(2**31) <= value < 2**31:
            raise ParamWireError(f"value {value!r} is not an int32 (INT32 parameter)")
        return struct.pack("<i", int(value))
    if param_type == REAL32:
        try:
            return struct.pack("<f", float(value))
        except OverflowError:
            raise ParamWireError(f"value {value!r} is beyond float32 (REAL32 parameter)") from None
    raise ParamWireError(f"unsupported param type {param_type}")


def wire_float(value: ParamValueT, param_type: int) -> float:
    """The param_value float to give pymavlink (bytewise for INT32)."""
    return float(struct.unpack("<f", wire_bytes(value, param_type))[0])


def value_from_wire(param_value: float | bytes, param_type: int) -> ParamValueT:
    """Decode a received param_value (pymavlink float or the raw 4 bytes)."""
    raw = param_value if isinstance(param_value, bytes) else struct.pack("<f", param_value)
    if param_type == INT32:
        return int(struct.unpack("<i", raw)[0])
    if param_type == REAL32:
        return float(struct.unpack("<f", raw)[0])
    raise ParamWireError(f"unsupported param type {param_type}")

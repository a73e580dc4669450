"""The MAVLink 2 frame around a packed payload: header, CRC-16/MCRF4XX with the message's
CRC_EXTRA. No IO, and nothing heavier than ``struct`` and fastcrc to import, so a process can
talk before its codec (the generated dialect, numba) has loaded: ``autopilot.boot``.

``protocols.mavlink.MavCodec`` frames every message it packs here too.
"""

from __future__ import annotations

import struct

# pymavlink uses fastcrc too whenever it is importable (its generated x25crc checks for it).
from fastcrc.crc16 import mcrf4xx as _mcrf4xx

STX_V2 = 0xFD
_HDR_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def frame_v2(msgid: int, crc_extra: int, payload: bytes, seq: int, system_id: int,
             component_id: int) -> bytes:
    """One unsigned MAVLink 2 frame of ``payload`` (fields in wire order). Trailing zero bytes
    of the payload are dropped, at least one kept, as MAVLink 2 and pymavlink do."""
    payload = payload.rstrip(b"\x00") or b"\x00"
    frame = _HDR_V2.pack(STX_V2, len(payload), 0, 0, seq & 0xFF, system_id, component_id,
                         msgid & 0xFFFF, msgid >> 16) + payload
    crc = _mcrf4xx(bytes((crc_extra,)), _mcrf4xx(frame[1:]))
    return frame + _CRC.pack(crc)

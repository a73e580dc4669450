"""The autopilot's telemetry datagrams to its ground links (``autopilot.loop.Loop._send_out``):
the messages of one tick go to a peer that talks to us in one datagram (up to
``MAX_DATAGRAM`` bytes), a reply goes after the telemetry before it, and the peers that never
talked to us keep theirs packed until the housekeeping pass."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from autopilot.loop import MAX_DATAGRAM, Loop

HEARD = ("127.0.0.1", 14550)
SILENT = ("127.0.0.1", 14540)



def _loop(cap: int = MAX_DATAGRAM) -> tuple[Any, list[tuple[tuple[str, int], bytes]]]:
    sent: list[tuple[tuple[str, int], bytes]] = []
    fake: Any = SimpleNamespace(
        _heard_targets=[(None, HEARD)], _silent_targets=[(None, SILENT)],
        _silent=np.zeros(cap, np.uint8), _silent_len=0, socks={0: None},
        _send=lambda sock, data, addr: sent.append((addr, bytes(data))))
    fake._send_heard = lambda data: Loop._send_heard(fake, data)
    fake._flush_silent = lambda: Loop._flush_silent(fake)
    return fake, sent


def test_a_ticks_telemetry_is_one_datagram_to_a_heard_peer() -> None:
    fake, sent = _loop()
    frames = [bytes([0xFD, k]) * 20 for k in range(4)]
    Loop._send_out(fake, [(None, f) for f in frames])
    assert sent == [(HEARD, b"".join(frames))]  # the silent peer's wait in the buffer
    assert fake._silent_len == sum(len(f) for f in frames)


def test_a_reply_goes_after_the_telemetry_before_it() -> None:
    fake, sent = _loop()
    out = [(None, b"t1" * 10), (None, b"t2" * 10), ((0, HEARD), b"ack"), (None, b"t3" * 10)]
    Loop._send_out(fake, out)
    assert sent == [(HEARD, b"t1" * 10 + b"t2" * 10), (HEARD, b"ack"), (HEARD, b"t3" * 10)]


def test_datagrams_stay_under_the_limit_and_frames_whole() -> None:
    fake, sent = _loop()
    frames = [bytes([k]) * 500 for k in range(5)]
    Loop._send_out(fake, [(None, f) for f in frames])
    heard = [d for a, d in sent if a == HEARD]
    assert [len(d) for d in heard] == [1000, 1000, 500]
    assert b"".join(heard) == b"".join(frames)


def test_no_packing_buffer_is_one_datagram_a_message() -> None:
    fake, sent = _loop(cap=0)
    Loop._send_out(fake, [(None, b"a" * 5), (None, b"b" * 5)])
    assert sorted(sent) == sorted([(HEARD, b"a" * 5), (SILENT, b"a" * 5), (HEARD, b"b" * 5),
                                   (SILENT, b"b" * 5)])

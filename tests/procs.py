"""Starting and stopping the real processes in system tests (one helper for every test file),
and a fake autopilot that answers a real simulator loop on loopback."""

from __future__ import annotations

import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common

from protocols.dialect import eulerfl as dialect
from protocols.mavlink import HilSensor, MavCodec

ROOT = Path(__file__).resolve().parents[1]


def start(args: list[str]) -> subprocess.Popen[bytes]:
    """``python <args>`` from the repository root, output captured."""
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)


def stop(p: subprocess.Popen[bytes], timeout: float = 60.0) -> int:
    """SIGINT, then the exit code; killed (and -999) if it does not exit within ``timeout``
    (generous: a process starved of CPU saves its parameters and statistics first)."""
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        return -999


def wait_autopilot(conn: Any, timeout: float = 300.0, ready: bool = False) -> Any:
    """pymavlink's ``wait_heartbeat`` until the autopilot's loop runs (a heartbeat with a mode:
    while it loads, ``autopilot.boot`` sends MAV_STATE_BOOT ones without), and with ``ready``
    until it can arm (MAV_STATE_BOOT no more); the heartbeat, or None after ``timeout``
    (generous: a first run compiles the kernels, minutes on a loaded machine)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        hb = conn.wait_heartbeat(timeout=max(0.1, deadline - time.monotonic()))
        if hb is None or not hb.base_mode & common.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            continue
        if not ready or hb.system_status != common.MAV_STATE_BOOT:
            return hb
    return None


class AnsweringAutopilot(threading.Thread):
    """A fake autopilot on a loopback socket of its own: HEARTBEATs to ``sim_addr`` until the
    first datagram comes, then each new HIL_SENSOR frame (by its time; a resend is not new)
    answered once with ``reply(codec, time_usec)``. Keeps every datagram (``received``) and the
    (monotonic time, frame time) of each frame it answered (``frames``); ``done.set()`` stops
    it, and so does the first frame at or past ``until_usec`` (not answered: it falls silent)."""

    def __init__(self, sim_addr: tuple[str, int],
                 reply: Callable[[MavCodec, int], bytes], until_usec: int | None = None) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sim_addr, self.reply, self.until_usec = sim_addr, reply, until_usec
        self.received: list[bytes] = []
        self.frames: list[tuple[float, int]] = []
        self.done = threading.Event()

    def run(self) -> None:
        codec = MavCodec(1, 1)
        hb = codec.heartbeat(autopilot=dialect.MAV_AUTOPILOT_PX4)
        last = -1
        while not self.done.is_set():
            if not self.received:
                self.sock.sendto(hb, self.sim_addr)
            if not select.select([self.sock], [], [], 0.02)[0]:
                continue
            data = self.sock.recv(65535)
            self.received.append(data)
            t = next(m.time_usec for m in codec.parse_si(data) if type(m) is HilSensor)
            if t <= last:
                continue
            if self.until_usec is not None and t >= self.until_usec:
                self.done.set()
                return
            last = t
            self.frames.append((time.monotonic(), t))
            self.sock.sendto(self.reply(codec, t), self.sim_addr)


class Gcs:
    """A ground station in memory: pymavlink's encoder (sys 255 / comp 190) and a parser for
    the autopilot's replies (``GcsLink.handle`` / ``poll`` output)."""

    def __init__(self) -> None:
        self.mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = MavCodec(255, 190)

    def enc(self, msg: Any) -> bytes:
        b: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return b

    def parse(self, out: list[tuple[Any, bytes]]) -> list[Any]:
        return [m for _, b in out for m in self.rx.parse(b)]

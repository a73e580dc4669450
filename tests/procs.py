"""Starting and stopping the real processes in system tests (one helper for every test file)."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def start(args: list[str]) -> subprocess.Popen[bytes]:
    """``python <args>`` from the repository root, output captured."""
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)


def stop(p: subprocess.Popen[bytes], timeout: float = 5.0) -> int:
    """SIGINT, then the exit code; killed (and -999) if it does not exit within ``timeout``."""
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        return -999

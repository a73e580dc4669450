"""The closed x/y loop through the two processes in lockstep (system test: real processes).

``gcs demo --xy-loop closed`` with ideal measurements (the truth estimator flies on the wire's
HIL_STATE_QUATERNION, x/y quantized to ~1.1 cm), the paper's -20 % model error and wind
moments, 20 s. Measured over 40 s: horizontal tracking error rms 3.3 mm, max 1.9 cm (open
loop in the same flight: rms 9.2 cm, max 15 cm); bound here: rms below 1 cm, and the summary
says the flight was closed and keeps the observer's comparison."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from protocols import ports

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.system


def _paper_without_rotor_drag(tmp_path: Path) -> Path:
    """The paper preset as the paper models it (no rotor drag: the bound above was measured
    so, and the outer loop does not model the drag), as a preset file for ``--vehicle``."""
    text = (REPO / "protocols" / "presets" / "paper.toml").read_text()
    lines = [("drag_coefficient = 0.0" if ln.startswith("drag_coefficient") else ln)
             for ln in text.splitlines()]
    assert "drag_coefficient = 0.0" in lines
    path = tmp_path / "paper-no-drag.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_closed_loop_holds_the_helix_through_the_two_processes(tmp_path: Path) -> None:
    out = tmp_path / "closed"
    cmd = [sys.executable, "-m", "gcs", "demo", "--out", str(out), "--no-figures",
           "--vehicle", str(_paper_without_rotor_drag(tmp_path)),
           "--scenario", "uncertain", "--wind-moment", "0.02,0.03,0.04", "--adaptive",
           "--duration", "20", "--rate", "250", "--sensors", "ideal", "--estimator", "truth",
           "--ground", "--xy-loop", "closed", "--instance", str(ports.find_free_instance(70))]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["spec"]["xy_loop"] == "closed" and not s["crashed"]
    c = s["comparison"]
    assert c["tracking"]["horizontal"]["rms"] < 0.01
    assert c["observer_vs_truth"]["horizontal"]["max_abs"] > 0.01  # the observer still drifts

"""An autopilot that crashes while it boots is reported as that crash, not as silence: by
``gcs demo`` (which started it) with its exit code and stderr."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from procs import ROOT

# on PYTHONPATH: every Python process started with it fails to import autopilot.loop (the
# autopilot's import after its boot announcer started), as a missing dependency would
BLOCK = textwrap.dedent("""
    import sys

    class _Missing:
        def find_spec(self, name, path=None, target=None):
            if name == "autopilot.loop":
                raise ImportError("No module named 'missing_dependency'")
            return None

    sys.meta_path.insert(0, _Missing())
""")


@pytest.mark.system
def test_demo_reports_the_autopilot_that_crashed_while_booting(tmp_path: Path) -> None:
    (tmp_path / "block").mkdir()
    (tmp_path / "block" / "sitecustomize.py").write_text(BLOCK)
    env = dict(os.environ, PYTHONPATH=str(tmp_path / "block"))
    got = subprocess.run([sys.executable, "-m", "gcs", "demo", "--duration", "2", "--sensors",
                          "ideal", "--estimator", "truth", "--no-rrd", "--out",
                          str(tmp_path / "out")], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=900)
    assert got.returncode != 0
    assert "autopilot exited with code 1" in got.stderr
    assert got.stderr.rstrip().endswith("ImportError: No module named 'missing_dependency'")
    assert "HEARTBEAT" not in got.stderr

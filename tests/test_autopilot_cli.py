"""``python -m autopilot`` given bad options or files: one line on stderr, exit code 2, before
anything starts (issue 10: ``mass = true`` flew as 1 kg, an unreadable vehicle file and
out-of-range options ended in tracebacks or ran)."""

from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import pytest

from protocols import ports
from protocols.vehicle import PRESET_DIR

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.system


def _run(*args: str) -> tuple[int, str]:
    """(a free instance: a bad input taken would run, not fail on a port in use)"""
    n = str(ports.find_free_instance(random.randint(100, 400)))
    try:
        r = subprocess.run([sys.executable, "-m", "autopilot", "--instance", n, *args],
                           cwd=ROOT, capture_output=True, timeout=120)
    except subprocess.TimeoutExpired:
        return -1, "still running: the bad input was taken"
    return r.returncode, r.stderr.decode()


def _vehicle(tmp_path: Path, name: str, edit: tuple[str, str] | None,
             raw: bytes | None = None) -> str:
    f = tmp_path / name
    if raw is not None:
        f.write_bytes(raw)
    else:
        text = (PRESET_DIR / "paper.toml").read_text()
        assert edit is not None and edit[0] in text
        f.write_text(text.replace(*edit, 1))
    return str(f)


@pytest.mark.parametrize(("args", "words"), [
    (("--rate", "1e308"), "--rate"),
    (("--rate", "nan"), "--rate"),
    (("--model-scale", "1e308"), "--model-scale"),
    (("--instance", "-1"), "--instance"),  # (the last --instance counts)
])
def test_out_of_range_option(args: tuple[str, ...], words: str) -> None:
    rc, err = _run(*args)
    assert rc == 2 and err.count("\n") == 1 and words in err, err


def test_bad_vehicle_files(tmp_path: Path) -> None:
    mass = next(line for line in (PRESET_DIR / "paper.toml").read_text().splitlines()
                if line.startswith("mass"))
    for path in (_vehicle(tmp_path, "bool.toml", (mass, "mass = true")),
                 _vehicle(tmp_path, "binary.toml", None, raw=b"mass = \xff\xfe\n"),
                 str(tmp_path)):
        rc, err = _run("--vehicle", path)
        assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err


def test_bad_params_files(tmp_path: Path) -> None:
    bad = tmp_path / "p.json"
    bad.write_text('{"format": "eulerfl-params", "params": {')  # truncated
    binary = tmp_path / "b.json"
    binary.write_bytes(b"\xff\xfe\x00")
    other = tmp_path / "o.json"
    other.write_text("[1, 2, 3]")
    for path in (bad, binary, other, tmp_path):
        rc, err = _run("--params", str(path))
        assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err

"""The project's MAVLink dialect: ``eulerfl.xml`` (common + WIND_MOMENT_ESTIMATE 42500,
EULERFL_CONTROL 42501, SIM_CLOCK_CONSUMED 42502, SIM_CLOCK_HOLD 42503).

``eulerfl.py`` beside this file is generated from the XML by pymavlink's mavgen (MAVLink 2.0,
Python) and committed; ``tests/test_mavlink_wire.py`` regenerates it and checks that it has not
drifted. Regenerate after editing the XML with::

    python -m protocols.dialect

The included ``common.xml``, ``standard.xml`` and ``minimal.xml`` are vendored copies so that the
generated module depends only on this directory, not on the installed pymavlink's XML.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

DIALECT_DIR = Path(__file__).resolve().parent
XML_PATH = DIALECT_DIR / "eulerfl.xml"
GENERATED_PATH = DIALECT_DIR / "eulerfl.py"
# pymavlink version whose generator wrote the committed module; byte-for-byte regeneration is
# only expected with this version (other versions may format the module differently).
GENERATED_WITH_PYMAVLINK = "2.4.50"

WIND_MOMENT_ESTIMATE_ID = 42500


def generate(output: Path) -> Path:
    """Run mavgen (MAVLink 2.0, Python) on ``eulerfl.xml``; write ``output`` (a ``.py`` path)."""
    from pymavlink.generator import mavgen

    opts = mavgen.Opts(str(output), wire_protocol="2.0", language="Python", validate=True)
    log = io.StringIO()
    with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        ok = mavgen.mavgen(opts, [str(XML_PATH)])
    if ok is False or not output.exists():
        raise RuntimeError(f"mavgen failed on {XML_PATH}:\n{log.getvalue()}")
    return output


def main() -> None:
    """Regenerate the committed module ``eulerfl.py`` from ``eulerfl.xml``."""
    print(f"generated {generate(GENERATED_PATH)}")

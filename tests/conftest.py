"""pytest hooks of the test suite: the count of inputs the fuzz tests tried (tests/fuzzing.py)."""

from __future__ import annotations

from typing import Any


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: Any) -> None:
    import fuzzing  # (tests/ is on the path: the fuzz tests import it the same way)

    if not fuzzing.TRIED:
        return
    tr = terminalreporter
    total = sum(fuzzing.TRIED.values())
    tr.write_sep("-", f"fuzz: {total} inputs tried in {len(fuzzing.TRIED)} tests "
                      f"(profile {fuzzing.PROFILE})")
    for name, n in sorted(fuzzing.TRIED.items()):
        tr.write_line(f"{n:8d}  {name}")

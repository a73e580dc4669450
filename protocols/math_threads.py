"""One BLAS/OpenMP thread for the SITL processes (import and call before numpy is imported).

The simulator and the autopilot multiply 3x3 and 4x4 matrices; OpenBLAS would start a thread
per core on its first call and keep them spinning between calls, on a machine whose cores the
two processes (and a ground station) already use: measured in ``benchmarks/bench_lockstep.py``,
the lockstep pair ran a few per cent faster with one thread. An explicit setting in the
environment wins.
"""

from __future__ import annotations

import os

_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_math_thread() -> None:
    """Ask BLAS/OpenMP for a single thread, unless the environment says otherwise."""
    for name in _VARS:
        os.environ.setdefault(name, "1")

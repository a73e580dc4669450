"""``borrowed(a)``: inside a numba kernel, a view of array ``a`` that carries no reference count.

Every array a kernel binds to a variable (an argument, an inlined callee's parameter, a view
``a[i:j]``) takes a reference on the array's one counter, and gives it back where the variable
dies: an atomic increment and decrement through a runtime call each. numba's pruning pass
removes such pairs within a block or a simple diamond, not across a branchy kernel such as the
controller's tick, so a kernel that calls it once per control tick pays some forty atomic
operations per tick (about a third of ``autopilot.core.euler_fl_core_tick``'s time, measured
in docs/benchmarks.md).

``borrowed(a)`` is ``a`` with the same data, shape and strides but no owner (numba's meminfo
and parent pointers null), so taking and dropping references to it, or to views of it, costs
a null test and no atomic. The caller must hold ``a`` itself for as long as it uses the
borrowed array and must not let the borrowed array escape the kernel (return it, store it
in a longer-lived structure): nothing keeps its memory alive. For a long loop of a kernel
over arrays it owns, as ``gcs.campaign.batch_kernels.fly_one``'s flight.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

_A = TypeVar("_A", bound=np.ndarray)


@intrinsic
def _borrowed(typingctx: Any, a: types.Type) -> Any:
    """``a`` (an array) without an owner: see the module docstring. Kernels only."""
    if not isinstance(a, types.Array):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        view = context.make_array(a)(context, builder, value=args[0])
        view.meminfo = cgutils.get_null_value(view.meminfo.type)
        view.parent = cgutils.get_null_value(view.parent.type)
        return view._getvalue()

    return a(a), codegen


if TYPE_CHECKING:
    def borrowed(a: _A) -> _A:
        """``a`` without an owner (see the module docstring). Kernels only."""
else:
    borrowed = _borrowed

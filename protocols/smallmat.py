"""Allocation-free 3x3 and 4x4 matrix-vector products for the per-tick kernels, each in the
order of the BLAS call that numba (and numpy) makes for the same ``@``, so that replacing ``@``
by one of these keeps every result bit for bit (the golden traces pin them).

The orders (OpenBLAS's ``dgemv`` kernels as numba calls them, checked against ``@`` in
``tests/test_smallmat.py``; ``p_j = M[i, j] x[j]``, ``fma(a, b, c) = a b + c`` rounded once):

- ``M @ x``, ``M`` (3, 3) C-contiguous: ``fma(M[i, 2], x[2], fma(M[i, 0], x[0], p_1))``;
- ``M.T @ x``, ``M`` (3, 3) C-contiguous: ``((0 + p_0) + p_1) + p_2`` (column by column);
- ``M @ x``, ``M`` (4, 4) C-contiguous: ``(p_0 + p_2) + (p_1 + p_3)``.

A ``@`` inside a kernel is a BLAS call and allocates its result (about 0.1 us for a 3x3);
these are a few multiply-adds into a given ``out``.
"""

from __future__ import annotations

from typing import Any

from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from protocols.types import F64Array


@intrinsic
def _fma_intrinsic(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True, inline="always")
def fma(a: float, b: float, c: float) -> float:
    """``a * b + c`` with one rounding (the fused multiply-add a BLAS kernel uses)."""
    return _fma_intrinsic(a, b, c)  # type: ignore[call-arg]


@njit(cache=True, inline="always")
def mat3_vec_into(M: F64Array, x: F64Array, out: F64Array) -> None:
    """``out[:] = M @ x`` for a C-contiguous (3, 3) ``M``, bit for bit (``out`` not ``x``)."""
    r = mat3_vec(_rows(M), x[0], x[1], x[2])
    for i in range(3):
        out[i] = r[i]


@njit(cache=True, inline="always")
def mat3_vec(m: tuple[float, ...], x0: float, x1: float, x2: float
             ) -> tuple[float, float, float]:
    """``M @ x`` of a (3, 3) ``M`` given as a 9-tuple row by row, as ``mat3_vec_into`` (the
    scalars of a kernel: no array, no view)."""
    return (fma(m[2], x2, fma(m[0], x0, m[1] * x1)),
            fma(m[5], x2, fma(m[3], x0, m[4] * x1)),
            fma(m[8], x2, fma(m[6], x0, m[7] * x1)))


@njit(cache=True, inline="always")
def mat3_t_vec_into(M: F64Array, x: F64Array, out: F64Array) -> None:
    """``out[:] = M.T @ x`` for a C-contiguous (3, 3) ``M``, bit for bit (``out`` not ``x``)."""
    r = mat3_t_vec(_rows(M), x[0], x[1], x[2])
    for i in range(3):
        out[i] = r[i]


@njit(cache=True, inline="always")
def mat3_t_vec(m: tuple[float, ...], x0: float, x1: float, x2: float
               ) -> tuple[float, float, float]:
    """``M.T @ x`` of a 9-tuple ``M`` (row by row), as ``mat3_t_vec_into``."""
    return (((0.0 + m[0] * x0) + m[3] * x1) + m[6] * x2,
            ((0.0 + m[1] * x0) + m[4] * x1) + m[7] * x2,
            ((0.0 + m[2] * x0) + m[5] * x1) + m[8] * x2)


@njit(cache=True, inline="always")
def _rows(M: F64Array) -> tuple[float, ...]:
    """A (3, 3) array as a 9-tuple, row by row."""
    return (M[0, 0], M[0, 1], M[0, 2], M[1, 0], M[1, 1], M[1, 2], M[2, 0], M[2, 1], M[2, 2])


@njit(cache=True, inline="always")
def mat4_vec_into(M: F64Array, x: F64Array, out: F64Array) -> None:
    """``out[:] = M @ x`` for a C-contiguous (4, 4) ``M``, bit for bit (``out`` not ``x``)."""
    mat4_flat_vec_into(M.reshape(16), x, out)


@njit(cache=True, inline="always")
def mat4_flat_vec_into(M: F64Array, x: F64Array, out: F64Array) -> None:
    """``mat4_vec_into`` of a (4, 4) matrix held row-major in a (16,) ``M`` (a slice of a
    workspace needs no reshape, which is a call into numba's runtime)."""
    r = mat4_flat_vec_at(M, 0, x[0], x[1], x[2], x[3])
    for i in range(4):
        out[i] = r[i]


@njit(cache=True, inline="always")
def mat4_flat_vec_at(A: F64Array, o: int, x0: float, x1: float, x2: float, x3: float
                     ) -> tuple[float, float, float, float]:
    """``M @ x`` of the (4, 4) matrix ``M`` held row-major in ``A[o:o + 16]``, as
    ``mat4_vec_into`` (no view of ``A``: a kernel's view of a shared array costs two atomic
    reference-count updates)."""
    return ((A[o] * x0 + A[o + 2] * x2) + (A[o + 1] * x1 + A[o + 3] * x3),
            (A[o + 4] * x0 + A[o + 6] * x2) + (A[o + 5] * x1 + A[o + 7] * x3),
            (A[o + 8] * x0 + A[o + 10] * x2) + (A[o + 9] * x1 + A[o + 11] * x3),
            (A[o + 12] * x0 + A[o + 14] * x2) + (A[o + 13] * x1 + A[o + 15] * x3))

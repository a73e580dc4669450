"""``protocols.smallmat``'s products: bit for bit the documented order of sums (checked with
exact rational arithmetic, so the verdict does not depend on the machine's BLAS), and within
rounding of numba's ``@``. On this project's machines the order is OpenBLAS's, so ``@`` is
matched bit for bit there (the golden traces depend on it); another BLAS build may order its
sums differently, which the last test allows for."""

from __future__ import annotations

from collections.abc import Iterator
from fractions import Fraction

import numpy as np
from numba import njit

from protocols.smallmat import fma, mat3_t_vec_into, mat3_vec_into, mat4_vec_into


@njit(cache=True)
def _blas(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    return M @ x


@njit(cache=True)
def _blas_t(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    return M.T @ x


@njit(cache=True)
def _ours(M: np.ndarray, x: np.ndarray, out: np.ndarray, transposed: bool) -> None:
    if M.shape[0] == 4:
        mat4_vec_into(M, x, out)
    elif transposed:
        mat3_t_vec_into(M, x, out)
    else:
        mat3_vec_into(M, x, out)


@njit(cache=True)
def _fma(a: float, b: float, c: float) -> float:
    return fma(a, b, c)


def test_fma_rounds_once() -> None:
    e = 2.0 ** -30
    a = 1.0 + e
    # (1 + e)^2 - (1 + 2e) = e^2 exactly, lost when the product is rounded first
    assert _fma(a, a, -(1.0 + 2.0 * e)) == e * e
    assert a * a - (1.0 + 2.0 * e) == 0.0


def _fma_exact(a: float, b: float, c: float) -> float:
    return float(Fraction(a) * Fraction(b) + Fraction(c))


def _documented(M: np.ndarray, x: np.ndarray, transposed: bool) -> np.ndarray:
    """The orders of protocols.smallmat's docstring, each operation rounded once."""
    n = M.shape[0]
    out = np.empty(n)
    for i in range(n):
        if n == 4:
            p = [M[i, j] * x[j] for j in range(4)]
            out[i] = (p[0] + p[2]) + (p[1] + p[3])
        elif transposed:
            out[i] = ((0.0 + M[0, i] * x[0]) + M[1, i] * x[1]) + M[2, i] * x[2]
        else:
            out[i] = _fma_exact(M[i, 2], x[2], _fma_exact(M[i, 0], x[0], M[i, 1] * x[1]))
    return out


def _cases() -> Iterator[tuple[int, bool, int, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(3)
    for n, transposed in ((3, False), (3, True), (4, False)):
        for k in range(200):
            M = rng.standard_normal((n, n)) * 10.0 ** rng.integers(-3, 4)
            if k % 4 == 0:  # the structural zeros of N, W and the mixer's matrices
                M[rng.integers(0, n), rng.integers(0, n)] = 0.0
            yield n, transposed, k, M, rng.standard_normal(n)


def test_products_follow_the_documented_order_bit_for_bit() -> None:
    for n, transposed, k, M, x in _cases():
        got = np.empty(n)
        _ours(M, x, got, transposed)
        assert np.array_equal(got, _documented(M, x, transposed)), (n, transposed, k)


def test_products_equal_blas_within_rounding() -> None:
    for n, transposed, k, M, x in _cases():
        want = _blas_t(M, x) if transposed else _blas(M, x)
        got = np.empty(n)
        _ours(M, x, got, transposed)
        scale = np.abs(M) @ np.abs(x) if not transposed else np.abs(M).T @ np.abs(x)
        assert np.all(np.abs(got - want) <= 4 * np.finfo(float).eps * scale), (n, transposed, k)

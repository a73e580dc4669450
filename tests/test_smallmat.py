"""``protocols.smallmat``'s products equal numba's ``@`` (the BLAS call) bit for bit."""

from __future__ import annotations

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


def test_products_equal_blas_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    for n, transposed in ((3, False), (3, True), (4, False)):
        for k in range(200):
            M = rng.standard_normal((n, n)) * 10.0 ** rng.integers(-3, 4)
            if k % 4 == 0:  # the structural zeros of N, W and the mixer's matrices
                M[rng.integers(0, n), rng.integers(0, n)] = 0.0
            x = rng.standard_normal(n)
            want = _blas_t(M, x) if transposed else _blas(M, x)
            got = np.empty(n)
            _ours(M, x, got, transposed)
            assert np.array_equal(got, want), (n, transposed, k)

"""``protocols.borrowed.borrowed``: a kernel's view of an array without its reference count,
the same memory (writes reach the owner), shape and strides."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit
from numba.core.errors import TypingError

from protocols.borrowed import borrowed


@njit(cache=True)
def _write_through(a: np.ndarray, b: np.ndarray) -> float:
    """Writes through borrowed views of ``a`` (1-d, and a slice) and ``b`` (2-d, a column)."""
    va, vb = borrowed(a), borrowed(b)
    va[1:3] = 7.0
    for i in range(vb.shape[0]):
        vb[i, 1] = vb[i, 0] + 1.0
    return va.sum() + vb.strides[0]


def test_borrowed_view_writes_into_the_owner() -> None:
    a = np.zeros(4)
    b = np.arange(6.0).reshape(3, 2)
    assert _write_through(a, b) == 14.0 + 16.0  # two 7s; the row stride of b, 2 doubles
    assert a.tolist() == [0.0, 7.0, 7.0, 0.0]
    assert b[:, 1].tolist() == [1.0, 3.0, 5.0]


@njit(cache=True)
def _strided(a: np.ndarray) -> float:
    v = borrowed(a)
    return v[1] + v.shape[0]


def test_borrowed_keeps_a_views_strides() -> None:
    a = np.arange(10.0)
    assert _strided(a[::3]) == 3.0 + 4.0  # the view's second element, its length


@njit
def _not_an_array(x: float) -> float:
    return borrowed(x)  # type: ignore[no-any-return]


def test_borrowed_takes_arrays_only() -> None:
    with pytest.raises(TypingError):
        _not_an_array(1.0)

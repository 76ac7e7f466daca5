"""Gathering rows by index on every core: ``values[index]`` for the large 1-D and 2-D columns of a cloud.

NumPy's fancy indexing runs on one core; a cloud of tens of millions of points selected by
its crop, its GNSS coverage or its reflectance threshold spends seconds there. :func:`take`
gives the same array (values, dtype, shape) from a compiled parallel loop when the input is a
native-endian numeric array and the index a valid integer array, and falls back to NumPy
otherwise (negative or out-of-range indices, masks, small inputs).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["take", "MIN_PARALLEL_ROWS"]

MIN_PARALLEL_ROWS = 1 << 16  #: below this many rows NumPy's own indexing is as fast

#: the unsigned integer of each item width: every column of that width is gathered through its bits
_BITS = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}


@njit(cache=True, parallel=True)
def _take1(src: np.ndarray, idx: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in prange(idx.size):
        out[i] = src[idx[i]]


@njit(cache=True, parallel=True)
def _take2(src: np.ndarray, idx: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in prange(idx.size):
        r = idx[i]
        for j in range(src.shape[1]):
            out[i, j] = src[r, j]


def take(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``values[index]`` (rows), gathered in parallel where that pays."""
    idx = np.asarray(index)
    if (idx.ndim != 1 or idx.dtype.kind not in "iu" or idx.size < MIN_PARALLEL_ROWS or values.ndim not in (1, 2)
            or values.dtype.kind not in "biuf" or not values.dtype.isnative or not values.flags.c_contiguous
            or values.dtype.itemsize not in _BITS):
        return values[idx]
    lo, hi = idx.min(), idx.max()
    if lo < 0 or hi >= values.shape[0]:
        return values[idx]  # NumPy's wrap-around and its IndexError
    idx = idx.astype(np.int64, copy=False)
    out = np.empty((idx.size,) + values.shape[1:], values.dtype)
    bits = _BITS[values.dtype.itemsize]  # rows moved as unsigned words of their width: one kernel a width, not a dtype
    (_take1 if values.ndim == 1 else _take2)(values.view(bits), idx, out.view(bits))
    return out

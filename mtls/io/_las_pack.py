"""Columns to uncompressed LAS point records in one compiled pass per slice.

The inverse of :mod:`mtls.io._las_columns`: X, Y, Z as laspy computes them (``round((x - offset) /
scale)``, rounding half to even, stored as int32), GPS time shifted to adjusted standard time, every
other field copied byte for byte from a column already in the field's dtype, and the return-number
byte set to a constant (return 1 of 1 when the cloud has no return columns). Used by
:func:`mtls.io.las.write_las_chunks` for uncompressed files without bit-field columns; the tests
compare its records with laspy's own setters.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numba
import numpy as np
from numba import njit, prange

__all__ = ["pack_records"]


@njit(cache=True, parallel=True)
def _pack_coords(xyz, a, scales, offsets, rec_x, rec_y, rec_z, rec, t, t_shift, rec_t, bits, bits_at,
                 extremes):  # pragma: no cover - compiled
    m = rec.shape[0]
    n_blocks = extremes.shape[0]
    for blk in prange(n_blocks):  # X, Y, Z, time; each block's extremes (min, max) kept for the header
        lo = np.full(4, np.inf)
        hi = np.full(4, -np.inf)
        for i in range(blk * m // n_blocks, (blk + 1) * m // n_blocks):
            k = a + i
            vx = np.rint((xyz[k, 0] - offsets[0]) / scales[0])
            vy = np.rint((xyz[k, 1] - offsets[1]) / scales[1])
            vz = np.rint((xyz[k, 2] - offsets[2]) / scales[2])
            rec_x[i] = np.int32(vx)
            rec_y[i] = np.int32(vy)
            rec_z[i] = np.int32(vz)
            lo[0], hi[0] = min(lo[0], vx), max(hi[0], vx)
            lo[1], hi[1] = min(lo[1], vy), max(hi[1], vy)
            lo[2], hi[2] = min(lo[2], vz), max(hi[2], vz)
            if t.size:
                v = t[k] - t_shift
                rec_t[i] = v
                lo[3], hi[3] = min(lo[3], v), max(hi[3], v)
            if bits_at >= 0:
                rec[i, bits_at] = bits
        extremes[blk, :4] = lo
        extremes[blk, 4:] = hi


@njit(cache=True, parallel=True)
def _copy_field(rec, src, a, w, o):  # pragma: no cover - compiled
    """Bytes ``a * w ..`` of one column (``src``, its bytes) into bytes ``o .. o + w`` of each record: one
    compiled copy whatever the field's dtype and the number of fields (one specialization, not one per layout)."""
    m = rec.shape[0]
    if w == 8:
        for i in prange(m):
            k = (a + i) * 8
            for b in range(8):
                rec[i, o + b] = src[k + b]
    elif w == 4:
        for i in prange(m):
            k = (a + i) * 4
            for b in range(4):
                rec[i, o + b] = src[k + b]
    elif w == 2:
        for i in prange(m):
            k = (a + i) * 2
            rec[i, o] = src[k]
            rec[i, o + 1] = src[k + 1]
    elif w == 1:
        for i in prange(m):
            rec[i, o] = src[a + i]
    else:
        for i in prange(m):
            k = (a + i) * w
            for b in range(w):
                rec[i, o + b] = src[k + b]


def pack_records(buf: np.ndarray, xyz: np.ndarray, a: int, scales: np.ndarray, offsets: np.ndarray,
                 fields: dict[str, np.ndarray], time: np.ndarray | None, time_shift: float,
                 bit_fields: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Fill ``buf`` (a structured array of the point format's dtype) with the records of rows
    ``a .. a + len(buf)``: ``fields`` maps record fields to whole contiguous columns in their dtype.

    Returns the (min, max) of the stored X, Y, Z and GPS time (inf / -inf without time): what laspy's
    header tracks, without a pass over the interleaved records."""
    dtype = buf.dtype
    layout: Mapping[str, Any] = dtype.fields or {}  # a record dtype: name -> (dtype, byte offset)
    rec = buf.view(np.uint8).reshape(len(buf), dtype.itemsize)
    t = np.zeros(0) if time is None else time
    rec_t = buf["gps_time"] if time is not None else np.zeros(len(buf))
    extremes = np.empty((max(1, min(len(buf) // 4096, 4 * numba.get_num_threads())), 8))
    _pack_coords(xyz, a, scales, offsets, buf["X"], buf["Y"], buf["Z"], rec, t, float(time_shift), rec_t,
                 np.uint8(bit_fields or 0), -1 if bit_fields is None else layout["bit_fields"][1], extremes)
    for name, column in fields.items():  # field by field, each copy unrolled for its width
        _copy_field(rec, column.view(np.uint8), a, dtype[name].itemsize, layout[name][1])
    return extremes[:, :4].min(axis=0), extremes[:, 4:].max(axis=0)

"""Uncompressed LAS point records to contiguous columns in one pass, chunk by chunk.

A LAS record interleaves every dimension (57 bytes a point in a georeferenced mtls cloud); a
column taken as a view of the record array is strided, and every later pass over it (a
threshold, a minimum, the writer's packing) reads all the records again. Here the file is read
in chunks into one reused buffer and a compiled loop copies each wanted field of each record
into its own contiguous column (the bytes as stored) and scales X, Y, Z to metres exactly as
laspy does (``X * scale + offset``): the records are never in memory whole.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numba import njit, prange

__all__ = ["read_columns", "readable", "unpack_records"]

_CHUNK_BYTES = 32 << 20  #: the reused read buffer


@njit(cache=True, parallel=True)
def _unpack(rec, x, y, z, k0, offs, widths, bases, out, scales, offsets, xyz):  # pragma: no cover - compiled
    m = rec.shape[0]
    for i in prange(m):
        k = k0 + i
        xyz[k, 0] = x[i] * scales[0] + offsets[0]
        xyz[k, 1] = y[i] * scales[1] + offsets[1]
        xyz[k, 2] = z[i] * scales[2] + offsets[2]
    for f in range(offs.size):  # field by field, each copy unrolled for its width
        w = widths[f]
        src = offs[f]
        base = bases[f] + k0 * w
        if w == 8:
            for i in prange(m):
                d = base + i * 8
                for b in range(8):
                    out[d + b] = rec[i, src + b]
        elif w == 4:
            for i in prange(m):
                d = base + i * 4
                for b in range(4):
                    out[d + b] = rec[i, src + b]
        elif w == 2:
            for i in prange(m):
                d = base + i * 2
                out[d] = rec[i, src]
                out[d + 1] = rec[i, src + 1]
        else:
            for i in prange(m):
                d = base + i * w
                for b in range(w):
                    out[d + b] = rec[i, src + b]


def readable(header: Any, fields: list[str]) -> bool:
    """True when :func:`read_columns` can read these fields of this file: records laid out as the point
    format's dtype, uncompressed, and every field a whole field of it (not a bit field, not an array)."""
    dtype = header.point_format.dtype()
    if header.are_points_compressed or dtype.itemsize != header.point_format.size or dtype.names[:3] != ("X", "Y", "Z"):
        return False
    return all(f in dtype.names and not dtype[f].shape and dtype[f].itemsize in (1, 2, 4, 8) for f in fields)


def read_columns(path: Path, header: Any, fields: list[str], first: int = 0, count: int | None = None,
                 reuse: dict[str, np.ndarray] | None = None) -> tuple[np.ndarray, dict[str, np.ndarray], int]:
    """(xyz in metres (N, 3), the named record fields as contiguous arrays of their stored dtype, N read)
    for the records ``first`` .. ``first + count`` (default: to the end) of a file :func:`readable` accepts.

    ``header`` is the file's laspy header; N is less than asked when the file is cut short. With
    ``reuse`` (a dict, empty at first) the arrays of one call are kept there and overwritten by the
    next: a chunked reader then touches new memory once, not once per chunk.
    """
    dtype = header.point_format.dtype()
    start = int(header.offset_to_point_data) + first * dtype.itemsize
    left = int(header.point_count) - first if count is None else min(count, int(header.point_count) - first)
    n = max(0, min(left, (path.stat().st_size - start) // dtype.itemsize))
    order = sorted(set(fields), key=lambda f: (-dtype[f].itemsize, dtype.names.index(f)))  # aligned blocks
    widths = np.array([dtype[f].itemsize for f in order], np.int64)
    offs = np.array([dtype.fields[f][1] for f in order], np.int64)
    bases = n * np.concatenate([[0], np.cumsum(widths)[:-1]]).astype(np.int64)
    out = _buffer(reuse, "out", (int(n * widths.sum()),), np.uint8)
    xyz = _buffer(reuse, "xyz", (n, 3), np.float64)
    scales = np.asarray(header.scales, np.float64)
    offsets = np.asarray(header.offsets, np.float64)
    per = max(1, _CHUNK_BYTES // dtype.itemsize)
    buf = _buffer(reuse, "records", (min(n, per),), dtype)
    k = 0
    with path.open("rb") as fh:
        fh.seek(start)
        while k < n:
            m = min(per, n - k)
            got = fh.readinto(buf[:m].data.cast("B")) // dtype.itemsize
            if got == 0:
                break
            part = buf[:got]
            _unpack(part.view(np.uint8).reshape(got, dtype.itemsize), part["X"], part["Y"], part["Z"], k, offs, widths,
                    bases, out, scales, offsets, xyz)
            k += got
    cols = {f: out[bases[j]: bases[j] + n * widths[j]].view(dtype[f])[:k] for j, f in enumerate(order)}
    return xyz[:k], cols, k


def _buffer(reuse: dict[str, np.ndarray] | None, key: str, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
    """A new array, or the front of the one kept under ``key`` when it is large enough."""
    size = int(np.prod(shape))
    if reuse is None:
        return np.empty(shape, dtype)
    kept = reuse.get(key)
    if kept is None or kept.dtype != np.dtype(dtype) or kept.size < size:
        kept = reuse[key] = np.empty(size, dtype)
    return kept[:size].reshape(shape)


def unpack_records(records: np.ndarray, header: Any, fields: list[str]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """:func:`read_columns` of records already in memory (a structured array of the header's point format):
    (xyz in metres (N, 3), the named fields as contiguous arrays of their stored dtype), the same values."""
    dtype = header.point_format.dtype()
    n = len(records)
    order = sorted(set(fields), key=lambda f: (-dtype[f].itemsize, dtype.names.index(f)))
    widths = np.array([dtype[f].itemsize for f in order], np.int64)
    offs = np.array([dtype.fields[f][1] for f in order], np.int64)
    bases = n * np.concatenate([[0], np.cumsum(widths)[:-1]]).astype(np.int64)
    out = np.empty(int(n * widths.sum()), np.uint8)
    xyz = np.empty((n, 3), np.float64)
    if n:
        _unpack(records.view(np.uint8).reshape(n, dtype.itemsize), records["X"], records["Y"], records["Z"], 0, offs,
                widths, bases, out, np.asarray(header.scales, np.float64), np.asarray(header.offsets, np.float64),
                xyz)
    return xyz, {f: out[bases[j]: bases[j] + n * widths[j]].view(dtype[f]) for j, f in enumerate(order)}

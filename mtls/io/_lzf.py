"""LZF compression (liblzf's format), as used by PCD ``binary_compressed``.

Compiled with numba: no well-kept, binary-wheeled LZF package exists for every
platform, and the format is small. The decompressor validates every back
reference and length, so corrupt input raises instead of reading out of bounds.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["lzf_compress", "lzf_decompress"]

_HLOG = 14
_MAX_LIT = 32
_MAX_OFF = 1 << 13
_MAX_REF = (1 << 8) + (1 << 3)


@njit(cache=True, nogil=True)
def _decompress(src: np.ndarray, dst: np.ndarray) -> int:
    """Return bytes written (>= 0), or -(position + 1) of the first invalid input byte."""
    ip = 0
    op = 0
    n_in = src.shape[0]
    n_out = dst.shape[0]
    while ip < n_in:
        ctrl = np.int64(src[ip])
        start = ip
        ip += 1
        if ctrl < 32:
            length = ctrl + 1
            if op + length > n_out or ip + length > n_in:
                return -(start + 1)
            for k in range(length):
                dst[op + k] = src[ip + k]
            op += length
            ip += length
        else:
            length = ctrl >> 5
            if length == 7:
                if ip >= n_in:
                    return -(start + 1)
                length += np.int64(src[ip])
                ip += 1
            if ip >= n_in:
                return -(start + 1)
            ref = op - ((ctrl & 0x1F) << 8) - 1 - np.int64(src[ip])
            ip += 1
            length += 2
            if ref < 0 or op + length > n_out:
                return -(start + 1)
            for k in range(length):
                dst[op + k] = dst[ref + k]
            op += length
    return op


@njit(cache=True, nogil=True)
def _compress(src: np.ndarray, dst: np.ndarray) -> int:
    n_in = src.shape[0]
    htab = np.full(1 << _HLOG, -1, dtype=np.int64)
    ip = 0
    op = 1  # reserve the first literal-run length byte
    lit = 0
    while ip + 2 < n_in:
        h = ((np.int64(src[ip]) << 16) | (np.int64(src[ip + 1]) << 8) | np.int64(src[ip + 2]))
        h = ((h * 2654435761) >> 10) & ((1 << _HLOG) - 1)
        ref = htab[h]
        htab[h] = ip
        off = ip - ref - 1
        if (
            ref >= 0
            and off < _MAX_OFF
            and src[ref] == src[ip]
            and src[ref + 1] == src[ip + 1]
            and src[ref + 2] == src[ip + 2]
        ):
            length = 2
            maxlen = n_in - ip - length
            if maxlen > _MAX_REF:
                maxlen = _MAX_REF
            while True:
                length += 1
                if not (length < maxlen and src[ref + length] == src[ip + length]):
                    break
            # close the literal run
            if lit:
                dst[op - lit - 1] = lit - 1
            else:
                op -= 1
            length -= 2
            if length < 7:
                dst[op] = (off >> 8) + (length << 5)
                op += 1
            else:
                dst[op] = (off >> 8) + (7 << 5)
                dst[op + 1] = length - 7
                op += 2
            dst[op] = off & 0xFF
            op += 1
            lit = 0
            op += 1  # reserve the next run's length byte
            ip += length + 2
            continue
        lit += 1
        dst[op] = src[ip]
        op += 1
        ip += 1
        if lit == _MAX_LIT:
            dst[op - lit - 1] = lit - 1
            lit = 0
            op += 1
    while ip < n_in:
        lit += 1
        dst[op] = src[ip]
        op += 1
        ip += 1
        if lit == _MAX_LIT:
            dst[op - lit - 1] = lit - 1
            lit = 0
            op += 1
    if lit:
        dst[op - lit - 1] = lit - 1
    else:
        op -= 1
    return op


def lzf_compress(data: bytes | np.ndarray) -> bytes:
    """Compress bytes in liblzf's format."""
    src = data.view(np.uint8).ravel() if isinstance(data, np.ndarray) else np.frombuffer(bytes(data), dtype=np.uint8)
    if src.size == 0:
        return b""
    dst = np.empty(src.size + src.size // 32 + 16, dtype=np.uint8)
    n = _compress(src, dst)
    return dst[:n].tobytes()


def lzf_decompress(data: bytes | np.ndarray, size: int) -> bytes:
    """Decompress liblzf data whose decompressed size is ``size`` bytes.

    Raises
    ------
    ValueError
        ``"invalid LZF data at byte K"`` for corrupt or truncated input, or when the
        output is not exactly ``size`` bytes.
    """
    src = data.view(np.uint8).ravel() if isinstance(data, np.ndarray) else np.frombuffer(bytes(data), dtype=np.uint8)
    dst = np.empty(int(size), dtype=np.uint8)
    n = _decompress(src, dst)
    if n < 0:
        raise ValueError(f"invalid LZF data at byte {-n - 1}")
    if n != size:
        raise ValueError(f"LZF data decompressed to {n} bytes, expected {size}")
    return dst.tobytes()

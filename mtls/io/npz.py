"""NumPy ``.npz`` clouds: lossless for every column, dtype, CRS, frame and time reference.

Layout: ``xyz`` (N, 3) float64, one array ``column/<name>`` per column and a JSON
string ``meta`` (``crs`` as WKT, ``frame``, ``time_reference``, column order).
Loaded with ``allow_pickle=False``.
"""

from __future__ import annotations

import json
import os
import tokenize
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import PointCloud
from mtls.errors import DataFormatError
from mtls.io._files import atomic_path, check_readable, ensure_finite_xyz, keep_rows

__all__ = ["read_npz", "write_npz"]

_PREFIX = "column/"


#: what zipfile, zlib and NumPy's .npy parser raise on damaged bytes
_CORRUPT = (zipfile.BadZipFile, ValueError, OSError, KeyError, EOFError, zlib.error, NotImplementedError,
            AttributeError, TypeError, SyntaxError, tokenize.TokenError, RuntimeError)
#: a member's bytes may expand at most this much (deflate cannot exceed 1032:1; real clouds reach 2-5)
NPZ_MAX_EXPANSION = 1100


def _check_members(p: Path) -> None:
    """Every member's declared sizes against the file, and its .npy header against its size, before loading.

    np.load allocates the whole array an .npy header announces before it reads a byte of data,
    so a damaged header could ask for terabytes: the announced bytes must be what the member holds.
    """
    try:
        with zipfile.ZipFile(p) as zf:
            infos = zf.infolist()
            if sum(i.compress_size for i in infos) > p.stat().st_size:
                raise DataFormatError("the zip directory announces more bytes than the file holds", path=p)
            for info in infos:
                if info.file_size > NPZ_MAX_EXPANSION * max(info.compress_size, 1) + 4096:
                    raise DataFormatError(f"member {info.filename!r} would expand {info.compress_size} bytes to "
                                          f"{info.file_size}", path=p)
                if not info.filename.endswith(".npy"):
                    continue
                with zf.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                                   else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read_header(fh)
                    start = fh.tell()
                if dtype.hasobject:
                    raise DataFormatError(f"member {info.filename!r} holds Python objects", path=p)
                need = int(np.prod(shape, dtype=object)) * dtype.itemsize
                if need != info.file_size - start:
                    raise DataFormatError(f"member {info.filename!r} announces {need} bytes of data, it holds "
                                          f"{info.file_size - start}", path=p)
    except DataFormatError:
        raise
    except _CORRUPT as exc:
        raise DataFormatError(f"corrupt or truncated npz ({type(exc).__name__}: {exc})", path=p) from None


def read_npz(path: str | os.PathLike[str], *, nonfinite: str = "error") -> PointCloud:
    """Read a cloud written by :func:`write_npz` (or any npz with an ``xyz`` array).

    Raises
    ------
    DataFormatError
        If the file is not a valid npz, lacks ``xyz`` or holds inconsistent arrays.
    """
    p = check_readable(path)
    _check_members(p)
    try:
        with np.load(p, allow_pickle=False) as z:
            if "xyz" not in z.files:
                raise DataFormatError(f"npz has no 'xyz' array (arrays: {z.files})", path=p)
            xyz = np.asarray(z["xyz"], dtype=np.float64)
            meta = json.loads(str(z["meta"])) if "meta" in z.files else {}
            order = meta.get("columns") or [f[len(_PREFIX):] for f in z.files if f.startswith(_PREFIX)]
            cols = {name: z[_PREFIX + name] for name in order}
    except DataFormatError:
        raise
    except _CORRUPT as exc:
        raise DataFormatError(f"corrupt or truncated npz ({type(exc).__name__}: {exc})", path=p) from None
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise DataFormatError(f"'xyz' has shape {xyz.shape}, expected (N, 3)", path=p)
    xyz, cols = keep_rows(xyz, cols, ensure_finite_xyz(xyz, p, nonfinite=nonfinite))
    try:
        pc = PointCloud(
            xyz, cols, crs=meta.get("crs"), frame=meta.get("frame", "unknown"),
            time_reference=meta.get("time_reference", "unknown"),
        )
    except ValueError as exc:  # inconsistent arrays or metadata (DataFormatError is a ValueError)
        raise DataFormatError(getattr(exc, "reason", str(exc)), path=p) from None
    return pc


def write_npz(cloud: PointCloud, path: str | os.PathLike[str], *, compress: bool = True) -> Path:
    """Write a cloud as ``.npz`` (zip-deflated by default)."""
    out = Path(path)
    meta = {
        "crs": cloud.crs.to_wkt() if cloud.crs is not None else None,
        "frame": cloud.frame.value,
        "time_reference": cloud.time_reference.value,
        "columns": cloud.column_names,
    }
    arrays: dict[str, Any] = {"xyz": cloud.xyz, "meta": np.array(json.dumps(meta))}  # savez's **kwds
    arrays.update({_PREFIX + k: v for k, v in cloud.columns.items()})
    with atomic_path(out) as tmp:
        with tmp.open("wb") as fh:
            (np.savez_compressed if compress else np.savez)(fh, **arrays)
    return out

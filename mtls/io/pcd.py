"""PCD (Point Cloud Library) reading and writing: ``ascii``, ``binary`` and ``binary_compressed``.

Written by hand because the common readers lose data: Open3D's legacy reader
drops ``intensity`` and other scalar fields, and PDAL's fails on padded binary
files. Supported: PCD v0.5-0.7 headers, any ``TYPE``/``SIZE`` combination NumPy
can express, ``COUNT`` > 1 (columns ``name_0``, ``name_1``, ...), padding fields
named ``_`` (skipped), organised clouds (``HEIGHT`` > 1; invalid points are NaN
and need ``nonfinite="drop"``).

Coordinates are written as float64 (``F 8``) by default, since UTM coordinates do
not survive float32; pass ``xyz_dtype="float32"`` for tools that need float x/y/z.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from mtls.cloud import PointCloud
from mtls.errors import DataFormatError
from mtls.io._files import atomic_path, check_readable, ensure_finite_xyz, keep_rows
from mtls.io._lzf import lzf_compress, lzf_decompress
from mtls.io._meta import MARKER, apply_meta, meta_json
from mtls.io.text import parse_numeric_table

__all__ = ["read_pcd", "write_pcd"]

_HEADER_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_DTYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("F", 2): "<f2",
           ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
           ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}


def _parse_header(raw: bytes, path: Path) -> tuple[dict[str, list[str]], int, int]:
    """Return (header fields, byte offset of the data, line number of the first data line).

    An mtls metadata comment, if any, is returned under the key ``"#mtls"``.
    """
    header: dict[str, list[str]] = {}
    pos = 0
    line_no = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise DataFormatError("header ends before its DATA line", path=path, offset=len(raw))
        line_no += 1
        try:
            line = raw[pos:end].decode("ascii").strip()
        except UnicodeDecodeError:
            raise DataFormatError("non-ASCII bytes in the PCD header", path=path, line=line_no, offset=pos) from None
        start = pos
        pos = end + 1
        if not line or line.startswith("#"):
            if line[1:].strip().startswith(MARKER):
                header["#mtls"] = [line[1:].strip()[len(MARKER):]]
            continue
        key, *vals = line.split()
        key = key.upper()
        if key not in _HEADER_KEYS:
            raise DataFormatError(
                f"unknown PCD header key {key!r}; expected one of {', '.join(_HEADER_KEYS)}",
                path=path, line=line_no, offset=start,
            )
        header[key] = vals
        if key == "DATA":
            return header, pos, line_no + 1


def _layout(header: dict[str, list[str]], path: Path) -> tuple[list[str], list[np.dtype], list[int], int]:
    for key in ("FIELDS", "SIZE", "TYPE", "DATA"):
        if key not in header:
            raise DataFormatError(f"PCD header has no {key} line", path=path)
    names = header["FIELDS"]
    sizes = header["SIZE"]
    types = header["TYPE"]
    counts = header.get("COUNT", ["1"] * len(names))
    if not (len(names) == len(sizes) == len(types) == len(counts)):
        raise DataFormatError(
            f"FIELDS, SIZE, TYPE and COUNT disagree on the number of fields "
            f"({len(names)}, {len(sizes)}, {len(types)}, {len(counts)})", path=path,
        )
    dtypes = []
    cnts = []
    for n, s, t, c in zip(names, sizes, types, counts):
        try:
            type_size = (t.upper(), int(s))
            cnt = int(c)
        except ValueError:
            raise DataFormatError(f"field {n!r}: SIZE {s!r} / COUNT {c!r} are not integers", path=path) from None
        if type_size not in _DTYPES or cnt < 1:
            raise DataFormatError(f"field {n!r}: unsupported TYPE {t} SIZE {s} COUNT {c}", path=path)
        dtypes.append(np.dtype(_DTYPES[type_size]))
        cnts.append(cnt)
    try:
        width = int(header.get("WIDTH", ["0"])[0])
        height = int(header.get("HEIGHT", ["1"])[0])
        points = int(header["POINTS"][0]) if "POINTS" in header else width * height
    except (ValueError, IndexError):
        raise DataFormatError("WIDTH, HEIGHT and POINTS must be integers", path=path) from None
    if points < 0:
        raise DataFormatError(f"POINTS is negative ({points})", path=path)
    size = path.stat().st_size
    if sum(cnts) > size:  # every value of a record takes at least a byte, whatever the encoding
        raise DataFormatError(f"the header announces {sum(cnts)} values per point (COUNT), more than the file's "
                              f"{size} bytes", path=path)
    return names, dtypes, cnts, points


def _columns_from_fields(names, arrays) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for name, arr in zip(names, arrays):
        if name == "_":
            continue
        if arr.ndim == 2 and arr.shape[1] > 1:
            for k in range(arr.shape[1]):
                out[f"{name}_{k}"] = np.ascontiguousarray(arr[:, k])
        else:
            out[name] = np.ascontiguousarray(arr.reshape(-1))
    return out


def read_pcd(path: str | os.PathLike[str], *, nonfinite: str = "error") -> PointCloud:
    """Read a PCD file (ascii, binary or binary_compressed).

    Parameters
    ----------
    path
        ``.pcd`` file.
    nonfinite
        ``"error"`` or ``"drop"`` for points with non-finite coordinates.

    Returns
    -------
    PointCloud
        ``x y z`` as coordinates; every other field (padding ``_`` excepted) as a column
        of its own type.

    Raises
    ------
    DataFormatError
        On a missing/garbled header, fewer data than POINTS announces (naming the byte
        offset or line), bad compression, or fields without x, y and z.
    """
    p = check_readable(path)
    raw = p.read_bytes()
    if not raw.lstrip().startswith((b"#", b"VERSION", b"FIELDS")):
        raise DataFormatError(f"not a PCD file: starts with {raw[:16]!r}", path=p, offset=0)
    header, data_start, data_line = _parse_header(raw, p)
    names, dtypes, counts, n = _layout(header, p)
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise DataFormatError(f"PCD has no field {axis!r}; the fields are {names}", path=p)
    mode = header["DATA"][0].lower() if header["DATA"] else ""
    fields: list[np.ndarray]
    if mode == "ascii":
        fields = _read_ascii(raw, data_start, data_line, names, dtypes, counts, n, p)
    elif mode == "binary":
        record = np.dtype([(f"f{i}", dt, (c,)) for i, (dt, c) in enumerate(zip(dtypes, counts))])
        need = n * record.itemsize
        have = len(raw) - data_start
        if have < need:
            raise DataFormatError(
                f"truncated binary data: {n} points need {need} bytes after the header, the file holds {have} "
                f"(ends at byte {len(raw)})", path=p, offset=len(raw),
            )
        table = np.frombuffer(raw, dtype=record, count=n, offset=data_start)
        fields = [table[f"f{i}"] for i in range(len(names))]
    elif mode == "binary_compressed":
        fields = _read_compressed(raw, data_start, names, dtypes, counts, n, p)
    else:
        raise DataFormatError(
            f"DATA {mode!r} is not one of ascii, binary, binary_compressed", path=p, line=data_line - 1
        )
    cols = _columns_from_fields(names, fields)
    xyz = np.column_stack([cols.pop("x"), cols.pop("y"), cols.pop("z")]).astype(np.float64)
    xyz, cols = keep_rows(xyz, cols, ensure_finite_xyz(xyz, p, nonfinite=nonfinite))
    return apply_meta(PointCloud(xyz, cols), header.get("#mtls", [None])[0])


def _read_ascii(raw, start, first_line, names, dtypes, counts, n, path) -> list[np.ndarray]:
    text = raw[start:].decode("ascii", errors="replace")
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if len(lines) < n:
        raise DataFormatError(
            f"truncated ascii data: POINTS announces {n} lines, the file holds {len(lines)}",
            path=path, line=first_line + len(lines),
        )
    lines = lines[:n]
    total = sum(counts)
    int64 = {k: dt for k, (dt, c) in enumerate(_expand(dtypes, counts)) if dt.kind in "iu" and dt.itemsize == 8}
    cols = parse_numeric_table(lines, path=path, first_line=first_line, n_columns=total, delimiter=None,
                               integer_columns=int64)
    out: list[np.ndarray] = []
    k = 0
    for dt, c in zip(dtypes, counts):
        block = np.column_stack(cols[k:k + c]) if c > 1 else cols[k].reshape(-1, 1)
        if dt.kind in "iu":
            info = np.iinfo(dt)
            if block.size and (np.any(block != np.round(block)) or block.min() < info.min or block.max() > info.max):
                raise DataFormatError(f"values out of range for {dt} field {names[len(out)]!r}", path=path)
        out.append(block.astype(dt))
        k += c
    return out


def _expand(dtypes, counts):
    for dt, c in zip(dtypes, counts):
        for _ in range(c):
            yield dt, c


def _read_compressed(raw, start, names, dtypes, counts, n, path) -> list[np.ndarray]:
    if len(raw) < start + 8:
        raise DataFormatError("truncated: no compressed/uncompressed size words after the header",
                              path=path, offset=len(raw))
    csize, usize = struct.unpack_from("<II", raw, start)
    payload = raw[start + 8:start + 8 + csize]
    if len(payload) < csize:
        raise DataFormatError(
            f"truncated compressed data: {csize} bytes announced, {len(payload)} present "
            f"(file ends at byte {len(raw)})",
            path=path, offset=len(raw),
        )
    sizes = [dt.itemsize * c for dt, c in zip(dtypes, counts)]
    need = n * sum(sizes)
    if usize != need:
        raise DataFormatError(
            f"uncompressed size {usize} does not match {n} points x {sum(sizes)} bytes = {need}",
            path=path, offset=start + 4,
        )
    try:
        data = lzf_decompress(payload, usize) if usize else b""
    except ValueError as exc:
        raise DataFormatError(f"corrupt LZF data ({exc})", path=path, offset=start + 8) from None
    out = []
    pos = 0
    for dt, c, size in zip(dtypes, counts, sizes):
        block = np.frombuffer(data, dtype=dt, count=n * c, offset=pos).reshape(n, c)
        out.append(block)
        pos += n * size
    return out


def _pcd_type(dtype: np.dtype) -> tuple[str, int, np.dtype]:
    if dtype.kind == "b":
        return "U", 1, np.dtype("u1")
    if dtype.kind == "f":
        if dtype.itemsize <= 4:
            return "F", 4, np.dtype("<f4")
        return "F", 8, np.dtype("<f8")
    if dtype.kind in "iu":
        return ("I" if dtype.kind == "i" else "U"), dtype.itemsize, dtype.newbyteorder("<")
    raise DataFormatError(f"column dtype {dtype} cannot be stored in PCD")


def write_pcd(
    cloud: PointCloud,
    path: str | os.PathLike[str],
    *,
    data: str = "binary",
    xyz_dtype: str = "float64",
) -> Path:
    """Write a cloud as PCD v0.7.

    Parameters
    ----------
    cloud
        The cloud; every column becomes a field after ``x y z``.
    path
        Output file (temporary name, then renamed).
    data
        ``"ascii"``, ``"binary"`` (default) or ``"binary_compressed"``.
    xyz_dtype
        ``"float64"`` (default, exact) or ``"float32"``.

    Returns
    -------
    Path
    """
    out = Path(path)
    if data not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(f"data must be 'ascii', 'binary' or 'binary_compressed'; got {data!r}")
    if xyz_dtype not in ("float64", "float32"):
        raise ValueError(f"xyz_dtype must be 'float64' or 'float32'; got {xyz_dtype!r}")
    if any(c in ("x", "y", "z") for c in cloud.column_names):
        raise DataFormatError("a column may not be named x, y or z in a PCD file", path=out)
    xdt = np.dtype("<f8" if xyz_dtype == "float64" else "<f4")
    names = ["x", "y", "z"]
    types = [("F", xdt.itemsize, xdt)] * 3
    arrays = [cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2]]
    for name in cloud.column_names:
        if not name.replace("_", "").isalnum() or " " in name:
            raise DataFormatError(f"column name {name!r} is not a valid PCD field name", path=out)
        names.append(name)
        types.append(_pcd_type(cloud[name].dtype))
        arrays.append(cloud[name])
    arrays = [a.astype(t[2]) for a, t in zip(arrays, types)]
    n = cloud.n_points
    head = (
        "# .PCD v0.7 - Point Cloud Data file format (written by mtls)\n"
        f"# {MARKER}{meta_json(cloud)}\n"
        "VERSION 0.7\n"
        f"FIELDS {' '.join(names)}\n"
        f"SIZE {' '.join(str(t[1]) for t in types)}\n"
        f"TYPE {' '.join(t[0] for t in types)}\n"
        f"COUNT {' '.join('1' for _ in names)}\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    )
    with atomic_path(out) as tmp:
        with tmp.open("wb") as fh:
            fh.write(head.encode("ascii"))
            if data == "binary":
                record = np.dtype([(f"f{i}", t[2]) for i, t in enumerate(types)])
                table = np.empty(n, dtype=record)
                for i, a in enumerate(arrays):
                    table[f"f{i}"] = a
                fh.write(table.tobytes())
            elif data == "binary_compressed":
                blob = b"".join(a.tobytes() for a in arrays)
                comp = lzf_compress(blob)
                fh.write(struct.pack("<II", len(comp), len(blob)))
                fh.write(comp)
            else:
                fmts = ["%.17g" if t[2] == np.dtype("<f8") else "%.9g" if t[0] == "F" else "%d" for t in types]
                fmt = " ".join(fmts)
                chunk = 200_000
                for s in range(0, n, chunk):
                    rows = zip(*[a[s:s + chunk].tolist() for a in arrays])
                    fh.write(("\n".join(fmt % r for r in rows) + "\n").encode("ascii"))
    return out

"""PLY reading and writing (ascii, binary little and big endian) with scalar vertex properties.

Only the ``vertex`` element is read; elements after it (faces, edges) are ignored,
elements before it must have scalar properties only, so that their size is known.
Every scalar vertex property other than x, y, z becomes a column of its own type.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mtls.cloud import PointCloud
from mtls.errors import DataFormatError
from mtls.io._files import atomic_path, check_readable, ensure_finite_xyz, keep_rows
from mtls.io._meta import MARKER, MAX_LINE, apply_meta, meta_json
from mtls.io.text import parse_numeric_table

__all__ = ["read_ply", "write_ply"]

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
    "int64": "i8", "uint64": "u8",  # non-standard, written by some tools
}
_TYPE_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
               "f4": "float", "f8": "double", "i8": "int64", "u8": "uint64"}


def _parse_header(raw: bytes, path: Path):
    if not raw.startswith(b"ply"):
        raise DataFormatError(f"not a PLY file: starts with {raw[:8]!r}, expected b'ply'", path=path, offset=0)
    end = raw.find(b"end_header")
    if end < 0:
        raise DataFormatError("no end_header line", path=path, offset=len(raw))
    nl = raw.find(b"\n", end)
    if nl < 0:
        raise DataFormatError("header ends without a newline after end_header", path=path, offset=len(raw))
    text = raw[:end].decode("ascii", errors="replace").replace("\r", "")
    fmt = None
    meta = None
    elements: list[tuple[str, int, list[tuple[str, str | None, str]]]] = []
    for line_no, line in enumerate(text.split("\n"), start=1):
        tok = line.split()
        if tok and tok[0] == "comment" and line.split(None, 1)[-1].startswith(MARKER):
            meta = line.split(None, 1)[-1][len(MARKER):]
        if not tok or tok[0] in ("ply", "comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) < 2 or tok[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise DataFormatError(f"unknown PLY format line {line!r}", path=path, line=line_no)
            fmt = tok[1]
        elif tok[0] == "element":
            try:
                elements.append((tok[1], int(tok[2]), []))
            except (IndexError, ValueError):
                raise DataFormatError(f"bad element line {line!r}", path=path, line=line_no) from None
        elif tok[0] == "property":
            if not elements:
                raise DataFormatError("property before any element", path=path, line=line_no)
            if len(tok) >= 5 and tok[1] == "list":
                elements[-1][2].append((tok[4], tok[2], tok[3]))
            elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1][2].append((tok[2], None, tok[1]))
            else:
                raise DataFormatError(f"bad property line {line!r}", path=path, line=line_no)
        else:
            raise DataFormatError(f"unknown PLY header keyword {tok[0]!r}", path=path, line=line_no)
    if fmt is None:
        raise DataFormatError("no format line in the PLY header", path=path)
    header_lines = text.count("\n") + 2
    return fmt, elements, nl + 1, header_lines, meta


def read_ply(path: str | os.PathLike[str], *, nonfinite: str = "error") -> PointCloud:
    """Read the vertices of a PLY file with every scalar property.

    Parameters
    ----------
    path
        ``.ply`` file.
    nonfinite
        ``"error"`` or ``"drop"`` for points with non-finite coordinates.

    Raises
    ------
    DataFormatError
        On a bad header, a missing vertex element or x/y/z property, or truncated data.
    """
    p = check_readable(path)
    raw = p.read_bytes()
    fmt, elements, start, first_line, meta = _parse_header(raw, p)
    names_el = [e[0] for e in elements]
    if "vertex" not in names_el:
        raise DataFormatError(f"no vertex element (elements: {names_el})", path=p)
    vi = names_el.index("vertex")
    _, n, props = elements[vi]
    if any(lt is not None for _, lt, _ in props):
        raise DataFormatError("list properties on vertices are not supported", path=p)
    pnames = [pn for pn, _, _ in props]
    for axis in ("x", "y", "z"):
        if axis not in pnames:
            raise DataFormatError(f"vertex element has no property {axis!r} (has {pnames})", path=p)
    endian = ">" if fmt == "binary_big_endian" else "<"
    dtypes = [np.dtype(endian + _PLY_TYPES[t]) if _PLY_TYPES[t][1] != "1" else np.dtype(_PLY_TYPES[t])
              for _, _, t in props]
    if fmt == "ascii":
        body = raw[start:].decode("ascii", errors="replace").splitlines()
        lines = [ln for ln in body if ln.strip()]
        skip = 0
        for name, count, eprops in elements[:vi]:
            if any(lt is not None for _, lt, _ in eprops):
                raise DataFormatError(f"element {name!r} with list properties precedes the vertices", path=p)
            skip += count
        vlines = lines[skip:skip + n]
        if len(vlines) < n:
            raise DataFormatError(f"truncated: {n} vertices announced, {len(vlines)} lines present",
                                  path=p, line=first_line + skip + len(vlines))
        int64 = {k: dt for k, dt in enumerate(dtypes) if dt.kind in "iu" and dt.itemsize == 8}
        cols = parse_numeric_table(vlines, path=p, first_line=first_line + skip, n_columns=len(props),
                                   delimiter=None, integer_columns=int64)
        for (name, _, _), c, dt in zip(props, cols, dtypes):  # a value the declared type cannot hold is an error
            bad = None
            if dt.kind in "iu" and c.dtype.kind == "f" and c.size:
                info = np.iinfo(dt)
                bad = ~np.isfinite(c) | (c != np.round(c)) | (c < info.min) | (c > info.max)
            elif dt.kind == "f" and dt.itemsize < c.dtype.itemsize and c.size:
                bad = np.isfinite(c) & (np.abs(c) > np.finfo(dt).max)
            if bad is not None and bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise DataFormatError(f"property {name!r} ({dt}) cannot hold {c[k]!r}", path=p,
                                      line=first_line + skip + k)
        arrays = [c.astype(dt.newbyteorder("=")) for c, dt in zip(cols, dtypes)]
    else:
        offset = start
        for name, count, eprops in elements[:vi]:
            if any(lt is not None for _, lt, _ in eprops):
                raise DataFormatError(f"element {name!r} with list properties precedes the vertices", path=p)
            offset += count * sum(np.dtype(_PLY_TYPES[t]).itemsize for _, _, t in eprops)
        record = np.dtype([(f"p{i}", dt) for i, dt in enumerate(dtypes)])
        need = offset + n * record.itemsize
        if len(raw) < need:
            raise DataFormatError(
                f"truncated: {n} vertices need the file to reach byte {need}, it ends at byte {len(raw)}",
                path=p, offset=len(raw),
            )
        table = np.frombuffer(raw, dtype=record, count=n, offset=offset)
        arrays = [table[f"p{i}"].astype(dtypes[i].newbyteorder("=")) for i in range(len(props))]
    by_name = dict(zip(pnames, arrays))
    xyz = np.column_stack([by_name.pop("x"), by_name.pop("y"), by_name.pop("z")]).astype(np.float64)
    xyz, by_name = keep_rows(xyz, by_name, ensure_finite_xyz(xyz, p, nonfinite=nonfinite))
    return apply_meta(PointCloud(xyz, by_name), meta)


def write_ply(cloud: PointCloud, path: str | os.PathLike[str], *, binary: bool = True) -> Path:
    """Write a cloud as a PLY vertex element (binary little endian by default, or ascii).

    x, y, z are doubles; each column a scalar property of its own type (booleans as uchar).
    """
    out = Path(path)
    if any(c in ("x", "y", "z") for c in cloud.column_names):
        raise DataFormatError("a column may not be named x, y or z in a PLY file", path=out)
    arrays = [cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2]]
    names = ["x", "y", "z"]
    for name in cloud.column_names:
        if not name or any(ch.isspace() for ch in name):
            raise DataFormatError(f"column name {name!r} is not a valid PLY property name", path=out)
        a = cloud[name]
        if a.dtype.kind == "b":
            a = a.astype(np.uint8)
        elif a.dtype.kind == "f" and a.dtype.itemsize < 4:
            a = a.astype(np.float32)
        arrays.append(a)
        names.append(name)
    dts = [np.dtype(a.dtype.str[1:]) for a in arrays]
    props = "".join(f"property {_TYPE_NAMES[dt.str[1:]]} {nm}\n" for nm, dt in zip(names, dts))
    fmt = "binary_little_endian" if binary else "ascii"
    head = (f"ply\nformat {fmt} 1.0\ncomment written by mtls\ncomment {MARKER}{meta_json(cloud, max_line=MAX_LINE)}\n"
            f"element vertex {cloud.n_points}\n{props}end_header\n")
    with atomic_path(out) as tmp:
        with tmp.open("wb") as fh:
            fh.write(head.encode("ascii"))
            if binary:
                record = np.dtype([(f"p{i}", dt.newbyteorder("<")) for i, dt in enumerate(dts)])
                table = np.empty(cloud.n_points, dtype=record)
                for i, a in enumerate(arrays):
                    table[f"p{i}"] = a
                fh.write(table.tobytes())
            else:
                fmts = " ".join("%.17g" if dt.str[1:] == "f8" else "%.9g" if dt.kind == "f" else "%d" for dt in dts)
                for s in range(0, cloud.n_points, 200_000):
                    rows = zip(*[a[s:s + 200_000].tolist() for a in arrays])
                    fh.write(("\n".join(fmts % r for r in rows) + "\n").encode("ascii"))
    return out

"""Delimited text clouds: ``.txt``, ``.xyz``, ``.csv`` (with or without a header line).

Reading
    The delimiter (comma, semicolon, tab or whitespace) is detected from the first
    data line. A first line holding a token that is not a number is a header: its
    names become column names (lower-cased; CloudCompare's ``//X`` is understood)
    and ``x``, ``y``, ``z`` must be among them. Without a header the columns are
    ``x y z reflectance extra field_5 field_6 ...``: the LFuji-air layout
    (x, y, z, reflectance in %, one extra value). Pass ``columns=[...]`` to name
    them yourself. Lines starting with ``#`` or ``//`` are comments. Columns whose
    every token is an integer are read as int64, the others as float64.

Writing
    A header line and one row per point; float64 with 17 significant digits and
    float32 with 9 (both round-trip exactly), integers as integers. ``.csv`` uses
    commas, the other extensions spaces.
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from mtls.cloud import PointCloud
from mtls.errors import DataFormatError
from mtls.io._files import atomic_path, check_readable, ensure_finite_xyz, keep_rows, report_if_cut

__all__ = ["read_text", "write_text", "parse_numeric_table", "HEADERLESS_COLUMNS", "is_number"]

#: Column names given to a file without a header (the LFuji-air layout first).
HEADERLESS_COLUMNS = ("x", "y", "z", "reflectance", "extra")

_INT_TOKEN = re.compile(r"^[+-]?\d+$")


def is_number(token: str) -> bool:
    """True when ``float`` parses ``token``."""
    try:
        float(token)
    except ValueError:
        return False
    return True


def _split(line: str, delimiter: str | None) -> list[str]:
    if delimiter is None:
        return line.split()
    return [t.strip() for t in line.split(delimiter)]


def _detect_delimiter(line: str) -> str | None:
    for d in (",", ";", "\t"):
        if d in line:
            return d if d != "\t" else None
    return None


def parse_numeric_table(
    lines: Sequence[str],
    *,
    path: str | os.PathLike[str],
    first_line: int,
    n_columns: int,
    delimiter: str | None,
    integer_columns: Mapping[int, np.dtype | str] | Sequence[int] = (),
) -> list[np.ndarray]:
    """Parse rows of numbers into one array per column, with exact line numbers on error.

    Parameters
    ----------
    lines
        Data lines, without comments or header.
    path
        File name for errors.
    first_line
        1-based file line number of ``lines[0]``.
    n_columns
        Expected number of fields per line.
    delimiter
        Field separator, None for runs of whitespace.
    integer_columns
        Columns to parse exactly as integers (not through float64): a mapping of column
        to integer dtype, or a sequence of columns for int64 (uint64 when the values need it).

    Returns
    -------
    list of numpy.ndarray
        float64 arrays, integers for ``integer_columns``.

    Raises
    ------
    DataFormatError
        Naming the first line with the wrong number of fields or a token that is not a number.
    """
    if not lines:
        return [np.zeros(0, np.int64 if k in integer_columns else np.float64) for k in range(n_columns)]
    text = "\n".join(lines)
    try:
        table = np.loadtxt(io.StringIO(text), dtype=np.float64, delimiter=delimiter, ndmin=2, comments=None)
    except ValueError:
        table = None
    if table is not None and table.shape[1] == n_columns:
        cols = [table[:, k] for k in range(n_columns)]
        wanted = dict(integer_columns) if isinstance(integer_columns, Mapping) else dict.fromkeys(integer_columns)
        for k, dt in wanted.items():
            for cand in ([dt] if dt is not None else [np.int64, np.uint64]):
                try:
                    cols[k] = np.loadtxt(io.StringIO(text), dtype=cand, delimiter=delimiter, usecols=k, ndmin=1)
                    break
                except (ValueError, OverflowError):
                    if dt is not None:
                        raise DataFormatError(f"column {k}: values are not {np.dtype(dt)}", path=path) from None
        return cols
    # slow path: find the first bad line to name it
    for i, line in enumerate(lines):
        tokens = _split(line, delimiter)
        if len(tokens) != n_columns:
            raise DataFormatError(
                f"{len(tokens)} field(s), expected {n_columns}", path=path, line=first_line + i
            )
        for tok in tokens:
            if not is_number(tok):
                raise DataFormatError(f"{tok!r} is not a number", path=path, line=first_line + i)
    raise DataFormatError("could not parse the numeric table", path=path, line=first_line)


def read_text(
    path: str | os.PathLike[str],
    *,
    columns: Sequence[str] | None = None,
    delimiter: str | None = "auto",
    nonfinite: str = "error",
) -> PointCloud:
    """Read a delimited text cloud.

    Parameters
    ----------
    path
        ``.txt``, ``.xyz``, ``.csv`` or any delimited text file.
    columns
        Names for the columns, overriding a header or the headerless default;
        must include ``x``, ``y`` and ``z``.
    delimiter
        ``"auto"`` (detect), None (whitespace) or a separator character.
    nonfinite
        ``"error"`` or ``"drop"`` for points with non-finite coordinates.

    Returns
    -------
    PointCloud

    Raises
    ------
    DataFormatError
        On binary content, a field-count mismatch or a non-numeric token (naming the line),
        or a header without x, y and z.
    """
    p = check_readable(path)
    raw = p.read_bytes()
    if b"\x00" in raw[:4096]:
        raise DataFormatError("binary content in a text cloud (NUL byte)", path=p, offset=raw.index(b"\x00"))
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DataFormatError(f"not UTF-8 text ({exc.reason})", path=p, offset=exc.start) from None
    report_if_cut(p, text)
    all_lines = text.splitlines()
    body: list[tuple[int, str]] = []
    for i, ln in enumerate(all_lines):
        s = ln.strip()
        if not s:
            continue
        # comments, except CloudCompare's header line ``//X,Y,Z,...`` before any data
        if s.startswith("#") or (s.startswith("//") and (body or not s[2:3].isalpha())):
            continue
        body.append((i + 1, ln))
    if not body:
        raise DataFormatError("no data lines", path=p, line=1)
    first_no, first = body[0]
    delim = _detect_delimiter(first) if delimiter == "auto" else delimiter
    tokens = _split(first, delim)
    header: list[str] | None = None
    if not all(is_number(t) for t in tokens):
        header = [t.strip().lstrip("/#").strip().lower() for t in tokens]
        body = body[1:]
    if columns is not None:
        names = [str(c) for c in columns]
    elif header is not None:
        names = header
    else:
        names = [HEADERLESS_COLUMNS[k] if k < len(HEADERLESS_COLUMNS) else f"field_{k}" for k in range(len(tokens))]
    if len(names) != len(tokens):
        raise DataFormatError(f"{len(tokens)} field(s), expected {len(names)} ({names})", path=p, line=first_no)
    if any(not n for n in names):
        raise DataFormatError(f"empty column name in the header {names}", path=p, line=first_no)
    if len(set(names)) != len(names):
        raise DataFormatError(f"repeated column names {names}", path=p, line=first_no)
    missing = [c for c in ("x", "y", "z") if c not in names]
    if missing:
        raise DataFormatError(f"no column named {missing}; the columns are {names}", path=p, line=first_no)
    if not body:
        empty = PointCloud(np.zeros((0, 3)), {n: np.zeros(0) for n in names if n not in ("x", "y", "z")})
        return empty
    data_lines = [ln for _, ln in body]
    first_data = body[0][0]
    # Lines are contiguous apart from comments; map positions back to file lines on error.
    try:
        int_cols = _integer_columns(data_lines, delim, len(names))
        cols = parse_numeric_table(
            data_lines, path=p, first_line=1, n_columns=len(names), delimiter=delim, integer_columns=int_cols
        )
    except DataFormatError as exc:
        line = body[exc.line - 1][0] if exc.line is not None and exc.line - 1 < len(body) else first_data
        raise DataFormatError(exc.reason, path=p, line=line) from None
    by_name = dict(zip(names, cols))
    xyz = np.column_stack([by_name["x"], by_name["y"], by_name["z"]]).astype(np.float64)
    keep = None
    try:
        keep = ensure_finite_xyz(xyz, p, nonfinite=nonfinite, base_line=0)
    except DataFormatError as exc:
        idx = int(np.flatnonzero(~np.isfinite(xyz).all(axis=1))[0])
        raise DataFormatError(exc.reason, path=p, line=body[idx][0]) from None
    xyz, cols = keep_rows(xyz, {n: v for n, v in by_name.items() if n not in ("x", "y", "z")}, keep)
    return PointCloud(xyz, cols)


def _integer_columns(lines: Sequence[str], delimiter: str | None, n: int) -> list[int]:
    """Columns whose every token is an integer (a sample of lines rules most columns out cheaply first)."""
    sample = sorted({0, len(lines) - 1, *range(0, len(lines), max(1, len(lines) // 200))})
    candidates = set(range(n))
    for i in sample:
        toks = _split(lines[i], delimiter)
        if len(toks) != n:
            return []  # the parser will report the bad line
        candidates = {k for k in candidates if _INT_TOKEN.match(toks[k])}
        if not candidates:
            return []
    rows = [_split(ln, delimiter) for ln in lines]
    return [k for k in sorted(candidates) if all(len(r) > k and _INT_TOKEN.match(r[k]) for r in rows)]


def write_text(cloud: PointCloud, path: str | os.PathLike[str], *, delimiter: str | None = None) -> Path:
    """Write a cloud as delimited text with a header line.

    Parameters
    ----------
    cloud
        The cloud; every column is written after ``x y z``.
    path
        Output file (temporary name, then renamed).
    delimiter
        Separator; default ``,`` for ``.csv``, a space otherwise.

    Returns
    -------
    Path
    """
    out = Path(path)
    if delimiter is None:
        delimiter = "," if out.suffix.lower() == ".csv" else " "
    names = ["x", "y", "z"] + cloud.column_names
    if any(n in ("x", "y", "z") for n in cloud.column_names):
        raise DataFormatError("a column may not be named x, y or z in a text file", path=out)
    arrays = [cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2]] + [cloud[n] for n in cloud.column_names]
    fmts = []
    for a in arrays:
        if a.dtype.kind == "f":
            fmts.append("%.9g" if a.dtype.itemsize <= 4 else "%.17g")
        else:
            fmts.append("%d")
    with atomic_path(out) as tmp:
        with tmp.open("w", encoding="utf-8", newline="\n") as fh:
            fh.write(delimiter.join(names) + "\n")
            if cloud.n_points:
                fmt = delimiter.join(fmts)
                chunk = 200_000
                for start in range(0, cloud.n_points, chunk):
                    stop = min(start + chunk, cloud.n_points)
                    rows = zip(*[a[start:stop].tolist() for a in arrays])
                    fh.write("\n".join(fmt % r for r in rows))
                    fh.write("\n")
    return out

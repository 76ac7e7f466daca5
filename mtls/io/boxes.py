"""Ground-truth and detection boxes: the CSV contract and LFuji-air ground-truth folders.

CSV contract: a header ``id,xmin,ymin,zmin,xmax,ymax,zmax`` (an optional trailing
``yaw_rad`` column), one box per row, UTM metres.

LFuji-air ground truth: a folder with one text file per fruit, each holding the
vertices of the fruit's region of interest as ``x y z`` rows (spaces, tabs or
commas); the box is their axis-aligned bounding box and the id the last integer
in the file name (files are numbered in name order when a name has none).

:func:`read_truth` reads either form: a folder is LFuji-air ground truth, a file a boxes CSV.
"""

from __future__ import annotations

import csv
import io
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import Boxes
from mtls.errors import DataFormatError
from mtls.io._files import atomic_path, check_readable, decode_text, report_if_cut
from mtls.io.text import parse_numeric_table

__all__ = ["read_truth", "read_boxes_csv", "write_boxes_csv", "read_lfuji_boxes", "BOX_COLUMNS", "cloud_kind"]

BOX_COLUMNS = ("id", "xmin", "ymin", "zmin", "xmax", "ymax", "zmax")


def read_boxes_csv(path: str | os.PathLike[str], *, crs: Any = None) -> Boxes:
    """Read boxes from the CSV contract.

    Raises
    ------
    DataFormatError
        Naming the line of a missing column, a non-numeric value, a duplicate id or
        a min corner above its max corner.
    """
    p = check_readable(path)
    text = decode_text(p.read_bytes(), p)
    report_if_cut(p, text)
    try:
        return _parse_boxes(p, csv.reader(io.StringIO(text)), crs)
    except csv.Error as exc:
        raise DataFormatError(f"not a boxes CSV ({exc})", path=p) from None


def _parse_boxes(p: Path, reader: Any, crs: Any) -> Boxes:
    try:
        header = [h.strip().lower() for h in next(reader)]
    except StopIteration:
        raise DataFormatError("no header line", path=p, line=1) from None
    missing = [c for c in BOX_COLUMNS if c not in header]
    if missing:
        raise DataFormatError(f"header lacks {missing}; expected {','.join(BOX_COLUMNS)}", path=p, line=1)
    idx = [header.index(c) for c in BOX_COLUMNS]
    yaw_idx = header.index("yaw_rad") if "yaw_rad" in header else None
    ids, lo, hi, yaw = [], [], [], []
    seen: dict[int, int] = {}
    for row in reader:
        line_no = reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise DataFormatError(f"{len(row)} field(s), expected {len(header)}", path=p, line=line_no)
        try:
            box_id = int(row[idx[0]])
            if not -(2**63) <= box_id < 2**63:
                raise ValueError(f"id {box_id} does not fit 64 bits")
            vals = [float(row[k]) for k in idx[1:]]
            if yaw_idx is not None:
                yaw.append(float(row[yaw_idx]))
        except ValueError as exc:
            raise DataFormatError(f"not a number ({exc})", path=p, line=line_no) from None
        if not np.all(np.isfinite(vals)):
            raise DataFormatError("non-finite corner", path=p, line=line_no)
        if any(vals[k] > vals[k + 3] for k in range(3)):
            raise DataFormatError(f"box {box_id}: a min corner is above its max corner", path=p, line=line_no)
        if box_id in seen:
            raise DataFormatError(f"box id {box_id} repeats the one on line {seen[box_id]}", path=p, line=line_no)
        seen[box_id] = line_no
        ids.append(box_id)
        lo.append(vals[:3])
        hi.append(vals[3:])
    return Boxes(
        np.array(ids, dtype=np.int64), np.array(lo).reshape(-1, 3), np.array(hi).reshape(-1, 3),
        yaw_rad=np.array(yaw) if yaw_idx is not None else None, crs=crs,
    )


def write_boxes_csv(boxes: Boxes, path: str | os.PathLike[str]) -> Path:
    """Write boxes in the CSV contract (17 significant digits: exact round trip)."""
    out = Path(path)
    cols = list(BOX_COLUMNS) + (["yaw_rad"] if boxes.yaw_rad is not None else [])
    with atomic_path(out) as tmp:
        with tmp.open("w", encoding="utf-8", newline="\n") as fh:
            fh.write(",".join(cols) + "\n")
            for j in range(len(boxes)):
                vals = [*boxes.min_xyz[j], *boxes.max_xyz[j]]
                if boxes.yaw_rad is not None:
                    vals.append(boxes.yaw_rad[j])
                fh.write(str(int(boxes.ids[j])) + "," + ",".join(repr(float(v)) for v in vals) + "\n")
    return out


def read_lfuji_boxes(folder: str | os.PathLike[str], *, pattern: str = "*.txt", crs: Any = None) -> Boxes:
    """Read an LFuji-air ground-truth folder (one ROI vertex file per fruit) as axis-aligned boxes.

    Parameters
    ----------
    folder
        Folder of per-fruit files.
    pattern
        Glob for the fruit files.

    Raises
    ------
    DataFormatError
        For an empty folder, a file without vertices or with rows that are not x y z.
    """
    root = Path(folder)
    if not root.is_dir():
        raise DataFormatError("expected a folder of per-fruit ROI files", path=root)
    files = sorted(f for f in root.glob(pattern) if f.is_file())
    if not files:
        raise DataFormatError(f"no files matching {pattern!r}", path=root)
    groups = []
    used: set[int] = set()
    for k, f in enumerate(files):
        check_readable(f)
        lines = [ln for ln in f.read_text(encoding="utf-8", errors="replace").splitlines()
                 if ln.strip() and not ln.lstrip().startswith("#")]
        if not lines:
            raise DataFormatError("no vertex rows", path=f, line=1)
        delim = "," if "," in lines[0] else None
        n_fields = len(lines[0].split(delim))
        if n_fields < 3:
            raise DataFormatError(f"{n_fields} field(s), expected x y z", path=f, line=1)
        cols = parse_numeric_table(lines, path=f, first_line=1, n_columns=n_fields, delimiter=delim)
        pts = np.column_stack(cols[:3])
        if not np.isfinite(pts).all():
            raise DataFormatError("non-finite vertex", path=f)
        nums = re.findall(r"\d+", f.stem)
        box_id = int(nums[-1]) if nums else k
        if box_id in used:
            box_id = max(used) + 1
        used.add(box_id)
        groups.append((box_id, pts))
    return Boxes.from_points(groups, crs=crs)


#: what ground truth is, for the error of a path that is neither form
TRUTH_FORMS = ("a boxes CSV (header " + ",".join(BOX_COLUMNS) + ") or an LFuji-air ground-truth folder "
               "(one ROI vertex file per fruit)")
#: leading bytes of the point-cloud formats mtls reads (a cloud given where truth is expected)
_CLOUD_MAGIC = ((b"LASF", "LAS"), (b"ply", "PLY"), (b"# .PCD", "PCD"), (b"VERSION", "PCD"), (b"PK\x03\x04", "NPZ"),
                (b"\xd4\xc3\xb2\xa1", "pcap"), (b"\xa1\xb2\xc3\xd4", "pcap"), (b"\x0a\x0d\x0d\x0a", "pcapng"),
                (b"#ROSBAG", "ROS bag"))


def read_truth(path: str | os.PathLike[str], *, crs: Any = None) -> Boxes:
    """Read ground-truth boxes: a folder as LFuji-air ground truth, a file as a boxes CSV.

    The one reader of every ``truth`` input (``--truth`` of the commands, ``Pipeline(truth=...)``).

    Parameters
    ----------
    path
        A boxes CSV (:func:`read_boxes_csv`) or an LFuji-air folder (:func:`read_lfuji_boxes`).
    crs
        CRS of the boxes (default none).

    Raises
    ------
    FileNotFoundError
        When nothing exists at ``path``.
    DataFormatError
        Naming the path, when it is a point cloud (by extension or leading bytes) or another file that is
        not a boxes CSV, or a folder without per-fruit files; the message says what truth is.
    """
    p = Path(path)
    if p.is_dir():
        try:
            return read_lfuji_boxes(p, crs=crs)
        except DataFormatError as exc:
            if exc.path == os.fspath(p):  # the folder itself (no fruit files), not one of its files
                raise DataFormatError(f"{exc.reason}; truth is {TRUTH_FORMS}", path=p) from None
            raise
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file or folder (truth is {TRUTH_FORMS})")
    kind = cloud_kind(p)
    if kind is not None:
        raise DataFormatError(f"looks like a point cloud ({kind}), not ground truth: truth (--truth) is "
                              f"{TRUTH_FORMS}", path=p)
    try:
        return read_boxes_csv(p, crs=crs)
    except DataFormatError as exc:
        if exc.path == os.fspath(p) and exc.line in (None, 1):  # not text, or not the boxes header
            raise DataFormatError(f"{exc.reason} (truth is a boxes CSV or an LFuji-air ground-truth folder)", path=p,
                                  line=exc.line, offset=exc.offset) from None
        raise


def cloud_kind(p: Path) -> str | None:
    """The point-cloud format ``p`` looks like (its extension, else its first bytes), or None."""
    from mtls.io import EXTENSIONS

    fmt = EXTENSIONS.get(p.suffix.lower())
    if fmt is not None and fmt != "text":
        return p.suffix.lstrip(".").upper()
    try:
        with p.open("rb") as fh:
            head = fh.read(8)
    except OSError:
        return None
    return next((kind for magic, kind in _CLOUD_MAGIC if head.startswith(magic)), None)

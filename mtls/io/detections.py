"""Detections out: CSV (one row per fruit) and GeoJSON (one feature per fruit, properties = the row).

GeoJSON coordinates follow RFC 7946 (WGS 84 longitude, latitude, height) when the
cloud's CRS is known, converted with pyproj; the row keeps the coordinates in the
cloud's own CRS (``x_m, y_m, z_m``) and the collection names that CRS under
``mtls:crs``. Without a CRS the coordinates are written as they are (not valid
RFC 7946) and ``mtls:crs`` is null.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import DETECTION_COLUMNS, DetectionTable
from mtls.errors import DataFormatError, decode_text
from mtls.io._files import atomic_path

__all__ = ["write_detections_csv", "write_detections_geojson", "read_table_csv", "read_detections_csv",
           "DETECTION_COLUMNS"]


def write_detections_csv(table: DetectionTable | list[dict[str, Any]], path: str | os.PathLike[str]) -> Path:
    """Write detections as CSV (header = the table's columns, or the standard columns when empty)."""
    out = Path(path)
    rows = list(table)
    cols = list(rows[0]) if rows else list(DETECTION_COLUMNS)
    with atomic_path(out) as tmp:
        with tmp.open("w", encoding="utf-8", newline="\n") as fh:
            fh.write(",".join(cols) + "\n")
            for r in rows:
                fh.write(",".join(repr(r[c]) if isinstance(r[c], float) else str(r[c]) for c in cols) + "\n")
    return out


def _json_value(v: Any) -> Any:
    """JSON has no NaN or infinity: an unknown number (a size without a fit) is null."""
    return None if isinstance(v, float) and not math.isfinite(v) else v


def write_detections_geojson(table: DetectionTable | list[dict[str, Any]], path: str | os.PathLike[str], *,
                             crs=None, id_key: str = "id") -> Path:
    """Write rows with ``x_m``, ``y_m`` (and ``z_m``, when the rows have it) as a GeoJSON FeatureCollection of
    points; each feature's id is its row's ``id_key``, its properties the row."""
    out = Path(path)
    rows = list(table)
    has_z = bool(rows) and "z_m" in rows[0]
    keys = ("x_m", "y_m", "z_m") if has_z else ("x_m", "y_m")
    xyz = np.array([[r[k] for k in keys] for r in rows], dtype=np.float64).reshape(-1, len(keys))
    if crs is not None and len(rows):
        from pyproj import Transformer

        tr = Transformer.from_crs(crs, "EPSG:4979" if has_z else "EPSG:4326", always_xy=True)
        coords = np.column_stack(tr.transform(xyz[:, 0], xyz[:, 1], xyz[:, 2]) if has_z
                                 else tr.transform(xyz[:, 0], xyz[:, 1]))
    else:
        coords = xyz
    feats = [{"type": "Feature", "id": r[id_key], "geometry": {"type": "Point", "coordinates": [float(c) for c in co]},
              "properties": {k: _json_value(v) for k, v in r.items()}} for r, co in zip(rows, coords)]
    doc = {"type": "FeatureCollection", "mtls:crs": crs.to_string() if crs is not None else None, "features": feats}
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return out


def read_table_csv(path: str | os.PathLike[str], required: tuple[str, ...]) -> dict[str, np.ndarray]:
    """A CSV with a header as float columns; a missing column or a bad number names the file and line."""
    p = Path(path)
    rows = list(csv.reader(decode_text(p.read_bytes(), p).splitlines()))
    if not rows:
        raise DataFormatError("empty file, expected a header", path=p, line=1)
    head = [c.strip() for c in rows[0]]
    missing = [c for c in required if c not in head]
    if missing:
        raise DataFormatError(f"missing column(s) {missing}; the header has {head}", path=p, line=1)
    cols: dict[str, list[float]] = {c: [] for c in head}
    for n, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(head):
            raise DataFormatError(f"{len(row)} fields, expected {len(head)}", path=p, line=n)
        for c, v in zip(head, row):
            try:
                cols[c].append(float(v) if v.strip() not in ("", "nan", "None") else float("nan"))
            except ValueError:
                raise DataFormatError(f"column {c!r}: {v!r} is not a number", path=p, line=n) from None
    return {c: np.asarray(v, np.float64) for c, v in cols.items()}


def read_detections_csv(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """A detections CSV of mtls detect as float columns (``id`` as int64); the first eight columns are required."""
    cols = read_table_csv(path, DETECTION_COLUMNS[:8])
    cols["id"] = cols["id"].astype(np.int64)
    return cols

"""The mtls metadata comment carried by PCD and PLY headers.

One header comment ``mtls {json}`` records the CRS (WKT), frame, time reference
and each column's dtype, so that those formats round-trip a cloud exactly
(booleans, for one, are stored as uint8). Other tools ignore the comment.
"""

from __future__ import annotations

import json
import logging
from typing import Any

import numpy as np

from mtls.cloud import PointCloud

log = logging.getLogger(__name__)

__all__ = ["meta_json", "apply_meta", "MARKER", "compact_crs"]

MARKER = "mtls "
#: PLY readers built on RPly (Open3D's) abort on header lines over 1 KiB.
MAX_LINE = 1000


def compact_crs(crs) -> str | None:
    """``AUTHORITY:CODE`` when the CRS is exactly an authority's, else its WKT; None without a CRS."""
    if crs is None:
        return None
    auth = crs.to_authority(min_confidence=100)
    return f"{auth[0]}:{auth[1]}" if auth else crs.to_wkt()


def meta_json(cloud: PointCloud, *, max_line: int | None = None) -> str:
    """One-line JSON with the cloud's CRS, frame, time reference and column dtypes.

    With ``max_line`` (PLY: :data:`MAX_LINE`) the line is kept that short: a CRS that
    has no authority code and whose WKT would make it longer is left out (with a
    warning), then the dtypes.
    """
    meta = {
        "crs": compact_crs(cloud.crs),
        "frame": cloud.frame.value,
        "time_reference": cloud.time_reference.value,
        "dtypes": {k: v.dtype.str for k, v in cloud.columns.items()},
    }
    if cloud.metadata:
        meta["metadata"] = cloud.metadata
    text = json.dumps(meta, separators=(",", ":"))
    if max_line is None:
        return text
    if len(text) > max_line and meta["crs"] is not None:
        log.warning("CRS has no authority code and its WKT is too long for a header comment; not stored")
        meta["crs"] = None
        text = json.dumps(meta, separators=(",", ":"))
    if len(text) > max_line:
        meta.pop("metadata", None)
        text = json.dumps(meta, separators=(",", ":"))
    if len(text) > max_line:
        meta["dtypes"] = {}
        text = json.dumps(meta, separators=(",", ":"))
    return text


def apply_meta(cloud: PointCloud, text: str | None) -> PointCloud:
    """Restore what :func:`meta_json` recorded; a missing or unreadable comment changes nothing."""
    if not text:
        return cloud
    try:
        meta: dict[str, Any] = json.loads(text)
        dtypes = {k: np.dtype(str(v)) for k, v in dict(meta.get("dtypes", {})).items()}
        if any(dt.kind not in "biuf" or dt.shape for dt in dtypes.values()):
            return cloud  # a damaged comment: the file's own types stand
        cols = {k: (v.astype(dtypes[k]) if k in dtypes else v) for k, v in cloud.columns.items()}
        return PointCloud(
            cloud.xyz, cols, crs=meta.get("crs"), frame=meta.get("frame", "unknown"),
            time_reference=meta.get("time_reference", "unknown"),
            metadata=meta.get("metadata") if isinstance(meta.get("metadata"), dict) else None, validate=False,
        )
    except (ValueError, KeyError, TypeError, AttributeError, SyntaxError):
        return cloud

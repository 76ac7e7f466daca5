"""Summaries of a cloud: what ``mtls info`` prints, as plain data."""

from __future__ import annotations

from typing import Any

import numpy as np

from mtls.cloud import PointCloud, TimeReference
from mtls.time import GPS_EPOCH_UNIX_S

__all__ = ["describe", "guess_reflectance_scale", "GPS_EPOCH_UNIX_S"]



def guess_reflectance_scale(values: np.ndarray) -> str:
    """Guess the scale of reflectance-like values.

    Returns
    -------
    str
        ``"percent"`` (0-100, retro-reflectors up to 255 allowed when most values are <= 100),
        ``"fraction"`` (0-1), ``"byte"`` (0-255 with many values above 100),
        ``"uint16"`` (above 255), ``"empty"`` or ``"invalid"`` (NaN or negative values).
    """
    v = np.asarray(values).reshape(-1)
    if v.size == 0:
        return "empty"
    lo, hi = v.min(), v.max()  # NaN and infinities reach the min or the max (NumPy propagates NaN)
    finite = bool(np.isfinite(lo) and np.isfinite(hi))
    return reflectance_scale_from(float(lo), float(hi), int(np.count_nonzero(v > 100.0)) if finite else 0, v.size)


def reflectance_scale_from(lo: float, hi: float, n_above_100: int, n: int) -> str:
    """:func:`guess_reflectance_scale` from the values' minimum, maximum, count above 100 and count
    (statistics a chunked reader gathers without holding the values)."""
    if n == 0:
        return "empty"
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo < 0:
        return "invalid"
    if hi <= 1.0:
        return "fraction"
    if hi > 255.0:
        return "uint16"
    if hi <= 100.0 or n_above_100 / n < 0.01:
        return "percent"
    return "byte"


def describe(cloud: PointCloud) -> dict[str, Any]:
    """A JSON-ready summary: points, bounds, per-column dtype/min/max, CRS, frame, time span, reflectance scale."""
    lo, hi = cloud.bounds
    cols = {}
    for name in cloud.column_names:
        v = cloud[name]
        entry: dict[str, Any] = {"dtype": str(v.dtype)}
        if v.size:
            finite = v[np.isfinite(v)] if v.dtype.kind == "f" else v
            entry["min"] = finite.min().item() if finite.size else None
            entry["max"] = finite.max().item() if finite.size else None
            if v.dtype.kind == "f":
                entry["n_nonfinite"] = int(v.size - finite.size)
        cols[name] = entry
    out: dict[str, Any] = {
        "n_points": cloud.n_points,
        "bounds": {"min": lo.tolist(), "max": hi.tolist()} if cloud.n_points else None,
        "columns": cols,
        "crs": cloud.crs.to_string() if cloud.crs is not None else None,
        "crs_name": cloud.crs.name if cloud.crs is not None else None,
        "frame": cloud.frame.value,
    }
    if "time" in cloud and cloud.n_points:
        t = cloud["time"]
        span: dict[str, Any] = {"start_s": float(t.min()), "end_s": float(t.max()),
                                "duration_s": float(t.max() - t.min()), "reference": cloud.time_reference.value}
        if cloud.time_reference == TimeReference.GPS:
            import datetime as dt

            # GPS time has no leap seconds; shown in GPS time scale, labelled as such.
            start = dt.datetime.fromtimestamp(GPS_EPOCH_UNIX_S + float(t.min()), tz=dt.timezone.utc)
            span["start_gps_iso"] = start.strftime("%Y-%m-%dT%H:%M:%S.%f") + " (GPS time scale)"
        out["time"] = span
    if "reflectance" in cloud:
        out["reflectance_scale"] = guess_reflectance_scale(cloud["reflectance"])
        stated = cloud.metadata.get("reflectance")
        if isinstance(stated, dict):  # what the reader said it is (mtls.reflectance)
            out["reflectance_stated"] = stated
    elif "intensity" in cloud:
        out["intensity_scale"] = guess_reflectance_scale(cloud["intensity"])
    return out

"""Reflectance analysis of labelled clouds (Table 1 and Fig. 7b of Gené-Mola et al. 2019).

Per class: number of points, mean and standard deviation of the reflectance (the
maximum-likelihood Gaussian fit); :mod:`mtls.pipeline.figures` writes them as CSV and the
histograms with their Gaussians as a PNG.
"""

from __future__ import annotations

import numpy as np

from mtls.cloud import PointCloud
from mtls.errors import InputError

__all__ = ["reflectance_by_class", "DEFAULT_CLASS_NAMES"]

#: classification codes of the twin (and LAS: 5 high vegetation) -> names
DEFAULT_CLASS_NAMES = {5: "leaves", 64: "trunks", 65: "apples"}


def reflectance_by_class(cloud: PointCloud, *, class_column: str = "classification",
                         names: dict[int, str] | None = None) -> list[dict]:
    """One row per class: ``class``, ``code``, ``n``, ``mean_pct``, ``std_pct`` (Gaussian fit: mean, population std)."""
    names = names or DEFAULT_CLASS_NAMES
    if class_column not in cloud:
        raise InputError(f"no class column {class_column!r}; the cloud has {cloud.column_names}")
    if "reflectance" not in cloud:
        raise InputError("the cloud has no 'reflectance' column")
    cls = cloud[class_column]
    r = cloud["reflectance"].astype(np.float64)
    rows = []
    for code, name in names.items():
        v = r[cls == code]
        rows.append({"class": name, "code": int(code), "n": int(v.size),
                     "mean_pct": float(v.mean()) if v.size else float("nan"),
                     "std_pct": float(v.std()) if v.size else float("nan")})
    return rows



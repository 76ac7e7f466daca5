"""Reflectance analysis of labelled clouds (Table 1 and Fig. 7b of Gené-Mola et al. 2019).

Per class: number of points, mean and standard deviation of the reflectance (the
maximum-likelihood Gaussian fit), written as CSV, and the histograms with their
Gaussians as a PNG.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mtls.cloud import PointCloud
from mtls.errors import InputError
from mtls.evaluate.plots import new_figure, save_png
from mtls.io._files import atomic_path

__all__ = ["reflectance_by_class", "write_reflectance_csv", "plot_reflectance", "DEFAULT_CLASS_NAMES"]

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


def write_reflectance_csv(rows: list[dict], path: str | os.PathLike[str]) -> Path:
    out = Path(path)
    with atomic_path(out) as tmp:
        tmp.write_text("class,code,n,mean_pct,std_pct\n" + "".join(
            f"{r['class']},{r['code']},{r['n']},{r['mean_pct']:.4f},{r['std_pct']:.4f}\n" for r in rows))
    return out


def plot_reflectance(cloud: PointCloud, rows: list[dict], path: str | os.PathLike[str], *,
                     class_column: str = "classification", threshold_pct: float | None = 60.0) -> Path:
    """Histograms per class with their Gaussian fits (Fig. 7b), and the threshold line."""
    fig, ax = new_figure()
    x = np.linspace(0, 100, 401)
    for row, colour in zip(rows, ("tab:green", "tab:brown", "tab:red", "tab:blue")):
        v = cloud["reflectance"][cloud[class_column] == row["code"]]
        if not v.size:
            continue
        ax.hist(v, bins=np.arange(0, 102, 2), density=True, alpha=0.25, color=colour)
        g = np.exp(-0.5 * ((x - row["mean_pct"]) / row["std_pct"]) ** 2) / (row["std_pct"] * np.sqrt(2 * np.pi))
        ax.plot(x, g, color=colour, label=f"{row['class']} {row['mean_pct']:.1f} ± {row['std_pct']:.1f} %")
    if threshold_pct is not None:
        ax.axvline(threshold_pct, color="k", ls="-.", lw=1, label=f"R_th = {threshold_pct:g} %")
    ax.set_xlabel("apparent reflectance R [%]")
    ax.set_ylabel("density")
    ax.legend(fontsize=8)
    return save_png(fig, path)

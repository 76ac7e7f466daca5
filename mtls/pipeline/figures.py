"""Tables and figures of the evaluation as files: Table 1's CSV and Fig. 7b (a sweep's figures are in its HTML report).

The numbers come from :mod:`mtls.evaluate` (in memory); this module only writes them, as PNG
(matplotlib, Agg backend) and CSV, each under a temporary name renamed when complete.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mtls.cloud import PointCloud
from mtls.io.atomic import atomic_path

__all__ = ["new_figure", "save_png", "write_reflectance_csv", "plot_reflectance"]


def new_figure(width_in: float = 6.0, height_in: float = 4.0):
    """(figure, axes) on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(width_in, height_in), dpi=120)


def save_png(fig, path: str | os.PathLike[str]) -> Path:
    """Write a figure as PNG (temporary name, then renamed) and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out = Path(path)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return out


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

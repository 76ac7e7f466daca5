"""``mtls reflectance``'s files: a labelled cloud in, Table 1 (reflectance per class) as CSV and Fig. 7b as PNG."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["reflectance_files"]


def reflectance_files(cloud_path: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
                      names: Mapping[int, str], class_column: str = "classification",
                      threshold_pct: float | None = 60.0,
                      reflectance: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
    """Write ``reflectance.csv`` and ``reflectance.png`` of a labelled cloud into ``out_dir`` (created).

    Parameters
    ----------
    cloud_path
        A cloud with reflectance (%) and a class column.
    out_dir
        The output folder.
    names
        Class code -> name, the classes of the table in this order.
    class_column
        The column holding the class codes.
    threshold_pct
        R_th, drawn as a line on the figure (None: no line).
    reflectance
        ``from``, ``scale`` and ``max`` (see :func:`~mtls.pipeline.inputs.map_reflectance`).

    Returns
    -------
    list of dict
        The table's rows (class, code, n, mean_pct, std_pct).
    """
    from mtls.evaluate.reflectance import reflectance_by_class
    from mtls.io import read
    from mtls.pipeline.figures import plot_reflectance, write_reflectance_csv
    from mtls.pipeline.inputs import map_reflectance

    opts = dict(reflectance or {})
    cloud = map_reflectance(read(cloud_path), column=opts.get("from"), scale=opts.get("scale"),
                            max_pct=opts.get("max"), path=cloud_path)
    rows = reflectance_by_class(cloud, class_column=class_column, names=dict(names))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_reflectance_csv(rows, out / "reflectance.csv")
    plot_reflectance(cloud, rows, out / "reflectance.png", class_column=class_column, threshold_pct=threshold_pct)
    return rows

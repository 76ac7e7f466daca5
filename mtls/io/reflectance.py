"""Reflectance taken from another column as a cloud is read: the ``--reflectance-from/-scale/-max`` options.

The one mapping of every command that reads a cloud with those options (``detect``, ``steps``, ``sweep``,
``train``), and of a labels file rebuilt from its source cloud (:mod:`mtls.io.labels`), which applies the
options the detector recorded.
"""

from __future__ import annotations

import logging
from typing import Any

from mtls.errors import DataFormatError, UsageError

__all__ = ["map_reflectance"]

log = logging.getLogger(__name__)


def map_reflectance(cloud: Any, *, column: str | None = None, scale: float | None = None, max_pct: float | None = None,
                    path: Any = None) -> Any:
    """The cloud with ``reflectance`` (%) taken from ``column`` times ``scale``, retro-reflectors clipped.

    ``max_pct`` accepts values in (100, max_pct] (the VLP-16 reports retro-reflectors as 101-255):
    they are clipped to 100 % with a warning; a value above ``max_pct`` is an error. Without any
    option the cloud is returned as it is.
    """
    import numpy as np

    if column is None and scale is None and max_pct is None:
        return cloud
    name = column or "reflectance"
    if name not in cloud:
        raise DataFormatError(f"--reflectance-from {name}: no such column (columns: {cloud.column_names})", path=path)
    r = np.asarray(cloud[name], np.float64) * (1.0 if scale is None else scale)
    if max_pct is not None:
        if max_pct < 100:
            raise UsageError(f"--reflectance-max must be at least 100 %; got {max_pct:g}")
        beyond = r > max_pct
        if beyond.any():
            raise DataFormatError(f"{int(beyond.sum())} reflectance value(s) above --reflectance-max {max_pct:g} % "
                                  f"(largest {r.max():g})", path=path)
        over = r > 100
        if over.any():
            log.warning("%s: %d reflectance value(s) in (100, %g] %% (retro-reflectors) clipped to 100 %%",
                        path or "cloud", int(over.sum()), max_pct)
            r = np.minimum(r, 100.0)
    out = cloud.with_columns(reflectance=r.astype(np.float32))
    if column is not None or scale is not None:  # the user has said what the values are: % from now on
        from mtls.reflectance import reflectance_statement, statement_of

        was = statement_of(cloud)
        sensor = was["sensor"] if was else "the cloud"
        out.metadata["reflectance"] = reflectance_statement(
            "percent", sensor=sensor, meaning=f"% of diffuse reflectance: {name} × {1.0 if scale is None else scale:g}"
                                              " (--reflectance-from/--reflectance-scale)")
    return out

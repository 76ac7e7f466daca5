"""``mtls merge``: clouds that share a CRS into one file, the recording of each point kept."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import PointCloud, crs_equal
from mtls.errors import InputError, UsageError
from mtls.io import read, write
from mtls.provenance import provenance

__all__ = ["merge_clouds", "merge_files"]


def merge_clouds(clouds: Sequence[PointCloud], names: Sequence[str], *, columns: str = "same",
                 source_column: str | None = "point_source_id") -> PointCloud:
    """One cloud from several in the same CRS and frame.

    Parameters
    ----------
    clouds, names
        The clouds and what to call them in messages (their files).
    columns
        ``"same"``: every cloud must have the same columns (an error names the difference);
        ``"common"``: keep the columns all of them have, drop the others.
    source_column
        A uint16 column numbering each point's cloud 1, 2, ... (``point_source_id``, LAS's own field),
        or None. A cloud that already has the column keeps its values.

    Raises
    ------
    InputError
        For clouds in different CRSs or frames, or (``columns="same"``) with different columns.
    """
    if columns not in ("same", "common"):
        raise UsageError(f"columns must be 'same' or 'common'; got {columns!r}")
    if not clouds:
        raise UsageError("nothing to merge")
    first = clouds[0]
    for c, name in zip(clouds[1:], names[1:]):
        if not crs_equal(c.crs, first.crs):
            raise InputError(f"{name} is in {c.crs.name if c.crs else 'no CRS'}, {names[0]} in "
                             f"{first.crs.name if first.crs else 'no CRS'}: reproject one of them first")
        if c.frame != first.frame:
            raise InputError(f"{name} is in frame {c.frame.value!r}, {names[0]} in {first.frame.value!r}")
    out = []
    for k, c in enumerate(clouds, start=1):
        if source_column and source_column not in c:
            c = c.with_columns(**{source_column: np.full(c.n_points, k, np.uint16)})
        out.append(c)
    common = set.intersection(*(set(c.column_names) for c in out))
    if columns == "same":
        for c, name in zip(out[1:], names[1:]):
            if set(c.column_names) != set(out[0].column_names):
                only_a = sorted(set(out[0].column_names) - set(c.column_names))
                only_b = sorted(set(c.column_names) - set(out[0].column_names))
                raise InputError(f"{names[0]} and {name} have different columns (only in {names[0]}: {only_a}; only "
                                 f"in {name}: {only_b}): merge with --columns common to keep the shared ones")
    else:
        keep = [n for n in out[0].column_names if n in common]
        out = [c.without_columns(*[n for n in c.column_names if n not in keep]) for c in out]
    return PointCloud.concatenate(out)


def merge_files(inputs: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str], *, columns: str = "same",
                source_column: str | None = "point_source_id") -> Path:
    """Read, merge (:func:`merge_clouds`) and write one file with the provenance of every input."""
    paths = [Path(p) for p in inputs]
    merged = merge_clouds([read(p) for p in paths], [str(p) for p in paths], columns=columns,
                          source_column=source_column)
    target = Path(out)
    record = provenance(inputs={f"cloud_{k}": p for k, p in enumerate(paths, start=1)},
                        params={"columns": columns, "source_column": source_column}, command="merge")
    options: dict[str, Any] = {"provenance": record} if target.suffix.lower() in (".las", ".laz") else {}
    return write(merged, target, **options)

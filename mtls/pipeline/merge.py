"""``mtls merge``: clouds that share a CRS into one file, the recording of each point kept."""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import PointCloud, crs_equal
from mtls.errors import InputError, UsageError
from mtls.georef.align import AlignParams, align_passes
from mtls.io import read, write
from mtls.provenance import provenance

__all__ = ["merge_clouds", "merge_files", "source_ids"]

log = logging.getLogger(__name__)


def source_ids(values: Sequence[np.ndarray | None], n_points: Sequence[int]) -> tuple[list[np.ndarray], bool]:
    """Each input's source column, renumbered when it does not tell the inputs apart.

    Parameters
    ----------
    values
        Per input, its ``point_source_id`` values, or None where it has no such column.
    n_points
        Per input, its number of points.

    Returns
    -------
    (per input a uint16 array, whether the column was renumbered)
        The values are kept when every input has the column and no value is held by two inputs
        (files of mtls georef of different recordings: 1 and 2). Otherwise (an input without the
        column, or a value shared by two inputs: LAS files of another tool with ``point_source_id``
        all 0) every distinct (input, value) pair gets the next number from 1, in the order of the
        inputs and then of the values: each input's own number (1, 2, ...) when each holds one value
        (or none: an input without the column is one source).

    Raises
    ------
    InputError
        When the renumbered sources would pass 65,535 (LAS's uint16 field).
    """
    if all(v is not None for v in values):
        seen: set[int] = set()
        disjoint = True
        for v in values:
            held = set(np.unique(np.asarray(v)).tolist())
            disjoint = disjoint and not (seen & held)
            seen |= held
        if disjoint:
            return [np.asarray(v).astype(np.uint16) for v in values], False
    out, nxt = [], 1
    for v, n in zip(values, n_points, strict=True):
        if v is None:
            out.append(np.full(n, nxt, np.uint16))
            nxt += 1
            continue
        u, inv = np.unique(np.asarray(v), return_inverse=True)
        if nxt + max(u.size, 1) - 1 > 65535:
            raise InputError("more than 65,535 sources: point_source_id cannot tell them apart")
        out.append((nxt + inv.reshape(-1)).astype(np.uint16))
        nxt += max(u.size, 1)
    return out, True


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
        or None. Clouds that all have the column keep its values when no value is in two of them;
        otherwise the column does not tell the clouds apart (LAS files of another tool: all 0) and is
        replaced (:func:`source_ids`: each cloud's number, or one number per cloud and former value),
        with a warning.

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
    out = list(clouds)
    if source_column:
        ids, renumbered = source_ids([c[source_column] if source_column in c else None for c in clouds],
                                     [c.n_points for c in clouds])
        if renumbered and any(source_column in c and not np.array_equal(c[source_column], i)
                              for c, i in zip(clouds, ids)):
            held = ", ".join(f"{name}: {_values(c[source_column])}" for c, name in zip(clouds, names)
                             if source_column in c)
            log.warning("%s does not tell the inputs apart (%s): replaced by each point's input, numbered %d..%d "
                        "in the order given", source_column, held, 1, int(max(int(i.max(initial=0)) for i in ids)))
        out = [c.with_columns(**{source_column: i}) for c, i in zip(clouds, ids)]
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


def _values(v: np.ndarray) -> str:
    u = np.unique(v)
    return "none" if u.size == 0 else (f"all {u[0]}" if u.size == 1 else f"{u.size} values from {u[0]} to {u[-1]}")


def merge_files(inputs: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str], *, columns: str = "same",
                source_column: str | None = "point_source_id", align: bool = False,
                align_params: AlignParams | None = None) -> tuple[Path, dict[str, Any] | None]:
    """Read, merge (:func:`merge_clouds`) and write one file with the provenance of every input.

    With ``align`` the clouds are passes of one row: each after the first is registered onto the first
    (:func:`mtls.georef.align.align_passes`, bounded by ``align_params``' σ or its defaults) before the merge.

    Returns
    -------
    (the written file, the alignment report or None; it is in the file's provenance too)
    """
    paths = [Path(p) for p in inputs]
    clouds = [read(p) for p in paths]
    report = None
    if align:
        clouds, report = align_passes(clouds, params=align_params)
    merged = merge_clouds(clouds, [str(p) for p in paths], columns=columns, source_column=source_column)
    target = Path(out)
    params: dict[str, Any] = {"columns": columns, "source_column": source_column, "align_passes": align}
    if report is not None:
        params["alignment"] = report
    record = provenance(inputs={f"cloud_{k}": p for k, p in enumerate(paths, start=1)}, params=params,
                        command="merge")
    options: dict[str, Any] = {"provenance": record} if target.suffix.lower() in (".las", ".laz") else {}
    return write(merged, target, **options), report

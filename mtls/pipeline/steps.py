"""The per-step table (Table 2) of a cloud file against its ground truth, and its JSON file.

The one path of ``mtls steps`` and of the pipeline's steps stage (:class:`~mtls.pipeline.pipeline.Pipeline`):
the truth is read by :func:`~mtls.io.boxes.read_truth` and, as in :mod:`mtls.pipeline.evaluate`, the boxes
the cloud shows fewer than ``min_truth_points`` points of are left out before
:func:`~mtls.evaluate.steps.step_table` runs the detector step by step.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mtls.pipeline.evaluate import EVALUATE_DEFAULTS

if TYPE_CHECKING:
    from mtls.cloud import Boxes
    from mtls.params import DetectionParams

__all__ = ["steps_file", "write_steps", "TIMING_KEYS"]

#: the keys of a row that depend on the machine's speed
TIMING_KEYS = ("seconds", "timings_s")


def steps_file(cloud_path: str | os.PathLike[str], truth: Boxes | str | os.PathLike[str],
               params: DetectionParams | None = None, *,
               min_truth_points: int = EVALUATE_DEFAULTS["min_truth_points"],
               reflectance: Mapping[str, Any] | None = None,
               progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """The rows of the per-step table of a cloud (S, S+M1..M3, with and without the FP filter).

    Parameters
    ----------
    cloud_path
        A cloud with reflectance (%), or a labels file of ``mtls detect`` (:mod:`mtls.io.labels`: its source
        is read where the candidates do not hold every point the steps need).
    truth
        The boxes, or their path: a boxes CSV or an LFuji-air folder.
    params
        The detector's parameters (default Table A1).
    min_truth_points
        Boxes holding fewer of the cloud's points are left out of the truth (0: every box counts).
    reflectance
        ``from``, ``scale`` and ``max``: where the reflectance comes from (see
        :func:`~mtls.pipeline.inputs.map_reflectance`; default the ``reflectance`` column as it is).
    progress
        Called with each step and each of its detector stages.

    Returns
    -------
    list of dict
        One row per step: its scores, ``step``, ``seconds`` and ``timings_s``.
    """
    from mtls.evaluate.metrics import visible_boxes
    from mtls.evaluate.steps import step_table
    from mtls.io.labels import labelled_cloud
    from mtls.params import DetectionParams
    from mtls.pipeline.evaluate import load_truth
    from mtls.pipeline.inputs import map_reflectance

    opts = dict(reflectance or {})
    threshold = (params or DetectionParams()).reflectance_min_pct  # a labels file's candidates hold the points past it
    cloud = map_reflectance(labelled_cloud(cloud_path, whole=int(min_truth_points) > 0, min_reflectance_pct=threshold),
                            column=opts.get("from"), scale=opts.get("scale"), max_pct=opts.get("max"), path=cloud_path)
    boxes = visible_boxes(load_truth(truth), cloud.xyz, int(min_truth_points))
    return step_table(cloud, boxes, params, progress=progress)


def write_steps(path: str | os.PathLike[str], rows: Sequence[dict[str, Any]] | Mapping[str, Sequence[dict[str, Any]]],
                *, timings: bool = True) -> Path:
    """Write the rows as JSON (indented, a final newline; temporary name, then renamed).

    Parameters
    ----------
    path
        The JSON file.
    rows
        One input's rows (a list), or rows by input (an object of lists).
    timings
        Keep :data:`TIMING_KEYS`; without them the file's bytes do not depend on the machine's speed.
    """
    from mtls.io.atomic import atomic_path

    def strip(rs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
        return [dict(r) if timings else {k: v for k, v in r.items() if k not in TIMING_KEYS} for r in rs]

    doc: Any = strip(rows) if not isinstance(rows, Mapping) else {str(k): strip(v) for k, v in rows.items()}
    out = Path(path)
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return out

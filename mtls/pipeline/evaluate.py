"""Scoring files: a labelled cloud against ground-truth boxes (Section 2.4).

The one path of ``mtls evaluate`` and of the pipeline's evaluate stage (:class:`~mtls.pipeline.pipeline.Pipeline`),
so that the two cannot disagree: the truth is read by :func:`~mtls.io.boxes.read_truth`, the boxes the
cloud shows fewer than ``min_truth_points`` points of are left out (:func:`~mtls.evaluate.metrics.visible_boxes`),
and the rest scored by :func:`~mtls.evaluate.metrics.evaluate_points`. The defaults of every option are
:data:`EVALUATE_DEFAULTS`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mtls.cloud import Boxes
    from mtls.evaluate.metrics import Scores

__all__ = ["EVALUATE_DEFAULTS", "ASSIGNMENTS", "evaluate_labels", "write_scores", "load_truth"]

#: the scoring options and their defaults: mtls evaluate's options and a pipeline's [evaluate] keys
EVALUATE_DEFAULTS: dict[str, Any] = {"assignment": "paper", "min_points_in_box": 10, "min_truth_points": 0}
#: the scoring rules (see mtls.evaluate.metrics.evaluate_points)
ASSIGNMENTS = ("paper", "one_to_one", "public_code")


def load_truth(truth: Boxes | str | os.PathLike[str]) -> Boxes:
    """``truth`` itself when it is boxes, else the boxes read from the path (:func:`~mtls.io.boxes.read_truth`)."""
    from mtls.cloud import Boxes
    from mtls.io.boxes import read_truth

    return truth if isinstance(truth, Boxes) else read_truth(truth)


def evaluate_labels(labels_path: str | os.PathLike[str], truth: Boxes | str | os.PathLike[str], *,
                    assignment: str = EVALUATE_DEFAULTS["assignment"],
                    min_points_in_box: int = EVALUATE_DEFAULTS["min_points_in_box"],
                    min_truth_points: int = EVALUATE_DEFAULTS["min_truth_points"]) -> Scores:
    """Score a labelled cloud (``mtls detect``'s ``.labels.las``) against ground-truth boxes.

    Parameters
    ----------
    labels_path
        A cloud with a ``detection_id`` column (-1: no detection): a labels file of either form
        (:mod:`mtls.io.labels`; its source cloud is read only for ``min_truth_points``).
    truth
        The boxes, or their path: a boxes CSV or an LFuji-air folder.
    assignment
        The scoring rule, one of :data:`ASSIGNMENTS`.
    min_points_in_box
        Points of a detection inside a box for the detection to hit it.
    min_truth_points
        Boxes holding fewer of the cloud's points are left out of the truth (0: every box counts).

    Returns
    -------
    Scores
        The Section 2.4 counts and rates.

    Raises
    ------
    DataFormatError
        When the cloud has no ``detection_id`` column, or the truth is not boxes (see read_truth).
    """
    from mtls.errors import DataFormatError
    from mtls.evaluate.metrics import evaluate_points, visible_boxes
    from mtls.io.labels import labelled_cloud

    # the scores count only the labelled points; the truth boxes' visibility counts every point of the cloud
    cloud = labelled_cloud(labels_path, whole=int(min_truth_points) > 0)
    if "detection_id" not in cloud:
        raise DataFormatError(f"no 'detection_id' column (columns: {cloud.column_names}); run mtls detect first",
                              path=labels_path)
    boxes = visible_boxes(load_truth(truth), cloud.xyz, int(min_truth_points))
    return evaluate_points(cloud.xyz, cloud["detection_id"], boxes, assignment=str(assignment),
                           min_points_in_box=int(min_points_in_box))


def write_scores(path: str | os.PathLike[str], scores: Scores | Mapping[str, Scores], *,
                 options: Mapping[str, Any] | None = None) -> Path:
    """Write scores as JSON (indented, a final newline; temporary name, then renamed).

    Parameters
    ----------
    path
        The JSON file.
    scores
        One input's scores (an object of the counts and rates), or scores by input (an object of those).
    options
        Also recorded, under ``options``, in one input's object (the pipeline records its [evaluate] options).
    """
    from mtls.evaluate.metrics import Scores
    from mtls.io.atomic import atomic_path

    if isinstance(scores, Scores):
        doc: dict[str, Any] = scores.as_dict()
        if options is not None:
            doc = dict(doc, options=dict(options))
    else:
        doc = {str(k): v.as_dict() for k, v in scores.items()}
    out = Path(path)
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return out

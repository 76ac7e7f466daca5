"""The labels as files other commands read, written as one set from the state (on every save, and by ``--export``).

In ``LABELS_DIR``:

- ``boxes.csv``: one box per labelled fruit, the boxes contract (:func:`mtls.io.boxes.write_boxes_csv`), what
  ``mtls evaluate --truth``, ``steps``, ``sweep`` and ``train`` read;
- ``ground_truth/<stem>/fruit_<id>.txt``: the same boxes as an LFuji-air ground-truth folder (each file the
  eight corners of one box as ``x y z`` rows, :func:`mtls.io.boxes.read_lfuji_boxes` gives the box back);
  ``--truth LABELS_DIR/ground_truth/`` matches it to the cloud by stem;
- ``reviewed.csv``: every detection with its review: ``id, x_m, y_m, z_m, n_points, status`` (pending,
  accepted, rejected, split, merged), ``fruit`` (the fruit ids it became, ``;``-separated), ``probability``
  (the model's, with ``--model``; empty without), ``review_rank`` (its place in the review order);
- ``label.json``: the record (written last): inputs with their SHA-256, the journal's revision, counts of
  fruit, of each status and of each action, and the software versions.

The set is written by :func:`mtls.io.atomic.output_set`: whole or not at all.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import Boxes
from mtls.io.atomic import output_set
from mtls.io.boxes import write_boxes_csv
from mtls.io.detections import write_detections_csv
from mtls.label.state import STATUSES, LabelState

__all__ = ["write_labels", "fruit_boxes", "reviewed_rows", "EXPORT_NAMES", "RECORD_NAME"]

RECORD_NAME = "label.json"
EXPORT_NAMES = ("boxes.csv", "reviewed.csv", "ground_truth", RECORD_NAME)


def fruit_boxes(state: LabelState, crs: Any = None) -> Boxes:
    """The labelled fruit as :class:`~mtls.cloud.Boxes`, in fruit id order."""
    fruit = sorted(state.fruit.values(), key=lambda f: f.id)
    b = np.array([f.box for f in fruit], np.float64).reshape(-1, 6)
    return Boxes(np.array([f.id for f in fruit], np.int64), b[:, :3], b[:, 3:], crs=crs)


def reviewed_rows(state: LabelState) -> list[dict[str, Any]]:
    """One row per candidate, in id order (see the module notes)."""
    rank = {c: k for k, c in enumerate(state.order)}
    rows = []
    for cid in sorted(state.candidates):
        c = state.candidates[cid]
        rows.append({"id": cid, "x_m": float(c.centroid[0]), "y_m": float(c.centroid[1]), "z_m": float(c.centroid[2]),
                     "n_points": c.n_points, "status": state.status[cid],
                     "fruit": ";".join(str(f) for f in state.fruit_of(cid)),
                     "probability": "" if c.probability is None else float(c.probability),
                     "review_rank": rank[cid]})
    return rows


def _corners(box: tuple[float, ...]) -> str:
    lines = []
    for x in (box[0], box[3]):
        for y in (box[1], box[4]):
            for z in (box[2], box[5]):
                lines.append(f"{x!r} {y!r} {z!r}")
    return "\n".join(lines) + "\n"


def write_labels(state: LabelState, folder: str | os.PathLike[str], stem: str, *, crs: Any = None,
                 record: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write the labels set of ``state`` into ``folder`` (see the module notes); returns the paths by name.

    Parameters
    ----------
    state
        The review state.
    folder
        ``LABELS_DIR``.
    stem
        The cloud's stem (names the LFuji-air folder).
    crs
        The cloud's CRS (recorded; the boxes are in it).
    record
        Extra fields of ``label.json`` (the inputs and their hashes).
    """
    out = Path(folder)
    boxes = fruit_boxes(state, crs)
    statuses = dict.fromkeys(STATUSES, 0)
    for s in state.status.values():
        statuses[s] += 1
    doc = dict(record or {}, revision=state.revision, fruit=len(boxes), candidates=len(state.order),
               reviewed=state.reviewed, status=statuses, actions=dict(state.counts),
               crs=crs.to_wkt() if crs is not None else None)
    with output_set(out, RECORD_NAME, members=EXPORT_NAMES) as staged:
        write_boxes_csv(boxes, staged.path("boxes.csv"))
        write_detections_csv(reviewed_rows(state), staged.path("reviewed.csv"))
        gt = staged.path("ground_truth") / stem
        gt.mkdir(parents=True)
        for f in sorted(state.fruit.values(), key=lambda f: f.id):
            (gt / f"fruit_{f.id}.txt").write_text(_corners(f.box), encoding="utf-8")
        staged.path(RECORD_NAME).write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return {name: out / name for name in EXPORT_NAMES}

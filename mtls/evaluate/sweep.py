"""The reflectance-threshold sweep of Fig. 7a: precision, recall and F1 against R_th, before FP removal."""

from __future__ import annotations

import dataclasses

from mtls.cloud import Boxes, PointCloud
from mtls.cluster.detect import detect
from mtls.evaluate.metrics import evaluate_points
from mtls.params import DetectionParams

__all__ = ["threshold_sweep"]


def threshold_sweep(cloud: PointCloud, truth: Boxes, thresholds_pct, *, params: DetectionParams | None = None,
                    split: str = "m2") -> list[dict]:
    """Scores of segmentation + ``split`` (no FP removal, as Fig. 7a) for each threshold."""
    base = params or DetectionParams()
    rows = []
    for th in thresholds_pct:
        p = dataclasses.replace(base, reflectance_min_pct=float(th))
        res = detect(cloud, p, split=split, fp_filter=False)
        s = evaluate_points(cloud.xyz, res.labels, truth)
        rows.append({"reflectance_min_pct": float(th), "precision": s.precision, "recall": s.recall, "f1": s.f1,
                     "success_l": s.success_l, "detections": s.n_detections})
    return rows



"""Detection on files: read a cloud, detect, write the four outputs of ``mtls detect``.

For an input ``<stem>.<ext>`` the outputs in the output folder are:

- ``<stem>.detections.csv``: one row per detected fruit;
- ``<stem>.detections.geojson``: one point feature per fruit (properties = the row);
- ``<stem>.labels.las``: every input point, every input column, plus ``detection_id``
  (int32, -1 for none), with the provenance record in a VLR;
- ``<stem>.run.json``: resolved parameters, software versions, input hash, counts and
  per-stage timings.

The first three are byte-for-byte reproducible; ``run.json`` holds timings, which are not.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import PointCloud
from mtls.cluster.detect import DetectionResult, detect
from mtls.cluster.split import SplitMethod
from mtls.io import read
from mtls.io._files import atomic_path
from mtls.io.detections import detection_rows, write_detections_csv, write_detections_geojson
from mtls.io.las import write_las
from mtls.params import DetectionParams, params_to_dict
from mtls.provenance import provenance

__all__ = ["detect_file", "output_stem"]


def output_stem(path: str | os.PathLike[str]) -> str:
    """``tree3.laz`` -> ``tree3``; ``a.b.pcd`` -> ``a.b``."""
    return Path(path).name.rsplit(".", 1)[0] if "." in Path(path).name else Path(path).name


def detect_file(
    path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    params: DetectionParams | None = None,
    *,
    split: SplitMethod | str = SplitMethod.M2,
    fp_filter: bool = True,
    cloud: PointCloud | None = None,
    model=None,
    sphere_fit: bool = False,
    extra_provenance: dict[str, Any] | None = None,
) -> dict[str, Path]:
    """Detect fruit in one file and write the outputs; returns their paths by kind.

    With ``model`` (a :class:`~mtls.cluster.learn.DetectorModel`) the calibrated detector
    runs instead of the paper's; with ``sphere_fit`` every row gets a RANSAC sphere
    (``sphere_x_m``, ``sphere_y_m``, ``sphere_z_m``, ``sphere_diameter_m``, NaN when no fit).
    """
    params = params or DetectionParams()
    method = SplitMethod.parse(split)
    src = Path(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pc = cloud if cloud is not None else read(src)
    stem = output_stem(src)
    if model is not None:
        from mtls.cluster.features import cluster_features
        from mtls.cluster.learn import detect_with_model

        labels = detect_with_model(pc, model)
        sel = labels >= 0
        feats = cluster_features(pc.xyz[sel], pc["reflectance"][sel].astype(np.float64), labels[sel])
        params = model.params
        result = None
        extra_prov = {"model": str(model.training.get("clouds", [])), "point_threshold": model.point_threshold}
    else:
        result = detect(pc, params, split=method, fp_filter=fp_filter)
        labels, feats = result.labels, result.detections
        extra_prov = {}
    inputs = {"cloud": src}
    record = provenance(inputs=inputs, params=params_to_dict(params), split=method.value if model is None else "model",
                        fp_filter=fp_filter, sphere_fit=sphere_fit, command="detect", **extra_prov,
                        **(extra_provenance or {}))
    extra = None
    if sphere_fit:
        from mtls.cluster.sphere import fit_spheres

        fits = fit_spheres(pc.xyz, labels)
        nan = np.full(len(feats), np.nan)
        cols = {k: nan.copy() for k in ("sphere_x_m", "sphere_y_m", "sphere_z_m", "sphere_diameter_m")}
        for i, d in enumerate(feats.ids):
            f = fits.get(int(d))
            if f is not None:
                cols["sphere_x_m"][i], cols["sphere_y_m"][i], cols["sphere_z_m"][i] = f.centre
                cols["sphere_diameter_m"][i] = 2 * f.radius_m
        extra = cols
    rows = detection_rows(feats, extra)
    paths = {
        "csv": write_detections_csv(rows, out / f"{stem}.detections.csv"),
        "geojson": write_detections_geojson(rows, out / f"{stem}.detections.geojson", crs=pc.crs),
        "labels": write_las(pc.with_columns(detection_id=labels.astype(np.int32)), out / f"{stem}.labels.las",
                            provenance=record),
    }
    counts = _counts(result) if result is not None else {"input_points": pc.n_points, "detections": len(feats)}
    run = dict(record, counts=counts, timings_s=result.timings_s if result is not None else {},
               outputs={k: str(v) for k, v in paths.items()})
    with atomic_path(out / f"{stem}.run.json") as tmp:
        tmp.write_text(json.dumps(run, indent=2) + "\n", encoding="utf-8")
    paths["run"] = out / f"{stem}.run.json"
    return paths


def _counts(r: DetectionResult) -> dict[str, Any]:
    return {
        "input_points": r.n_input,
        "above_threshold": int(r.threshold_mask.sum()),
        "inliers": int(r.inlier_mask.sum()),
        "segmentation_clusters": len(r.features_segmentation),
        "split_clusters": len(r.features_split),
        "detections": r.n_detections,
    }

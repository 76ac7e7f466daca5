"""Fruit width from the VLP-16's own scan lines, as the laser-line webcam seed measures it with its line.

A scan line is one laser of one rotation (``laser_id``, ``frame``): its returns ordered by azimuth.
For each fruit (a detection) and each line through it:

1. the line's returns the detector kept for the fruit are extended along the line to its edges:
   neighbouring firings (at most 1.5 azimuth steps apart) whose range changes by at most
   ``max_range_step_m`` and that stay within ``max_radius_m`` of the fruit's centroid (the detector's
   reflectance threshold drops the fruit's dim, grazing edges);
2. the chord is the distance between the two extreme returns plus one azimuth step at their range
   (each end lies on average half a step inside the fruit's silhouette).

Lines cross a sphere at every offset from its centre, so chords run from 0 to the diameter: the
diameter is the ``quantile`` (0.9) of the chords of a fruit with at least ``min_lines`` lines (an upper
statistic that one noisy chord does not decide), the median over the row's sides (``side``, e.g. LAS
``point_source_id``) when there are several, times a per-cultivar correction factor fitted as for the
masks (:func:`mtls.sizing.size.fit_correction`). On the paper twin: MAE 9.8 mm, MBE -8.8 mm before
correction, against 32.7 mm for the RANSAC sphere fit of the same points.

References
----------
The laser-line method: fruit width from the two ends of a laser line on the fruit, the median over
frames, and a correction factor per fruit type (``fruit_grading_laser_webcam`` seed).
"""

from __future__ import annotations

import numpy as np

__all__ = ["scanline_diameters"]


def scanline_diameters(xyz: np.ndarray, detection_id: np.ndarray, laser_id: np.ndarray, frame: np.ndarray,
                       azimuth_deg: np.ndarray, range_m: np.ndarray, *, side: np.ndarray | None = None,
                       quantile: float = 0.9, min_lines: int = 3, step_deg: float | None = None,
                       max_range_step_m: float = 0.02, max_radius_m: float = 0.07) -> dict[int, tuple[float, int]]:
    """Diameter (m) and number of lines of every detection id >= 0, from a labelled cloud's scan lines.

    ``step_deg`` defaults to the median azimuth step between neighbouring returns of a line (0.2° at 600 rpm).
    Fruit with fewer than ``min_lines`` lines get NaN.
    """
    det = np.asarray(detection_id, np.int64)
    sides = np.zeros(det.size, np.int64) if side is None else np.asarray(side, np.int64)
    line = (sides * (int(np.max(frame, initial=0)) + 1) + np.asarray(frame, np.int64)) * 64 + np.asarray(laser_id,
                                                                                                         np.int64)
    order = np.lexsort((azimuth_deg, line))
    ln, az, rg, x, d, sd = (line[order], np.asarray(azimuth_deg)[order], np.asarray(range_m)[order],
                            np.asarray(xyz)[order], det[order], sides[order])
    if step_deg is None:
        da = np.diff(az)[np.diff(ln) == 0]
        da = da[(da > 0) & (da < 1.0)]
        step_deg = float(np.median(da)) if da.size else 0.2
    step = np.deg2rad(step_deg)
    # cont[i]: return i continues the surface of return i - 1 on the same line
    cont = np.zeros(ln.size, bool)
    cont[1:] = (ln[1:] == ln[:-1]) & (np.diff(az) <= 1.5 * step_deg) & (np.abs(np.diff(rg)) <= max_range_step_m)
    on = np.flatnonzero(d >= 0)
    if not on.size:
        return {}
    centroid: dict[int, np.ndarray] = {}
    ids, inv = np.unique(d[on], return_inverse=True)
    sums = np.zeros((ids.size, 3))
    np.add.at(sums, inv, x[on])
    counts = np.bincount(inv, minlength=ids.size)
    for k, i in enumerate(ids):
        centroid[int(i)] = sums[k] / counts[k]
    key = d[on] * (ln.max() + 1) + ln[on]
    o = np.argsort(key, kind="stable")
    on, key = on[o], key[o]
    cuts = np.flatnonzero(np.diff(key)) + 1
    chords: dict[tuple[int, int], list[float]] = {}
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, key.size]):
        i0, i1 = int(on[a]), int(on[b - 1])  # the fruit's extreme kept returns on this line
        fid = int(d[i0])
        c = centroid[fid]
        while i0 > 0 and cont[i0] and np.linalg.norm(x[i0 - 1] - c) < max_radius_m:
            i0 -= 1
        while i1 + 1 < ln.size and cont[i1 + 1] and np.linalg.norm(x[i1 + 1] - c) < max_radius_m:
            i1 += 1
        if i1 > i0:
            chord = float(np.linalg.norm(x[i1] - x[i0]) + rg[i0:i1 + 1].mean() * step)
            chords.setdefault((fid, int(sd[i0])), []).append(chord)
    out: dict[int, tuple[float, int]] = {}
    per_fruit: dict[int, list[tuple[float, int]]] = {}
    for (fid, _), ch in chords.items():
        if len(ch) >= min_lines:
            per_fruit.setdefault(fid, []).append((float(np.quantile(ch, quantile)), len(ch)))
    for fid in centroid:
        got = per_fruit.get(fid)
        out[fid] = ((float(np.median([g[0] for g in got])), int(sum(g[1] for g in got))) if got
                    else (float("nan"), int(sum(len(v) for (f, _), v in chords.items() if f == fid))))
    return out

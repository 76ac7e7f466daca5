"""Detection on files: read a cloud, detect, write the four outputs of ``mtls detect``.

For an input ``<stem>.<ext>`` the outputs in the output folder are:

- ``<stem>.detections.csv``: one row per detected fruit (with ``pass_id`` and ``n_passes``, the passes its
  points come from, when the cloud has ``point_source_id``: :func:`mtls.cluster.features.pass_columns`);
- ``<stem>.detections.geojson``: one point feature per fruit (properties = the row);
- ``<stem>.labels.las``: by default (``labels="candidates"``) the points that passed the reflectance
  threshold, every column they have plus ``detection_id`` (int32, -1 for none) and ``source_index``
  (their index in the input), with a VLR naming the input and its SHA-256 (:mod:`mtls.io.labels`: the
  choice of points, and how the consumers read them); with ``labels="all"`` every input point and
  column plus ``detection_id``, a full copy. Either holds the provenance record in a VLR;
- ``<stem>.run.json``: resolved parameters, software versions, input hash, counts,
  per-stage timings and how the run was executed (whole or tiled).

The four are one set (:func:`mtls.io.atomic.output_set`): written under a hidden staging folder
and renamed together, run.json last, so an interrupted run leaves the input's earlier set or none,
never a detections file without its labelled cloud and run.json.

The first three are byte-for-byte reproducible, and the same whether the run was tiled or not;
``run.json`` holds timings, which are not.

**Tiled runs** (``tile_m``, or by themselves when :func:`estimate_whole_run_bytes` exceeds
``memory_gb``): a LAS/LAZ input is read in chunks (laspy's chunk iterator) and only the points
that can pass the reflectance threshold are kept; the detector's neighbourhood stages run tile
by tile along the row on them (:mod:`mtls.cluster.tiles`), everything else on whole merged
clusters; the candidates labels are the points pass 1 kept, and a full copy (``labels="all"``) is
written chunk by chunk from a second pass over the file. The file is never loaded whole. Other
formats are read whole (they have no chunked reader) and then detected tile by tile.
"""

from __future__ import annotations

import contextvars
import dataclasses
import json
import logging
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mtls.cloud import PointCloud
from mtls.cluster.detect import DetectionResult, detect
from mtls.cluster.features import detection_table, pass_columns
from mtls.cluster.split import SplitMethod
from mtls.enums import LabelsForm
from mtls.io import read
from mtls.io.atomic import output_set
from mtls.io.detections import write_detections_csv, write_detections_geojson
from mtls.io.labels import LabelsSource, candidate_index, write_candidate_labels
from mtls.io.las import LasLayout, read_las_chunks, write_las, write_las_chunks
from mtls.params import DetectionParams, params_to_dict
from mtls.pipeline.inputs import DETECT_OUTPUTS, map_reflectance, output_stem
from mtls.provenance import hash_in_background, provenance

if TYPE_CHECKING:
    from mtls.pipeline.candidates import Candidates

__all__ = ["detect_file", "stage_reporter", "output_stem", "estimate_whole_run_bytes", "memory_budget_bytes",
           "DEFAULT_TILE_M"]

log = logging.getLogger(__name__)

#: where :func:`detect_file` called without ``progress`` reports its stages (see :func:`stage_reporter`): a
#: context variable, so it is scoped to the ``with`` block and its thread
_REPORTER: contextvars.ContextVar[Callable[[str], None] | None] = contextvars.ContextVar("mtls_stage_reporter",
                                                                                        default=None)


@contextmanager
def stage_reporter(progress: Callable[[str], None] | None) -> Iterator[None]:
    """Within the block, :func:`detect_file` called without ``progress`` reports its stages to ``progress``
    (how the CLI's status line reaches a batch job run in this process).

    The reporter holds for this thread until the block ends; another thread, or a batch worker in
    another process, does not see it (a callable on this terminal cannot cross to another process:
    a batch of several inputs shows its progress per input instead, however many workers run it).
    """
    token = _REPORTER.set(progress)
    try:
        yield
    finally:
        _REPORTER.reset(token)


DEFAULT_TILE_M = 10.0  #: tile length when a run tiles itself because of its memory estimate
_BASE_BYTES = 256 * 2**20  #: the interpreter with what detect loads (measured ~220 MB)


def memory_budget_bytes(memory_gb: float | None = None) -> int:
    """``memory_gb`` in bytes, or 60 % of the machine's physical memory."""
    if memory_gb is not None:
        return int(memory_gb * 2**30)
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        total = 8 * 2**30
    return int(0.6 * total)


def _las_shape(path: Path) -> tuple[int, int, bool] | None:
    """(points, record length, read as columns) from a LAS/LAZ header, or None for another format."""
    if path.suffix.lower() not in (".las", ".laz"):
        return None
    import laspy

    from mtls.io.las import reads_as_columns

    try:
        with laspy.open(path) as reader:
            header = reader.header
            return int(header.point_count), int(header.point_format.size), reads_as_columns(path, header)
    except Exception:  # the reader proper reports a damaged file
        return None


def estimate_whole_run_bytes(path: str | os.PathLike[str]) -> int:
    """Peak memory of an untiled run on this file, estimated from its header (or size for other formats).

    A whole-cloud run holds the cloud's columns and float64 coordinates, then packs the labelled
    cloud's records slice by slice. A file written by mtls is read as columns in one pass (about a
    record and 26 bytes per point at the peak); another LAS/LAZ goes through its record array first
    (about two records and 24 bytes). Plus the loaded libraries. Measured on twin clouds written by
    mtls of 4.4 and 35 M points (benchmarks/bench_row.py): 8 % and 2 % above the peak RSS.
    """
    p = Path(path)
    return _estimate(p, _las_shape(p))


def _estimate(path: Path, shape: tuple[int, int, bool] | None) -> int:
    if shape is None:
        return _BASE_BYTES + 6 * path.stat().st_size
    n, record, columns = shape
    return _BASE_BYTES + n * (record + 26 if columns else 2 * record + 24)


@dataclass
class _Detected:
    """What a detection run gives the writers: labels of ``label_index`` points, the detections, counts."""

    label_index: np.ndarray | None  #: input index of each labelled point (None: ``labels`` covers every point)
    labels: np.ndarray
    feats: Any
    params: DetectionParams
    result: DetectionResult | None
    timings_s: dict[str, float]


def _run_detector(pc: PointCloud, params: DetectionParams, method: SplitMethod, fp_filter: bool, model,
                  tile_m: float | None, say: Callable[[str], None]) -> _Detected:
    if model is not None:
        say("calibrated detector")
        from mtls.calibrate.learn import detect_with_model
        from mtls.cluster.features import cluster_features

        t = time.perf_counter()
        labels = detect_with_model(pc, model, tile_m=tile_m)
        sel = labels >= 0
        feats = cluster_features(pc.xyz[sel], pc["reflectance"][sel].astype(np.float64), labels[sel])
        return _Detected(None, labels, feats, model.params, None, {"model": time.perf_counter() - t})
    result = detect(pc, params, split=method, fp_filter=fp_filter, tile_m=tile_m, progress=say)
    return _Detected(None, result.labels, result.detections, params, result, result.timings_s)


def _candidate_floor(params: DetectionParams, model) -> float:
    return float(model.params.reflectance_min_pct if model is not None else params.reflectance_min_pct)


def _read_candidates(path: Path, floor_pct: float, chunk_points: int, n_points: int, reflectance: dict[str, Any],
                     say: Callable[[str], None]) -> tuple[PointCloud, np.ndarray, LasLayout, int]:
    """Pass 1: (the points that can pass the threshold, as a cloud in file order; their input indices; the
    layout of the labelled output; the number of chunks): :class:`~mtls.pipeline.candidates.CandidateCollector`
    over the file's chunks."""
    from mtls.pipeline.candidates import CandidateCollector

    collect = CandidateCollector(floor_pct, path, reflectance, track_layout=True)
    for chunk in read_las_chunks(path, chunk_points, reuse_buffers=True):  # each chunk is done with here
        say(f"reading chunk {collect.chunks + 1} of {-(-n_points // chunk_points)}")
        collect.add(chunk)
    got = collect.result()
    assert got.layout is not None  # track_layout
    return got.cloud, got.index, got.layout, got.chunks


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
    tile_m: float | None = None,
    memory_gb: float | None = None,
    reflectance: dict[str, Any] | None = None,
    chunk_points: int | None = None,
    labels: LabelsForm | str = LabelsForm.CANDIDATES,
    progress: Callable[[str], None] | None = None,
    candidates: Candidates | None = None,
) -> dict[str, Path]:
    """Detect fruit in one file and write the outputs; returns their paths by kind.

    With ``model`` (a :class:`~mtls.calibrate.learn.DetectorModel`) the calibrated detector
    runs instead of the paper's; with ``sphere_fit`` every row gets a RANSAC sphere
    (``sphere_x_m``, ``sphere_y_m``, ``sphere_z_m``, ``sphere_diameter_m``, NaN when no fit).
    ``tile_m`` runs tiled (see the module notes); without it the run tiles itself, with tiles of
    :data:`DEFAULT_TILE_M`, when its estimated memory exceeds ``memory_gb`` (default 60 % of RAM).
    ``reflectance`` holds the ``--reflectance-from/-scale/-max`` options (applied when the
    file is read here, not to a given ``cloud``). ``labels`` chooses what ``<stem>.labels.las`` holds
    (see the module notes; with ``cloud``, ``source_index`` counts its points). ``progress`` is called with
    each stage's name. ``candidates``: the points of ``path`` past the candidate floor, already collected
    (:class:`~mtls.pipeline.candidates.Candidates`, as the file holds them: ``mtls run`` collects them while
    it writes the file), so the file is not read; the same outputs as reading it, with the candidates labels.
    """
    params = params or DetectionParams()
    form = LabelsForm.parse(labels, owner="detect_file")
    method = SplitMethod.parse(split)
    src = Path(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = output_stem(src)
    report = progress or _REPORTER.get()

    def say(stage: str) -> None:
        if report is not None:
            report(f"{src.name}: {stage}")

    refl = dict(reflectance or {})
    if candidates is not None:  # the file may still be being written: its hash starts when it is whole
        if cloud is not None or form is not LabelsForm.CANDIDATES or any(v is not None for v in refl.values()):
            raise ValueError("collected candidates take neither a cloud, nor --labels all, nor --reflectance-* "
                             "options (they are the file's points past the floor, as stored)")
        return _write_outputs(src, out, stem, params, method, fp_filter, model, sphere_fit, extra_provenance,
                              refl, form, candidates.cloud, candidates.index, None, candidates.n_points,
                              candidates.crs, {"tile_m": tile_m, "streamed": True,
                                               "candidate_points": candidates.cloud.n_points,
                                               "chunks": candidates.chunks}, tile_m, say,
                              ready=candidates.ready)
    hash_in_background(src)  # its SHA-256 goes into the provenance: computed while the file is read and detected
    budget = memory_budget_bytes(memory_gb)
    shape = _las_shape(src) if cloud is None else None  # the header, read once
    estimate = _estimate(src, shape) if cloud is None else _BASE_BYTES
    if tile_m is None and cloud is None and estimate > budget:
        tile_m = DEFAULT_TILE_M
        log.info("%s: an untiled run needs about %.2f GB, above the %.2f GB budget: tiles of %g m",
                 src.name, estimate / 2**30, budget / 2**30, tile_m)
    else:
        log.info("%s: an untiled run needs about %.2f GB (budget %.2f GB)", src.name, estimate / 2**30,
                 budget / 2**30)
    chunked = tile_m is not None and shape is not None
    execution: dict[str, Any] = {"tile_m": tile_m, "memory_estimate_bytes": estimate, "memory_budget_bytes": budget,
                                 "chunked_read": chunked}
    if chunked:
        assert shape is not None  # chunked: the header was read
        per_point = 3 * shape[1] + 48  # a chunk's records, its columns and its labelled copy
        n_chunk = chunk_points or int(np.clip(budget / 8 / per_point, 50_000, 5_000_000))
        t = time.perf_counter()
        pc, label_index, layout, n_chunks = _read_candidates(src, _candidate_floor(params, model), n_chunk, shape[0],
                                                             refl, say)
        execution.update(chunk_points=n_chunk, chunks=n_chunks, candidate_points=pc.n_points,
                         read_s=time.perf_counter() - t)
        n_input = layout.n_points
        crs = layout.crs
    else:
        say("reading")
        pc = cloud if cloud is not None else map_reflectance(read(src), column=refl.get("from"),
                                                             scale=refl.get("scale"), max_pct=refl.get("max"),
                                                             path=src)
        n_input = pc.n_points
        crs = pc.crs
        label_index = None
    return _write_outputs(src, out, stem, params, method, fp_filter, model, sphere_fit, extra_provenance, refl,
                          form, pc, label_index, layout if chunked else None, n_input, crs, execution, tile_m, say,
                          n_chunk if chunked else None)


def _write_outputs(src: Path, out: Path, stem: str, params: DetectionParams, method: SplitMethod, fp_filter: bool,
                   model: Any, sphere_fit: bool, extra_provenance: dict[str, Any] | None, refl: dict[str, Any],
                   form: LabelsForm, pc: PointCloud, label_index: np.ndarray | None, layout: LasLayout | None,
                   n_input: int, crs: Any, execution: dict[str, Any], tile_m: float | None,
                   say: Callable[[str], None], n_chunk: int | None = None,
                   ready: Callable[[], None] | None = None) -> dict[str, Path]:
    """The detector on ``pc`` (every point of ``src``, or those at ``label_index`` past the floor) and the four
    outputs, one set (``ready``: waits until ``src`` is whole, before its SHA-256 is taken)."""
    det = _run_detector(pc, params, method, fp_filter, model, tile_m, say)
    say("writing the outputs")
    if ready is not None:
        ready()
    det.label_index = label_index
    inputs = {"cloud": src}
    extra_prov = ({"model": str(model.training.get("clouds", [])), "point_threshold": model.point_threshold}
                  if model is not None else {})
    record = provenance(inputs=inputs, params=params_to_dict(det.params),
                        split=method.value if model is None else "model", fp_filter=fp_filter, sphere_fit=sphere_fit,
                        command="detect", **extra_prov, **(extra_provenance or {}))
    extra_cols = _sphere_columns(pc, det) if sphere_fit else {}
    if "point_source_id" in pc:  # the pass of each fruit's points, for a join of the views of one fruit
        extra_cols.update(pass_columns(pc["point_source_id"], det.labels, det.feats.ids))
    rows = detection_table(det.feats, extra_cols or None)
    names = {k: f"{stem}{suffix}" for k, suffix in DETECT_OUTPUTS.items()}
    paths = {k: out / name for k, name in names.items()}
    with output_set(out, names["run"], members=names.values()) as staged:  # the four appear together
        write_detections_csv(rows, staged.path(names["csv"]))
        write_detections_geojson(rows, staged.path(names["geojson"]), crs=crs)
        if form is LabelsForm.CANDIDATES:
            source = LabelsSource(src.resolve(), os.path.relpath(src.resolve(), out.resolve()),
                                  record["inputs"]["cloud"]["sha256"], n_input, _candidate_floor(params, model), refl)
            n_labelled = _write_candidates(pc, det, staged.path(names["labels"]), source, record)
        elif layout is not None and n_chunk is not None:
            _write_labels_chunked(src, staged.path(names["labels"]), layout, det, refl, n_chunk, record)
            n_labelled = n_input
        else:
            write_las(pc.with_columns(detection_id=det.labels.astype(np.int32)), staged.path(names["labels"]),
                      provenance=record)
            n_labelled = n_input
        counts = (_counts(det.result, n_input) if det.result is not None
                  else {"input_points": n_input, "detections": len(det.feats)})
        counts["labelled_points"] = n_labelled
        run = dict(record, counts=counts, timings_s=det.timings_s, execution=execution, labels_form=form.value,
                   outputs={k: str(paths[k]) for k in ("csv", "geojson", "labels")})
        staged.path(names["run"]).write_text(json.dumps(run, indent=2) + "\n", encoding="utf-8")
    return paths


def _sphere_columns(pc: PointCloud, det: _Detected) -> dict[str, np.ndarray]:
    from mtls.cluster.sphere import fit_spheres

    fits = fit_spheres(pc.xyz, det.labels)
    nan = np.full(len(det.feats), np.nan)
    cols = {k: nan.copy() for k in ("sphere_x_m", "sphere_y_m", "sphere_z_m", "sphere_diameter_m")}
    for i, d in enumerate(det.feats.ids):
        f = fits.get(int(d))
        if f is not None:
            cols["sphere_x_m"][i], cols["sphere_y_m"][i], cols["sphere_z_m"][i] = f.centre
            cols["sphere_diameter_m"][i] = 2 * f.radius_m
    return cols


def _write_candidates(pc: PointCloud, det: _Detected, dst: Path, source: LabelsSource,
                      record: dict[str, Any]) -> int:
    """The candidates labels file (:mod:`mtls.io.labels`): the points past the floor with ``detection_id`` and
    ``source_index``; returns their number. A chunked run's ``pc`` holds those points already."""
    labels = det.labels.astype(np.int32)
    if det.label_index is not None:  # a chunked read kept the candidates, with their input indices
        points, index, ids = pc, det.label_index, labels
    else:
        index = candidate_index(pc["reflectance"], source.floor_pct) if pc.n_points else np.zeros(0, np.int64)
        points, ids = pc.select(index), labels[index]
        lost = int(np.count_nonzero(labels >= 0)) - int(np.count_nonzero(ids >= 0))
        if lost:  # every detector keeps points at or above its floor only
            raise RuntimeError(f"{lost} labelled point(s) below the candidate floor {source.floor_pct} %")
    write_candidate_labels(points, index, ids, dst, source=source, provenance=record)
    return int(index.size)


def _write_labels_chunked(src: Path, dst: Path, layout: LasLayout, det: _Detected, refl: dict[str, Any],
                          chunk_points: int, record: dict[str, Any]) -> Path:
    """Pass 2: every point of ``src`` with its ``detection_id``, chunk by chunk (the bytes of write_las)."""
    index = det.label_index
    assert index is not None  # a chunked read labels its candidates only, with their input indices
    labels = det.labels.astype(np.int32)
    # pass 1 saw detection_id as zeros: its range is that of the ids written (-1 for the points no cluster holds)
    values = np.concatenate([labels, [-1]]) if index.size < layout.n_points else labels
    rng = (float(values.min()), float(values.max())) if values.size else (float("nan"), float("nan"))
    layout = dataclasses.replace(layout, ranges={**layout.ranges, "detection_id": rng})

    def chunks():
        offset = 0
        for chunk in read_las_chunks(src, chunk_points, reuse_buffers=True):  # packed before the next
            chunk = map_reflectance(chunk, column=refl.get("from"), scale=refl.get("scale"), max_pct=refl.get("max"),
                                    path=src)
            ids = np.full(chunk.n_points, -1, np.int32)
            a, b = np.searchsorted(index, [offset, offset + chunk.n_points])
            ids[index[a:b] - offset] = labels[a:b]
            offset += chunk.n_points
            yield chunk.with_columns(detection_id=ids)

    return write_las_chunks(chunks, layout, dst, provenance=record)


def _counts(r: DetectionResult, n_input: int) -> dict[str, Any]:
    return {
        "input_points": n_input,
        "above_threshold": int(r.threshold_mask.sum()),
        "inliers": int(r.inlier_index.size),
        "segmentation_clusters": len(r.features_segmentation),
        "split_clusters": len(r.features_split),
        "detections": r.n_detections,
    }

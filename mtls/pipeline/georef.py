"""``georeference_files``: the whole chain on files, as ``mtls georef`` runs it."""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from mtls.georef.align import AlignParams, align_passes
from mtls.georef.georeference import georeference
from mtls.georef.odometry import OdometryParams
from mtls.georef.rig import Rig
from mtls.georef.trajectory import build_trajectory
from mtls.io.atomic import output_set
from mtls.io.clock import recording_date
from mtls.io.gnss import read_gnss
from mtls.io.imu import read_imu_csv
from mtls.io.las import LasLayout, LasPlan, write_las_chunks
from mtls.io.velodyne import read_velodyne
from mtls.pipeline.rigfiles import load_rig
from mtls.provenance import hash_in_background, provenance

__all__ = ["georeference_files", "georeference_recordings", "georeference_inputs", "odometry_params_from_toml",
           "qc_summary", "align_recordings", "stated_sigma", "recordings_in_memory", "georeference_one",
           "cloud_layout", "georeference_defaults", "write_clouds", "recording_track", "finish_qc",
           "recording_record", "joined_report", "hash_recording_inputs"]

log = logging.getLogger(__name__)


def georeference_files(
    lidar: str | os.PathLike[str],
    gnss: str | os.PathLike[str],
    rig: str | os.PathLike[str] | Rig,
    out: str | os.PathLike[str],
    *,
    crs: Any = None,
    gnss_format: str = "auto",
    gnss_crs: Any = None,
    date: dt.date | None = None,
    time_offset_s: float | str = 0.0,
    max_gap_s: float = 1.0,
    smooth_window: int = 1,
    heading_deg: float | None = None,
    imu: str | os.PathLike[str] | None = None,
    fix_filter: tuple[str, ...] | None = None,
    vertical_offsets: bool = False,
    odometry: str | None = None,
    odometry_params: OdometryParams | None = None,
    sensor: str = "auto",
    calibration: str | os.PathLike[str] | None = None,
    lidar_topic: str | None = None,
    gnss_topic: str | None = None,
    imu_topic: str | None = None,
    metadata: str | os.PathLike[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[Path, Path, dict[str, Any]]:
    """Decode, georeference and write a UTM LAS plus its QC report (``<out stem>.qc.json``); ``progress``
    is called with the name of each step. ``odometry="icp"`` fuses LiDAR odometry with the GNSS
    (:func:`mtls.georef.georeference.georeference`).

    ``lidar``, ``gnss`` and ``imu`` may be ROS 1/2 bags (:mod:`mtls.io.bags`), the same one or several;
    ``lidar_topic``, ``gnss_topic`` and ``imu_topic`` choose their topics where a bag has several
    (``imu_topic`` alone takes the attitude from the LiDAR bag). ``metadata`` is an Ouster's metadata JSON
    (default: ``X.json`` beside ``X.pcap``, when there is one: :mod:`mtls.io.ouster`).

    Returns
    -------
    (las path, qc path, qc dict)
    """
    cloud, qc, record = georeference_one(lidar, gnss, rig, crs=crs, gnss_format=gnss_format, gnss_crs=gnss_crs,
                                          date=date, time_offset_s=time_offset_s, max_gap_s=max_gap_s,
                                          smooth_window=smooth_window, heading_deg=heading_deg, imu=imu,
                                          fix_filter=fix_filter, vertical_offsets=vertical_offsets,
                                          odometry=odometry, odometry_params=odometry_params, sensor=sensor,
                                          calibration=calibration, lidar_topic=lidar_topic, gnss_topic=gnss_topic,
                                          imu_topic=imu_topic, metadata=metadata, progress=progress)
    if progress is not None:
        progress(f"writing {Path(out).name}")
    return write_clouds([cloud], qc, record, Path(out))


def cloud_layout(clouds: list[Any]) -> LasLayout:
    """The layout of the clouds written one after another as one (:class:`~mtls.io.las.LasLayout`)."""
    layout = LasLayout.of(clouds[0])
    for c in clouds[1:]:
        layout = layout.merged(LasLayout.of(c))
    return layout


def write_clouds(clouds: list[Any], qc: dict[str, Any], record: dict[str, Any], out_path: Path, *,
           plan: LasPlan | None = None, layout: LasLayout | None = None,
           chunks: Callable[[], Iterator[Any]] | None = None) -> tuple[Path, Path, dict[str, Any]]:
    """The clouds, with the same columns, written one after another as one cloud (LAS/LAZ, the bytes of
    their concatenation, provenance in a VLR) and ``<stem>.qc.json`` beside it: one set
    (:func:`mtls.io.atomic.output_set`), the QC report its record, so an interrupted run leaves the
    earlier cloud and report or neither, never a cloud without its report. ``plan`` and ``layout``: made
    already (:func:`mtls.io.las.plan_las` of :func:`cloud_layout` with the record as provenance); ``chunks``:
    the clouds' points as chunks, in order (default the clouds themselves)."""
    layout = layout or cloud_layout(clouds)
    qc_path = out_path.with_name(out_path.name.rsplit(".", 1)[0] + ".qc.json")
    with output_set(out_path.parent, qc_path.name, members=[out_path.name]) as staged:  # the cloud, then its QC
        write_las_chunks(chunks or (lambda: iter(clouds)), layout, staged.path(out_path.name), provenance=record,
                         plan=plan)
        staged.path(qc_path.name).write_text(json.dumps(dict(record, qc=qc), indent=2, default=str) + "\n")
    return out_path, qc_path, qc


def antenna_track(traj: Any, max_points: int = 600) -> dict[str, Any]:
    """The antenna's path for the QC report: at most ``max_points`` fixes, evenly spaced (GPS s, E and N in m)."""
    import numpy as np

    n = traj.time_s.size
    idx = np.unique(np.linspace(0, n - 1, min(n, max_points)).round().astype(np.int64)) if n else np.zeros(0, int)
    return {"time_gps_s": [round(float(t), 3) for t in traj.time_s[idx]],
            "x_m": [round(float(v), 3) for v in traj.xyz[idx, 0]],
            "y_m": [round(float(v), 3) for v in traj.xyz[idx, 1]]}


def stated_sigma(track: Any) -> dict[str, float] | None:
    """The track's stated 1-σ accuracy from its GST sentences: the median horizontal σ per axis (the mean of
    the latitude and longitude σ) and the vertical, m; None without GST."""
    import numpy as np

    sig = getattr(track, "sigma_m", None)
    if sig is None or not np.isfinite(sig).any():
        return None
    with np.errstate(all="ignore"):
        h = float(np.nanmedian(np.nanmean(sig[:, :2], axis=1)))
        v = float(np.nanmedian(sig[:, 2]))
    return {"horizontal": h, "vertical": v} if np.isfinite(h) and np.isfinite(v) else None


def _sigmas(qcs: list[dict[str, Any]]) -> list[tuple[float, float] | None]:
    out: list[tuple[float, float] | None] = []
    for q in qcs:
        s = q.get("gnss_track", {}).get("stated_sigma_m")
        out.append((s["horizontal"], s["vertical"]) if s else None)
    return out


def align_recordings(clouds: list[Any], qcs: list[dict[str, Any]], params: AlignParams | None = None,
                     progress: Callable[[str], None] | None = None) -> tuple[list[Any], dict[str, Any]]:
    """:func:`mtls.georef.align.align_passes` of georeferenced recordings, bounded by their tracks' stated σ."""
    if progress is not None:
        progress(f"aligning {len(clouds)} passes onto the first")
    return align_passes(clouds, sigmas_m=_sigmas(qcs), params=params)


def georeference_one(lidar: str | os.PathLike[str], gnss: str | os.PathLike[str], rig: str | os.PathLike[str] | Rig,
                      *, crs: Any, gnss_format: str, gnss_crs: Any, date: dt.date | None, time_offset_s: float | str,
                      max_gap_s: float, smooth_window: int, heading_deg: float | None,
                      imu: str | os.PathLike[str] | None, fix_filter: tuple[str, ...] | None, vertical_offsets: bool,
                      odometry: str | None = None, odometry_params: OdometryParams | None = None,
                      sensor: str = "auto", calibration: str | os.PathLike[str] | None = None,
                      lidar_topic: str | None = None, gnss_topic: str | None = None, imu_topic: str | None = None,
                      metadata: str | os.PathLike[str] | None = None,
                      progress: Callable[[str], None] | None = None) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """One recording and its track: (UTM cloud, QC report, provenance record)."""
    say = progress or (lambda stage: None)
    hash_recording_inputs(lidar, gnss, rig, imu, calibration, metadata)
    say(f"decoding {Path(lidar).name}")
    topic: dict[str, Any] = {"lidar_topic": lidar_topic} if lidar_topic else {}
    if metadata is not None:
        topic["metadata"] = metadata
    rec = read_velodyne(lidar, vertical_offsets=vertical_offsets, sensor=sensor, calibration=calibration, **topic)
    track, traj, rig_obj, day = recording_track(rec, lidar, gnss, rig, gnss_format=gnss_format, gnss_crs=gnss_crs,
                                                date=date, max_gap_s=max_gap_s, smooth_window=smooth_window,
                                                heading_deg=heading_deg, imu=imu, fix_filter=fix_filter,
                                                gnss_topic=gnss_topic, imu_topic=imu_topic, say=say)
    say(f"georeferencing {rec.cloud.n_points:,} returns" + (" with LiDAR odometry" if odometry else ""))
    n_decoded = rec.cloud.n_points
    cloud, qc = georeference(rec, track, traj, rig_obj, time_offset_s=time_offset_s, crs=crs, odometry=odometry,
                             odometry_params=odometry_params, reuse_recording=True)  # rec is spent
    log.debug("georeferenced %d of %d returns in the recording's own arrays", cloud.n_points, n_decoded)
    finish_qc(qc, track, traj)
    record = recording_record(rec, lidar, gnss, rig, rig_obj, day, crs=crs, gnss_format=gnss_format,
                              time_offset_s=time_offset_s, max_gap_s=max_gap_s, smooth_window=smooth_window,
                              heading_deg=heading_deg, imu=imu, fix_filter=fix_filter,
                              vertical_offsets=vertical_offsets, odometry=odometry, odometry_params=odometry_params,
                              calibration=calibration, lidar_topic=lidar_topic, gnss_topic=gnss_topic,
                              imu_topic=imu_topic, metadata=metadata)
    return cloud, qc, record


def hash_recording_inputs(lidar: Any, gnss: Any, rig: Any, imu: Any, calibration: Any, metadata: Any) -> None:
    """The inputs' SHA-256 started in the background (the provenance record waits for them)."""
    hash_in_background(*[p for p in (lidar, gnss, imu, calibration, metadata, None if isinstance(rig, Rig) else rig)
                         if p is not None])


def recording_track(rec: Any, lidar: Any, gnss: Any, rig: Any, *, gnss_format: str, gnss_crs: Any,
                    date: dt.date | None, max_gap_s: float, smooth_window: int, heading_deg: float | None,
                    imu: Any, fix_filter: tuple[str, ...] | None, gnss_topic: str | None, imu_topic: str | None,
                    say: Callable[[str], None]) -> tuple[Any, Any, Rig, dt.date | None]:
    """What georeferences a decoded recording (whole, or its packets only: a stream): (GNSS track, trajectory,
    rig, the recording's date); warns when its reflectance is not comparable to the paper's."""
    from mtls.io.bags import bag_gnss, bag_imu, is_bag
    from mtls.reflectance import COMPARABLE

    if rec.reflectance_scale not in COMPARABLE:
        log.warning("%s: the reflectance of %s is %s: the detector's reflectance threshold, in %% of a calibrated "
                    "Velodyne's reflectivity, may not mean the same; map it with --reflectance-from and "
                    "--reflectance-scale", lidar, rec.model, rec.reflectance_meaning)
    say(f"reading {Path(gnss).name}")
    day = date or recording_date(rec)
    if is_bag(gnss):
        track = bag_gnss(gnss, topic=gnss_topic, crs=gnss_crs)
    else:
        track = read_gnss(gnss, format=gnss_format, date=day, crs=gnss_crs)
    if fix_filter:
        track = track.filter_fix(fix_filter)
    if imu:
        attitude = bag_imu(imu, topic=imu_topic) if is_bag(imu) else read_imu_csv(imu)
    elif imu_topic:
        attitude = bag_imu(lidar, topic=imu_topic)
    else:
        attitude = None
    traj = build_trajectory(track, smooth_window=smooth_window, max_gap_s=max_gap_s, heading_deg=heading_deg,
                            attitude=attitude)
    rig_obj = rig if isinstance(rig, Rig) else load_rig(rig)
    return track, traj, rig_obj, day


def finish_qc(qc: dict[str, Any], track: Any, traj: Any) -> None:
    """Add the antenna's path and the track's stated σ to a recording's QC report."""
    qc["antenna_track"] = antenna_track(traj)
    qc["gnss_track"]["stated_sigma_m"] = stated_sigma(track)


def recording_record(rec: Any, lidar: Any, gnss: Any, rig: Any, rig_obj: Rig, day: dt.date | None, *, crs: Any,
                     gnss_format: str, time_offset_s: float | str, max_gap_s: float, smooth_window: int,
                     heading_deg: float | None, imu: Any, fix_filter: tuple[str, ...] | None, vertical_offsets: bool,
                     odometry: str | None, odometry_params: OdometryParams | None, calibration: Any,
                     lidar_topic: str | None, gnss_topic: str | None, imu_topic: str | None,
                     metadata: Any) -> dict[str, Any]:
    """The provenance record of one georeferenced recording (``mtls georef``'s)."""
    inputs = {"lidar": lidar, "gnss": gnss}
    if not isinstance(rig, Rig):
        inputs["rig"] = rig
    if imu:
        inputs["imu"] = imu
    if calibration:
        inputs["calibration"] = calibration
    if metadata is not None:
        inputs["metadata"] = metadata
    params = {"crs": None if crs is None else str(crs), "gnss_format": gnss_format, "date": str(day),
              "time_offset_s": time_offset_s, "max_gap_s": max_gap_s, "smooth_window": smooth_window,
              "heading_deg": heading_deg, "fix_filter": fix_filter, "vertical_offsets": vertical_offsets,
              "rig": rig_obj.as_dict(), "odometry": odometry, "sensor": rec.model,
              "calibration": rec.calibration, "reflectance": rec.reflectance_meaning, "lidar_topic": lidar_topic,
              "gnss_topic": gnss_topic,
              "imu_topic": imu_topic}
    if odometry:
        params["odometry_params"] = dataclasses.asdict(odometry_params or OdometryParams())
    return provenance(inputs=inputs, params=params, command="georef")


def georeference_recordings(
    recordings: list[tuple[str | os.PathLike[str], str | os.PathLike[str]]],
    rig: str | os.PathLike[str] | Rig,
    out: str | os.PathLike[str],
    *,
    align: bool = False,
    align_params: AlignParams | None = None,
    **options: Any,
) -> tuple[Path, Path, dict[str, Any]]:
    """Several recordings (both sides of a row, a row in parts), each with its GNSS log, into one cloud.

    Every point gets ``point_source_id``, the 1-based number of its recording in ``recordings``
    (LAS's own per-point recording field). The QC report holds one entry per recording and the
    summed counts. The options are those of :func:`georeference_files`, the same for every recording.
    With ``align`` every recording after the first is registered onto the first
    (:func:`mtls.georef.align.align_passes`, ``align_params``; bounded by the tracks' stated GST σ) and the QC
    report's ``alignment`` says what was corrected, or why not; ``align=False`` (the default) is the paper's exact
    chain. The alignment is off by default because on the paper twin it does not yet meet its targets (the README's
    Pass alignment section: seeds 1-5 from 1.7 to 1.0 cm on average, a twin with perfect positions made worse).

    Returns
    -------
    (cloud path, qc path, qc dict with ``recordings``: one QC per recording)
    """
    progress = options.get("progress")
    merged, report, record = recordings_in_memory(recordings, rig, align=align, align_params=align_params, **options)
    if progress is not None:
        progress(f"writing {Path(out).name}")
    return write_clouds(merged, report, record, Path(out))


def recordings_in_memory(recordings: list[tuple[str | os.PathLike[str], str | os.PathLike[str]]],
                         rig: str | os.PathLike[str] | Rig, *, align: bool = False,
                         align_params: AlignParams | None = None,
                         **options: Any) -> tuple[list[Any], dict[str, Any], dict[str, Any]]:
    """:func:`georeference_recordings` up to its file: (the clouds to write one after another, the QC report,
    the provenance record)."""
    import numpy as np

    from mtls.cloud import PointCloud
    from mtls.errors import InputError

    options = dict(options)
    if not recordings:
        raise InputError("no recording given")
    if len(recordings) > 65535:
        raise InputError(f"{len(recordings)} recordings: point_source_id holds at most 65,535")
    progress = options.pop("progress", None)
    clouds, qcs, params = [], [], None
    for k, (lidar, gnss) in enumerate(recordings, start=1):
        say = None if progress is None else (
            lambda stage, k=k: progress(f"recording {k} of {len(recordings)}: {stage}"))
        cloud, qc, record = georeference_one(lidar, gnss, rig, **georeference_defaults(options), progress=say)
        clouds.append(cloud.with_columns(point_source_id=np.full(cloud.n_points, k, np.uint16)))
        qcs.append(qc)
        params = record["params"]
    try:
        PointCloud.check_joinable(clouds)
    except InputError as exc:
        raise InputError(f"the recordings cannot share one cloud: {exc}") from None
    alignment = None
    if align:
        clouds, alignment = align_recordings(clouds, qcs, align_params, progress)
    first = clouds[0]
    if all(c.column_names == first.column_names and all(c[k].dtype == first[k].dtype for k in first.column_names)
           for c in clouds[1:]):
        merged = clouds  # written one after another: no joined copy in memory
    else:
        merged = [PointCloud.concatenate(clouds)]  # columns to reorder or promote
    report, record = joined_report(recordings, qcs, params, align=align, align_params=align_params,
                                   alignment=alignment)
    return merged, report, record


def joined_report(recordings: list[tuple[Any, Any]], qcs: list[dict[str, Any]], params: dict[str, Any] | None, *,
                  align: bool, align_params: AlignParams | None,
                  alignment: dict[str, Any] | None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(QC report, provenance record) of several recordings in one cloud (:func:`georeference_recordings`'):
    ``qcs`` their reports, ``params`` the last one's record's parameters, ``alignment`` the alignment's report."""
    inputs = {}
    for k, (lidar, gnss) in enumerate(recordings, start=1):
        inputs[f"lidar_{k}"] = lidar
        inputs[f"gnss_{k}"] = gnss
    params = dict(params or {}, align_passes=align,
                  align_params=dataclasses.asdict(align_params or AlignParams()) if align else None)
    record = provenance(inputs=inputs, params=params, command="georef",
                        recordings=[{"point_source_id": k, "lidar": str(a), "gnss": str(b)}
                                    for k, (a, b) in enumerate(recordings, start=1)])
    counts = {key: sum(q["counts"][key] for q in qcs) for key in qcs[0]["counts"]}
    report: dict[str, Any] = {"recordings": qcs, "counts": counts}
    report["alignment"] = alignment if alignment is not None else {"status": "off"}
    return report, record


def georeference_inputs(
    lidar: Sequence[str | os.PathLike[str]],
    gnss: Sequence[str | os.PathLike[str]],
    rig: str | os.PathLike[str] | Rig,
    out: str | os.PathLike[str],
    **options: Any,
) -> tuple[Path, Path, dict[str, Any]]:
    """One recording (:func:`georeference_files`) or several (:func:`georeference_recordings`) into one cloud.

    Parameters
    ----------
    lidar
        The recordings.
    gnss
        Their GNSS logs: one per recording, or one for all.
    rig, out, **options
        As :func:`georeference_files` (``progress`` included), and for several recordings ``align`` and
        ``align_params`` of :func:`georeference_recordings` (``align`` off by default); ``align=True`` with one
        recording is a warning and a QC entry (nothing to align onto). ``align_method`` (a pipeline's
        ``[georef] align_method``) sets :class:`~mtls.georef.align.AlignParams`' ``method`` where no
        ``align_params`` are given.

    Raises
    ------
    UsageError
        When the counts of recordings and logs do not match, or an IMU log comes with several recordings.
    """
    from mtls.errors import UsageError

    if len(gnss) not in (1, len(lidar)):
        raise UsageError(f"{len(lidar)} recording(s) but {len(gnss)} GNSS log(s): give one per recording "
                         f"or one for all")
    logs = list(gnss) * len(lidar) if len(gnss) == 1 else list(gnss)
    if len(lidar) > 1 and options.get("imu"):
        raise UsageError("--imu takes one attitude log: georeference several recordings with an IMU one by one")
    align = options.pop("align", None)
    align_params = options.pop("align_params", None)
    method = options.pop("align_method", None)
    if align_params is None and method not in (None, "icp"):
        align_params = AlignParams(method=method)
    if len(lidar) == 1:
        if align:
            log.warning("pass alignment: one recording given, nothing to align onto: the cloud is as georeferenced")
            return _one_pass_noted(georeference_files(lidar[0], logs[0], rig, out, **options))
        return georeference_files(lidar[0], logs[0], rig, out, **options)
    return georeference_recordings(list(zip(lidar, logs, strict=True)), rig, out, align=bool(align),
                                   align_params=align_params, **options)


def _one_pass_noted(written: tuple[Path, Path, dict[str, Any]]) -> tuple[Path, Path, dict[str, Any]]:
    """The QC report of one recording with ``alignment: one pass`` (alignment asked for, nothing to align onto)."""
    out, qc_path, qc = written
    qc["alignment"] = {"status": "one pass", "passes": []}
    doc = json.loads(qc_path.read_text())
    doc["qc"] = qc
    from mtls.io.atomic import atomic_path

    with atomic_path(qc_path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    return out, qc_path, qc


def odometry_params_from_toml(path: str | os.PathLike[str] | None) -> OdometryParams | None:
    """The ``[odometry]`` table of a TOML file as :class:`~mtls.georef.odometry.OdometryParams` (None: None).

    Raises
    ------
    ConfigError
        For another table, or an unknown or bad key (naming the file).
    """
    if path is None:
        return None
    from mtls.errors import ConfigError
    from mtls.params import load_toml, params_from_mapping

    doc = load_toml(path)
    unknown = sorted(set(doc) - {"odometry"})
    if unknown:
        raise ConfigError(f"unknown table(s) {unknown}; an odometry file has [odometry]", path=path)
    table = {k: tuple(v) if isinstance(v, list) else v for k, v in doc.get("odometry", {}).items()}
    return params_from_mapping(OdometryParams, table, path=path, table="odometry")


def georeference_defaults(options: dict[str, Any]) -> dict[str, Any]:
    """:func:`georeference_files`'s keyword defaults, updated with ``options`` (unknown keys are errors)."""
    import inspect

    sig = inspect.signature(georeference_files)
    kw = {n: p.default for n, p in sig.parameters.items()
          if p.kind is inspect.Parameter.KEYWORD_ONLY and n != "progress"}
    unknown = sorted(set(options) - set(kw))
    if unknown:
        raise TypeError(f"unknown option(s) {unknown}")
    kw.update(options)
    return kw


def qc_summary(qc: dict[str, Any]) -> str:
    """The QC report as a few lines of text (one block per recording for several)."""
    if "recordings" in qc:
        c = qc["counts"]
        head = (f"{len(qc['recordings'])} recordings, one cloud (point_source_id 1..{len(qc['recordings'])}): "
                f"{c['decoded_points']:,} points decoded, {c['output_points']:,} written")
        lines = [head] + [f"recording {k}:\n  " + qc_summary(q).replace("\n", "\n  ")
                          for k, q in enumerate(qc["recordings"], start=1)]
        if qc.get("alignment"):
            lines.append(_alignment_line(qc["alignment"]))
        return "\n".join(lines)
    t = qc["time"]
    c = qc["counts"]
    lines = [
        f"time source: {t['source']}; PPS {t['pps_status']}; hour rollovers {t['hour_rollovers']}",
        f"points: {c['decoded_points']:,} decoded, {c['output_points']:,} written; dropped: "
        + ", ".join(f"{k[8:]} {v:,}" for k, v in c.items() if k.startswith("dropped_")),
        (f"heading: {qc['heading_source']}; LiDAR clock offset applied {qc['time_offset_s']:+.6f} s "
         "(LiDAR minus GNSS)"),
    ]
    if "nmea_lag_s" in t:
        lines.append(f"position-packet NMEA lag: median {t['nmea_lag_s']['median']:.3f} s")
    if qc.get("clock_offset"):
        co = qc["clock_offset"]
        lines.append(f"measured LiDAR clock offset {co['offset_s']:+.6f} s ({co['method']}; assumes one computer)")
    else:
        lines.append("LiDAR clock offset: not measurable (no common logging clock)")
    if qc.get("odometry"):
        from mtls.georef.fusion import odometry_summary

        lines.append(odometry_summary(qc["odometry"]))
    if qc.get("alignment"):
        lines.append(_alignment_line(qc["alignment"]))
    d = qc["decoder"]
    lines.append(f"decoder: {d['data_packets']} data packets, {d['dropped_packets']} dropped, "
                 f"{d['position_packets']} position packets ({d['position_packets_truncated']} truncated)")
    return "\n".join(lines)



def _alignment_line(report: dict[str, Any]) -> str:
    if report.get("status") == "off":
        return "pass alignment: off (--no-align-passes: each pass as its GNSS placed it)"
    from mtls.georef.align import alignment_summary

    return alignment_summary(report)

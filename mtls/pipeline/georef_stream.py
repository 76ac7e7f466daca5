"""``mtls run``'s georef stage from the raw recordings, chunk by chunk: the row never whole in memory.

:func:`mtls.pipeline.stream.stream_row` writes a row that is in memory; here the row is never in memory at all.
Each recording is indexed (:func:`mtls.io.velodyne_stream.open_vlp16_stream`: what the decoder needs of every
packet, ~60 bytes a packet) and then read twice, :data:`mtls.io.velodyne_stream.CHUNK_PACKETS` packets at a time,
each chunk decoded and georeferenced (:class:`mtls.georef.chunked.ChunkGeoreference`) into arrays of its own size:

1. pass 1 gathers the row's :class:`~mtls.io.las.LasLayout` (its bounds fix the LAS offsets, its columns' ranges
   the extra-bytes statistics) and every recording's QC report, and drops each chunk;
2. the header is planned from it (:func:`mtls.io.las.plan_las`), and pass 2 (on a
   :class:`~mtls.pipeline.stream.BackgroundWrite`, which names the file in its failure) georeferences the chunks
   again, writes each to the row's staging file (:func:`mtls.pipeline.georef.write_clouds`, through
   :func:`mtls.io.atomic.output_set`) and hands it to the
   :class:`~mtls.pipeline.candidates.CandidateCollector`, which keeps the points past the detector's floor as the
   file stores them (:class:`~mtls.io.las_stream.StoredView`).

The peak memory is the interpreter's own, one chunk's points and their packed records, and the candidates
(README, "Orchard scale"); the price is decoding and georeferencing twice (about a third of the georef stage's
time). The row, its QC report and the candidates are the bytes and values of ``mtls georef`` + ``mtls detect``
(tests/pipeline/test_georef_stream.py).

What needs the whole recording is georeferenced whole, as :func:`mtls.pipeline.stream.stream_row` does (logged):
LiDAR odometry (``odometry="icp"``: rotations registered against each other), pass alignment (clouds registered
onto each other), and recordings the chunked reader does not read (pcapng, bags, raw payload files, Ouster
captures, models other than the VLP-16, a calibration file): :func:`stream_recordings` then returns None.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mtls.georef.rig import Rig
from mtls.pipeline.stream import BackgroundWrite, StreamedRow, WriteStopped

__all__ = ["stream_recordings"]

log = logging.getLogger(__name__)


def stream_recordings(lidar: list[str | os.PathLike[str]], gnss: list[str | os.PathLike[str]],
                      rig: str | os.PathLike[str] | Rig, dst: Path, *, options: dict[str, Any], floor_pct: float,
                      progress: Callable[[str], None] | None = None,
                      writers: list[BackgroundWrite] | None = None) -> StreamedRow | None:
    """The recordings (one GNSS log each) georeferenced into ``dst`` chunk by chunk, and the candidates past
    ``floor_pct`` collected from them (the module docstring); None, having read nothing but the captures' packet
    index, when one of them needs the whole recording (then georeference them whole).

    Parameters
    ----------
    lidar, gnss
        The recordings and their logs, as many of each.
    rig
        The rig file or object.
    dst
        The row (an uncompressed ``.las``).
    options
        The options of :func:`mtls.pipeline.georef.georeference_files`, and ``align``/``align_params`` of
        :func:`mtls.pipeline.georef.georeference_recordings`.
    floor_pct
        The detector's candidate floor, % (:meth:`mtls.pipeline.detect.DetectJob.candidate_floor`).
    progress
        Told each step.
    writers
        The row's (already finished) writer is appended to it, as :func:`~mtls.pipeline.stream.stream_row` does.
    """
    from mtls.cloud import PointCloud
    from mtls.errors import InputError
    from mtls.georef.chunked import ChunkGeoreference
    from mtls.io.velodyne_stream import open_vlp16_stream
    from mtls.pipeline.georef import (
        finish_qc,
        georeference_defaults,
        hash_recording_inputs,
        joined_report,
        recording_record,
        recording_track,
    )

    options = dict(options)
    align = bool(options.pop("align", False))
    align_params = options.pop("align_params", None)
    opts = georeference_defaults(options)
    say = progress or (lambda msg: None)
    multi = len(lidar) > 1
    why = ("LiDAR odometry registers whole rotations" if opts["odometry"] is not None else
           "pass alignment registers whole clouds" if align and multi else None)
    if why is not None:
        log.info("%s: the recordings are georeferenced whole", why)
        return None
    streams = []
    for path in lidar:
        stream = open_vlp16_stream(path, sensor=opts["sensor"], calibration=opts["calibration"],
                                   vertical_offsets=opts["vertical_offsets"], metadata=opts["metadata"],
                                   lidar_topic=opts["lidar_topic"])
        if stream is None:
            log.info("%s: not a VLP-16 libpcap capture without a calibration file (what the chunked reader "
                     "reads): the recordings are georeferenced whole", path)
            return None
        streams.append(stream)
    track_opts = {k: opts[k] for k in ("gnss_format", "gnss_crs", "date", "max_gap_s", "smooth_window",
                                       "heading_deg", "imu", "fix_filter", "gnss_topic", "imu_topic")}
    record_opts = {k: opts[k] for k in ("crs", "gnss_format", "time_offset_s", "max_gap_s", "smooth_window",
                                        "heading_deg", "imu", "fix_filter", "vertical_offsets", "odometry",
                                        "odometry_params", "calibration", "lidar_topic", "gnss_topic", "imu_topic",
                                        "metadata")}
    geos: list[ChunkGeoreference] = []
    qcs: list[dict[str, Any]] = []
    records: list[dict[str, Any]] = []
    empties: list[PointCloud] = []
    layout = None
    from mtls.io.las import LasLayout

    def georeferenced(k: int) -> Iterator[PointCloud]:
        for chunk in streams[k].chunks():
            out = geos[k](chunk)
            yield out.with_columns(point_source_id=np.full(out.n_points, k + 1, np.uint16)) if multi else out

    for k, (stream, log_path) in enumerate(zip(streams, gnss, strict=True)):
        step = (lambda stage, k=k: say(f"recording {k + 1} of {len(lidar)}: {stage}")) if multi else say
        hash_recording_inputs(lidar[k], log_path, rig, opts["imu"], opts["calibration"], opts["metadata"])
        track, traj, rig_obj, day = recording_track(stream.recording, lidar[k], log_path, rig, say=step, **track_opts)
        rec = stream.recording
        step(f"georeferencing {stream.n_packets:,} data packets in chunks (pass 1: the row's layout)")
        geos.append(ChunkGeoreference(rec, track, traj, rig_obj, time_offset_s=opts["time_offset_s"],
                                      crs=opts["crs"]))
        first = None
        for out in georeferenced(k):
            first = out.select(slice(0, 0)) if first is None else first
            lay = LasLayout.of(out)
            layout = lay if layout is None else layout.merged(lay)
        qc = geos[k].qc()  # raises when no point is left
        finish_qc(qc, track, traj)
        qcs.append(qc)
        records.append(recording_record(rec, lidar[k], log_path, rig, rig_obj, day, **record_opts))
        empties.append(first if first is not None else PointCloud(np.zeros((0, 3))))
    assert layout is not None
    if multi:
        try:
            PointCloud.check_joinable(empties)
        except InputError as exc:
            raise InputError(f"the recordings cannot share one cloud: {exc}") from None
        report, record = joined_report(list(zip(lidar, gnss, strict=True)), qcs, records[-1]["params"],
                                       align=align, align_params=align_params, alignment=None)
    else:
        report, record = qcs[0], records[0]
    return _written(dst, report, record, layout, lambda: (c for k in range(len(streams)) for c in georeferenced(k)),
                    floor_pct, say, writers)


def _written(dst: Path, qc: dict[str, Any], record: dict[str, Any], layout: Any,
             chunks: Callable[[], Iterator[Any]], floor_pct: float, say: Callable[[str], None],
             writers: list[BackgroundWrite] | None) -> StreamedRow:
    """Pass 2: the row written chunk by chunk as its candidates are collected (the module docstring)."""
    from mtls.io.las import plan_las
    from mtls.io.las_stream import StoredView
    from mtls.pipeline.candidates import CandidateCollector
    from mtls.pipeline.georef import write_clouds
    from mtls.provenance import hash_in_background

    plan = plan_las(layout, dst, provenance=record)
    view = StoredView(plan, dst)  # raises for LAZ
    collect = CandidateCollector(floor_pct, dst, stored=view)

    def work(stop: threading.Event) -> tuple[Path, Path, dict[str, Any]]:
        def collected() -> Iterator[Any]:
            for chunk in chunks():
                if stop.is_set():
                    raise WriteStopped
                collect.add(chunk)
                yield chunk

        out = write_clouds([], qc, record, dst, plan=plan, layout=layout, chunks=collected)
        hash_in_background(dst)  # the detector's provenance records it: started while the detector runs
        return out

    say(f"pass 2: writing {dst.name} chunk by chunk; collecting the points past {floor_pct:g} %")
    writer = BackgroundWrite(work, dst, writers)  # its failure named as stream_row's writer names it
    writer.result()
    candidates = collect.result(crs=view.crs)
    log.info("%s: %d of %d points past %g %% handed to the detector", dst.name, candidates.cloud.n_points,
             candidates.n_points, floor_pct)
    return StreamedRow(dst, candidates, writer)

"""``mtls run`` in one process: the georeferenced row written as it goes, its candidates handed to the detector.

This is the route of a row georeferenced whole, in memory (LiDAR odometry, pass alignment, a recording the
chunked reader does not read); a VLP-16 pcap is georeferenced chunk by chunk and never held whole
(:mod:`mtls.pipeline.georef_stream`, which shares :class:`BackgroundWrite` and :class:`StreamedRow`).

The two-command route writes the row (``mtls georef``), starts a second process, reads the whole
row back and keeps the few per cent of its points past the reflectance threshold (``mtls
detect``). Here, once the recordings are georeferenced (in their own arrays: no second copy,
:func:`mtls.georef.georeference.georeference` with ``reuse_recording``):

1. the LAS header is planned from the row's layout (:func:`mtls.io.las.plan_las`): the points
   cannot be written before it, as it fixes the scales and offsets;
2. the row goes by in chunks of :data:`CHUNK_POINTS`: a :class:`~mtls.pipeline.candidates.CandidateCollector`
   keeps the points past the detector's floor with their index in the row, each as the file will hold
   it (:class:`mtls.io.las_stream.StoredView`: 0.1 mm coordinates, standard GPS time), so the detector
   sees what ``mtls detect`` would read from the file;
3. a background thread (:class:`BackgroundWrite`) writes the row and its QC report, one set through
   the temporary names of :func:`mtls.io.atomic.output_set`, and starts its SHA-256, while the
   detector runs on the candidates in this thread;
4. the detector's outputs wait for the row to be whole (their provenance records its SHA-256):
   :meth:`BackgroundWrite.result` raises the writer's failure, naming the file.

The outputs are the bytes of ``mtls georef`` + ``mtls detect`` on the same inputs and parameters
(tests/pipeline/test_stream.py). A run interrupted anywhere leaves the earlier outputs or none: the
writer stops between slices when the run fails, and its staging folder goes with it.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from mtls.errors import OutputError

__all__ = ["BackgroundWrite", "StreamedRow", "stream_row", "CHUNK_POINTS", "WriteStopped"]

log = logging.getLogger(__name__)

CHUNK_POINTS = 1 << 20  #: rows handed to the candidate collector (and the writer) at a time


class WriteStopped(Exception):
    """The run failed elsewhere: the writer stops between slices (its staging folder is removed)."""


class BackgroundWrite:
    """``work(stop)`` on a thread of its own; :meth:`result` waits for it and raises its failure as an
    :class:`~mtls.errors.OutputError` naming ``path``; :meth:`stop` asks it to end between slices.

    ``work`` checks ``stop`` (a :class:`threading.Event`) between the slices it writes and raises when set;
    what it returns is :meth:`result`'s value. ``into``: a list the writer is appended to before it starts.
    """

    def __init__(self, work: Callable[[threading.Event], Any], path: Path,
                 into: list[BackgroundWrite] | None = None) -> None:
        self.path = path
        self._stop = threading.Event()
        self._done = threading.Event()  # set when work has returned or raised
        self._value: Any = None
        self._error: BaseException | None = None
        # not a daemon: an interpreter that exits (a signal, a failure elsewhere) waits for it to end its set, whole
        # or removed, instead of killing it mid-write
        self._thread = threading.Thread(target=self._run, args=(work,), name=f"mtls-write-{path.name}", daemon=False)
        if into is not None:  # the caller's list holds it before it runs: whatever interrupts the caller can stop it
            into.append(self)
        self._thread.start()

    def _run(self, work: Callable[[threading.Event], Any]) -> None:
        try:
            self._value = work(self._stop)
        except BaseException as exc:  # handed to the thread that waits (result)
            self._error = exc
        finally:
            self._done.set()

    def stop(self) -> None:
        """Ask the writer to stop, and wait until it has (its staging folder removed)."""
        self._stop.set()
        self._join()

    def _join(self) -> None:
        # an Event, not Thread.join: a KeyboardInterrupt inside join can mark a running thread as stopped
        # (CPython before 3.13), and the next wait would not wait
        while not self._done.wait(0.1):  # short waits: SIGINT and SIGTERM reach this thread between them
            pass

    def result(self) -> Any:
        """What the writer returned, once it has.

        Raises
        ------
        OutputError
            When the writer failed (a full disk, a folder without write permission ...), naming the file.
        """
        try:
            self._join()
        except BaseException:
            self.stop()
            raise
        if self._error is not None:
            exc = self._error
            if isinstance(exc, WriteStopped):
                raise OutputError(f"{self.path}: not written: the run stopped before it was complete")
            why = f"{exc.strerror} ({exc.filename})" if isinstance(exc, OSError) and exc.strerror else \
                f"{type(exc).__name__}: {exc}"
            raise OutputError(f"{self.path}: writing failed: {why}; nothing was left under that name") from exc
        return self._value


class StreamedRow:
    """A row being written: its path, the candidates collected (:class:`~mtls.pipeline.candidates.Candidates`)
    and the writer (:meth:`written` waits for the file and its QC report)."""

    def __init__(self, path: Path, candidates: Any, writer: BackgroundWrite) -> None:
        self.path = path
        self.candidates = candidates
        self.writer = writer

    def written(self) -> tuple[Path, Path]:
        """(the cloud, its QC report), once both are in place; raises the writer's failure (OutputError)."""
        cloud, qc, _ = self.writer.result()
        return cloud, qc


def stream_row(clouds: list[Any], qc: dict[str, Any], record: dict[str, Any], dst: Path, *, floor_pct: float,
               progress: Callable[[str], None] | None = None,
               writers: list[BackgroundWrite] | None = None) -> StreamedRow:
    """Write ``clouds`` (one after another, as :func:`mtls.pipeline.georef.georeference_inputs` writes them) to
    ``dst`` with their QC report on a background thread, and collect their candidates past ``floor_pct`` in this
    one (see the module docstring). ``writers``: the writer is appended to it before it starts (to stop it, as
    :meth:`BackgroundWrite.stop`, if the caller fails or is interrupted before this returns).

    Raises
    ------
    ValueError
        For a ``dst`` that is not an uncompressed LAS (LAZ is read back through laspy: use the two commands).
    """
    from mtls.io.las import plan_las
    from mtls.io.las_stream import StoredView
    from mtls.pipeline.candidates import CandidateCollector
    from mtls.pipeline.georef import cloud_layout, write_clouds
    from mtls.provenance import hash_in_background

    say = progress or (lambda msg: None)
    layout = cloud_layout(clouds)
    plan = plan_las(layout, dst, provenance=record)
    view = StoredView(plan, dst)  # raises for LAZ

    def work(stop: threading.Event) -> tuple[Path, Path, dict[str, Any]]:
        out = write_clouds(clouds, qc, record, dst, plan=plan, layout=layout, chunks=lambda: _chunks(clouds, stop))
        hash_in_background(dst)  # the detector's provenance records it: started while the detector runs
        return out

    say(f"writing {dst.name} in the background; collecting the points past {floor_pct:g} %")
    writer = BackgroundWrite(work, dst, writers)
    try:
        collect = CandidateCollector(floor_pct, dst, stored=view)
        for chunk in _chunks(clouds):
            collect.add(chunk)
        candidates = collect.result(crs=view.crs)
    except BaseException:
        writer.stop()
        raise
    log.info("%s: %d of %d points past %g %% handed to the detector", dst.name, candidates.cloud.n_points,
             candidates.n_points, floor_pct)
    return StreamedRow(dst, candidates, writer)


def _chunks(clouds: list[Any], stop: threading.Event | None = None) -> Iterator[Any]:
    """The clouds one after another in slices of :data:`CHUNK_POINTS` rows; raises ``WriteStopped`` between slices
    once ``stop`` is set."""
    for cloud in clouds:
        for a in range(0, cloud.n_points, CHUNK_POINTS):
            if stop is not None and stop.is_set():
                raise WriteStopped
            yield cloud.select(slice(a, min(cloud.n_points, a + CHUNK_POINTS)))

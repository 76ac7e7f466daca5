"""``mtls detect``'s labelled points (``<stem>.labels.las``): as large as the answer, or a full copy of the cloud.

Two forms (:class:`~mtls.enums.LabelsForm`):

- ``candidates`` (the default): the points that passed the reflectance threshold, in the source cloud's
  order, with every column they have there, ``detection_id`` (int32, -1 for none) and ``source_index`` (their
  index in the source cloud: uint32, uint64 for a source of 2**32 points or more). The threshold is the
  candidate floor of the detector that ran (R_th of Table A1, or a calibrated model's candidate floor):
  a point is kept when R >= floor in float64 or in the column's own dtype, a superset of every comparison
  the detectors make (``greater`` or ``greater_equal``), so every point a detection holds is kept. The
  threshold, not the points that reached DBSCAN (after the outlier removal), because every detector
  starts from it: a consumer that runs the detector again at any R_th at or above the floor (``steps``,
  ``sweep``) gets the answer it would get from the whole cloud, from this file alone. A VLR (user id
  ``mtls``, record 3) names the source cloud (absolute path, path relative to the labels file's folder,
  SHA-256, number of points), the floor and the reflectance options the detector read the source with;
  the provenance VLR (record 2) is the one a full copy holds.
- ``all``: every input point and column plus ``detection_id``: a second copy of the cloud.

What reads labels goes through :func:`labelled_cloud`, which reads the source cloud only where the
consumer needs the points that are not candidates (``whole``: the trees of a row, the other returns of a
report, the points in a truth box; or a reflectance threshold below the floor). The source is found by its
recorded path (absolute, then relative to the labels file's folder) and its SHA-256 checked;
:class:`~mtls.errors.SourceCloudError` names both files when it is missing or changed.
:func:`expand_labels` rebuilds the full copy, byte for byte the file ``--labels all`` writes.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import PointCloud
from mtls.errors import DataFormatError, SourceCloudError

__all__ = ["SOURCE_INDEX", "LABELS_FORMAT", "candidate_index", "LabelsSource", "LabelsFile", "read_labels",
           "find_source", "full_cloud", "labelled_cloud", "write_candidate_labels", "expand_labels"]

SOURCE_INDEX = "source_index"  #: the column of a candidates file: each point's index in the source cloud
LABELS_FORMAT = 1  #: the version of the record (VLR 3) naming the source


def candidate_index(reflectance: np.ndarray, floor_pct: float) -> np.ndarray:
    """Indices of the points with ``reflectance`` >= ``floor_pct`` in float64 or in the column's dtype (int64).

    The union of the two comparisons holds every point either detector keeps at the floor (the paper's
    ``reflectance_rule`` compares the stored values; a calibrated model compares float64).
    """
    r = np.asarray(reflectance)
    return np.flatnonzero((np.asarray(r, np.float64) >= floor_pct) | np.greater_equal(r, floor_pct))


@dataclass(frozen=True)
class LabelsSource:
    """The source cloud a candidates file was made from, as its VLR records it."""

    path: Path  #: absolute, as resolved when the detector ran
    relative: str  #: the same file relative to the labels file's folder (found there when the two moved together)
    sha256: str
    n_points: int
    floor_pct: float  #: the candidate floor
    reflectance: dict[str, Any] = field(default_factory=dict)  #: the ``--reflectance-*`` options it was read with

    def record(self) -> dict[str, Any]:
        """The JSON record (VLR 3)."""
        return {"mtls_labels": LABELS_FORMAT, "form": "candidates", "floor_pct": self.floor_pct,
                "reflectance_options": dict(self.reflectance),
                "source": {"path": str(self.path), "relative": self.relative, "sha256": self.sha256,
                           "n_points": self.n_points}}

    @classmethod
    def from_record(cls, rec: Mapping[str, Any], path: Path) -> LabelsSource:
        try:
            src = rec["source"]
            return cls(Path(str(src["path"])), str(src["relative"]), str(src["sha256"]), int(src["n_points"]),
                       float(rec["floor_pct"]), dict(rec.get("reflectance_options") or {}))
        except (KeyError, TypeError, ValueError) as exc:
            raise DataFormatError(f"the mtls labels VLR (record 3) is damaged ({type(exc).__name__}: {exc})",
                                  path=path) from None


@dataclass(frozen=True)
class LabelsFile:
    """A labels file as read: its points (with ``detection_id``) and, for the candidates form, where they come from."""

    path: Path
    points: PointCloud  #: the file's points, without ``source_index``
    source_index: np.ndarray | None  #: int64 index of each point in the source (None: a full copy or a plain cloud)
    source: LabelsSource | None
    provenance: dict[str, Any] | None  #: the record the detector wrote (VLR 2), the one a full copy holds

    @property
    def is_candidates(self) -> bool:
        """True for the candidates form (the points past the threshold, not the whole cloud)."""
        return self.source is not None


def read_labels(path: str | os.PathLike[str]) -> LabelsFile:
    """Read a labels file of either form (any other cloud reads as a full copy: every point, no source).

    Raises
    ------
    DataFormatError
        For a damaged file, a candidates file without ``source_index`` or with an index outside its source,
        or candidates (``source_index`` and ``detection_id``) without the record of their source.
    """
    from mtls.io import read

    p = Path(path)
    records = _records(p)
    cloud = read(p)
    if 3 not in records:
        if SOURCE_INDEX in cloud and "detection_id" in cloud:  # candidates whose record another writer dropped
            raise DataFormatError(f"holds the candidate points of another cloud ('{SOURCE_INDEX}') without the "
                                  "record naming it (copied through another tool or mtls convert?): give the "
                                  "labels file mtls detect wrote, or its full copy (mtls labels expand)", path=p)
        return LabelsFile(p, cloud, None, None, records.get(2))
    source = LabelsSource.from_record(records[3], p)
    if SOURCE_INDEX not in cloud:
        raise DataFormatError(f"a candidates labels file without its '{SOURCE_INDEX}' column", path=p)
    index = np.asarray(cloud[SOURCE_INDEX]).astype(np.int64)
    if index.size and (index.min() < 0 or index.max() >= source.n_points or np.any(np.diff(index) <= 0)):
        raise DataFormatError(f"'{SOURCE_INDEX}' is not increasing within the source's {source.n_points} points",
                              path=p)
    return LabelsFile(p, cloud.without_columns(SOURCE_INDEX), index, source, records.get(2))


def _records(path: Path) -> dict[int, dict[str, Any]]:
    if path.suffix.lower() not in (".las", ".laz"):
        return {}
    from mtls.io.las import read_mtls_records

    return read_mtls_records(path)


def find_source(labels: LabelsFile, source: str | os.PathLike[str] | None = None) -> Path:
    """The source cloud of a candidates file: ``source`` when given, else its recorded path (absolute, then
    relative to the labels file's folder), checked against the recorded SHA-256.

    Raises
    ------
    SourceCloudError
        When no such file exists, or its SHA-256 differs from the recorded one (both files named).
    """
    from mtls.provenance import file_sha256

    rec = labels.source
    if rec is None:
        raise ValueError(f"{labels.path} is a full copy: it has no source cloud")
    tried = [Path(source)] if source is not None else [rec.path, labels.path.parent / rec.relative]
    found = next((p for p in tried if p.is_file()), None)
    if found is None:
        raise SourceCloudError(f"{labels.path} holds the candidate points of {rec.path}, which is missing "
                               f"(looked for {', '.join(str(p) for p in dict.fromkeys(tried))}); the consumer needs "
                               "its other points: give the cloud, or write the labels with mtls detect --labels all")
    got = file_sha256(found)
    if got != rec.sha256:
        raise SourceCloudError(f"{labels.path} was made from a cloud of SHA-256 {rec.sha256[:16]}..., but {found} "
                               f"is now {got[:16]}...: the cloud changed since mtls detect ran (run it again)")
    return found


def _mapped(cloud: PointCloud, rec: LabelsSource, path: Path) -> PointCloud:
    from mtls.io.reflectance import map_reflectance

    r = rec.reflectance
    return map_reflectance(cloud, column=r.get("from"), scale=r.get("scale"), max_pct=r.get("max"), path=path)


def _full_ids(labels: LabelsFile) -> np.ndarray:
    assert labels.source is not None and labels.source_index is not None
    ids = np.full(labels.source.n_points, -1, np.int32)
    ids[labels.source_index] = np.asarray(labels.points["detection_id"], np.int32)
    return ids


def full_cloud(labels: LabelsFile, source: str | os.PathLike[str] | None = None) -> PointCloud:
    """Every point of the labels' source cloud with its ``detection_id``: the cloud a full copy holds.

    A full copy (or plain cloud) is returned as read.

    Raises
    ------
    SourceCloudError
        See :func:`find_source`.
    """
    from mtls.io import read

    if labels.source is None:
        return labels.points
    src = find_source(labels, source)
    cloud = _mapped(read(src), labels.source, src)
    if cloud.n_points != labels.source.n_points:
        raise SourceCloudError(f"{src} holds {cloud.n_points} points, {labels.path} records {labels.source.n_points}")
    return cloud.with_columns(detection_id=_full_ids(labels))


def labelled_cloud(path: str | os.PathLike[str], *, whole: bool = False, min_reflectance_pct: float | None = None,
                   source: str | os.PathLike[str] | None = None) -> PointCloud:
    """The labelled cloud a consumer of labels needs, from a labels file of either form.

    Parameters
    ----------
    path
        A labels file (``mtls detect``'s ``.labels.las``), or any cloud with a ``detection_id`` column.
    whole
        The consumer needs every point of the cloud (not only the candidates): a candidates file is
        expanded from its source cloud (:func:`full_cloud`).
    min_reflectance_pct
        The lowest reflectance threshold the consumer applies (it runs the detector again): below the
        file's floor the candidates do not hold every point it would keep, and the source is read.
    source
        The source cloud, instead of the path the file records.

    Returns
    -------
    PointCloud
        For a full copy (or a plain cloud), the file as read. For a candidates file, its points (without
        ``source_index``) unless the source is needed, else the full cloud.
    """
    labels = read_labels(path)
    rec = labels.source
    if rec is None:
        return labels.points
    below = min_reflectance_pct is not None and float(min_reflectance_pct) < rec.floor_pct
    return full_cloud(labels, source) if whole or below else labels.points


def write_candidate_labels(points: PointCloud, source_index: np.ndarray, detection_id: np.ndarray,
                           path: str | os.PathLike[str], *, source: LabelsSource,
                           provenance: dict[str, Any] | None = None) -> Path:
    """Write a candidates file: ``points`` (the candidates, in source order, with their columns) with
    ``detection_id`` and ``source_index``, the source's record (VLR 3) and ``provenance`` (VLR 2)."""
    from mtls.io.las import write_las

    index = np.asarray(source_index, np.int64)
    wide = np.uint32 if source.n_points <= np.iinfo(np.uint32).max else np.uint64
    cloud = points.with_columns(detection_id=np.asarray(detection_id, np.int32), **{SOURCE_INDEX: index.astype(wide)})
    return write_las(cloud, path, provenance=provenance, labels_source=source.record())


def expand_labels(path: str | os.PathLike[str], out: str | os.PathLike[str], *,
                  source: str | os.PathLike[str] | None = None, chunk_points: int = 2_000_000) -> Path:
    """Write the full copy of a candidates file (every point of its source with ``detection_id``): the bytes
    ``mtls detect --labels all`` writes. A LAS/LAZ source is read in chunks (twice), never whole.

    Raises
    ------
    SourceCloudError
        See :func:`find_source`.
    DataFormatError
        For a file that is not a candidates file (a full copy has nothing to expand).
    """
    from mtls.io import read
    from mtls.io.las import LasLayout, read_las_chunks, write_las, write_las_chunks

    labels = read_labels(path)
    rec = labels.source
    if rec is None:
        raise DataFormatError("not a candidates labels file (no source record): it is a full copy already",
                              path=labels.path)
    src = find_source(labels, source)
    ids = _full_ids(labels)
    if src.suffix.lower() not in (".las", ".laz"):
        cloud = _mapped(read(src), rec, src)
        if cloud.n_points != rec.n_points:
            raise SourceCloudError(f"{src} holds {cloud.n_points} points, {labels.path} records {rec.n_points}")
        return write_las(cloud.with_columns(detection_id=ids), out, provenance=labels.provenance)

    def chunks() -> Iterator[PointCloud]:
        offset = 0
        for chunk in read_las_chunks(src, chunk_points, reuse_buffers=True):  # each packed before the next
            chunk = _mapped(chunk, rec, src)
            if offset + chunk.n_points > ids.size:
                raise SourceCloudError(f"{src} holds more points than {labels.path} records ({rec.n_points})")
            yield chunk.with_columns(detection_id=ids[offset:offset + chunk.n_points])
            offset += chunk.n_points

    layout = None
    for chunk in chunks():
        lay = LasLayout.of(chunk)
        layout = lay if layout is None else layout.merged(lay)
    if layout is None or layout.n_points != rec.n_points:
        raise SourceCloudError(f"{src} holds {0 if layout is None else layout.n_points} points, {labels.path} "
                               f"records {rec.n_points}")
    return write_las_chunks(chunks, layout, out, provenance=labels.provenance)

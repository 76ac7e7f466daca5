"""The points that can pass the reflectance threshold, collected chunk by chunk from a cloud going by.

Two streams feed it: a LAS/LAZ file read in chunks (a tiled ``mtls detect``, pass 1) and a
georeferenced row being written (``mtls run``: :mod:`mtls.pipeline.stream`). Either way the
collector keeps, for each chunk, the points at or above the candidate floor (in the stored dtype
or in float64: a superset of both comparisons the detectors make, :func:`mtls.io.labels.candidate_index`)
with their index in the whole cloud, checks the reflectance column as :func:`~mtls.cluster.detect.check_reflectance`
checks a whole column, and gives them to the detector as one cloud in input order.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mtls.cloud import PointCloud
from mtls.cluster.detect import check_reflectance, check_reflectance_scale
from mtls.describe import reflectance_scale_from
from mtls.errors import DataFormatError
from mtls.io.labels import candidate_index
from mtls.io.las import LasLayout
from mtls.io.reflectance import map_reflectance

__all__ = ["Candidates", "CandidateCollector"]


@dataclass
class Candidates:
    """What the collector kept: the detector's input, and what the outputs say about the whole cloud."""

    cloud: PointCloud  #: the points past the floor, in input order (every column they have)
    index: np.ndarray  #: int64: the index of each in the whole cloud
    n_points: int  #: points in the whole cloud
    chunks: int  #: chunks seen
    crs: Any = None  #: the whole cloud's CRS (as its reader gives it)
    layout: LasLayout | None = None  #: the layout of the whole cloud with ``detection_id`` (``track_layout``)
    #: called before the detector's outputs record the cloud's SHA-256: waits until its file is whole (a stream
    #: that writes it in the background) and raises the writer's failure
    ready: Callable[[], None] | None = None


@dataclass
class CandidateCollector:
    """Feed it the chunks of one cloud in order (:meth:`add`); :meth:`result` gives the :class:`Candidates`.

    Parameters
    ----------
    floor_pct
        The candidate floor, % (the detector's R_th).
    path
        The cloud's file (named in errors).
    reflectance
        The ``--reflectance-from/-scale/-max`` options, applied to each chunk (:func:`map_reflectance`).
    track_layout
        Also gather the :class:`~mtls.io.las.LasLayout` of the whole cloud with a ``detection_id`` column
        (what a full labels copy written chunk by chunk needs).
    stored
        Applied to each chunk's kept points: how the file holds them (a stream that writes the cloud as it
        goes: :class:`mtls.io.las_stream.StoredView`), so that they are what a reader of the file would get.
    """

    floor_pct: float
    path: str | os.PathLike[str]
    reflectance: dict[str, Any] = field(default_factory=dict)
    track_layout: bool = False
    stored: Callable[[PointCloud], PointCloud] | None = None
    _parts: list[PointCloud] = field(default_factory=list, init=False, repr=False)
    _index: list[np.ndarray] = field(default_factory=list, init=False, repr=False)
    _layout: LasLayout | None = field(default=None, init=False, repr=False)
    _offset: int = field(default=0, init=False, repr=False)
    _chunks: int = field(default=0, init=False, repr=False)
    _lo: float = field(default=np.inf, init=False, repr=False)
    _hi: float = field(default=-np.inf, init=False, repr=False)
    _over: int = field(default=0, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.stored is not None and any(v is not None for v in self.reflectance.values()):
            raise ValueError("a stored view takes the reflectance as stored: no --reflectance-* options")

    @property
    def chunks(self) -> int:
        """Chunks added so far."""
        return self._chunks

    def add(self, chunk: PointCloud) -> None:
        """The next chunk of the cloud (it may be a reused buffer: nothing of it is kept past this call)."""
        path = Path(self.path)
        chunk = map_reflectance(chunk, column=self.reflectance.get("from"), scale=self.reflectance.get("scale"),
                                max_pct=self.reflectance.get("max"), path=path)
        self._chunks += 1
        if self.track_layout:
            lay = LasLayout.of(chunk.with_columns(detection_id=np.zeros(chunk.n_points, np.int32)))
            self._layout = lay if self._layout is None else self._layout.merged(lay)
        if "reflectance" not in chunk:
            check_reflectance(chunk)  # raises, saying how to map intensity
        r = np.asarray(chunk["reflectance"])
        if r.size:
            c_lo, c_hi = float(r.min()), float(r.max())  # NaN and infinities reach the min or the max
            if reflectance_scale_from(c_lo, c_hi, 0, r.size) == "invalid":
                check_reflectance(chunk)  # raises, counting the NaN and negative values
            self._lo, self._hi = min(self._lo, c_lo), max(self._hi, c_hi)
            self._over += int(np.count_nonzero(r > 100.0))
        keep = candidate_index(r, self.floor_pct)
        kept = chunk.select(keep)
        if self.stored is not None:
            kept = self.stored(kept)
        self._parts.append(kept)
        self._index.append(keep + self._offset)
        self._offset += chunk.n_points

    def result(self, crs: Any = None) -> Candidates:
        """The candidates of every chunk added (``crs``: the whole cloud's, when the chunks do not carry it).

        Raises
        ------
        DataFormatError
            For a cloud without chunks, or whose reflectance column the detector refuses.
        """
        if not self._chunks:
            raise DataFormatError("the file holds no point chunk", path=self.path)
        if self._offset:  # the verdict of check_reflectance on the whole column
            try:
                check_reflectance_scale(reflectance_scale_from(self._lo, self._hi, self._over, self._offset),
                                        self._hi, self._over / self._offset)
            except DataFormatError as exc:
                raise DataFormatError(exc.reason, path=self.path) from None
        cand = PointCloud.concatenate(self._parts) if len(self._parts) > 1 else self._parts[0]
        return Candidates(cand, np.concatenate(self._index), self._offset, self._chunks,
                          crs if crs is not None else cand.crs, self._layout)

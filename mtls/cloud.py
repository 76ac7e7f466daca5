"""The two core data types: :class:`PointCloud` and :class:`Boxes`.

A :class:`PointCloud` holds float64 coordinates (metres) and any number of named
per-point columns of equal length. A :class:`Boxes` holds axis-aligned boxes
(optionally with a yaw) with integer ids: ground-truth fruit or detections.

Both are plain containers over NumPy arrays. Conversion to Open3D, laspy or
trimesh objects happens only at the edges (``mtls.io`` and kernels that need it).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from mtls.enums import Frame, ParsableEnum, TimeReference
from mtls.errors import DataFormatError, InputError, MissingColumnError

__all__ = ["Frame", "TimeReference", "PointCloud", "Boxes", "ParsableEnum", "DetectionTable", "DETECTION_COLUMNS",
           "crs_equal"]


def _as_crs(crs: Any) -> Any:
    """Return a ``pyproj.CRS`` (or None) from anything pyproj understands."""
    if crs is None:
        return None
    import pyproj

    if isinstance(crs, pyproj.CRS):
        return crs
    try:
        return pyproj.CRS.from_user_input(crs)
    except pyproj.exceptions.CRSError as exc:
        raise InputError(f"crs {crs!r} is not a coordinate reference system pyproj understands: {exc}") from None


def crs_equal(a: Any, b: Any) -> bool:
    """True when both CRSs are None or both are equal (pyproj's comparison)."""
    if a is None or b is None:
        return a is None and b is None
    return bool(a == b)


def _all_finite(values: np.ndarray, rows: int = 1 << 16) -> bool:
    """``np.isfinite(values).all()`` a block of rows at a time: no full-size temporary for a large cloud."""
    return all(np.isfinite(values[a:a + rows]).all() for a in range(0, values.shape[0], rows))


class PointCloud:
    """Points with float64 coordinates and named per-point columns.

    Parameters
    ----------
    xyz
        Coordinates, shape (N, 3), metres; converted to float64.
    columns
        Per-point columns, each a 1-D array of length N (``reflectance`` in %,
        ``intensity``, ``time`` in seconds, ``ring``, ``azimuth``, ...).
    crs
        Coordinate reference system of ``xyz`` (anything ``pyproj.CRS.from_user_input``
        accepts), or None.
    frame
        The frame ``xyz`` is expressed in.
    time_reference
        What the ``time`` column counts from.
    metadata
        What the readers state about the cloud as a whole, JSON-ready (kept by selections and by the mtls
        formats: LAS, PCD, PLY): ``reflectance``, the statement of what the ``reflectance`` column means
        (:mod:`mtls.reflectance`), which the detector reads back.
    validate
        Check shapes and finiteness (default). Only internal code that has
        already validated its inputs turns this off.

    Raises
    ------
    DataFormatError
        If ``xyz`` is not (N, 3), holds non-finite values, or a column's length
        differs from N or is not one-dimensional.

    Examples
    --------
    >>> import numpy as np
    >>> pc = PointCloud(np.zeros((2, 3)), {"reflectance": np.array([40.0, 70.0], np.float32)})
    >>> len(pc[pc["reflectance"] > 50])
    1
    """

    __slots__ = ("_xyz", "_columns", "crs", "frame", "time_reference", "metadata")

    def __init__(
        self,
        xyz: npt.ArrayLike,
        columns: Mapping[str, npt.ArrayLike] | None = None,
        *,
        crs: Any = None,
        frame: Frame | str = Frame.UNKNOWN,
        time_reference: TimeReference | str = TimeReference.UNKNOWN,
        metadata: Mapping[str, Any] | None = None,
        validate: bool = True,
    ) -> None:
        arr = np.asarray(xyz, dtype=np.float64)
        if arr.ndim == 1 and arr.size == 0:
            arr = arr.reshape(0, 3)
        cols = {str(k): np.asarray(v) for k, v in (columns or {}).items()}
        if validate:
            self._validate(arr, cols)
        self._xyz = arr
        self._columns = cols
        self.crs = _as_crs(crs)
        self.frame = Frame.parse(frame)
        self.time_reference = TimeReference.parse(time_reference)
        self.metadata: dict[str, Any] = dict(metadata or {})

    @staticmethod
    def _validate(xyz: np.ndarray, cols: dict[str, np.ndarray]) -> None:
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise DataFormatError(f"xyz must have shape (N, 3); got {xyz.shape}")
        if not _all_finite(xyz):
            finite = np.isfinite(xyz).all(axis=1)
            bad = int(np.flatnonzero(~finite)[0])
            raise DataFormatError(
                f"xyz holds {int((~finite).sum())} non-finite point(s), the first at index {bad}: {xyz[bad].tolist()}"
            )
        PointCloud._validate_columns(xyz.shape[0], cols)

    @staticmethod
    def _validate_columns(n: int, cols: dict[str, np.ndarray]) -> None:
        for name, col in cols.items():
            if not name:
                raise DataFormatError("column names must be non-empty strings")
            if col.ndim != 1:
                raise DataFormatError(f"column '{name}' must be one-dimensional; got shape {col.shape}")
            if col.shape[0] != n:
                raise DataFormatError(f"column '{name}' has {col.shape[0]} values for {n} points")
            if col.dtype.kind not in "biuf":
                raise DataFormatError(f"column '{name}' must be boolean, integer or float; got dtype {col.dtype}")

    # -- basic access -----------------------------------------------------------------
    @property
    def xyz(self) -> np.ndarray:
        """Coordinates, shape (N, 3), float64, metres."""
        return self._xyz

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """The per-point columns (a shallow copy of the mapping; arrays are shared)."""
        return dict(self._columns)

    @property
    def column_names(self) -> list[str]:
        """Names of the per-point columns, in insertion order."""
        return list(self._columns)

    @property
    def n_points(self) -> int:
        """Number of points."""
        return int(self._xyz.shape[0])

    def __len__(self) -> int:
        return self.n_points

    def __contains__(self, name: object) -> bool:
        return name in self._columns

    def __iter__(self) -> Iterator[str]:
        return iter(self._columns)

    def __getitem__(self, key: str | npt.ArrayLike | slice) -> Any:
        """``pc["name"]`` returns a column; a mask, index array or slice selects points."""
        if isinstance(key, str):
            try:
                return self._columns[key]
            except KeyError:
                raise MissingColumnError(f"no column '{key}'; the cloud has {self.column_names}") from None
        return self.select(key)

    def get(self, name: str, default: Any = None) -> Any:
        """Column ``name`` or ``default`` when absent."""
        return self._columns.get(name, default)

    def __repr__(self) -> str:
        crs = self.crs.to_string() if self.crs is not None else None
        return (
            f"PointCloud(n_points={self.n_points}, columns={self.column_names}, "
            f"frame={self.frame.value!r}, crs={crs!r})"
        )

    # -- derived ----------------------------------------------------------------------
    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) corners, each shape (3,); NaN for an empty cloud."""
        if self.n_points == 0:
            nan = np.full(3, np.nan)
            return nan, nan.copy()
        # per column: numpy's axis-0 reduction of an (N, 3) array is ~7x slower
        lo = np.array([self._xyz[:, k].min() for k in range(3)])
        hi = np.array([self._xyz[:, k].max() for k in range(3)])
        return lo, hi

    # -- building new clouds ------------------------------------------------------------
    def _like(self, xyz: np.ndarray, columns: dict[str, np.ndarray]) -> PointCloud:
        return PointCloud(
            xyz, columns, crs=self.crs, frame=self.frame, time_reference=self.time_reference, metadata=self.metadata,
            validate=False
        )

    def select(self, index: npt.ArrayLike | slice) -> PointCloud:
        """Points selected by a boolean mask, an integer index array or a slice; every column follows.

        Raises
        ------
        IndexError
            If a boolean mask does not have one value per point.
        """
        if isinstance(index, slice):
            idx: Any = index
        else:
            idx = np.asarray(index)
            if idx.dtype == bool:
                if idx.shape != (self.n_points,):
                    raise IndexError(f"boolean mask has shape {idx.shape}; expected ({self.n_points},)")
            elif idx.dtype.kind not in "iu":
                if idx.size == 0:
                    idx = idx.astype(np.intp)
                else:
                    raise IndexError(f"index must be a boolean mask, integers or a slice; got dtype {idx.dtype}")
        if isinstance(idx, np.ndarray) and idx.dtype.kind in "iu":
            from mtls.take import take

            return self._like(take(self._xyz, idx), {k: take(v, idx) for k, v in self._columns.items()})
        return self._like(self._xyz[idx], {k: v[idx] for k, v in self._columns.items()})

    def with_columns(self, **columns: npt.ArrayLike) -> PointCloud:
        """A new cloud with columns added or replaced (the new columns validated; the rest are this cloud's)."""
        new = {str(k): np.asarray(v) for k, v in columns.items()}
        self._validate_columns(self.n_points, new)
        cols = dict(self._columns)
        cols.update(new)
        return self._like(self._xyz, cols)

    def without_columns(self, *names: str) -> PointCloud:
        """A new cloud without the named columns (missing names are ignored)."""
        return self._like(self._xyz, {k: v for k, v in self._columns.items() if k not in names})

    def with_xyz(self, xyz: npt.ArrayLike, *, crs: Any = None, frame: Frame | str | None = None) -> PointCloud:
        """A new cloud with the same columns and new coordinates (e.g. after a transform)."""
        return PointCloud(
            xyz,
            self._columns,
            crs=self.crs if crs is None else crs,
            frame=self.frame if frame is None else frame,
            time_reference=self.time_reference,
            metadata=self.metadata,
        )

    @staticmethod
    def check_joinable(clouds: Sequence[PointCloud]) -> None:
        """Raise :class:`~mtls.errors.InputError` unless the clouds can be joined end to end (the same column
        names, CRS and frame; at least one cloud), as :meth:`concatenate` requires."""
        if not clouds:
            raise InputError("concatenate needs at least one cloud")
        first = clouds[0]
        names = first.column_names
        for i, pc in enumerate(clouds[1:], start=1):
            if set(pc.column_names) != set(names):
                raise InputError(f"cloud {i} has columns {pc.column_names}; cloud 0 has {names}")
            if not crs_equal(pc.crs, first.crs):
                raise InputError(f"cloud {i} has a different CRS from cloud 0")
            if pc.frame != first.frame:
                raise InputError(f"cloud {i} is in frame {pc.frame.value!r}; cloud 0 in {first.frame.value!r}")

    @classmethod
    def concatenate(cls, clouds: Sequence[PointCloud]) -> PointCloud:
        """Join clouds end to end.

        All clouds must have the same column names (dtypes are promoted), the same
        CRS and the same frame. The joined cloud keeps the ``metadata`` entries all of them agree on (clouds
        whose reflectance means different things state none).

        Raises
        ------
        ValueError
            If the clouds disagree on columns, CRS or frame, or none is given.
        """
        clouds = list(clouds)
        cls.check_joinable(clouds)
        first = clouds[0]
        names = first.column_names
        xyz = np.concatenate([pc.xyz for pc in clouds], axis=0)
        cols = {k: np.concatenate([pc[k] for pc in clouds]) for k in names}
        refs = {pc.time_reference for pc in clouds}
        ref = first.time_reference if len(refs) == 1 else TimeReference.UNKNOWN
        meta = {k: v for k, v in first.metadata.items() if all(pc.metadata.get(k) == v for pc in clouds[1:])}
        return cls(xyz, cols, crs=first.crs, frame=first.frame, time_reference=ref, metadata=meta, validate=False)

    def equals(self, other: PointCloud) -> bool:
        """True when coordinates, columns (names, dtypes, values), CRS and frame are identical."""
        if not isinstance(other, PointCloud):
            return False
        if self.column_names != other.column_names or self.frame != other.frame:
            return False
        if not crs_equal(self.crs, other.crs) or not np.array_equal(self.xyz, other.xyz):
            return False
        return all(
            self[k].dtype == other[k].dtype and np.array_equal(self[k], other[k], equal_nan=self[k].dtype.kind == "f")
            for k in self.column_names
        )


class Boxes:
    """Axis-aligned 3D boxes with integer ids (ground-truth fruit or detections).

    Parameters
    ----------
    ids
        Integer id per box, shape (M,).
    min_xyz, max_xyz
        Lower and upper corners, shape (M, 3), metres.
    yaw_rad
        Optional rotation about +z of each box around its centre, shape (M,);
        the corners are then those of the box in its own (rotated) frame.
    crs
        Coordinate reference system of the corners, or None.

    Raises
    ------
    DataFormatError
        On wrong shapes, non-finite corners, a min corner above its max corner
        or repeated ids.
    """

    __slots__ = ("ids", "min_xyz", "max_xyz", "yaw_rad", "crs")

    def __init__(
        self,
        ids: npt.ArrayLike,
        min_xyz: npt.ArrayLike,
        max_xyz: npt.ArrayLike,
        *,
        yaw_rad: npt.ArrayLike | None = None,
        crs: Any = None,
    ) -> None:
        ids_arr = np.asarray(ids)
        lo = np.asarray(min_xyz, dtype=np.float64).reshape(-1, 3) if np.size(min_xyz) else np.zeros((0, 3))
        hi = np.asarray(max_xyz, dtype=np.float64).reshape(-1, 3) if np.size(max_xyz) else np.zeros((0, 3))
        if ids_arr.size == 0:
            ids_arr = ids_arr.astype(np.int64).reshape(0)
        if ids_arr.ndim != 1 or ids_arr.dtype.kind not in "iu":
            raise DataFormatError(
                f"box ids must be a 1-D integer array; got shape {ids_arr.shape}, dtype {ids_arr.dtype}"
            )
        m = ids_arr.shape[0]
        if lo.shape != (m, 3) or hi.shape != (m, 3):
            raise DataFormatError(f"box corners must have shape ({m}, 3); got {lo.shape} and {hi.shape}")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise DataFormatError("box corners must be finite")
        bad = np.flatnonzero((lo > hi).any(axis=1))
        if bad.size:
            raise DataFormatError(f"box {int(ids_arr[bad[0]])} has a min corner above its max corner")
        if np.unique(ids_arr).size != m:
            raise DataFormatError("box ids must be unique")
        yaw = None
        if yaw_rad is not None:
            yaw = np.asarray(yaw_rad, dtype=np.float64)
            if yaw.shape != (m,) or not np.isfinite(yaw).all():
                raise DataFormatError(f"yaw_rad must be {m} finite values; got shape {yaw.shape}")
        self.ids = ids_arr.astype(np.int64)
        self.min_xyz = lo
        self.max_xyz = hi
        self.yaw_rad = yaw
        self.crs = _as_crs(crs)

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def __repr__(self) -> str:
        return f"Boxes(n={len(self)}, yaw={'yes' if self.yaw_rad is not None else 'no'})"

    @property
    def centres(self) -> np.ndarray:
        """Box centres, shape (M, 3)."""
        return (self.min_xyz + self.max_xyz) / 2.0

    @property
    def sizes(self) -> np.ndarray:
        """Box edge lengths, shape (M, 3)."""
        return self.max_xyz - self.min_xyz

    def select(self, index: npt.ArrayLike | slice) -> Boxes:
        """Boxes selected by a mask, an index array or a slice."""
        idx = index if isinstance(index, slice) else np.asarray(index)
        return Boxes(
            self.ids[idx],
            self.min_xyz[idx],
            self.max_xyz[idx],
            yaw_rad=None if self.yaw_rad is None else self.yaw_rad[idx],
            crs=self.crs,
        )

    @classmethod
    def from_points(cls, groups: Iterable[tuple[int, npt.ArrayLike]], *, crs: Any = None) -> Boxes:
        """Axis-aligned boxes enclosing groups of points: ``[(id, xyz (K, 3)), ...]``."""
        ids, lo, hi = [], [], []
        for box_id, pts in groups:
            p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
            if p.shape[0] == 0:
                raise DataFormatError(f"box {box_id} has no points")
            ids.append(int(box_id))
            lo.append(p.min(axis=0))
            hi.append(p.max(axis=0))
        return cls(np.array(ids, dtype=np.int64), np.array(lo).reshape(-1, 3), np.array(hi).reshape(-1, 3), crs=crs)

    def point_pairs(self, xyz: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Every (point index, box row) pair with the point inside the closed box.

        Points are sorted along x once and each box scans only its x-slab, so the cost is
        O(N log N + points per slab) instead of O(N·M) (30-40x faster on orchard clouds).
        """
        p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        if p.shape[0] == 0 or len(self) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        order = np.argsort(p[:, 0], kind="stable")
        xs = p[order, 0]
        centres = self.centres
        pi, bi = [], []
        for j in range(len(self)):
            lo, hi = self.min_xyz[j], self.max_xyz[j]
            yaw = 0.0 if self.yaw_rad is None else float(self.yaw_rad[j])
            if yaw != 0.0:
                half = (hi - lo) / 2.0
                reach = float(np.hypot(half[0], half[1]))
                cand = order[np.searchsorted(xs, centres[j, 0] - reach, "left"):
                             np.searchsorted(xs, centres[j, 0] + reach, "right")]
                d = p[cand] - centres[j]
                c, s = np.cos(yaw), np.sin(yaw)
                local = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]])
                inside = (np.abs(local) <= half).all(axis=1)
            else:
                cand = order[np.searchsorted(xs, lo[0], "left"):np.searchsorted(xs, hi[0], "right")]
                q = p[cand]
                inside = (q[:, 1] >= lo[1]) & (q[:, 1] <= hi[1]) & (q[:, 2] >= lo[2]) & (q[:, 2] <= hi[2])
            hit = cand[inside]
            pi.append(hit)
            bi.append(np.full(hit.size, j, np.int64))
        return np.concatenate(pi), np.concatenate(bi)

    def contains(self, xyz: npt.ArrayLike) -> np.ndarray:
        """For each point, the row (0..M-1) of the first box holding it, -1 for none (boxes are closed)."""
        n = int(np.asarray(xyz).reshape(-1, 3).shape[0])
        out = np.full(n, -1, dtype=np.int64)
        pi, bi = self.point_pairs(xyz)
        first = np.full(n, np.iinfo(np.int64).max)
        np.minimum.at(first, pi, bi)
        hit = first < np.iinfo(np.int64).max
        out[hit] = first[hit]
        return out

    def equals(self, other: Boxes) -> bool:
        """True when ids, corners and yaw are identical."""
        same_yaw = (self.yaw_rad is None and other.yaw_rad is None) or (
            self.yaw_rad is not None and other.yaw_rad is not None and np.array_equal(self.yaw_rad, other.yaw_rad)
        )
        return (
            np.array_equal(self.ids, other.ids)
            and np.array_equal(self.min_xyz, other.min_xyz)
            and np.array_equal(self.max_xyz, other.max_xyz)
            and same_yaw
        )


#: the first columns of every detections table, in this order
DETECTION_COLUMNS = ("id", "x_m", "y_m", "z_m", "n_points", "volume_m3", "mean_reflectance_pct", "psi",
                     "extent_x_m", "extent_y_m", "extent_z_m")


@dataclass(frozen=True)
class DetectionTable:
    """Detected fruit, one row each: a mapping of column name to a JSON-ready value (int, float, str)."""

    rows: list[dict[str, Any]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.rows)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self.rows)

    @property
    def columns(self) -> list[str]:
        """The column names (the first row's keys; :data:`DETECTION_COLUMNS` for an empty table)."""
        return list(self.rows[0]) if self.rows else list(DETECTION_COLUMNS)

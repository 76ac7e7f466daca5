"""LAS / LAZ reading and writing through laspy (LAZ through lazrs).

Written files are LAS 1.4, point format 6 (7 with RGB, 8 with RGB + NIR), the
CRS as an OGC WKT VLR, GPS time as *adjusted standard GPS time* when the cloud's
``time`` column counts GPS seconds (``TimeReference.GPS``), and every other
column as a standard dimension when it fits one without loss, else as an extra
(Extra Bytes) dimension of its own dtype: ``reflectance`` (float32, %) first of
all. A small JSON VLR (user id ``mtls``) records the column list, dtypes, frame
and time reference, so a file written by mtls reads back exactly the columns that
were written.

Column mapping for files not written by mtls: ``intensity``, ``return_number``,
``number_of_returns``, ``classification``, ``user_data``, ``point_source_id``,
``scan_angle_rank`` (formats 0-5, degrees) or ``scan_angle`` (formats 6-10,
0.006° units), ``scanner_channel``, ``red``/``green``/``blue``/``nir`` where the
format has them, ``gps_time`` as ``time`` (seconds since the GPS epoch when the
file says adjusted standard time, else GPS week seconds), the classification flags
when any is set, and every extra dimension under its own name.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit, prange

from mtls.cloud import Frame, PointCloud, TimeReference
from mtls.errors import DataFormatError
from mtls.io._files import atomic_path, check_readable, ensure_finite_xyz, keep_rows
from mtls.io._las_checks import check_parsed_header, check_raw_header

__all__ = ["read_las", "read_las_chunks", "write_las", "write_las_chunks", "LasLayout", "reads_as_columns",
           "read_mtls_records", "GPS_STANDARD_OFFSET_S", "plan_las", "LasPlan", "record_packer", "columns_cloud",
           "columnar"]

log = logging.getLogger(__name__)

#: Adjusted standard GPS time = GPS seconds since 1980-01-06 minus 1e9 (LAS 1.4, global encoding bit 0).
GPS_STANDARD_OFFSET_S = 1.0e9

_MTLS_USER_ID = "mtls"
_MTLS_RECORD_ID = 1

# Standard dimensions of formats 6-8 a column may map to: name -> (dtype, min, max).
_STANDARD_DIMS: dict[str, tuple[str, int, int]] = {
    "intensity": ("u2", 0, 65535),
    "return_number": ("u1", 0, 15),
    "number_of_returns": ("u1", 0, 15),
    "classification": ("u1", 0, 255),
    "user_data": ("u1", 0, 255),
    "point_source_id": ("u2", 0, 65535),
    "scan_angle": ("i2", -30000, 30000),
    "scanner_channel": ("u1", 0, 3),
    "red": ("u2", 0, 65535),
    "green": ("u2", 0, 65535),
    "blue": ("u2", 0, 65535),
    "nir": ("u2", 0, 65535),
}
_BIT_DIMS = frozenset({"return_number", "number_of_returns", "scanner_channel"})  #: standard dims inside a byte
_PACK_POINTS = 1 << 18  #: records packed per slice while writing (a buffer of a few MB, reused)
_LAZ_CHUNK_POINTS = 50_000  #: points per LAZ chunk (laszip's default, which lazrs writes)
_LABELS_RECORD_ID = 3  #: the VLR record id of a labels file's source (:mod:`mtls.io.labels`)
_FLAGS = ("synthetic", "key_point", "withheld", "overlap", "scan_direction_flag", "edge_of_flight_line")
_FOREIGN_DIMS = (
    "intensity",
    "return_number",
    "number_of_returns",
    "classification",
    "user_data",
    "point_source_id",
    "scan_angle_rank",
    "scan_angle",
    "scanner_channel",
    "red",
    "green",
    "blue",
    "nir",
)


def _reserved_dims() -> frozenset[str]:
    """Names of the standard dimensions of formats 6-8 (bit fields included): an extra dimension may not take one."""
    import laspy

    return frozenset(laspy.PointFormat(8).dimension_names) | frozenset(_STANDARD_DIMS) | {"gps_time"}


def _lossless(values: np.ndarray, dtype: str, lo: int, hi: int) -> bool:
    if values.dtype.kind == "b":
        return False
    if values.dtype.kind in "iu" and np.can_cast(values.dtype, np.dtype(dtype), "safe") and lo == np.iinfo(dtype).min \
            and hi == np.iinfo(dtype).max:
        return True  # the dtype alone guarantees the range: no pass over the values
    if values.size == 0:
        return values.dtype.kind in "iu"
    if values.dtype.kind == "f":
        if not np.isfinite(values).all() or not np.array_equal(values, np.round(values)):
            return False
    vmin, vmax = values.min(), values.max()
    return bool(vmin >= lo and vmax <= hi)


def read_las(path: str | os.PathLike[str], *, nonfinite: str = "error") -> PointCloud:
    """Read a LAS or LAZ file.

    Parameters
    ----------
    path
        ``.las`` or ``.laz`` file.
    nonfinite
        ``"error"`` or ``"drop"`` for points with non-finite coordinates.

    Returns
    -------
    PointCloud
        ``xyz`` scaled to metres (float64), columns as described in the module docstring,
        CRS from the WKT or GeoTIFF VLRs when present.

    Raises
    ------
    DataFormatError
        For a file that is not LAS/LAZ, is truncated or is otherwise corrupt.
    """
    import laspy

    p = check_readable(path)
    size = p.stat().st_size
    check_raw_header(p, size)
    try:
        with laspy.open(p) as reader:
            header = reader.header
            check_parsed_header(p, header, size)
            plan = columnar(p, header)
            if plan is not None:
                cloud = _read_mtls_columns(p, header, plan)
                if cloud.n_points != header.point_count:
                    raise DataFormatError(f"truncated: the header announces {header.point_count} points, "
                                          f"{cloud.n_points} could be read", path=p)
                return cloud
            if _plain_records(header):
                las = _read_uncompressed(p, header)
            else:
                las = reader.read()
    except DataFormatError:
        raise
    except (KeyboardInterrupt, SystemExit, MemoryError):
        raise
    except BaseException as exc:  # laspy / lazrs raise many types on corrupt input (Rust panics are BaseExceptions)
        raise DataFormatError(f"corrupt or truncated LAS/LAZ ({type(exc).__name__}: {exc})", path=p) from None
    if len(las.points) != header.point_count:
        raise DataFormatError(
            f"truncated: the header announces {header.point_count} points, {len(las.points)} could be read",
            path=p,
        )
    return _las_to_cloud(las, p, nonfinite)


def _plain_records(header: Any) -> bool:
    """True for uncompressed point records laid out as the point format's NumPy dtype (read by
    :func:`_read_uncompressed`; LAZ and other layouts through laspy's reader)."""
    return (not header.are_points_compressed
            and header.point_format.dtype().itemsize == header.point_format.size)


def _read_uncompressed(path: Path, header: Any) -> Any:
    """The records of an uncompressed file read straight into their structured array (``np.fromfile``:
    no zero-filled buffer first, as laspy's reader makes); a file cut short gives fewer records."""
    import laspy

    with path.open("rb") as fh:
        fh.seek(header.offset_to_point_data)
        arr = np.fromfile(fh, dtype=header.point_format.dtype(), count=int(header.point_count))
    return laspy.LasData(header, points=laspy.PackedPointRecord(arr, header.point_format))


def read_las_chunks(path: str | os.PathLike[str], chunk_points: int = 2_000_000, *,
                    nonfinite: str = "error", reuse_buffers: bool = False) -> Iterator[PointCloud]:
    """Read a LAS or LAZ file as consecutive clouds of at most ``chunk_points`` points (laspy's chunk iterator).

    Each chunk holds the same values, columns, CRS, frame and time reference as the same rows of
    :func:`read_las`; the file is checked as :func:`read_las` checks it, and a file shorter than its
    header announces raises :class:`~mtls.errors.DataFormatError` at the chunk where it ends.
    With ``reuse_buffers`` the arrays of a chunk of a file written by mtls are overwritten by the next
    one (for a reader that is done with a chunk when it asks for the next: no new memory per chunk).
    """
    import laspy

    p = check_readable(path)
    size = p.stat().st_size
    check_raw_header(p, size)
    try:
        reader = laspy.open(p)
    except (KeyboardInterrupt, SystemExit, MemoryError):
        raise
    except BaseException as exc:
        raise DataFormatError(f"corrupt or truncated LAS/LAZ ({type(exc).__name__}: {exc})", path=p) from None
    with reader:
        header = reader.header
        check_parsed_header(p, header, size)
        plan = columnar(p, header)
        if plan is not None:  # a file written by mtls: contiguous columns, one pass per chunk
            total = 0
            reuse: dict[str, np.ndarray] | None = {} if reuse_buffers else None
            while total < header.point_count:
                chunk = _read_mtls_columns(p, header, plan, total, int(chunk_points), reuse)
                if chunk.n_points == 0:
                    break
                total += chunk.n_points
                yield chunk
            if total != header.point_count:
                raise DataFormatError(
                    f"truncated: the header announces {header.point_count} points, {total} could be read", path=p)
            return
        total = 0
        chunks = reader.chunk_iterator(int(chunk_points))
        while True:
            try:
                points = next(chunks)
            except StopIteration:
                break
            except (KeyboardInterrupt, SystemExit, MemoryError):
                raise
            except BaseException as exc:  # laspy / lazrs raise many types on corrupt input
                raise DataFormatError(f"corrupt or truncated LAS/LAZ at point {total} "
                                      f"({type(exc).__name__}: {exc})", path=p) from None
            if len(points) == 0:
                break
            total += len(points)
            yield _las_to_cloud(laspy.LasData(header, points=points), p, nonfinite)
        if total != header.point_count:
            raise DataFormatError(
                f"truncated: the header announces {header.point_count} points, {total} could be read", path=p)


def _mtls_meta(header: Any) -> dict[str, Any] | None:
    for vlr in header.vlrs:
        if getattr(vlr, "user_id", "") == _MTLS_USER_ID and getattr(vlr, "record_id", None) == _MTLS_RECORD_ID:
            try:
                return json.loads(bytes(vlr.record_data).decode("utf-8"))
            except (ValueError, UnicodeDecodeError):
                return None
    return None


def _cloud_metadata(header: Any) -> dict[str, Any]:
    """The cloud's ``metadata`` recorded in the mtls VLR (a reader's reflectance statement); {} without one."""
    meta = _mtls_meta(header)
    found = meta.get("metadata") if isinstance(meta, dict) else None
    return dict(found) if isinstance(found, dict) else {}


def read_mtls_records(path: str | os.PathLike[str]) -> dict[int, dict[str, Any]]:
    """The JSON records mtls wrote into a LAS/LAZ file's VLRs, by record id (1: the column map, 2: the
    provenance, 3: a labels file's source, :mod:`mtls.io.labels`); the header alone is read.

    Raises
    ------
    DataFormatError
        For a file that is not LAS/LAZ, or a record that is not JSON.
    """
    import laspy

    p = check_readable(path)
    check_raw_header(p, p.stat().st_size)
    try:
        with laspy.open(p) as reader:
            vlrs = list(reader.header.vlrs)
    except (KeyboardInterrupt, SystemExit, MemoryError):
        raise
    except BaseException as exc:  # laspy raises many types on a corrupt header
        raise DataFormatError(f"corrupt LAS/LAZ header ({type(exc).__name__}: {exc})", path=p) from None
    out: dict[int, dict[str, Any]] = {}
    for vlr in vlrs:
        if getattr(vlr, "user_id", "") == _MTLS_USER_ID and hasattr(vlr, "record_data"):
            try:
                out[int(vlr.record_id)] = json.loads(bytes(vlr.record_data).decode("utf-8"))
            except (ValueError, UnicodeDecodeError):
                raise DataFormatError(f"the mtls VLR record {vlr.record_id} is not JSON", path=p) from None
    return out


def _mtls_specs(header: Any, path: Path) -> tuple[Frame, TimeReference, list[tuple[str, str, np.dtype]]] | None:
    """(frame, time reference, [(column, dimension, dtype)]) from the mtls VLR, None without one."""
    meta = _mtls_meta(header)
    if meta is None:
        return None
    try:
        frame = Frame.parse(meta.get("frame", "unknown"))
        time_ref = TimeReference.parse(meta.get("time_reference", "unknown"))
        specs = [(str(sp["name"]), str(sp["dim"]), np.dtype(str(sp["dtype"]))) for sp in meta.get("columns", [])]
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise DataFormatError(f"the mtls metadata VLR is damaged ({type(exc).__name__}: {exc})", path=path) from None
    if any(dt.kind not in "biuf" or dt.shape for _, _, dt in specs):
        raise DataFormatError(f"the mtls metadata VLR names non-numeric column types {specs}", path=path)
    dims = set(header.point_format.dimension_names)
    for _, dim, _ in specs:
        if dim not in dims:
            raise DataFormatError(f"the mtls VLR names dimension '{dim}' that the file lacks", path=path)
    return frame, time_ref, specs


def reads_as_columns(path: str | os.PathLike[str], header: Any) -> bool:
    """True when :func:`read_las` reads this file (its laspy ``header``) as contiguous columns in one pass,
    without a record array: an uncompressed file written by mtls."""
    try:
        return columnar(Path(path), header) is not None
    except DataFormatError:
        return False


def columnar(path: Path, header: Any) -> tuple[Frame, TimeReference, list[tuple[str, str, np.dtype]], Any] | None:
    """(frame, time reference, column specs, CRS) of a file written by mtls that :mod:`mtls.io._las_columns`
    can read; None for any other file (the general reader takes it)."""
    from mtls.io._las_columns import readable

    parsed = _mtls_specs(header, path)
    if parsed is None or not (np.isfinite(header.scales).all() and np.isfinite(header.offsets).all()):
        return None
    if not readable(header, [dim for _, dim, _ in parsed[2]]):
        return None
    try:
        crs = header.parse_crs()
    except Exception as exc:  # a broken CRS VLR should not hide the points
        log.warning("%s: could not parse the CRS (%s); reading without one", path, exc)
        crs = None
    return (*parsed, crs)


def _read_mtls_columns(path: Path, header: Any, plan: tuple, first: int = 0, count: int | None = None,
                       reuse: dict[str, np.ndarray] | None = None) -> PointCloud:
    """Records ``first`` .. ``first + count`` of a file :func:`columnar` accepts, as a cloud of contiguous
    columns read in one pass (:mod:`mtls.io._las_columns`); fewer points when the file is cut short."""
    from mtls.io._las_columns import read_columns

    xyz, raw, _ = read_columns(path, header, [dim for _, dim, _ in plan[2]], first, count, reuse)
    return columns_cloud(header, plan, xyz, raw)


def columns_cloud(header: Any, plan: tuple, xyz: np.ndarray, raw: dict[str, np.ndarray]) -> PointCloud:
    """The cloud :func:`read_las` returns from a columnar file's X, Y, Z in metres and raw record fields
    (``plan``: :func:`columnar`'s answer)."""
    import laspy

    frame, time_ref, specs, crs = plan
    standard_time = header.global_encoding.gps_time_type == laspy.header.GpsTimeType.STANDARD
    columns = {}
    for name, dim, dtype in specs:
        values = raw[dim]
        if dim == "gps_time" and standard_time:
            values = values + GPS_STANDARD_OFFSET_S
        columns[name] = values.astype(dtype, copy=False)
    # scaled 32-bit integers with finite scale and offset: finite by construction (see _las_to_cloud)
    return PointCloud(xyz, columns, crs=crs, frame=frame, time_reference=time_ref, metadata=_cloud_metadata(header),
                      validate=False)


def _las_to_cloud(las: Any, path: Path, nonfinite: str) -> PointCloud:
    import laspy

    header = las.header
    xyz = _scaled_xyz(las)
    dims = set(header.point_format.dimension_names)
    standard_time = header.global_encoding.gps_time_type == laspy.header.GpsTimeType.STANDARD
    try:
        crs = header.parse_crs()
    except Exception as exc:  # a broken CRS VLR should not hide the points
        log.warning("%s: could not parse the CRS (%s); reading without one", path, exc)
        crs = None

    parsed = _mtls_specs(header, path)
    columns: dict[str, np.ndarray] = {}
    frame: Frame | str = Frame.UNKNOWN
    time_ref = TimeReference.UNKNOWN
    if parsed is not None:
        frame, time_ref, specs = parsed
        for name, dim, dtype in specs:
            raw = np.asarray(las[dim])
            if dim == "gps_time" and standard_time:
                raw = raw + GPS_STANDARD_OFFSET_S
            columns[name] = raw.astype(dtype, copy=False)
    else:
        for dim in _FOREIGN_DIMS:
            if dim in dims:
                columns[dim] = np.asarray(las[dim]).copy()
        for flag in _FLAGS:
            if flag in dims:
                vals = np.asarray(las[flag])
                if vals.any():
                    columns[flag] = vals.astype(np.uint8)
        if "gps_time" in dims:
            t = np.asarray(las.gps_time, dtype=np.float64)
            if standard_time:
                columns["time"] = t + GPS_STANDARD_OFFSET_S
                time_ref = TimeReference.GPS
            else:
                columns["time"] = t.copy()
                time_ref = TimeReference.GPS_WEEK
        for name in header.point_format.extra_dimension_names:
            vals = np.asarray(las[name])
            if vals.ndim == 2:
                for k in range(vals.shape[1]):
                    columns[f"{name}_{k}"] = vals[:, k].copy()
            else:
                columns[name] = vals.copy()
    if np.isfinite(header.scales).all() and np.isfinite(header.offsets).all():
        # scaled 32-bit integers with finite scale and offset: finite by construction, and every
        # column has one value per point record, so the full validation is skipped (it is 20 % of a read)
        return PointCloud(xyz, columns, crs=crs, frame=frame, time_reference=time_ref,
                          metadata=_cloud_metadata(header), validate=False)
    xyz, columns = keep_rows(xyz, columns, ensure_finite_xyz(xyz, path, nonfinite=nonfinite))
    return PointCloud(xyz, columns, crs=crs, frame=frame, time_reference=time_ref, metadata=_cloud_metadata(header))


@njit(cache=True, parallel=True)
def _scale_xyz(x, y, z, scales, offsets, out):  # pragma: no cover - compiled
    for i in prange(out.shape[0]):
        out[i, 0] = x[i] * scales[0] + offsets[0]
        out[i, 1] = y[i] * scales[1] + offsets[1]
        out[i, 2] = z[i] * scales[2] + offsets[2]


def _scaled_xyz(las: Any) -> np.ndarray:
    """(N, 3) metres from the records' X, Y, Z: laspy's ``X * scale + offset`` in one parallel pass."""
    arr = las.points.array
    scales = np.asarray(las.header.scales, np.float64)
    offsets = np.asarray(las.header.offsets, np.float64)
    out = np.empty((len(arr), 3))
    if len(arr):
        _scale_xyz(arr["X"], arr["Y"], arr["Z"], scales, offsets, out)
    return out


def _choose_scale(lo: np.ndarray, hi: np.ndarray, scale_m: float) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.where(np.isfinite(lo), np.floor(lo), 0.0)
    span = np.where(np.isfinite(hi), hi - offsets, 0.0)
    scales = np.full(3, float(scale_m))
    while np.any(span / scales > 2**31 - 2):
        scales = np.where(span / scales > 2**31 - 2, scales * 10.0, scales)
    if np.any(scales != scale_m):
        log.warning("coordinate span too large for a %.g m scale; using scales %s", scale_m, scales.tolist())
    return offsets, scales


@dataclass(frozen=True)
class LasLayout:
    """What :func:`write_las` decides from a whole cloud before writing: gathered over chunks, the same file."""

    names: tuple[str, ...]  #: the column order
    dtypes: dict[str, str]
    lossless: dict[str, bool]  #: per column with a standard dimension: its values fit it without loss
    ranges: dict[str, tuple[float, float]]  #: per column, (min, max) of its finite values (NaN when none)
    lo: np.ndarray
    hi: np.ndarray
    n_points: int
    frame: str
    time_reference: str
    crs: Any
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)  #: the cloud's (its first chunk's)

    @classmethod
    def of(cls, cloud: PointCloud) -> LasLayout:
        """The layout of one cloud (or chunk)."""
        cols = cloud.columns
        lossless = {n: _lossless(v, *_STANDARD_DIMS[n]) for n, v in cols.items() if n in _STANDARD_DIMS}
        lo, hi = cloud.bounds
        return cls(tuple(cloud.column_names), {n: v.dtype.str for n, v in cols.items()}, lossless,
                   {n: _finite_range(v) for n, v in cols.items()}, np.asarray(lo, np.float64),
                   np.asarray(hi, np.float64), cloud.n_points, cloud.frame.value, cloud.time_reference.value,
                   cloud.crs, dict(cloud.metadata))

    def merged(self, other: LasLayout) -> LasLayout:
        """The layout of this cloud followed by ``other`` (same columns)."""
        if other.names != self.names or other.dtypes != self.dtypes:
            raise ValueError(f"chunks with other columns: {other.names} vs {self.names}")
        if other.n_points == 0:
            return self
        if self.n_points == 0:
            return other
        ranges = {n: (float(np.fmin(lo, other.ranges[n][0])), float(np.fmax(hi, other.ranges[n][1])))
                  for n, (lo, hi) in self.ranges.items()}
        return dataclasses.replace(self, lossless={n: v and other.lossless[n] for n, v in self.lossless.items()},
                                   ranges=ranges, lo=np.minimum(self.lo, other.lo), hi=np.maximum(self.hi, other.hi),
                                   n_points=self.n_points + other.n_points)


def write_las(
    cloud: PointCloud,
    path: str | os.PathLike[str],
    *,
    compress: bool | None = None,
    xyz_scale_m: float = 1e-4,
    provenance: dict[str, Any] | None = None,
    labels_source: dict[str, Any] | None = None,
) -> Path:
    """Write a cloud as LAS 1.4 (format 6, 7 or 8), or LAZ when ``compress``.

    Parameters
    ----------
    cloud
        The cloud to write; every column is kept.
    path
        Output file; written to a temporary name beside it and renamed when complete.
    compress
        LAZ compression; by default from the extension (``.laz``).
    xyz_scale_m
        Coordinate resolution (LAS stores scaled integers); raised by powers of ten
        if the cloud's span does not fit 32 bits at this scale.
    provenance
        A JSON-ready record (parameters, versions, input hashes) stored in a VLR
        (user id ``mtls``, record 2).
    labels_source
        A labels file's record of its source cloud (user id ``mtls``, record 3; :mod:`mtls.io.labels`).

    Returns
    -------
    Path
        The written file.

    Notes
    -----
    LAZ is compressed by lazrs' parallel compressor (laspy's ``LazBackend.LazrsParallel``) on every core:
    it compresses the 50,000-point chunks of one write call side by side, so the records go to it in
    slices of a few chunks per core.
    """
    return write_las_chunks(lambda: iter([cloud]), LasLayout.of(cloud), path, compress=compress,
                            xyz_scale_m=xyz_scale_m, provenance=provenance, labels_source=labels_source)


def write_las_chunks(
    chunks: Callable[[], Iterable[PointCloud]],
    layout: LasLayout,
    path: str | os.PathLike[str],
    *,
    compress: bool | None = None,
    xyz_scale_m: float = 1e-4,
    provenance: dict[str, Any] | None = None,
    labels_source: dict[str, Any] | None = None,
    plan: LasPlan | None = None,
) -> Path:
    """:func:`write_las` for a cloud given as chunks (never whole in memory): the same bytes.

    ``layout`` is the chunks' :class:`LasLayout` merged in order (a first pass), ``chunks`` a
    function returning them again (the second pass). :func:`_plan_las` decides the header and where
    each column goes (or ``plan``, made by :func:`plan_las` from the same layout and options, when the
    caller needs the header first: :func:`mtls.io.las_stream.as_stored`); the records are then written by
    :func:`_write_records_laspy` (LAZ, or a column in a bit field) or by :func:`_write_records_compiled`
    (everything else), the same bytes either way.
    """
    import laspy

    out = Path(path)
    if compress is None:
        compress = out.suffix.lower() == ".laz"
    if plan is None:
        plan = _plan_las(layout, bool(compress), xyz_scale_m, provenance, labels_source)
    with atomic_path(out) as tmp:
        if layout.n_points == 0:  # laspy's empty-file header (bounds 0), as LasData.write gives it
            with tmp.open("wb") as fh:
                laspy.LasData(plan.header).write(fh, do_compress=plan.compress, laz_backend=_laz_backend(plan))
            return out
        with tmp.open("wb") as fh, laspy.LasWriter(fh, plan.header, do_compress=plan.compress, closefd=False,
                                                   laz_backend=_laz_backend(plan)) as writer:
            stats = _RecordStats() if plan.compiled else None
            for chunk in chunks():
                if not chunk.n_points:
                    continue
                if stats is None:
                    _write_records_laspy(writer, plan, chunk)
                else:
                    _write_records_compiled(writer, fh, plan, chunk, stats)
            if stats is not None:
                stats.apply(writer.header)
        _set_extra_bytes_ranges(tmp, {dim: layout.ranges[name] for dim, name in plan.extra.items()})
    return out


def plan_las(layout: LasLayout, path: str | os.PathLike[str], *, compress: bool | None = None,
             xyz_scale_m: float = 1e-4, provenance: dict[str, Any] | None = None,
             labels_source: dict[str, Any] | None = None) -> LasPlan:
    """What :func:`write_las_chunks` of ``layout`` to ``path`` with these options will write (the header and
    where each column goes), decided before any point is written: pass it as ``plan``."""
    if compress is None:
        compress = Path(path).suffix.lower() == ".laz"
    return _plan_las(layout, bool(compress), xyz_scale_m, provenance, labels_source)


@dataclass(frozen=True)
class LasPlan:
    """What a LAS file will hold, decided from the layout before any point is written."""

    header: Any  #: the laspy.LasHeader (point format, scales, offsets, VLRs, extra dimensions)
    compress: bool
    time_ref: TimeReference
    standard: dict[str, str]  #: column -> the dtype of the standard dimension it fills
    extra: dict[str, str]  #: extra dimension -> column
    bit_dims: tuple[str, ...]  #: standard dimensions inside a bit field (only laspy packs those)
    ones: tuple[str, ...]  #: return_number / number_of_returns without a column: written as 1

    @property
    def compiled(self) -> bool:
        """True when the compiled packer writes the records (uncompressed, no bit-field column)."""
        return not self.compress and not self.bit_dims


def _laz_backend(plan: LasPlan) -> Any:
    """lazrs' parallel compressor for LAZ (None for LAS: laspy writes no compressor)."""
    import laspy

    return laspy.LazBackend.LazrsParallel if plan.compress else None


def _laz_slice_points() -> int:
    """Records per write call to the parallel compressor: two LAZ chunks per core, at least :data:`_PACK_POINTS`."""
    return max(_PACK_POINTS, 2 * _LAZ_CHUNK_POINTS * (os.cpu_count() or 1))


def _plan_las(layout: LasLayout, compress: bool, xyz_scale_m: float, provenance: dict[str, Any] | None,
              labels_source: dict[str, Any] | None = None) -> LasPlan:
    """The header and the column mapping of a file of ``layout`` (see the module docstring)."""
    import laspy

    lossless = layout.lossless
    has_rgb = all(c in lossless and lossless[c] for c in ("red", "green", "blue"))
    has_nir = has_rgb and lossless.get("nir", False)
    point_format = 8 if has_nir else 7 if has_rgb else 6
    header = laspy.LasHeader(point_format=point_format, version="1.4")
    header.offsets, header.scales = _choose_scale(layout.lo, layout.hi, xyz_scale_m)
    time_ref = TimeReference.parse(layout.time_reference)

    specs: list[dict[str, Any]] = []
    standard: dict[str, str] = {}  # column -> the dimension's dtype
    extra: dict[str, str] = {}  # extra dimension -> column
    rgb_names = {"red", "green", "blue"} if has_rgb else set()
    if has_nir:
        rgb_names.add("nir")
    for name in layout.names:
        if name == "time":
            continue
        spec = _STANDARD_DIMS.get(name)
        usable = spec is not None and (name not in {"red", "green", "blue", "nir"} or name in rgb_names)
        if usable and lossless[name]:
            standard[name] = spec[0]  # type: ignore[index]
            specs.append({"name": name, "dim": name, "dtype": layout.dtypes[name]})
        else:
            dim = name if len(name) <= 32 and name not in _reserved_dims() else None
            if dim is None:
                dim = f"mtls_{len(extra)}_{name}"[:32]
            extra[dim] = name
            specs.append({"name": name, "dim": dim, "dtype": layout.dtypes[name]})

    if "time" in layout.names:
        specs.append({"name": "time", "dim": "gps_time", "dtype": layout.dtypes["time"]})
        if time_ref == TimeReference.GPS:
            header.global_encoding.gps_time_type = laspy.header.GpsTimeType.STANDARD

    order = {n: i for i, n in enumerate(layout.names)}  # the VLR keeps the cloud's column order
    specs.sort(key=lambda s: order[s["name"]])

    if extra:
        header.add_extra_dims([
            laspy.ExtraBytesParams(name=dim, type=(np.uint8 if np.dtype(layout.dtypes[c]).kind == "b"
                                                   else np.dtype(layout.dtypes[c])))
            for dim, c in extra.items()
        ])
    meta: dict[str, Any] = {"mtls_las_vlr": 1, "frame": layout.frame, "time_reference": time_ref.value,
                            "columns": specs}
    if layout.metadata:
        meta["metadata"] = layout.metadata
    header.vlrs.append(
        laspy.VLR(
            user_id=_MTLS_USER_ID,
            record_id=_MTLS_RECORD_ID,
            description="mtls column map",
            record_data=json.dumps(meta, separators=(",", ":")).encode("utf-8"),
        )
    )
    if provenance is not None:
        blob = json.dumps(provenance, separators=(",", ":"), sort_keys=True).encode("utf-8")
        if len(blob) > 65535:
            raise ValueError(f"provenance record of {len(blob)} bytes exceeds a VLR's 65,535")
        header.vlrs.append(laspy.VLR(user_id=_MTLS_USER_ID, record_id=2, description="mtls provenance",
                                     record_data=blob))
    if labels_source is not None:
        blob = json.dumps(labels_source, separators=(",", ":"), sort_keys=True).encode("utf-8")
        header.vlrs.append(laspy.VLR(user_id=_MTLS_USER_ID, record_id=_LABELS_RECORD_ID,
                                     description="mtls labels source", record_data=blob))
    if layout.crs is not None:
        header.add_crs(layout.crs)
    return LasPlan(header=header, compress=compress, time_ref=time_ref, standard=standard, extra=extra,
                    bit_dims=tuple(n for n in standard if n in _BIT_DIMS),
                    ones=tuple(d for d in ("return_number", "number_of_returns") if d not in standard))


def _write_records_laspy(writer: Any, plan: LasPlan, cloud: PointCloud) -> None:
    """The records of ``cloud`` through laspy's writer (LAZ, or columns in a bit field), packed slice by
    slice into one reused buffer with laspy's own values: ``round((x - offset) / scale)``, the columns
    cast to their dimension's type."""
    import laspy

    fmt = plan.header.point_format
    scales, offsets = np.asarray(plan.header.scales, np.float64), np.asarray(plan.header.offsets, np.float64)
    cols = cloud.columns
    n = cloud.n_points
    step = _laz_slice_points() if plan.compress else _PACK_POINTS
    buf = np.zeros(min(n, step), fmt.dtype())
    for a in range(0, n, step):
        b = min(n, a + step)
        rec = buf[: b - a]
        for k, dim in enumerate(("X", "Y", "Z")):
            rec[dim] = np.round((cloud.xyz[a:b, k] - offsets[k]) / scales[k])
        for name, dt in plan.standard.items():
            if name not in _BIT_DIMS:
                rec[name] = cols[name][a:b].astype(dt)
        for dim, name in plan.extra.items():
            values = cols[name][a:b]
            rec[dim] = values.astype(np.uint8) if values.dtype.kind == "b" else values
        if "time" in cols:
            t = cols["time"][a:b].astype(np.float64)
            rec["gps_time"] = t - GPS_STANDARD_OFFSET_S if plan.time_ref == TimeReference.GPS else t
        points = laspy.PackedPointRecord(rec, fmt)
        for name in plan.bit_dims:
            points[name] = cols[name][a:b].astype(plan.standard[name])
        for dim in plan.ones:  # LAS requires return numbers >= 1
            points[dim] = np.ones(b - a, np.uint8)
        writer.write_points(points)


def _write_records_compiled(writer: Any, fh: Any, plan: LasPlan, cloud: PointCloud, stats: _RecordStats) -> None:
    """The records of ``cloud`` (uncompressed, no bit-field column) packed slice by slice by
    :func:`mtls.io._las_pack.pack_records` (the values of :func:`_write_records_laspy`) and written straight
    to the file; ``stats`` gathers what laspy's writer would for the header, from the packing pass."""
    n = cloud.n_points
    buf = np.zeros(min(n, _PACK_POINTS), plan.header.point_format.dtype())
    packer = record_packer(plan, cloud)
    for a in range(0, n, _PACK_POINTS):
        rec = buf[: min(n, a + _PACK_POINTS) - a]
        lo, hi = packer(rec, a)
        stats.grow(lo, hi, len(rec))
        fh.write(rec.data.cast("B"))
    writer.header.point_count += n  # on the header laspy writes when it closes


def record_packer(plan: LasPlan, cloud: PointCloud) -> Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]:
    """``pack(records, a)``: fill ``records`` (the plan's point format) with the records of rows ``a ..`` of
    ``cloud`` as :func:`write_las_chunks` writes them (a compiled plan: uncompressed, no bit-field column);
    returns the stored X, Y, Z and GPS time extremes."""
    from mtls.io._las_pack import pack_records

    dtype = plan.header.point_format.dtype()
    scales, offsets = np.asarray(plan.header.scales, np.float64), np.asarray(plan.header.offsets, np.float64)
    cols = cloud.columns
    fields: dict[str, np.ndarray] = {}
    for name, dt in plan.standard.items():
        fields[name] = np.ascontiguousarray(cols[name].astype(dt, copy=False))
    for dim, name in plan.extra.items():
        values = cols[name]
        values = values.view(np.uint8) if values.dtype.kind == "b" else values
        fields[dim] = np.ascontiguousarray(values.astype(dtype[dim], copy=False))
    t = np.ascontiguousarray(cols["time"], np.float64) if "time" in cols else None
    shift = GPS_STANDARD_OFFSET_S if plan.time_ref == TimeReference.GPS else 0.0
    xyz = np.ascontiguousarray(cloud.xyz, np.float64)

    def pack(records: np.ndarray, a: int) -> tuple[np.ndarray, np.ndarray]:
        return pack_records(records, xyz, a, scales, offsets, fields, t, shift, 0x11)  # return 1 of 1

    return pack


class _RecordStats:
    """What laspy's ``LasHeader.grow`` gathers over written records (extremes of X, Y, Z and GPS time, points
    per return number: all return 1 here), from the packing pass instead of the interleaved records."""

    def __init__(self) -> None:
        self.lo = np.full(4, np.inf)  #: X, Y, Z (stored integers) and GPS time
        self.hi = np.full(4, -np.inf)
        self.n = 0

    def grow(self, lo: np.ndarray, hi: np.ndarray, n: int) -> None:
        self.lo = np.minimum(self.lo, lo)
        self.hi = np.maximum(self.hi, hi)
        self.n += n

    def apply(self, header: Any) -> None:
        """Set the header's statistics as laspy computes them: ``X.max() * scale + offset``."""
        header.maxs = np.maximum(header.maxs, self.hi[:3] * header.scales + header.offsets)
        header.mins = np.minimum(header.mins, self.lo[:3] * header.scales + header.offsets)
        if np.isfinite(self.hi[3]):
            header.max_gps_time = max(header.max_gps_time, float(self.hi[3]))
            header.min_gps_time = min(header.min_gps_time, float(self.lo[3]))
        by_return = np.zeros(15, np.uint64)
        by_return[0] = self.n
        header.number_of_points_by_return = header.number_of_points_by_return + by_return


def _finite_range(values: np.ndarray) -> tuple[float, float]:
    if values.size and values.dtype.kind == "f":
        lo, hi = values.min(), values.max()  # NaN or an infinity reaches one of them: then filter
        if np.isfinite(lo) and np.isfinite(hi):
            return float(lo), float(hi)
    v = values if values.dtype.kind != "f" else values[np.isfinite(values)]
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.min()), float(v.max())


#: Extra Bytes data types (LAS 1.4 Table 24) -> the type of their min/max fields
_EB_LONG = {1: "<u8", 2: "<i8", 3: "<u8", 4: "<i8", 5: "<u8", 6: "<i8", 7: "<u8", 8: "<i8", 9: "<f8", 10: "<f8"}


def _set_extra_bytes_ranges(path: Path, ranges: dict[str, tuple[float, float]]) -> None:
    """Write each extra dimension's true min and max into the Extra Bytes VLR of a written file.

    laspy 2.5 tracks them from the first point of each write call only (it indexes ``pts[..., i]``
    on a one-dimensional field), so the file would claim a range its points exceed, and one that
    depends on how the points were cut into writes. The VLR lies before the point data, also in LAZ.
    """
    if not ranges:
        return
    with path.open("r+b") as fh:
        head = fh.read(104)
        header_size = int.from_bytes(head[94:96], "little")
        n_vlrs = int.from_bytes(head[100:104], "little")
        pos = header_size
        for _ in range(n_vlrs):
            fh.seek(pos)
            vh = fh.read(54)
            user = vh[2:18].split(b"\0", 1)[0]
            record_id = int.from_bytes(vh[18:20], "little")
            length = int.from_bytes(vh[20:22], "little")
            if user == b"LASF_Spec" and record_id == 4:
                for t in range(length // 192):
                    at = pos + 54 + 192 * t
                    fh.seek(at)
                    rec = fh.read(192)
                    name = rec[4:36].split(b"\0", 1)[0].decode("ascii", "replace")
                    dtype = _EB_LONG.get(rec[2])
                    if name not in ranges or dtype is None or not np.isfinite(ranges[name]).all():
                        continue
                    lo, hi = ranges[name]
                    fh.seek(at + 3)
                    fh.write(bytes([rec[3] | 0b110]))  # options: min and max are relevant
                    fh.seek(at + 64)
                    fh.write(np.array([lo, 0, 0], dtype).tobytes())
                    fh.seek(at + 88)
                    fh.write(np.array([hi, 0, 0], dtype).tobytes())
                return
            pos += 54 + length

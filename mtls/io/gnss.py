"""GNSS tracks: NMEA 0183 logs, CSV with configurable columns, and the GRAP track text.

Every reader returns a :class:`GnssTrack`: GPS time (s since the GPS epoch),
projected coordinates (easting, northing, ellipsoidal height) in a CRS, the fix
quality and, where the log has them, the logging computer's clock, the course over
ground and the position standard deviations.

NMEA 0183 (GGA, RMC, GST, VTG): checksums are verified; a sentence with a bad
checksum or bad fields is counted and skipped, never fatal. A line may carry a
logging-clock prefix before the ``$`` (``1533110593.258 $GPGGA,...`` or
``1533110593.258,$GPGGA,...``: Unix seconds); it becomes ``host_time_s``. GGA gives
no date: it comes from the RMC sentences (or ``date=``), with midnight rollovers.
Heights are ellipsoidal (GGA altitude + geoid separation).

Geographic coordinates go to UTM with pyproj: the zone from the data (WGS 84 /
UTM, EPSG 326zz/327zz) unless a ``crs`` is given (e.g. ``EPSG:25831``).
"""

from __future__ import annotations

import datetime as dt
import io
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mtls.errors import DataFormatError
from mtls.io._files import check_readable, decode_text, report_if_cut
from mtls.io.text import is_number
from mtls.time import unix_from_datetime, utc_to_gps

__all__ = ["nmea_track", "GnssTrack", "NmeaStats", "parse_nmea_sentence", "read_nmea", "read_gnss_csv",
           "read_grap_track", "read_gnss", "project_lonlat", "check_gnss_file", "utm_crs_for",
           "FIX_QUALITY"]

log = logging.getLogger(__name__)

#: GGA fix quality codes
FIX_QUALITY = {0: "invalid", 1: "gps", 2: "dgps", 3: "pps", 4: "rtk_fixed", 5: "rtk_float", 6: "dead_reckoning",
               7: "manual", 8: "simulation"}


@dataclass
class NmeaStats:
    """What a log held: sentences read, by type, and the bad ones."""

    lines: int = 0
    sentences: dict[str, int] = field(default_factory=dict)
    bad_checksum: int = 0
    bad_fields: int = 0
    unsupported: int = 0
    first_bad: list[tuple[int, str]] = field(default_factory=list)  #: (line, reason), up to 20

    def bad(self, line: int, reason: str) -> None:
        if len(self.first_bad) < 20:
            self.first_bad.append((line, reason))


@dataclass
class GnssTrack:
    """A GNSS antenna track, sorted by time."""

    time_s: np.ndarray  #: GPS seconds since the GPS epoch, float64 (M,)
    xyz: np.ndarray  #: easting, northing, ellipsoidal height in ``crs``, float64 (M, 3)
    crs: Any  #: pyproj CRS of ``xyz``
    fix_quality: np.ndarray  #: int8 (M,), FIX_QUALITY codes, -1 unknown
    host_time_s: np.ndarray | None = None  #: logging computer's clock, Unix s (M,), when logged
    course_deg: np.ndarray | None = None  #: course over ground, degrees from north clockwise (M,)
    sigma_m: np.ndarray | None = None  #: position standard deviations (lat, lon, alt) from GST, (M, 3)
    source: str = ""
    stats: NmeaStats | None = None

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    def select(self, mask: np.ndarray) -> GnssTrack:
        """Rows selected by a mask or index."""
        def pick(a):
            return None if a is None else a[mask]

        return GnssTrack(self.time_s[mask], self.xyz[mask], self.crs, self.fix_quality[mask],
                         pick(self.host_time_s), pick(self.course_deg), pick(self.sigma_m), self.source, self.stats)

    def filter_fix(self, allowed: tuple[str, ...] = ("rtk_fixed", "rtk_float")) -> GnssTrack:
        """Keep fixes of the allowed qualities (unknown quality, -1, is kept)."""
        codes = [k for k, v in FIX_QUALITY.items() if v in allowed]
        keep = np.isin(self.fix_quality, codes) | (self.fix_quality < 0)
        dropped = int((~keep).sum())
        if dropped:
            log.info("%s: dropped %d fixes not in %s", self.source, dropped, allowed)
        return self.select(keep)


def _checksum_ok(sentence: str) -> bool | None:
    if "*" not in sentence:
        return None
    body, _, given = sentence[1:].partition("*")
    calc = 0
    for ch in body:
        calc ^= ord(ch)
    try:
        return calc == int(given[:2], 16)
    except ValueError:
        return False


def _latlon(value: str, hemi: str, degrees_digits: int) -> float:
    if not value:
        return float("nan")
    deg = float(value[:degrees_digits])
    minutes = float(value[degrees_digits:])
    out = deg + minutes / 60.0
    return -out if hemi in ("S", "W") else out


def _hms(value: str) -> float:
    return int(value[0:2]) * 3600 + int(value[2:4]) * 60 + float(value[4:])


def parse_nmea_sentence(sentence: str) -> dict[str, Any]:
    """Parse one NMEA sentence (GGA, RMC, GST, VTG); raises ValueError on bad fields.

    Returns a dict with ``type`` and the fields (``sod``: seconds of the UTC day).
    """
    s = sentence.strip()
    if "*" in s:
        s = s[: s.index("*")]
    parts = s.split(",")
    kind = parts[0][3:] if len(parts[0]) >= 6 else ""
    if kind == "GGA":
        if len(parts) < 12:
            raise ValueError("GGA with fewer than 12 fields")
        alt = float(parts[9]) if parts[9] else float("nan")
        sep = float(parts[11]) if parts[11] else 0.0
        quality = int(parts[6] or 0)
        if not 0 <= quality <= 9:
            raise ValueError(f"fix quality {quality} is not a GGA code 0-9")
        return {"type": "GGA", "sod": _hms(parts[1]), "lat": _latlon(parts[2], parts[3], 2),
                "lon": _latlon(parts[4], parts[5], 3), "quality": quality,
                "n_sat": int(parts[7] or 0), "h": alt + sep}
    if kind == "RMC":
        if len(parts) < 10:
            raise ValueError("RMC with fewer than 10 fields")
        date = dt.date(2000 + int(parts[9][4:6]), int(parts[9][2:4]), int(parts[9][0:2])) if parts[9] else None
        return {"type": "RMC", "sod": _hms(parts[1]), "valid": parts[2] == "A",
                "lat": _latlon(parts[3], parts[4], 2), "lon": _latlon(parts[5], parts[6], 3),
                "speed_mps": float(parts[7] or "nan") * 0.514444, "course_deg": float(parts[8] or "nan"), "date": date}
    if kind == "GST":
        if len(parts) < 9:
            raise ValueError("GST with fewer than 9 fields")
        return {"type": "GST", "sod": _hms(parts[1]),
                "sigma": (float(parts[6] or "nan"), float(parts[7] or "nan"), float(parts[8] or "nan"))}
    if kind == "VTG":
        return {"type": "VTG", "course_deg": float(parts[1] or "nan"),
                "speed_mps": float(parts[7] or "nan") / 3.6 if len(parts) > 7 else float("nan")}
    raise KeyError(kind)


def utm_crs_for(lon: float, lat: float):
    """WGS 84 / UTM CRS of the zone holding (lon, lat)."""
    import pyproj

    zone = int(np.floor((lon + 180.0) / 6.0)) % 60 + 1
    return pyproj.CRS.from_epsg((32600 if lat >= 0 else 32700) + zone)


def project_lonlat(lon: np.ndarray, lat: np.ndarray, crs) -> tuple[np.ndarray, np.ndarray, Any]:
    """WGS 84 longitudes and latitudes (degrees) to (easting, northing, CRS) in ``crs`` (None: their UTM zone)."""
    import pyproj

    finite = np.isfinite(lon) & np.isfinite(lat)
    if crs is None:
        if not finite.any():
            raise ValueError("no position to choose a UTM zone from")
        crs = utm_crs_for(float(np.median(lon[finite])), float(np.median(lat[finite])))
    crs = pyproj.CRS.from_user_input(crs)
    tr = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    e, n = tr.transform(lon, lat)
    return np.asarray(e), np.asarray(n), crs


_PREFIX = re.compile(r"^\s*([0-9]+(?:\.[0-9]*)?)[\s,;]*$")


def read_nmea(path: str | os.PathLike[str], *, crs=None, date: dt.date | None = None) -> GnssTrack:
    """Read an NMEA 0183 log into a track (one fix per GGA; RMC where there is no GGA).

    Parameters
    ----------
    path
        Log file; lines of NMEA sentences, optionally with a logging-clock prefix.
    crs
        Target projected CRS; default the UTM zone of the data (WGS 84).
    date
        UTC date of the first fix, when the log has no RMC sentence.

    Raises
    ------
    DataFormatError
        When the file holds no valid fix, or GGA fixes but no date.
    """
    p = check_readable(path)
    text = p.read_bytes().decode("ascii", errors="replace")
    report_if_cut(p, text)
    return nmea_track(text, source=p, crs=crs, date=date)


def nmea_track(text: str, *, source: str | os.PathLike[str], crs=None, date: dt.date | None = None) -> GnssTrack:
    """:func:`read_nmea` of a log's text (``source`` names it in messages): the lines of a file, or the
    sentences of a bag's ``nmea_msgs/Sentence`` messages, each prefixed with its stamp as the logging clock."""
    p = source
    stats = NmeaStats()
    rows: list[dict[str, Any]] = []
    rmc_dates: list[tuple[float, dt.date]] = []
    sigma_by_sod: dict[float, tuple] = {}
    course_by_sod: dict[float, float] = {}
    with io.StringIO(text, newline=None) as fh:
        for line_no, line in enumerate(fh, start=1):
            stats.lines += 1
            if "$" not in line:
                if line.strip():
                    stats.unsupported += 1
                continue
            pre, _, rest = line.partition("$")
            sentence = "$" + rest.strip()
            host = None
            if pre.strip():
                m = _PREFIX.match(pre)
                host = float(m.group(1)) if m else None
            ok = _checksum_ok(sentence)
            if ok is False:
                stats.bad_checksum += 1
                stats.bad(line_no, "bad checksum")
                continue
            try:
                rec = parse_nmea_sentence(sentence)
            except KeyError:
                stats.unsupported += 1
                continue
            except (ValueError, IndexError) as exc:
                stats.bad_fields += 1
                stats.bad(line_no, f"bad fields ({exc})")
                continue
            kind = rec["type"]
            stats.sentences[kind] = stats.sentences.get(kind, 0) + 1
            if kind == "RMC" and rec["date"] is not None:
                rmc_dates.append((rec["sod"], rec["date"]))
                course_by_sod[rec["sod"]] = rec["course_deg"]
                if not rec["valid"]:
                    continue
            if kind == "GST":
                sigma_by_sod[rec["sod"]] = rec["sigma"]
                continue
            if kind == "VTG":  # counted; the course comes from RMC
                continue
            if kind in ("GGA", "RMC"):
                rec["host"] = host
                rec["line"] = line_no
                rows.append(rec)
    have_gga = any(r["type"] == "GGA" for r in rows)
    fixes = [r for r in rows if r["type"] == ("GGA" if have_gga else "RMC")]
    if have_gga:
        fixes = [r for r in fixes if r["quality"] > 0]
    if not fixes:
        raise DataFormatError(f"no valid fix (sentences: {stats.sentences}, bad checksums {stats.bad_checksum}, "
                              f"bad fields {stats.bad_fields})", path=p)
    # dates: from the RMC nearest in the log, rolling over at midnight
    if rmc_dates:
        first_date = rmc_dates[0][1]
        first_sod = rmc_dates[0][0]
    elif date is not None:
        first_date, first_sod = date, fixes[0]["sod"]
    else:
        raise DataFormatError("GGA fixes but no RMC sentence to give the date; pass date=", path=p)
    day0 = unix_from_datetime(dt.datetime(first_date.year, first_date.month, first_date.day))
    sod = np.array([r["sod"] for r in fixes])
    # unwrap midnight: a drop of more than 12 h between consecutive fixes starts a new day
    days = np.concatenate([[0], np.cumsum(np.diff(sod) < -43200)])
    if sod[0] < first_sod - 43200:
        days = days + 1
    unix = day0 + days * 86400.0 + sod
    lat = np.array([r["lat"] for r in fixes])
    lon = np.array([r["lon"] for r in fixes])
    h = np.array([r.get("h", float("nan")) for r in fixes])
    e, n, crs_out = project_lonlat(lon, lat, crs)
    quality = np.array([r.get("quality", -1) for r in fixes], dtype=np.int8)
    host_s = np.array([np.nan if r["host"] is None else r["host"] for r in fixes])
    course = np.array([course_by_sod.get(s, np.nan) for s in sod])
    sigma = np.array([sigma_by_sod.get(s, (np.nan,) * 3) for s in sod]).reshape(-1, 3)
    if stats.bad_checksum or stats.bad_fields:
        log.warning("%s: skipped %d sentence(s) with bad checksums and %d with bad fields (first: %s)",
                    p, stats.bad_checksum, stats.bad_fields, stats.first_bad[:3])
    order = np.argsort(unix, kind="stable")
    track = GnssTrack(utc_to_gps(unix), np.column_stack([e, n, h]), crs_out, quality,
                      host_s if np.isfinite(host_s).any() else None, course, sigma, str(p), stats)
    return track.select(order)


def read_gnss_csv(
    path: str | os.PathLike[str],
    *,
    time_column: str = "time",
    x_column: str = "x",
    y_column: str = "y",
    z_column: str = "z",
    time_format: str = "gps_s",
    crs=None,
    geographic: bool = False,
    quality_column: str | None = None,
    host_time_column: str | None = None,
    delimiter: str = ",",
) -> GnssTrack:
    """Read a track from a CSV with named columns.

    Parameters
    ----------
    time_column, x_column, y_column, z_column
        Column names (header line required). With ``geographic`` x/y are lon/lat degrees.
    time_format
        ``"gps_s"`` (GPS seconds since the GPS epoch), ``"unix_s"`` (UTC Unix seconds) or
        ``"iso"`` (ISO 8601 UTC).
    crs
        CRS of x/y (projected input), or the target CRS (geographic input).
    """
    import csv
    import io

    p = check_readable(path)
    text = decode_text(p.read_bytes(), p)
    report_if_cut(p, text)
    try:
        with io.StringIO(text, newline="") as fh:
            reader = csv.DictReader(fh, delimiter=delimiter)
            cols = reader.fieldnames or []
            for c in (time_column, x_column, y_column, z_column):
                if c not in cols:
                    raise DataFormatError(f"no column {c!r}; the columns are {cols}", path=p, line=1)
            t, x, y, z, q, hst = [], [], [], [], [], []
            for line_no, row in enumerate(reader, start=2):
                try:
                    tv = row[time_column]
                    if time_format == "iso":
                        t.append(unix_from_datetime(dt.datetime.fromisoformat(tv)))
                    else:
                        t.append(float(tv))
                    x.append(float(row[x_column]))
                    y.append(float(row[y_column]))
                    z.append(float(row[z_column]))
                    q.append(int(row[quality_column]) if quality_column else -1)
                    if not -128 <= q[-1] <= 127:
                        raise ValueError(f"fix quality {q[-1]} out of range")
                    hst.append(float(row[host_time_column]) if host_time_column else np.nan)
                except (ValueError, TypeError) as exc:
                    raise DataFormatError(f"bad value ({exc})", path=p, line=line_no) from None
    except csv.Error as exc:
        raise DataFormatError(f"not a CSV track ({exc})", path=p) from None
    tt = np.array(t)
    if time_format in ("unix_s", "iso"):
        tt = utc_to_gps(tt)
    elif time_format != "gps_s":
        raise ValueError(f"time_format must be 'gps_s', 'unix_s' or 'iso'; got {time_format!r}")
    xa, ya = np.array(x), np.array(y)
    if geographic:
        xa, ya, crs = project_lonlat(xa, ya, crs)
    elif crs is None:
        raise ValueError("a projected CSV track needs its crs")
    import pyproj

    order = np.argsort(tt, kind="stable")
    track = GnssTrack(tt, np.column_stack([xa, ya, np.array(z)]), pyproj.CRS.from_user_input(crs),
                      np.array(q, np.int8), np.array(hst) if host_time_column else None, source=str(p))
    return track.select(order)


def read_grap_track(path: str | os.PathLike[str], *, date: dt.date, crs="EPSG:25831",
                    pc_utc_offset_h: float = 2.0) -> GnssTrack:
    """Read the GRAP rig's track text: UTC ``hhmmss.ss``, PC clock ``hhmmss.sss`` (local time), E, N, h, PC clock.

    Parameters
    ----------
    date
        UTC date of the first row (the text holds none; the VLP-16's ``$GPRMC`` gives it).
    crs
        CRS of E, N (ETRS89 / UTM 31N for the GRAP recordings).
    pc_utc_offset_h
        Local-time offset of the PC clock column (UTC+2 in the Lleida summer recording).

    Raises
    ------
    DataFormatError
        Naming the line of a row without 6 numeric fields.
    """
    import pyproj

    p = check_readable(path)
    text = p.read_bytes().decode("ascii", errors="replace")
    report_if_cut(p, text)
    rows = []
    with io.StringIO(text, newline=None) as fh:
        for line_no, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            parts = line.split()
            if len(parts) < 5:
                raise DataFormatError(f"{len(parts)} field(s), expected 6 (UTC, PC clock, E, N, h, PC clock)",
                                      path=p, line=line_no)
            try:
                row = [float(v) for v in parts[:6]]
            except ValueError as exc:
                raise DataFormatError(f"not a number ({exc})", path=p, line=line_no) from None
            if not np.isfinite(row[:5]).all() or not 0 <= row[0] < 240000:
                raise DataFormatError(f"expected finite values and a UTC time hhmmss.ss, got {parts[:5]}", path=p,
                                      line=line_no)
            rows.append(row + ([np.nan] if len(row) < 6 else []))
    if not rows:
        raise DataFormatError("no rows", path=p, line=1)
    a = np.array(rows)

    def sod(v: np.ndarray) -> np.ndarray:
        hh = np.floor(v / 10000.0)
        mm = np.floor((v - hh * 10000.0) / 100.0)
        return hh * 3600.0 + mm * 60.0 + (v - hh * 10000.0 - mm * 100.0)

    utc_sod = sod(a[:, 0])
    days = np.concatenate([[0], np.cumsum(np.diff(utc_sod) < -43200)])
    day0 = unix_from_datetime(dt.datetime(date.year, date.month, date.day))
    unix = day0 + days * 86400.0 + utc_sod
    pc = sod(a[:, 1]) - pc_utc_offset_h * 3600.0
    pc_unix = day0 + days * 86400.0 + pc
    pc_unix = np.where(pc_unix - unix > 43200, pc_unix - 86400, np.where(unix - pc_unix > 43200, pc_unix + 86400,
                                                                         pc_unix))
    return GnssTrack(utc_to_gps(unix), a[:, 2:5].copy(), pyproj.CRS.from_user_input(crs),
                     np.full(len(a), -1, np.int8), pc_unix, source=str(p))


def check_gnss_file(path: str | os.PathLike[str]) -> Path:
    """``path`` as a readable file that is no point cloud or LiDAR recording (``--lidar`` and ``--gnss`` mixed up).

    Raises
    ------
    DataFormatError
        Naming the file, when it looks like a cloud or recording by extension or leading bytes: a VLP-16 pcap
        holds $GPRMC sentences, so read as NMEA it would give a track of NaN.
    """
    from mtls.io.boxes import cloud_kind

    p = check_readable(path)
    kind = cloud_kind(p)
    if kind is not None:
        raise DataFormatError(f"looks like a point cloud or LiDAR recording ({kind}), not a GNSS log: a GNSS log "
                              f"(--gnss) is an NMEA log, a GRAP track text or a CSV of fixes; a recording goes in "
                              f"--lidar", path=p)
    return p


def read_gnss(path: str | os.PathLike[str], *, format: str = "auto", date: dt.date | None = None, crs=None,
              **options) -> GnssTrack:
    """Read a track, choosing the reader by content (``$`` sentences: NMEA; 6 numeric columns: GRAP; else CSV)."""
    p = check_gnss_file(path)
    if format == "auto":
        head = p.read_text(encoding="ascii", errors="replace")[:4096]
        if "$GP" in head or "$GN" in head or "$GL" in head:
            format = "nmea"
        else:
            first = head.splitlines()[0].split() if head.strip() else []
            format = "grap" if len(first) >= 5 and all(is_number(v) for v in first[:5]) else "csv"
    if format == "nmea":
        return read_nmea(p, crs=crs, date=date)
    if format == "grap":
        if date is None:
            raise DataFormatError("the GRAP track holds no date; pass date= (the VLP-16's $GPRMC gives it)", path=p)
        return read_grap_track(p, date=date, crs=crs or "EPSG:25831", **options)
    if format == "csv":
        return read_gnss_csv(p, crs=crs, **options)
    raise ValueError(f"format must be 'auto', 'nmea', 'grap' or 'csv'; got {format!r}")

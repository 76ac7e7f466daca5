"""Time scales: UTC, GPS seconds, leap seconds, and the VLP-16's microseconds past the hour.

mtls keeps absolute time as **GPS seconds since 1980-01-06T00:00:00** (no leap
seconds), the scale of LAS's adjusted standard GPS time. UTC is converted with the
GPS-UTC leap-second table below (18 s since 2017-01-01).

A VLP-16 stamps every packet with the microseconds past the top of the (UTC) hour of
its PPS-disciplined clock; the hour itself comes from the NMEA sentences it receives:
:func:`resolve_hours` picks, for every counter value, the hour start that puts it
nearest to a reference UTC time (a position packet's ``$GPRMC``, an external NMEA
log, or, as a last resort, the capture's host clock), which handles hour rollovers.
"""

from __future__ import annotations

import datetime as dt

import numpy as np
import numpy.typing as npt

__all__ = ["GPS_EPOCH", "GPS_EPOCH_UNIX_S", "LEAP_SECONDS", "leap_seconds", "utc_to_gps", "gps_to_utc", "resolve_hours",
           "unix_from_datetime"]

GPS_EPOCH = dt.datetime(1980, 1, 6, tzinfo=dt.timezone.utc)
GPS_EPOCH_UNIX_S = GPS_EPOCH.timestamp()  #: 315964800.0
_GPS_EPOCH_UNIX = GPS_EPOCH_UNIX_S
#: (UTC date from which it applies, GPS - UTC in seconds)
LEAP_SECONDS: tuple[tuple[dt.date, int], ...] = (
    (dt.date(1981, 7, 1), 1), (dt.date(1982, 7, 1), 2), (dt.date(1983, 7, 1), 3), (dt.date(1985, 7, 1), 4),
    (dt.date(1988, 1, 1), 5), (dt.date(1990, 1, 1), 6), (dt.date(1991, 1, 1), 7), (dt.date(1992, 7, 1), 8),
    (dt.date(1993, 7, 1), 9), (dt.date(1994, 7, 1), 10), (dt.date(1996, 1, 1), 11), (dt.date(1997, 7, 1), 12),
    (dt.date(1999, 1, 1), 13), (dt.date(2006, 1, 1), 14), (dt.date(2009, 1, 1), 15), (dt.date(2012, 7, 1), 16),
    (dt.date(2015, 7, 1), 17), (dt.date(2017, 1, 1), 18),
)
_LEAP_UNIX = np.array([dt.datetime(d.year, d.month, d.day, tzinfo=dt.timezone.utc).timestamp()
                       for d, _ in LEAP_SECONDS])
_LEAP_VALUES = np.array([v for _, v in LEAP_SECONDS], dtype=np.float64)


def unix_from_datetime(value: dt.datetime) -> float:
    """Unix seconds of a datetime (naive datetimes are taken as UTC)."""
    if value.tzinfo is None:
        value = value.replace(tzinfo=dt.timezone.utc)
    return value.timestamp()


def leap_seconds(unix_utc_s: npt.ArrayLike) -> np.ndarray:
    """GPS - UTC (s) in force at each UTC instant (Unix seconds)."""
    t = np.asarray(unix_utc_s, dtype=np.float64)
    one = _one_leap(t)
    if one is not None:
        return np.full(t.shape, one)
    idx = np.searchsorted(_LEAP_UNIX, t, side="right") - 1
    return np.where(idx >= 0, _LEAP_VALUES[np.clip(idx, 0, None)], 0.0)


def _one_leap(t: np.ndarray) -> float | None:
    """The GPS - UTC in force at every instant of ``t`` when one value holds over all of it (a recording,
    nearly always), else None; found from the extremes, without a search per instant."""
    if t.size < 64:
        return None
    lo, hi = t.min(), t.max()
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    i, j = np.searchsorted(_LEAP_UNIX, [lo, hi], side="right") - 1
    if i != j:
        return None
    return float(_LEAP_VALUES[i]) if i >= 0 else 0.0


def utc_to_gps(unix_utc_s: npt.ArrayLike) -> np.ndarray:
    """UTC (Unix seconds) to GPS seconds since the GPS epoch."""
    t = np.asarray(unix_utc_s, dtype=np.float64)
    one = _one_leap(t)
    if one is not None:
        return (t - _GPS_EPOCH_UNIX) + one
    return (t - _GPS_EPOCH_UNIX) + leap_seconds(t)


def gps_to_utc(gps_s: npt.ArrayLike) -> np.ndarray:
    """GPS seconds since the GPS epoch to UTC (Unix seconds)."""
    g = np.asarray(gps_s, dtype=np.float64)
    approx = g + _GPS_EPOCH_UNIX
    return approx - leap_seconds(approx - leap_seconds(approx))


def resolve_hours(counter_us: npt.ArrayLike, reference_unix_s: npt.ArrayLike) -> tuple[np.ndarray, int]:
    """Absolute UTC (Unix s) of microsecond-past-the-hour counters, given a nearby UTC reference for each.

    Parameters
    ----------
    counter_us
        Microseconds past the top of the hour, (N,).
    reference_unix_s
        For each counter, a UTC time (Unix s) known to be within 30 minutes of it, (N,).

    Returns
    -------
    unix_s : numpy.ndarray
        float64 (N,): hour start + counter.
    rollovers : int
        Number of times the resolved hour changes along the sequence.
    """
    c = np.asarray(counter_us, dtype=np.float64) * 1e-6
    ref = np.asarray(reference_unix_s, dtype=np.float64)
    base = np.floor(ref / 3600.0) * 3600.0
    best = base + c
    for k in (-1.0, 1.0):
        cand = base + k * 3600.0 + c
        better = np.abs(cand - ref) < np.abs(best - ref)
        best = np.where(better, cand, best)
    hours = np.floor((best - c) / 3600.0 + 0.5)
    rollovers = int(np.count_nonzero(np.diff(hours))) if hours.size > 1 else 0
    return best, rollovers

import datetime as dt

import numpy as np

from mtls.time import gps_to_utc, leap_seconds, resolve_hours, unix_from_datetime, utc_to_gps


def test_leap_seconds_table():
    assert leap_seconds(unix_from_datetime(dt.datetime(2018, 8, 1)))[()] == 18
    assert leap_seconds(unix_from_datetime(dt.datetime(2016, 12, 31, 23, 59, 59)))[()] == 17
    assert leap_seconds(unix_from_datetime(dt.datetime(1980, 1, 6)))[()] == 0


def test_gps_utc_round_trip_and_epoch():
    assert utc_to_gps(unix_from_datetime(dt.datetime(1980, 1, 6)))[()] == 0.0
    t = unix_from_datetime(dt.datetime(2018, 8, 1, 8, 3, 10, 271170))
    g = utc_to_gps(t)
    assert g == t - 315964800.0 + 18
    assert gps_to_utc(g) == t


def test_resolve_hours_with_rollover():
    hour = unix_from_datetime(dt.datetime(2018, 8, 1, 8))
    # counters just before and after the top of the hour, all referenced to one NMEA time at 08:59:59
    counter = np.array([3_599_000_000, 3_599_900_000, 100_000, 2_000_000])
    ref = np.full(4, hour + 3599.0)
    unix, rollovers = resolve_hours(counter, ref)
    np.testing.assert_allclose(unix - hour, [3599.0, 3599.9, 3600.1, 3602.0])
    assert rollovers == 1


def test_resolve_hours_reference_after_rollover():
    hour = unix_from_datetime(dt.datetime(2018, 8, 1, 9))
    unix, _ = resolve_hours([3_599_500_000], [hour + 0.8])  # NMEA already says 09:00:00.8
    np.testing.assert_allclose(unix - hour, [-0.5])


def test_point_gps_kernel_equals_numpy():
    """The compiled per-point GPS time is utc_to_gps(hour_start[packet] + past_hour) to the bit, and across a
    leap second (2017-01-01) it hands over to NumPy's per-instant table."""
    from mtls.io.clock import gps_of_points

    rng = np.random.default_rng(8)
    for start in (1.7e9, 1483228800.0 - 1800.0):  # a recording in 2023; one that spans the 2017 leap second
        hour_start = start + 3600.0 * np.arange(2)
        packet = np.sort(rng.integers(0, 2, 200_000)).astype(np.int32)
        past = rng.uniform(0, 3600, packet.size)
        want = utc_to_gps(hour_start[packet] + past)
        np.testing.assert_array_equal(gps_of_points(hour_start, packet, past), want)

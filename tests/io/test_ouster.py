"""Ouster pcap + metadata JSON through ouster-sdk: geometry, destaggering, per-point time, reflectivity.

The captures are written by ouster-sdk's own encoder and recorder (``frame_to_packets``, ``pcap.record``,
through :func:`mtls.sim.ouster.write_ouster_pcap`). The points are held against the twin's ray geometry
(:func:`mtls.sim.ouster.beam_rays`, the Ouster manual's range-to-XYZ written out) and ouster-sdk's
``XYZLut`` against the same: two implementations of the manual that must agree.
"""

import json
import logging

import numpy as np
import pytest

import mtls.io as mio
from mtls.errors import DataFormatError, UsageError
from mtls.io.clock import point_times
from mtls.io.velodyne import read_velodyne
from mtls.sim.ouster import OUSTER_MODELS, beam_rays, ouster_metadata, write_ouster_pcap
from mtls.time import gps_to_utc

core = pytest.importorskip("ouster.sdk.core")

W, H, WINDOW = 1024, 64, (288, 735)
MODEL = OUSTER_MODELS["os1-64"]
T0_NS = 1_790_000_000 * 10**9  # 2026-09-22, PTP (TAI) ns
TAI_MINUS_UTC_S = 37.0  # 18 leap seconds (GPS - UTC) + 19 s (TAI - GPS), 2017-2026


def _frames(rng: np.random.Generator, n: int = 3, *, t0_ns: int = T0_NS) -> list[dict]:
    frames = []
    for f in range(n):
        r = np.zeros((H, W), np.uint32)
        r[:, WINDOW[0]:WINDOW[1] + 1] = rng.integers(500, 60_000, (H, WINDOW[1] - WINDOW[0] + 1))
        r[rng.random((H, W)) < 0.2] = 0  # no return
        valid = np.zeros(W, bool)
        valid[WINDOW[0]:WINDOW[1] + 1] = True
        if f == 0:  # the recording starts inside the window
            valid[:400] = False
            r[:, :400] = 0
        ts = np.where(valid, t0_ns + f * 100_000_000 + np.arange(W) * 97_656, 0).astype(np.uint64)
        host = t0_ns - int(TAI_MINUS_UTC_S * 1e9) + f * 100_000_000 + (np.arange(W // 16) + 1) * 1_562_500 + 400_000
        frames.append({"frame_id": f + 10, "range_mm": r, "reflectivity": rng.integers(0, 256, (H, W), np.uint8),
                       "timestamp_ns": ts, "valid": valid, "host_ns": host})
    return frames


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    d = tmp_path_factory.mktemp("ouster")
    meta = ouster_metadata(MODEL, columns=W, fps=10, window=WINDOW, serial="992200000042", init_id=42)
    frames = _frames(np.random.default_rng(3))
    pcap, meta_path = write_ouster_pcap(d / "rec.pcap", meta, frames)
    return pcap, meta_path, frames


def test_ouster_sdk_xyzlut_equals_the_twins_ray_geometry():
    meta = ouster_metadata(MODEL, columns=W, fps=10, window=(0, W - 1), serial="992200000001", init_id=1)
    info = core.SensorInfo(json.dumps(meta))
    rng_mm = np.random.default_rng(0).integers(300, 90_000, (H, W)).astype(np.uint32)
    theirs = core.XYZLut(info)(rng_mm).reshape(-1, 3)
    beam, mid = np.repeat(np.arange(H), W), np.tile(np.arange(W), H)
    o, d = beam_rays(MODEL, W, mid, beam)
    ours = o + d * (rng_mm.ravel() * 1e-3 - MODEL.beam_origin_mm * 1e-3)[:, None]
    assert np.abs(theirs - ours).max() < 1e-9


def test_pcap_reads_destaggered_with_column_times_and_reflectivity(capture):
    pcap, _, frames = capture
    rec = read_velodyne(pcap)  # the metadata found beside it
    c = rec.cloud
    expected = sum(int(((f["range_mm"] > 0) & f["valid"][None, :]).sum()) for f in frames)
    assert rec.model == "OS-1-64" and c.n_points == expected and rec.n_frames == 3
    assert rec.counts["dropped_packets"] == 0 and rec.counts["udp_profile_lidar"] == "RNG19_RFL8_SIG16_NIR16"
    # each point back to its pixel: beam = ring, column from its time (hand-derived: 97,656 ns a column)
    utc = gps_to_utc(point_times(rec)[0])
    k = c["frame"]
    start_utc = np.array([(T0_NS + f * 100_000_000) * 1e-9 - TAI_MINUS_UTC_S for f in range(3)])
    col = np.round((utc - start_utc[k]) / 97_656e-9).astype(int)
    assert np.abs((utc - start_utc[k]) - col * 97_656e-9).max() < 1e-6  # every time is a column's stamp
    ring = c["ring"].astype(int)
    r_mm = np.array([frames[a]["range_mm"][b, m] for a, b, m in zip(k, ring, col)])
    assert np.array_equal(c["range_m"], r_mm * 1e-3)
    assert np.array_equal(c["reflectance"], [frames[a]["reflectivity"][b, m] for a, b, m in zip(k, ring, col)])
    o, d = beam_rays(MODEL, W, col, ring)
    assert np.abs(c.xyz - (o + d * (r_mm * 1e-3 - MODEL.beam_origin_mm * 1e-3)[:, None])).max() < 1e-9
    # destaggered: in a rotation, ring by ring, each ring's points in order of azimuth (the direction of travel
    # of the columns, +measurement id); a staggered layout would interleave the four azimuth offsets
    first = (k == 1) & (ring == 0)
    assert np.all(np.diff(col[first]) > 0) and np.all(np.diff(ring[k == 1]) >= 0)
    az = np.unwrap(np.deg2rad(c["azimuth_deg"][first]))
    assert np.all(np.diff(az) * np.sign(az[-1] - az[0]) > 0)


def test_metadata_given_explicitly_and_errors_named(capture, tmp_path):
    pcap, meta_path, _ = capture
    lone = tmp_path / "lone.pcap"
    lone.write_bytes(pcap.read_bytes())
    with pytest.raises(DataFormatError, match=r"7502, an Ouster's lidar port.*--metadata"):
        read_velodyne(lone)
    rec = read_velodyne(lone, metadata=meta_path)
    assert rec.cloud.n_points == read_velodyne(pcap).cloud.n_points
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"lidar_data_format": {}}))
    with pytest.raises(DataFormatError, match="bad.json.*not valid Ouster metadata"):
        read_velodyne(lone, metadata=bad)
    with pytest.raises(DataFormatError, match="missing.json.*does not exist"):
        read_velodyne(lone, metadata=tmp_path / "missing.json")
    with pytest.raises(UsageError, match="Ouster capture.*sensor"):
        read_velodyne(pcap, sensor="vlp32c")
    other = tmp_path / "vlp.pcap"  # a Velodyne capture with an Ouster's metadata: no packet of its format
    from mtls.sim.packets import write_pcap

    write_pcap(other, [(1.0, 2368, bytes(1206))])
    with pytest.raises(DataFormatError, match="no Ouster lidar packet"):
        read_velodyne(other, metadata=meta_path)


def test_an_unsynchronised_clock_goes_onto_the_host_clock(tmp_path, caplog):
    meta = ouster_metadata(MODEL, columns=W, fps=10, window=WINDOW, serial="992200000042", init_id=42)
    meta["config_params"]["timestamp_mode"] = "TIME_FROM_INTERNAL_OSC"
    frames = _frames(np.random.default_rng(4), 2, t0_ns=5 * 10**9)  # 5 s after power-on
    host0 = 1_790_000_000 * 10**9
    for f in frames:
        f["host_ns"] = f["host_ns"] - f["host_ns"][0] + host0 + (f["frame_id"] - 10) * 100_000_000
    pcap, _ = write_ouster_pcap(tmp_path / "osc.pcap", meta, frames)
    with caplog.at_level(logging.WARNING):
        rec = read_velodyne(pcap)
    assert "not absolute" in caplog.text and rec.counts["time_source"] == "host_time"
    utc = gps_to_utc(point_times(rec)[0])
    assert abs(float(utc.min()) - host0 * 1e-9) < 0.2  # on the host clock, within a rotation


def test_info_and_convert_read_an_ouster_capture(capture, tmp_path, capsys):
    from mtls.cli.main import main

    pcap, meta_path, frames = capture
    assert main(["info", str(pcap), "--json"]) == 0
    (d,) = json.loads(capsys.readouterr().out)
    assert d["reflectance_stated"]["scale"] == "calibrated_reflectivity" and d["reflectance_stated"]["sensor"] == \
        "OS-1-64"
    out = tmp_path / "rec.las"
    assert main(["convert", str(pcap), str(out), "--metadata", str(meta_path), "-q"]) == 0
    cloud = mio.read(out)
    expected = sum(int(((f["range_mm"] > 0) & f["valid"][None, :]).sum()) for f in frames)
    assert cloud.n_points == expected and cloud.time_reference.value == "gps"
    assert set(np.unique(cloud["ring"])) <= set(range(H))

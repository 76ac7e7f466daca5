"""The chunked VLP-16 reader (mtls.io.velodyne_stream): the points and packet fields of the whole decode
(read_velodyne, itself held to VeloView's export in test_velodyne.py), chunk by chunk; None for what it does not
read."""

import dataclasses
import math

import numpy as np
import pytest

from mtls.cloud import PointCloud
from mtls.errors import DataFormatError
from mtls.io.velodyne import read_velodyne
from mtls.io.velodyne_stream import open_vlp16_stream
from tests.io.velodyne_synth import build, write_pcap

HOUR = 1_600_000_000.0 - 1_600_000_000.0 % 3600


def _same_recording(whole, stream, packets):
    parts = list(stream.chunks(packets))
    assert len(parts) == math.ceil(stream.n_packets / packets)
    got = PointCloud.concatenate(parts)
    want = whole.cloud
    assert got.column_names == want.column_names and got.n_points == want.n_points > 0
    assert np.array_equal(got.xyz, want.xyz)
    for name in want.column_names:
        assert got[name].dtype == want[name].dtype and np.array_equal(got[name], want[name]), name
    rec = stream.recording
    for f in ("packet_timestamp_us", "packet_host_time_s", "packet_sequence"):
        a, b = getattr(rec, f), getattr(whole, f)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), f
    for f in ("return_mode", "model_byte", "n_frames", "counts", "gaps", "model", "packet_period_s", "calibration",
              "reflectance_scale"):
        assert getattr(rec, f) == getattr(whole, f), f
    assert list(rec.counts) == list(whole.counts)  # the QC report's key order too
    assert [dataclasses.astuple(p)[:3] for p in rec.positions] == [dataclasses.astuple(p)[:3] for p in whole.positions]


@pytest.mark.parametrize("mode", ["strongest", "last", "dual"])
@pytest.mark.parametrize("packets", [1, 7, 2048])
def test_chunks_are_the_whole_decode(tmp_path, mode, packets):
    payloads, stamps = build("vlp16", 300, mode=mode, seed=3)
    path = tmp_path / "rec.pcap"
    write_pcap(path, payloads, stamps, HOUR)
    whole = read_velodyne(path)
    stream = open_vlp16_stream(path)
    assert stream is not None and stream.n_packets == 300
    _same_recording(whole, stream, packets)
    if mode == "dual":
        assert stream.recording.counts["dual_duplicates_removed"] > 0  # counted over the chunks


@pytest.mark.parametrize("packets", [5, 100])
def test_chunks_of_a_real_capture_are_its_whole_decode(realdata, packets):
    path = realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap"  # position packets between data packets
    stream = open_vlp16_stream(path)
    assert stream is not None
    _same_recording(read_velodyne(path), stream, packets)


def test_what_it_does_not_read_is_left_to_the_whole_reader(tmp_path, realdata):
    payloads, stamps = build("hdl32e", 40, seed=1)
    write_pcap(tmp_path / "hdl.pcap", payloads, stamps, HOUR)
    assert open_vlp16_stream(tmp_path / "hdl.pcap") is None  # another model
    vlp = tmp_path / "vlp.pcap"
    write_pcap(vlp, *build("vlp16", 40, seed=1), HOUR)
    assert open_vlp16_stream(vlp, calibration=tmp_path / "cal.xml") is None  # a laser table of its own
    assert open_vlp16_stream(vlp, sensor="hdl32e") is None
    assert open_vlp16_stream(vlp, lidar_topic="/velodyne_packets") is None
    pcapng = next(realdata.rglob("*.pcapng"), None)
    if pcapng is not None:
        assert open_vlp16_stream(pcapng) is None


def test_a_bad_block_flag_is_the_whole_readers_error(tmp_path):
    payloads, stamps = build("vlp16", 20, seed=2)
    bad = bytearray(payloads[5])
    bad[300:302] = b"\x00\x00"  # block 3's flag
    payloads[5] = bytes(bad)
    path = tmp_path / "bad.pcap"
    write_pcap(path, payloads, stamps, HOUR)
    with pytest.raises(DataFormatError) as whole:
        read_velodyne(path, sensor="vlp16")
    with pytest.raises(DataFormatError) as chunked:
        open_vlp16_stream(path, sensor="vlp16")
    assert str(chunked.value) == str(whole.value)
    assert "data packet 5 block 3" in str(chunked.value)

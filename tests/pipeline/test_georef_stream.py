"""mtls run's georef stage chunk by chunk (mtls.pipeline.georef_stream, issue 28 items 2 and 4): the bytes of
mtls georef, the candidates of the file, the whole-recording route where a feature needs it, and a peak memory
bounded by a chunk, not by the row."""

import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def twin(twin_factory):
    return twin_factory("tiny", 4).out_dir  # read only, shared with test_stream and test_pipeline


@pytest.mark.slow
def test_two_recordings_streamed_are_the_bytes_of_georef_and_the_files_candidates(twin, tmp_path, monkeypatch):
    import mtls.io.velodyne_stream as vs
    from mtls.io.labels import candidate_index
    from mtls.io.las import read_las
    from mtls.pipeline.georef import georeference_inputs
    from mtls.pipeline.georef_stream import stream_recordings

    monkeypatch.setattr(vs, "CHUNK_PACKETS", 333)  # many chunks, one across each recording's end
    lidar, gnss = [twin / "side_1.pcap"] * 2, [twin / "side_1.nmea"] * 2  # two passes: point_source_id 1 and 2
    opts = {"time_offset_s": "auto", "crs": "EPSG:32631"}
    (tmp_path / "s").mkdir()
    streamed = stream_recordings(lidar, gnss, twin / "rig.toml", tmp_path / "s" / "row.las", options=opts,
                                 floor_pct=55.0)
    assert streamed is not None
    row, qc = streamed.written()
    (tmp_path / "w").mkdir()
    georeference_inputs(lidar, gnss, twin / "rig.toml", tmp_path / "w" / "row.las", **opts)
    assert row.read_bytes() == (tmp_path / "w" / "row.las").read_bytes()
    assert qc.read_bytes() == (tmp_path / "w" / "row.qc.json").read_bytes()
    cloud = read_las(row)  # the candidates: what mtls detect keeps of the file read back
    index = candidate_index(cloud["reflectance"], 55.0)
    cand = streamed.candidates
    assert cand.n_points == cloud.n_points and np.array_equal(cand.index, index) and 0 < index.size < cloud.n_points
    assert np.array_equal(cand.cloud.xyz, cloud.xyz[index])
    for name in cloud.column_names:
        assert np.array_equal(cand.cloud[name], cloud[name][index]), name
    assert set(np.unique(cloud["point_source_id"])) == {1, 2}


def test_what_needs_the_whole_recording_is_left_to_the_whole_route(twin, tmp_path, caplog):
    from mtls.pipeline.georef_stream import stream_recordings

    args = ([twin / "side_1.pcap"] * 2, [twin / "side_1.nmea"] * 2, twin / "rig.toml", tmp_path / "row.las")
    with caplog.at_level(logging.INFO, logger="mtls.pipeline.georef_stream"):
        assert stream_recordings(*args, options={"odometry": "icp"}, floor_pct=60.0) is None
        assert stream_recordings(*args, options={"align": True}, floor_pct=60.0) is None
    assert "LiDAR odometry" in caplog.text and "pass alignment" in caplog.text
    assert not list(tmp_path.iterdir())  # nothing written


_MEASURE = r"""
import ctypes, gc, json, sys
from pathlib import Path
import mtls.io.velodyne_stream as vs
from mtls.pipeline.georef import georeference_one, georeference_defaults
from mtls.pipeline.georef_stream import stream_recordings
from mtls.pipeline.stream import stream_row

twin, out = Path(sys.argv[1]), Path(sys.argv[2])
vs.CHUNK_PACKETS = 256
args = ([twin / "side_1.pcap"], [twin / "side_1.nmea"], twin / "rig.toml")

def status(key):
    return next(int(line.split()[1]) * 1024 for line in Path("/proc/self/status").read_text().splitlines()
                if line.startswith(key))

def grown(run):
    gc.collect()
    ctypes.CDLL("libc.so.6").malloc_trim(0)
    before = status("VmRSS")
    Path("/proc/self/clear_refs").write_text("5")  # VmHWM back to VmRSS
    kept = run()
    return status("VmHWM") - before, kept

def streamed(name):
    (out / name).mkdir()
    return stream_recordings(*args, out / name / "row.las", options={"time_offset_s": "auto"}, floor_pct=60.0)

def whole(name):
    (out / name).mkdir()
    cloud, qc, record = georeference_one(args[0][0], args[1][0], args[2],
                                         **georeference_defaults({"time_offset_s": "auto"}))
    return stream_row([cloud], qc, record, out / name / "row.las", floor_pct=60.0)

streamed("warm_s"), whole("warm_w")  # every kernel compiled and loaded: what is measured is the data
# the least of three runs: with the other core busy, the allocator's timing can leave one run's freed chunks
# unreturned for a while (measured once in a loaded suite run: 22.8 MB where idle runs give 7.8 MB)
runs = [(grown(lambda k=k: streamed(f"s{k}")), grown(lambda k=k: whole(f"w{k}"))) for k in range(3)]
g_stream, row = min((s for s, _ in runs), key=lambda r: r[0])
g_whole = min(w[0] for _, w in runs)
n = row.candidates.n_points
print(json.dumps({"stream": g_stream, "whole": g_whole, "n_points": n}))
"""


@pytest.mark.slow
def test_the_streamed_georef_peak_memory_is_a_chunks_not_the_rows(twin, tmp_path):
    """The growth of the peak RSS (VmHWM, reset before each) while the row is georeferenced, written and its
    candidates collected, against the capture's bytes and the row's size in memory (float64 xyz and its columns:
    59 bytes a point here).

    What the chunked route holds at once: while the capture is indexed, its pages (its size, once: the index walks
    every record through a memory map) and ~60 bytes a data packet; then one chunk of 256 data packets (at most
    98,304 returns, ~14,000 here, ~150 bytes each while decoded and georeferenced: ~2 MB), its packed records and
    the candidates (the ~2 % past 60 %). So the bound asserted: the capture's bytes + 0.25x the row (~4 MB; the
    allocator's slack included). The whole-recording route, measured the same way in the same process, holds the
    capture, its decode and the row (>= the capture + 1x the row): the measure sees a row held in memory, and the
    test fails on one.
    """
    if not Path("/proc/self/clear_refs").exists():
        pytest.skip("no /proc/self/clear_refs: the peak RSS cannot be reset")
    r = subprocess.run([sys.executable, "-c", _MEASURE, str(twin), str(tmp_path)], capture_output=True, text=True,
                       cwd=ROOT)
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout.strip().splitlines()[-1])
    cloud_bytes = 59 * m["n_points"]  # xyz 24, time 8, azimuth 8, range 8, reflectance 4, frame 4, 3 x uint8
    capture = (twin / "side_1.pcap").stat().st_size
    assert m["whole"] >= capture + 1.0 * cloud_bytes, m
    assert m["stream"] <= capture + 0.25 * cloud_bytes, m

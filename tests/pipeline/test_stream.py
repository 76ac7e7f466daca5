"""mtls run in one process (issue 28, item 2): the row written in the background while the detector takes its
candidates from the stream; the bytes of mtls georef + mtls detect, the stage cache kept, a writer's failure
failing the run with the file named."""

import json
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_mtls

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def twin(twin_factory):
    return twin_factory("tiny", 4).out_dir  # read only


def _toml(path: Path, twin: Path) -> Path:
    path.write_text(f'out = "out"\n[input]\nlidar = ["{twin}/side_1.pcap"]\ngnss = ["{twin}/side_1.nmea"]\n'
                    f'rig = "{twin}/rig.toml"\n[georef]\ntime_offset_s = "auto"\n'
                    '[detect]\nreflectance_min_pct = 55.0\n')
    return path


OUTPUTS = ("georef/row.las", "georef/row.qc.json", "detect/row.detections.csv", "detect/row.detections.geojson",
           "detect/row.labels.las")


@pytest.mark.slow
def test_mtls_run_streams_and_writes_the_bytes_of_georef_plus_detect(twin, tmp_path):
    p = _toml(tmp_path / "p.toml", twin)
    r = run_mtls("run", p)
    assert r.returncode == 0, r.stderr
    run = json.loads((tmp_path / "out" / "detect" / "row.run.json").read_text())
    assert run["execution"]["streamed"] is True  # the detector took the stream's candidates, not the file
    assert run["counts"]["labelled_points"] == run["execution"]["candidate_points"]
    again = run_mtls("run", p)  # the stage cache: nothing redone
    assert "georef: unchanged, not redone" in again.stderr and "detect: unchanged, not redone" in again.stderr
    # the two-command route into the same paths (the labels and the provenance name them)
    shutil.move(tmp_path / "out", tmp_path / "streamed")
    out = tmp_path / "out"
    assert run_mtls("-q", "georef", "--lidar", twin / "side_1.pcap", "--gnss", twin / "side_1.nmea", "--rig",
                    twin / "rig.toml", "-o", out / "georef" / "row.las", "--time-offset-s", "auto").returncode == 0
    cfg = tmp_path / "d.toml"
    cfg.write_text('[detect]\nreflectance_min_pct = 55.0\njoin = "passes"\n')  # mtls run's default join
    assert run_mtls("-q", "detect", out / "georef" / "row.las", "-o", out / "detect", "--config", cfg).returncode == 0
    for name in OUTPUTS:
        assert (out / name).read_bytes() == (tmp_path / "streamed" / name).read_bytes(), name
    two = json.loads((out / "detect" / "row.run.json").read_text())
    assert "streamed" not in two["execution"]
    for doc in (run, two):  # what differs: the machine's timings and how the run was executed
        del doc["timings_s"], doc["execution"]
    assert run == two


def test_stored_view_is_what_the_reader_reads_back(tmp_path):
    from mtls.cloud import PointCloud
    from mtls.io.las import LasLayout, plan_las, read_las, write_las_chunks
    from mtls.io.las_stream import StoredView

    rng = np.random.default_rng(7)
    n = 5000
    xyz = rng.uniform([500_000.0, 4_600_000.0, 0.0], [500_100.0, 4_600_010.0, 4.0], (n, 3))
    cloud = PointCloud(xyz, {"time": 1.4e9 + rng.uniform(0, 60, n), "reflectance": rng.uniform(0, 100, n)
                             .astype(np.float32), "ring": rng.integers(0, 16, n).astype(np.uint8),
                             "range_m": rng.uniform(0, 5, n).astype(np.float32)},
                       crs="EPSG:32631", frame="utm", time_reference="gps")
    dst = tmp_path / "c.las"
    layout = LasLayout.of(cloud)
    plan = plan_las(layout, dst, provenance={"k": 1})
    write_las_chunks(lambda: iter([cloud]), layout, dst, provenance={"k": 1}, plan=plan)
    back = read_las(dst)
    pick = np.sort(rng.choice(n, 300, replace=False))
    seen = StoredView(plan, dst)(cloud.select(pick))
    assert not np.array_equal(seen.xyz, cloud.xyz[pick])  # 0.1 mm integers: not the points given
    np.testing.assert_array_equal(seen.xyz, back.xyz[pick])  # but the file's, bit for bit
    for name in back.column_names:
        np.testing.assert_array_equal(seen[name], back[name][pick], err_msg=name)
        assert seen[name].dtype == back[name].dtype
    assert seen.crs == back.crs and seen.metadata == back.metadata


def test_georeferencing_in_the_recordings_arrays_gives_the_same_cloud(twin):
    from mtls.georef.georeference import georeference
    from mtls.georef.trajectory import build_trajectory
    from mtls.io.gnss import read_gnss
    from mtls.io.velodyne import read_velodyne
    from mtls.pipeline.rigfiles import load_rig

    track = read_gnss(twin / "side_1.nmea")
    traj = build_trajectory(track)
    rig = load_rig(twin / "rig.toml")
    ref, qc_ref = georeference(read_velodyne(twin / "side_1.pcap"), track, traj, rig, time_offset_s="auto")
    rec = read_velodyne(twin / "side_1.pcap")
    got, qc = georeference(rec, track, traj, rig, time_offset_s="auto", reuse_recording=True)
    assert np.shares_memory(got.xyz, rec.cloud.xyz)  # no second copy
    assert ref.n_points < rec.cloud.n_points  # the crop dropped points: rows moved
    np.testing.assert_array_equal(got.xyz, ref.xyz)
    assert got.column_names == ref.column_names
    for name in ref.column_names:
        np.testing.assert_array_equal(got[name], ref[name], err_msg=name)
    assert qc == qc_ref


def _limited(limit: int):
    def apply():  # a file system that is full past ``limit`` bytes a file: writes fail with EFBIG
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


@pytest.mark.slow
def test_a_failing_background_writer_fails_the_run_naming_the_file_and_leaves_nothing(twin, tmp_path):
    p = _toml(tmp_path / "p.toml", twin)
    r = subprocess.run([sys.executable, "-m", "mtls", "run", p], capture_output=True, text=True,
                       preexec_fn=_limited(2_000_000), cwd=ROOT)
    assert r.returncode == 2, r.stderr
    assert "row.las" in r.stderr and "writing failed" in r.stderr and "File too large" in r.stderr, r.stderr
    out = tmp_path / "out"
    assert not (out / "georef" / "row.las").exists() and not (out / "georef" / "stage.json").exists()
    assert not (out / "detect" / "row.run.json").exists() and not (out / "detect" / "row.labels.las").exists()
    assert [q.name for q in out.rglob(".*")] == []  # no staging folder, no temporary file
    ok = run_mtls("run", p)  # the next run, with room, writes everything
    assert ok.returncode == 0, ok.stderr
    assert (out / "georef" / "row.las").is_file() and (out / "detect" / "row.run.json").is_file()


@pytest.mark.slow
def test_a_full_labels_copy_is_written_from_the_file_not_streamed(twin, tmp_path):
    from mtls.io.las import read_las
    from mtls.pipeline.pipeline import Pipeline

    res = Pipeline(out=tmp_path / "out", lidar=[twin / "side_1.pcap"], gnss=[twin / "side_1.nmea"],
                   rig=twin / "rig.toml", georef={"time_offset_s": "auto"}, detect={"labels": "all"}).run()
    assert res.stages["georef"] == "ran" and res.stages["detect"] == "ran"
    run = json.loads((tmp_path / "out" / "detect" / "row.run.json").read_text())
    assert "streamed" not in run["execution"] and run["labels_form"] == "all"
    row = read_las(tmp_path / "out" / "georef" / "row.las")
    assert read_las(tmp_path / "out" / "detect" / "row.labels.las").n_points == row.n_points  # every point

"""Clear errors for the usual mix-ups: each is exit 2 and one line that names the file and says what to give."""

from __future__ import annotations

import numpy as np
import pytest

import mtls.io as mio
from mtls.cloud import Boxes, PointCloud
from mtls.errors import DataFormatError
from mtls.io.gnss import read_gnss
from tests.conftest import ROOT, run_mtls

RIG = ROOT / "examples" / "rig_grap.toml"
BASE = np.array([336297.0, 4623494.0, 312.0])


def fake_pcap(path):
    """A pcap's global header (little-endian, microseconds) and a payload holding a $GPRMC sentence, as a VLP-16
    position packet does: NMEA-looking text inside a binary file."""
    header = b"\xd4\xc3\xb2\xa1" + (2).to_bytes(2, "little") + (4).to_bytes(2, "little") + bytes(8) \
        + (65535).to_bytes(4, "little") + (1).to_bytes(4, "little")
    sentence = b"$GPRMC,120000,A,4137.0000,N,00052.0000,E,0.0,0.0,010119,,,A*00\r\n"
    path.write_bytes(header + bytes(16) + sentence + bytes(200))
    return path


def blobs_cloud(rng, shift=(0.0, 0.0, 0.0)):
    """Four apple-like blobs (R 70 %, 150 points each) among leaves (R 20 %), UTM metres."""
    centres = BASE + np.array([[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0.3], [1.5, 0, 0]]) + shift
    xyz = [c + rng.normal(scale=0.015, size=(150, 3)) for c in centres]
    leaves = BASE + shift + rng.uniform(-0.5, 2.0, (600, 3))
    refl = np.r_[np.full(600, 70.0), rng.uniform(5, 30, 600)].astype(np.float32)
    return PointCloud(np.vstack([*xyz, leaves]), {"reflectance": refl}, crs="EPSG:25831", frame="utm"), centres


def boxes_at(centres, half=0.05):
    return Boxes(np.arange(1, len(centres) + 1), centres - half, centres + half)


def test_a_pcap_given_as_a_gnss_log_names_the_file_and_says_where_it_goes(tmp_path):
    rec = fake_pcap(tmp_path / "side_1.pcap")
    with pytest.raises(DataFormatError) as err:
        read_gnss(rec)
    text = str(err.value)
    assert text.startswith(f"{rec}: looks like a point cloud or LiDAR recording (PCAP), not a GNSS log")
    assert "a recording goes in --lidar" in text
    assert "non-finite" not in text
    nmea_named = fake_pcap(tmp_path / "track.nmea")  # the content tells, whatever the extension
    with pytest.raises(DataFormatError, match=r"LiDAR recording \(pcap\), not a GNSS log"):
        read_gnss(nmea_named)


def test_georef_with_the_pcap_as_gnss_is_exit_2_naming_it_before_reading_the_recordings(tmp_path):
    rec = fake_pcap(tmp_path / "side_1.pcap")  # not a readable recording: its error would come first if it were read
    r = run_mtls("georef", "--lidar", rec, "--gnss", rec, "--rig", RIG, "-o", tmp_path / "row.las")
    assert r.returncode == 2, r.stderr
    assert f"mtls: error: {rec}: looks like a point cloud or LiDAR recording (PCAP), not a GNSS log" in r.stderr
    assert "non-finite" not in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "row.las").exists()


@pytest.fixture()
def las_and_labels(tmp_path):
    rng = np.random.default_rng(0)
    cloud, _ = blobs_cloud(rng)
    mio.write(cloud, tmp_path / "row.las")
    ids = np.r_[np.repeat(np.arange(1, 5), 150), np.full(600, -1)].astype(np.int32)
    mio.write(cloud.with_columns(detection_id=ids), tmp_path / "row.labels.las")
    return tmp_path / "row.las", tmp_path / "row.labels.las"


@pytest.mark.parametrize("command", ["evaluate", "steps", "sweep", "train"])
def test_a_las_given_as_truth_is_named_as_a_point_cloud(las_and_labels, tmp_path, command):
    cloud, labels = las_and_labels
    args = {
        "evaluate": ["evaluate", labels, "--truth", cloud],
        "steps": ["steps", cloud, "--truth", cloud],
        "sweep": ["sweep", cloud, "--truth", cloud, "-o", tmp_path / "sweep", "--workers", "1"],
        "train": ["train", cloud, cloud, "--truth", cloud, cloud, "-o", tmp_path / "model.skops"],
    }[command]
    r = run_mtls(*args)
    assert r.returncode == 2, r.stderr
    assert f"{cloud}: looks like a point cloud (LAS), not ground truth" in r.stderr
    assert "internal error" not in r.stderr and "Traceback" not in r.stderr


def test_mixed_up_counts_of_recordings_and_logs_say_the_counts_without_a_raw_dict(tmp_path):
    recs = [fake_pcap(tmp_path / f"side_{k}.pcap") for k in (1, 2)]
    logs = [tmp_path / f"side_{k}.nmea" for k in (1, 2, 3)]
    for p in logs:
        p.write_text("$GPGGA\n")
    r = run_mtls("georef", "--lidar", *recs, "--gnss", *logs, "--rig", RIG, "-o", tmp_path / "row.las")
    assert r.returncode == 2
    assert "mtls: error: 2 recording(s) but 3 GNSS log(s): give one per recording or one for all" in r.stderr
    assert "{" not in r.stderr and "[" not in r.stderr
    toml = tmp_path / "pipe.toml"
    toml.write_text(f'out = "out"\n[input]\nlidar = ["side_1.pcap", "side_2.pcap"]\n'
                    f'gnss = ["side_1.nmea", "side_2.nmea", "side_3.nmea"]\nrig = "{RIG}"\n')
    r = run_mtls("run", toml)
    assert r.returncode == 2
    assert "2 lidar recording(s) and 3 gnss log(s): give one log per recording, or one for all" in r.stderr
    assert "{" not in r.stderr


def test_a_missing_input_leaves_no_failed_log(tmp_path):
    missing = tmp_path / "nowhere.las"
    r = run_mtls("detect", missing, "-o", tmp_path / "out")
    assert r.returncode == 2
    assert f"mtls: error: {missing}: no such file or folder" in r.stderr and "traceback" not in r.stderr.lower()
    assert not (tmp_path / "out" / "failed").exists()


def test_training_boxes_outside_their_cloud_name_the_cloud_and_the_frames():
    from mtls.calibrate.learn import train

    rng = np.random.default_rng(1)
    (c1, k1), (c2, k2) = blobs_cloud(rng), blobs_cloud(rng)
    local = boxes_at(k2 - BASE)  # the second cloud's boxes in a local frame: 4.6 Mm away from its UTM points
    with pytest.raises(DataFormatError) as err:
        train([c1, c2], [boxes_at(k1), local], names=["tree_a", "tree_b"])
    text = str(err.value)
    assert text.startswith("tree_b: none of its 600 candidate point(s) (reflectance >= 35 %)")  # the blobs' points
    assert "of its 4 truth box(es)" in text and "outside the cloud's" in text
    assert "give the boxes in the cloud's frame and CRS" in text


def test_training_clusters_that_meet_no_box_say_what_was_found():
    from mtls.calibrate.learn import train

    rng = np.random.default_rng(2)
    (c1, k1), (c2, k2) = blobs_cloud(rng), blobs_cloud(rng)
    # boxes 1 cm across: a few blob points lie in each (candidates in a box), never the 10 a cluster needs to hit it
    with pytest.raises(DataFormatError) as err:
        train([c1, c2], [boxes_at(k1, 0.005), boxes_at(k2, 0.005)], point_threshold_grid=(0.4,), eps_grid=(0.03,),
              min_points_grid=(10,), sor_alpha_grid=(3.0,))
    text = str(err.value)
    assert text.startswith("no cluster of the training data holds fruit (cloud 1: ")
    assert "4 box(es)" in text and "cluster(s)" in text and "candidate point(s) in a box" in text
    assert "fewer than 10 points in a box" in text

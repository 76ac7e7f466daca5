"""Issue 15, item 6: multi-view counting (epipolar segments, Hungarian, tracks, triangulation, the time offset).

Known answers first (rays through one point, skew lines, a point on a segment and beyond its ends, a
parabola's vertex), then the twin: the tiny row with a 640 x 480 camera, noise-free GNSS (so that the poses
are the renderer's) and a camera clock 0.11 s late, georeferenced, detected, and counted with
``mtls count-views --time-offset estimate``.
"""

import dataclasses
import json

import numpy as np
import pytest

from mtls.errors import DataFormatError
from mtls.pipeline.count_views import merge_across, read_image_boxes_csv
from mtls.rotation import rotation_rpy
from mtls.sizing.camera import Intrinsics, Pose
from mtls.sizing.multiview import epipolar_cost, triangulate
from mtls.sizing.offset import estimate_time_offset
from tests.conftest import run_mtls


def cli(*args):
    return run_mtls(*args)


def test_triangulate_known_answers():
    p = np.array([1.0, 2.0, 3.0])
    origins = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0], [2.0, 2, 0]])
    d = p - origins
    assert triangulate(origins, d / np.linalg.norm(d, axis=1, keepdims=True)) == pytest.approx(p, abs=1e-12)
    # two skew lines: x-axis at z = 0 and y-direction at (0, 0, 1): closest points (0,0,0), (0,0,1)
    got = triangulate([[5.0, 0, 0], [0.0, -3, 1]], [[1.0, 0, 0], [0.0, 1, 0]])
    assert got == pytest.approx([0.0, 0.0, 0.5], abs=1e-12)
    assert np.isnan(triangulate([[0.0, 0, 0], [0.0, 1, 0]], [[1.0, 0, 0], [1.0, 0, 0]])).all()  # parallel


def test_epipolar_segment_cost():
    """Camera a at the origin looking along +z, camera b 0.3 m to its right (x): a ray of a through the
    principal point, clipped at 2 and 4 m, lands in b on the row v = cy from u = cx - f·0.3/2 to cx - f·0.3/4."""
    intr = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
    a = Pose(np.zeros(3), np.eye(3))
    b = Pose(np.array([0.3, 0.0, 0.0]), np.eye(3))
    ends = (320 - 500 * 0.3 / 2, 320 - 500 * 0.3 / 4)  # 245, 282.5
    uv_b = np.array([[260.0, 240.0], [260.0, 247.0], [240.0, 240.0], [290.0, 243.0]])
    c = epipolar_cost([[320.0, 240.0]], a, uv_b, b, intr, 2.0, 4.0)[:, 0]
    assert c[0] == pytest.approx(0.0, abs=1e-9)
    assert c[1] == pytest.approx(7.0, abs=1e-9)  # the perpendicular distance
    assert np.isinf(c[2]) and np.isinf(c[3])  # beyond the near end (u < 245) and the far end (u > 282.5)
    assert ends[0] < 260 < ends[1]
    # per-detection clips: 2.9 to 3.1 m leaves only u in [271.6, 268.3]'s neighbourhood
    c2 = epipolar_cost([[320.0, 240.0]], a, [[260.0, 240.0], [270.0, 240.0]], b, intr, [2.9], [3.1])[:, 0]
    assert np.isinf(c2[0]) and c2[1] == pytest.approx(0.0, abs=1e-9)
    # a rotated camera b (yaw 90°) sees the ray behind it: no segment
    back = Pose(np.array([0.3, 0.0, 0.0]), rotation_rpy(0.0, np.pi, 0.0))
    assert np.isinf(epipolar_cost([[320.0, 240.0]], a, uv_b, back, intr, 2.0, 4.0)).all()


def test_time_offset_search_finds_a_vertex_off_the_grid():
    off, grid, errs = estimate_time_offset(lambda t: 3.0 + (t - 0.1234) ** 2, step_s=0.01)
    assert off == pytest.approx(0.1234, abs=2e-4) and grid[0] == pytest.approx(-0.3) and errs.size == grid.size


def test_merge_across_sequences():
    xyz = np.array([[0.0, 0, 0], [0.03, 0, 0], [0.05, 0, 0], [1.0, 0, 0], [1.02, 0, 0]])
    seq = np.array([0, 1, 1, 0, 0])
    g = merge_across(xyz, seq, 0.06)
    assert g[0] == g[1] and g[2] != g[0]  # the closest of side 1 joins; a group holds one track per side
    assert g[3] != g[4]  # the same side never merges


def test_boxes_csv(tmp_path):
    p = tmp_path / "boxes.csv"
    p.write_text("frame,x_min,y_min,x_max,y_max\n0,10,20,30,60\n1,0,0,4,4\n1,5,5,9,7\n")
    d = read_image_boxes_csv(p, 2, 0, [10.0, 12.5])
    assert d[0].uv.tolist() == [[20.0, 40.0]] and d[0].area_px.tolist() == [800.0]
    assert len(d[1].uv) == 2 and d[1].time_s == 12.5
    p.write_text("frame,x_min,y_min,x_max,y_max\n0,10,20,30,60\n5,0,0,4,4\n")
    with pytest.raises(DataFormatError, match="line 3"):
        read_image_boxes_csv(p, 2, 0, [10.0, 12.5])


@pytest.fixture(scope="module")
def counted(tmp_path_factory):
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, enabled=True, width_px=640, height_px=480,
                                                              fx_px=500.0, fy_px=500.0, frame_rate_hz=2.0,
                                                              time_offset_s=0.11),
                              gnss=dataclasses.replace(cfg.gnss, sigma_h_m=0.0, sigma_v_m=0.0))
    d = tmp_path_factory.mktemp("views")
    res = simulate(cfg, 4, d)
    georeference_twin(d)
    assert cli("-q", "detect", d / "georef_side_1.las", "-o", d / "det").returncode == 0
    from tests.sizing.conftest import write_trunks

    write_trunks(d)
    r = cli("count-views", "--frames", d / "camera_1", "--gnss", d / "side_1.nmea", "--detections", d / "det",
            "--time-offset", "estimate", "--trees", d / "trunks.csv", "-o", d / "tracks.csv")
    assert r.returncode == 0, r.stderr
    return d, res, r.stdout


def test_the_camera_clock_offset_is_recovered(counted):
    """The twin stamps its frames 0.11 s late; minimising the mean distance from the detections to the
    projected LiDAR fruit over offsets finds it to within 5 ms (the issue's target)."""
    d, _, out = counted
    rec = json.loads((d / "tracks.json").read_text())
    s = rec["summary"]
    assert s["time_offset_source"] == "estimate"
    assert s["time_offset_s"] == pytest.approx(0.11, abs=0.005)
    curve = s["time_offset_curve"]
    assert curve["error"] == "lidar" and curve["at_estimate_px"] < curve["at_zero_px"]
    assert "time offset 0.1" in out
    # provenance: the masks' files hashed together, as the frames' count
    n_frames = len(list((d / "camera_1").glob("frame_*.npz")))
    assert rec["masks"]["masks_1"]["files"] == n_frames and len(rec["masks"]["masks_1"]["sha256"]) == 64
    assert rec["inputs"]["camera_1"]["sha256"] and rec["software"]["pycocotools"] != "not installed"


def test_tracks_count_the_apples_the_camera_sees(counted):
    """Each track follows one apple (the twin's labels), and the tracks count the apples seen in two or more
    frames within 15 %; every track is triangulated near its apple's true centre."""
    from scipy.spatial import cKDTree

    d, res, _ = counted
    tr = np.genfromtxt(d / "tracks.csv", delimiter=",", names=True)
    truth = np.genfromtxt(d / "truth_apples.csv", delimiter=",", names=True)
    centres = np.column_stack([truth["x_m"], truth["y_m"], truth["z_m"]])
    seen = {}
    for f in sorted((d / "camera_1").glob("frame_*.npz")):
        m = np.load(f)["modal"]
        ids, n = np.unique(m[m >= 0], return_counts=True)
        for i in ids[n >= 40]:
            seen[int(i)] = seen.get(int(i), 0) + 1
    multi = sum(1 for v in seen.values() if v >= 2)
    assert tr.size > 5 and abs(tr.size - multi) <= 0.15 * multi
    xyz = np.column_stack([tr["x_m"], tr["y_m"], tr["z_m"]])
    ok = np.isfinite(xyz).all(axis=1)
    dist, _ = cKDTree(centres).query(xyz[ok])
    assert np.median(dist) < 0.03
    trees = np.genfromtxt(d / "tracks.tree_counts.csv", delimiter=",", names=True)
    assert trees["fused"].sum() >= trees["lidar"].sum()


def test_boxes_track_as_the_masks_do(counted, tmp_path):
    """Boxes instead of masks (each visible mask's bounding box, as a detector gives them): about as many
    tracks as from the masks' centroids (within 20 %)."""
    d, _, _ = counted
    lines = ["frame,x_min,y_min,x_max,y_max"]
    for k, f in enumerate(sorted((d / "camera_1").glob("frame_*.npz"))):
        m = np.load(f)["modal"]
        for i in np.unique(m[m >= 0]):
            rr, cc = np.nonzero(m == i)
            if rr.size >= 40:
                lines.append(f"{k},{cc.min()},{rr.min()},{cc.max() + 1},{rr.max() + 1}")
    (tmp_path / "boxes.csv").write_text("\n".join(lines) + "\n")
    r = cli("count-views", "--frames", d / "camera_1", "--gnss", d / "side_1.nmea", "--boxes", tmp_path / "boxes.csv",
            "--detections", d / "det", "--time-offset", "0.11", "-o", tmp_path / "tracks.csv")
    assert r.returncode == 0, r.stderr
    n_boxes = np.genfromtxt(tmp_path / "tracks.csv", delimiter=",", names=True).size
    n_masks = np.genfromtxt(d / "tracks.csv", delimiter=",", names=True).size
    assert abs(n_boxes - n_masks) <= 0.2 * n_masks


def test_count_views_bad_inputs(counted, tmp_path):
    d, _, _ = counted
    bad = tmp_path / "camera.toml"
    bad.write_text("[intrinsics]\nfx = 500.0\n")
    r = cli("count-views", "--frames", d / "camera_1", "--gnss", d / "side_1.nmea", "--camera", bad,
            "-o", tmp_path / "t.csv")
    assert r.returncode == 2 and "camera.toml" in r.stderr and "needs" in r.stderr
    notimes = tmp_path / "c2.toml"
    notimes.write_text((d / "camera_1" / "camera.toml").read_text().split("[frames]")[0])
    r = cli("count-views", "--frames", d / "camera_1", "--gnss", d / "side_1.nmea", "--camera", notimes,
            "-o", tmp_path / "t.csv")
    assert r.returncode == 2 and "no frame times" in r.stderr and "c2.toml" in r.stderr


@pytest.fixture(scope="module")
def paper_counts(camera_twin):
    d = camera_twin
    r = cli("count-views", "--frames", d / "camera_1", d / "camera_2", "--gnss", d / "side_1.nmea",
            d / "side_2.nmea", "--detections", d / "detm", "--trees", d / "trunks.csv", "--cloud", d / "merged.las",
            "--time-offset", "estimate", "-o", d / "tracks.csv")
    assert r.returncode == 0, r.stderr
    return d, json.loads((d / "tracks.json").read_text())["summary"]


def test_per_tree_counts_on_the_paper_twin(paper_counts):
    """Item 7: per-tree counts of the LiDAR (both sides merged, S+M2+FPr), the camera multi-view tracks and the
    two fused, against the twin's true apples per tree (zero-intercept slope, as the mango seed reports); the
    trees' canopy boundaries from the cloud and the known trunks, the camera tracks' trees through the tree
    masks projected into their frames. Measured (seed 2, the offset estimated): LiDAR 170/141/126 (slope
    1.01: its misses and its split apples cancel), camera 295/212/237 (1.72: occlusion breaks tracks, and
    both sides see nearly every apple, triangulated too loosely, 5 cm median, to merge), fused 177/126/143
    (1.03; the issue's target 1.00 ± 0.05). R² is low for all three: the three trees hold 149, 145 and 139
    apples, too alike for a line to explain."""
    from mtls.orchard.tally import count_regression

    d, s = paper_counts
    truth = np.genfromtxt(d / "truth_apples.csv", delimiter=",", names=True)
    true = np.bincount(truth["tree"].astype(int), minlength=3)
    per = s["per_tree"]
    slopes = {k: count_regression(true, np.array(per[k]))[0] for k in ("lidar", "camera", "fused")}
    assert slopes["fused"] == pytest.approx(1.0, abs=0.05), slopes
    assert slopes["camera"] > 1.2  # each side's tracks alone count many apples twice
    assert s["lidar_fruit_merged"] > 20  # the camera joins the LiDAR's split apples
    trees = np.genfromtxt(d / "tracks.tree_counts.csv", delimiter=",", names=True)
    assert trees["fused"].tolist() == per["fused"] and trees.size == 3
    assert s["trees_by"] == "tree masks in the images"


def test_time_offset_on_the_paper_twin_with_rtk_noise(paper_counts):
    """Item 7's offset on the paper twin: 0.11 s simulated, 0.14 s estimated (measured 0.1439 s). The estimate
    compares each detection with the LiDAR fruit, which the scanner saw about 2.4 s before or after the camera
    did (the camera sits 0.3 m ahead of it, at 0.125 m/s); over 2.4 s the RTK error (σ 14 mm, 30 s correlated)
    drifts about 5 mm, which is 40 ms of travel: the offset is observable to a few tens of milliseconds here,
    to 1 ms with noise-free GNSS (the tiny twin above). It still beats no estimate: the mean association error
    is lower at the estimate than at 0."""
    _, s = paper_counts
    assert s["time_offset_s"] == pytest.approx(0.11, abs=0.05)
    c = s["time_offset_curve"]
    assert c["at_estimate_px"] < c["at_zero_px"]


def test_counts_in_the_report(paper_counts, tmp_path):
    """The report's section: the offset and its error curve, and the per-tree table as tracks.tree_counts.csv
    has it."""
    import shutil

    d, s = paper_counts
    for name in ("tracks.csv", "tracks.json", "tracks.tree_counts.csv"):
        shutil.copy(d / name, tmp_path / name)
    r = cli("-q", "report", tmp_path, "-o", tmp_path / "report.html", "--markdown", tmp_path / "report.md")
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "report.md").read_text()
    assert "## Counts across camera views" in md and f"fused {s['fused']}" in md
    rows = [line for line in md.split("| tree | LiDAR | camera | fused |", 1)[1].splitlines() if line.startswith("| ")]
    assert [int(r.split("|")[4]) for r in rows[:3]] == s["per_tree"]["fused"]
    assert "Mean association error against the time offset" in (tmp_path / "report.html").read_text()

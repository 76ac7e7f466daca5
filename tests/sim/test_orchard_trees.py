"""Trees found in the cloud (mtls.orchard.trees.find_trees) against the twin's known trunks and apples.

The truth is the twin's own geometry: each trunk at local (x_tree, 0) mapped to UTM by twin.json, and
each apple's tree in truth_apples.csv. A detection's true tree is that of the nearest true apple.

The share of fruit given to the right tree is bounded by the twin itself: its canopies (0.7 m
radius at the base, trunks 1.1 m apart) overlap, and 10 of the 412 apples of the default twin hang
nearer the neighbouring trunk than their own (97.6 % for a perfect cut between trunks). The issue's
98 % is therefore out of reach of any cut along the row on this twin; the tests ask 95 %.
"""

import dataclasses
import json

import numpy as np
import pytest

import mtls.io as mio
from mtls.cluster.detect import detect
from mtls.errors import InputError
from mtls.orchard.trees import find_trees
from tests.conftest import run_mtls


def truth_trunks(twin):
    meta = json.loads((twin / "twin.json").read_text())
    rot = np.array(meta["local_to_utm"]["rotation"])
    trans = np.array(meta["local_to_utm"]["translation"])
    return np.array([rot @ [x, 0.0, 0.0] + trans for x in meta["tree_x_local_m"]])[:, :2]


def check_row(twin, clouds, *, tol_m=0.10, share=0.95):
    truth_xy = truth_trunks(twin)
    apples = np.genfromtxt(twin / "truth_apples.csv", delimiter=",", names=True)
    apple_xyz = np.column_stack([apples["x_m"], apples["y_m"], apples["z_m"]])
    found = []
    for cloud in clouds:
        rows = find_trees(cloud.xyz)
        d = np.linalg.norm(rows.trunk_xy[:, None] - truth_xy[None], axis=2)
        assert rows.n_trees == len(truth_xy), (rows.n_trees, len(truth_xy))
        match = d.argmin(axis=1)
        assert sorted(match.tolist()) == list(range(len(truth_xy)))  # one found trunk per true trunk
        assert d.min(axis=1).max() <= tol_m, d.min(axis=1)
        det = detect(cloud).detections
        mine = match[rows.tree_of(det.centroid)]  # found tree -> the true tree of its trunk
        near = np.linalg.norm(det.centroid[:, None] - apple_xyz[None], axis=2)
        real = near.min(axis=1) <= 0.06  # detections of a true apple (not false positives)
        true_tree = apples["tree"][near.argmin(axis=1)].astype(int)
        ok = (rows.tree_of(det.centroid) >= 0) & (mine == true_tree)
        assert ok[real].mean() >= share, (ok[real].mean(), real.sum())
        found.append(rows.trunk_xy)
    return found


def test_default_twin_trees_on_each_side_and_both(paper_twin):
    twin = paper_twin(1)
    s1, s2 = mio.read(twin / "georef_side_1.las"), mio.read(twin / "georef_side_2.las")
    a, b, both = check_row(twin, [s1, s2, mio.PointCloud.concatenate([s1, s2])])
    assert np.linalg.norm(a - b, axis=1).max() <= 0.10  # both sides of the row agree on the trees


def test_dense_orchard_trees(paper_twin):
    twin = paper_twin(2, "dense")
    check_row(twin, [mio.read(twin / "georef_side_1.las")])


@pytest.mark.slow
def test_a_30_tree_row(tmp_path):
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, n_trees=30, tree_spacing_m=1.0,
                                                             apples_per_tree=20))
    simulate(cfg, 5, tmp_path)
    georeference_twin(tmp_path)
    check_row(tmp_path, [mio.read(tmp_path / "georef_side_1.las")])


def test_no_ground_and_no_trunks_are_clear_errors(paper_twin):
    cloud = mio.read(paper_twin(1) / "georef_side_1.las")
    rows = find_trees(cloud.xyz)
    above = cloud.xyz[rows.height_above_ground(cloud.xyz) > 0.7]  # cropped above the trunks and the ground
    with pytest.raises(InputError, match="no trunk found|no ground found"):
        find_trees(above)
    with pytest.raises(InputError, match="too few"):
        find_trees(cloud.xyz[:10])


def cli(*args):
    return run_mtls(*args)


def test_mtls_orchard_tables_on_the_default_twin(paper_twin, tmp_path):
    import csv

    from mtls.sim.config import preset

    twin = paper_twin(1)
    cloud = twin / "georef_side_1.las"
    assert cli("-q", "detect", cloud, "-o", tmp_path / "det", "--sphere-fit").returncode == 0
    r = cli("orchard", cloud, "--detections", tmp_path / "det", "-o", tmp_path / "orch")
    assert r.returncode == 0, r.stderr
    trees = list(csv.DictReader((tmp_path / "orch" / "georef_side_1.trees.csv").open()))
    fruit = list(csv.DictReader((tmp_path / "orch" / "georef_side_1.fruit.csv").open()))
    dets = list(csv.DictReader((tmp_path / "det" / "georef_side_1.detections.csv").open()))
    assert len(trees) == 3 and [f["id"] for f in fruit] == [d["id"] for d in dets]  # one row per detection
    # counts per tree are the fruit table's tree ids, and every fruit inside a tree is counted once
    ids = [int(f["tree_id"]) for f in fruit]
    assert [int(t["fruit"]) for t in trees] == [ids.count(k) for k in range(3)]
    assert sum(int(t["fruit"]) for t in trees) >= 0.97 * len(fruit)
    # trunks as found by find_trees; canopy against the twin's geometry (tall spindle, 3.75 m; the
    # scanner, 2.4 m away at 1.8 m, sees the top of the canopy only partly)
    truth = truth_trunks(twin)
    xy = np.array([[float(t["x_m"]), float(t["y_m"])] for t in trees])
    assert np.linalg.norm(xy[:, None] - truth[None], axis=2).min(axis=1).max() <= 0.10
    cfg = preset("paper").scene
    for t in trees:
        assert 0.7 * cfg.tree_height_m <= float(t["canopy_height_m"]) <= cfg.tree_height_m + 0.2
        assert 0.5 <= float(t["canopy_length_m"]) <= cfg.tree_spacing_m + 0.2
        # the sphere fit of 77 mm apples: the paper detector keeps only their bright caps (R > 60 %), so the
        # spheres run small (48-52 mm here; the calibrated detector's are within 12-15 mm, README)
        assert 0.035 <= float(t["fruit_diameter_mean_m"]) <= 0.1
        assert 0.5 <= float(t["fruit_height_mean_m"]) <= cfg.tree_height_m
        assert 0 < float(t["volume_voxels_m3"]) and 0 < float(t["volume_hull_m3"])
    doc = json.loads((tmp_path / "orch" / "georef_side_1.trees.geojson").read_text())
    assert len(doc["features"]) == 3 and doc["features"][0]["geometry"]["coordinates"][1] > 41  # lat, Agramunt
    block = (tmp_path / "orch" / "block.csv").read_text().splitlines()
    assert block[0] == "row,trees,fruit,fruit_per_tree" and block[-1].startswith("block,3,")
    # the batch runner's resume: the same command again skips the row, and block.csv is the same
    again = cli("orchard", cloud, "--detections", tmp_path / "det", "-o", tmp_path / "orch")
    assert again.returncode == 0, again.stderr
    assert json.loads((tmp_path / "orch" / "batch.json").read_text())["items"][0]["status"] == "skipped"
    assert (tmp_path / "orch" / "block.csv").read_text().splitlines() == block
    # known trunks instead: the same trees
    (tmp_path / "trunks.csv").write_text("x_m,y_m\n" + "".join(f"{float(x)!r},{float(y)!r}\n" for x, y in truth))
    r = cli("orchard", cloud, "--detections", tmp_path / "det", "-o", tmp_path / "known", "--trees",
            tmp_path / "trunks.csv")
    assert r.returncode == 0, r.stderr
    known = list(csv.DictReader((tmp_path / "known" / "georef_side_1.trees.csv").open()))
    assert abs(sum(int(t["fruit"]) for t in known) - sum(int(t["fruit"]) for t in trees)) <= 3
    # --truth: the labelled fruit per tree beside the detections, every box counted once (on a tree or outside)
    r = cli("orchard", cloud, "--detections", tmp_path / "det", "-o", tmp_path / "labelled", "--truth",
            twin / "truth_boxes.csv")
    assert r.returncode == 0, r.stderr
    labelled = list(csv.DictReader((tmp_path / "labelled" / "georef_side_1.trees.csv").open()))
    rec = json.loads((tmp_path / "labelled" / "georef_side_1.orchard.json").read_text())
    n_boxes = len((twin / "truth_boxes.csv").read_text().splitlines()) - 1
    assert [t["fruit"] for t in labelled] == [t["fruit"] for t in trees]
    assert sum(int(t["truth_fruit"]) for t in labelled) + rec["counts"]["truth_fruit_outside_trees"] == n_boxes
    assert rec["counts"]["truth_fruit"] == n_boxes and "truth" in rec["inputs"]
    # detections of another cloud: refused, naming them
    other = tmp_path / "det2"
    other.mkdir()
    shifted = "".join(line if k == 0 else line.replace(line.split(",")[1], str(float(line.split(",")[1]) + 500), 1)
                      for k, line in enumerate((tmp_path / "det" / "georef_side_1.detections.csv").open()))
    (other / "georef_side_1.detections.csv").write_text(shifted)
    r = cli("orchard", cloud, "--detections", other, "-o", tmp_path / "bad")
    assert r.returncode == 2 and "lie outside the cloud" in r.stderr


@pytest.fixture(scope="module")
def varied_row(tmp_path_factory):
    """A 12-tree row whose trees carry 30 ± 12 apples (so that the counts vary between trees, as harvests do), both
    sides georeferenced; its trees found in the cloud and matched to the twin's trunks; the true apples per tree."""
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    d = tmp_path_factory.mktemp("varied_row")
    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, n_trees=12, tree_spacing_m=1.0,
                                                             apples_per_tree=30, apples_per_tree_sd=12),
                              motion=dataclasses.replace(cfg.motion, sides=2))
    simulate(cfg, 11, d)
    georeference_twin(d)
    cloud = mio.PointCloud.concatenate([mio.read(d / f"georef_side_{k}.las") for k in (1, 2)])
    rows = find_trees(cloud.xyz)
    match = np.linalg.norm(rows.trunk_xy[:, None] - truth_trunks(d)[None], axis=2).argmin(axis=1)
    apples = np.genfromtxt(d / "truth_apples.csv", delimiter=",", names=True)
    true = np.bincount(apples["tree"].astype(int), minlength=12)
    assert true.std() > 5  # the row's yields do vary
    return cloud, rows, match, true


def _per_tree(rows, match, centres) -> np.ndarray:
    tree = rows.tree_of(centres)
    counts = np.zeros(12, np.int64)
    np.add.at(counts, match[tree[tree >= 0]], 1)
    return counts


@pytest.mark.slow
def test_per_tree_counts_against_the_truth(varied_row):
    """Issue 14, item 5, for the paper pipeline: LiDAR counts per tree against the true apples per tree."""
    from mtls.orchard.tally import count_regression

    cloud, rows, match, true = varied_row
    lidar = _per_tree(rows, match, detect(cloud).detections.centroid)
    slope, r2 = count_regression(true, lidar)
    print(f"\nper-tree counts: true {true.tolist()}, LiDAR {lidar.tolist()}: slope {slope:.3f}, R² {r2:.3f}")
    assert 0.6 <= slope <= 1.2 and r2 >= 0.7


def test_per_tree_counts_of_the_calibrated_detector(varied_row, calibrated_model):
    """Issue 14, item 5, for the calibrated model: trained on two trees of the paper twin (seed 1), as the
    calibration tests train it, then counted per tree on the varied row (another seed, other trees)."""
    from mtls.calibrate.learn import detect_with_model
    from mtls.orchard.tally import count_regression

    cloud, rows, match, true = varied_row
    labels = detect_with_model(cloud, calibrated_model("paper"))
    ids, inv = np.unique(labels[labels >= 0], return_inverse=True)
    xyz = cloud.xyz[labels >= 0]
    centres = np.column_stack([np.bincount(inv, weights=xyz[:, k]) for k in range(3)]) / np.bincount(inv)[:, None]
    lidar = _per_tree(rows, match, centres)
    slope, r2 = count_regression(true, lidar)
    print(f"\ncalibrated per-tree counts: true {true.tolist()}, LiDAR {lidar.tolist()}: slope {slope:.3f}, "
          f"R² {r2:.3f} ({ids.size} detections)")
    assert 0.6 <= slope <= 1.2 and r2 >= 0.7

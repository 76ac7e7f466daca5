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

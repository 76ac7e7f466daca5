"""The boxes mtls label proposes, on clouds whose answer is known by construction."""

import numpy as np

from mtls.label.boxes import CloudIndex, candidate_box, fit_box, in_box, miss_sites, points_box, split_boxes


def sphere(centre, r=0.035, n=400, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return np.asarray(centre) + r * d / np.linalg.norm(d, axis=1, keepdims=True)


def scene():
    """Two bright apples (R 70 %) 0.2 m apart, a dim apple (R 45 %: below R_th 60, above 0.6 R_th), leaves (R 15 %)."""
    rng = np.random.default_rng(1)
    a, b, dim = sphere([0, 0, 1], seed=2), sphere([0.2, 0, 1], seed=3), sphere([0.6, 0, 1], seed=4)
    leaves = rng.uniform([-0.5, -0.5, 0.5], [1.0, 0.5, 1.5], (3000, 3))
    xyz = np.vstack([a, b, dim, leaves])
    r = np.r_[np.full(800, 70.0), np.full(400, 45.0), np.full(3000, 15.0)].astype(np.float32)
    return xyz, r


def test_split_boxes_cut_two_touching_apples_into_one_box_each():
    a, b = sphere([0, 0, 1]), sphere([0.07, 0, 1], seed=1)  # touching: 7 cm apart, 3.5 cm radius
    boxes = split_boxes(np.vstack([a, b]), 2)
    assert len(boxes) == 2
    inside = sorted((in_box(a, bx).mean(), in_box(b, bx).mean()) for bx in boxes)
    assert inside[0][1] > 0.9 and inside[1][0] > 0.9  # each box holds one apple's points (the K-means cut)


def test_points_box_pads_by_5_mm():
    assert points_box(np.array([[0.0, 0, 0], [1, 2, 3]])) == (-0.005, -0.005, -0.005, 1.005, 2.005, 3.005)


def test_fit_box_where_the_user_clicks_holds_that_apple_and_not_its_neighbour():
    xyz, r = scene()
    index = CloudIndex(xyz, r, 60.0)
    box = fit_box(index, xyz[810])  # a point of the dim apple
    assert in_box(xyz[800:1200], box).mean() == 1.0
    assert not in_box(xyz[:800], box).any()
    # a click where no fruit-like return is: the median fruit's cube around it
    empty = fit_box(index, [5.0, 5.0, 5.0], default_edge_m=0.07)
    assert np.allclose(np.subtract(empty[3:], empty[:3]), 0.07)


def test_a_candidate_box_grows_to_the_dim_flanks_of_its_apple():
    xyz, r = scene()
    index = CloudIndex(xyz, r, 60.0)
    cap = xyz[:400][xyz[:400, 1] < -0.02]  # the bright cap a detector would keep
    grown = candidate_box(cap, index)
    assert in_box(xyz[:400], grown).mean() > in_box(xyz[:400], points_box(cap)).mean()
    assert not in_box(xyz[400:800], grown).any()  # not into the next apple


def test_miss_sites_find_the_apple_no_detection_holds():
    xyz, r = scene()
    index = CloudIndex(xyz, r, 60.0)
    claimed = np.zeros(len(xyz), bool)
    claimed[:800] = True  # the two bright apples are detections
    sites = miss_sites(index, claimed, [])
    assert len(sites) >= 1 and np.linalg.norm(np.subtract(sites[0], [0.6, 0, 1])) < 0.01
    boxed = miss_sites(index, claimed, [points_box(xyz[800:1200])])  # once boxed, it is no miss
    assert all(np.linalg.norm(np.subtract(s, [0.6, 0, 1])) > 0.05 for s in boxed)


def test_a_crop_is_the_cube_around_its_centre():
    xyz, r = scene()
    index = CloudIndex(xyz, r, 60.0)
    for centre in ([0, 0, 1], [0.9, 0.4, 1.4], [-0.5, -0.5, 0.5], [3, 3, 3]):
        want = np.flatnonzero(np.all(np.abs(xyz - centre) <= 0.25, axis=1))
        assert np.array_equal(index.crop(centre, 0.25), want)

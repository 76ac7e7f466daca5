"""The join of the views of one fruit (mtls.cluster.join): known answers built by hand.

A sphere's two hemispheres seen from the two sides of a row (two passes) are one apple; two touching apples side
by side are two, whichever passes see them; two pieces of one pass are never joined; the geometry (the sphere, its
residual, the gap) checked against values derived by hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from mtls.cloud import PointCloud
from mtls.cluster.detect import detect
from mtls.cluster.join import JoinSettings, fit_sphere_ls, join_views, pair_geometry
from mtls.params import DetectionParams

R = 0.0385  # a 77 mm apple, the twin's


def sphere_points(centre, radius, n, seed, *, side=None, noise_m=0.0):
    """Points on a sphere (a Fibonacci lattice: an even cover); ``side`` -1 / +1 keeps the half facing -y / +y."""
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    theta = np.pi * (1 + 5 ** 0.5) * k
    u = np.column_stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)])
    if side is not None:
        u = u[np.sign(u[:, 1]) == side]
    p = np.asarray(centre, float) + radius * u
    if noise_m:
        p = p + np.random.default_rng(seed).normal(0, noise_m, p.shape)
    return p


def test_the_sphere_of_exact_points_is_found():
    p = sphere_points([1.0, 2.0, 3.0], 0.05, 400, 0, side=-1)  # a half sphere: the algebraic fit is exact too
    s = fit_sphere_ls(p)
    assert s is not None
    np.testing.assert_allclose(s.centre, [1.0, 2.0, 3.0], atol=1e-9)
    assert s.radius_m == pytest.approx(0.05, abs=1e-9)
    assert fit_sphere_ls(p[:3]) is None  # three points fix no sphere
    flat = np.column_stack([np.linspace(0, 1, 50), np.linspace(0, 2, 50) ** 2, np.zeros(50)])
    assert fit_sphere_ls(flat) is None  # coplanar points: rank < 4


def test_pair_geometry_by_hand():
    # the two halves of one 40 mm-radius sphere, the +y half moved 1 cm away along y: no sphere explains both
    # exactly; unmoved, one does, with residual 0 and the gap between the halves that of the lattice's rim rows
    a = sphere_points([0, 0, 0], 0.04, 2000, 0, side=-1)
    b = sphere_points([0, 0, 0], 0.04, 2000, 0, side=1)
    g = pair_geometry(a, b)
    assert g["diameter_m"] == pytest.approx(0.08, abs=1e-9)
    assert g["rms_frac"] == pytest.approx(0.0, abs=1e-9)
    assert g["gap_frac"] < 0.05  # the rim rows lie a lattice step (about 3.5 mm) apart
    moved = b + [0, 0.01, 0]
    gm = pair_geometry(a, moved)
    # the gap is the shortest distance between the rims: 1 cm, at most (the rims are circles in y = 0 and y = 1 cm)
    assert gm["gap_frac"] * gm["diameter_m"] == pytest.approx(0.01, abs=0.004)
    # the union is a capsule 9 cm long across y: its sphere is wider than either half's, and explains neither exactly
    assert 0.08 < gm["diameter_m"] < 0.09
    assert 0.0 < gm["rms_frac"] < 0.2


def test_two_hemispheres_of_two_passes_are_one_fruit():
    a = sphere_points([0, 0, 1.5], R, 600, 1, side=-1, noise_m=0.002)
    b = sphere_points([0, 0.012, 1.5], R, 600, 2, side=1, noise_m=0.002)  # the second pass 1.2 cm off
    xyz = np.concatenate([a, b])
    labels = np.repeat([4, 9], [len(a), len(b)])
    source = np.repeat([1, 2], [len(a), len(b)])
    out = join_views(xyz, labels, JoinSettings(), source)
    assert np.all(out == 4)  # the lowest id survives
    # the same halves told apart by time alone (the second side scanned two minutes later), no pass column
    t = np.repeat([10.0, 130.0], [len(a), len(b)])
    assert np.all(join_views(xyz, labels, JoinSettings(), None, t) == 4)
    # one pass: never joined, by pass id or by time
    assert np.array_equal(join_views(xyz, labels, JoinSettings(), np.ones(len(xyz), int)), labels)
    assert np.array_equal(join_views(xyz, labels, JoinSettings(), None, t - np.repeat([0, 119], [len(a), len(b)])),
                          labels)
    assert np.array_equal(join_views(xyz, labels, JoinSettings()), labels)  # nothing tells the passes apart


def test_two_touching_apples_side_by_side_stay_two():
    # A and B touch (centres one diameter apart along the row); each is seen from both sides: four clusters
    ca, cb = np.array([0, 0, 1.5]), np.array([2 * R, 0, 1.5])
    parts = [sphere_points(ca, R, 600, 1, side=-1, noise_m=0.002), sphere_points(ca, R, 600, 2, side=1, noise_m=0.002),
             sphere_points(cb, R, 600, 3, side=-1, noise_m=0.002), sphere_points(cb, R, 600, 4, side=1, noise_m=0.002)]
    xyz = np.concatenate(parts)
    n = [len(p) for p in parts]
    labels = np.repeat([0, 1, 2, 3], n)
    source = np.repeat([1, 2, 1, 2], n)
    out = join_views(xyz, labels, JoinSettings(), source)
    assert np.array_equal(out, np.repeat([0, 0, 2, 2], n))  # A's halves joined, B's joined, never A with B
    # A seen only from side 1 and B only from side 2: two apples, not one
    xyz2 = np.concatenate([parts[0], parts[3]])
    lab2 = np.repeat([0, 3], [n[0], n[3]])
    assert np.array_equal(join_views(xyz2, lab2, JoinSettings(), np.repeat([1, 2], [n[0], n[3]])), lab2)
    # their union's sphere is two apples wide: beyond an apple's diameter
    assert pair_geometry(parts[0], parts[3])["diameter_m"] > JoinSettings().diameter_max_m


def test_a_group_holds_one_cluster_per_pass():
    # one apple's side-2 half, and its side-1 half in two pieces: the better piece joins, the other stays
    a = sphere_points([0, 0, 1.5], R, 600, 1, side=-1, noise_m=0.002)
    left, right = a[a[:, 0] < 0], a[a[:, 0] >= 0]
    b = sphere_points([0, 0, 1.5], R, 600, 2, side=1, noise_m=0.002)
    xyz = np.concatenate([left, right, b])
    n = [len(left), len(right), len(b)]
    labels = np.repeat([0, 1, 2], n)
    out = join_views(xyz, labels, JoinSettings(), np.repeat([1, 1, 2], n))
    assert len(np.unique(out)) == 2 and np.unique(out[labels == 2]).size == 1
    assert out[labels == 0][0] != out[labels == 1][0]


def _two_sided_apple_cloud():
    """One apple's two halves as two passes' returns (reflectance 80 %), 3.5 cm apart across the row (beyond
    DBSCAN's ε of 3 cm, so two clusters)."""
    a = sphere_points([0, 0, 1.5], R, 1500, 1, side=-1, noise_m=0.001)
    b = sphere_points([0, 0.035, 1.5], R, 1500, 2, side=1, noise_m=0.001)
    xyz = np.concatenate([a, b])
    return PointCloud(xyz, {"reflectance": np.full(len(xyz), 80.0, np.float32),
                            "point_source_id": np.repeat([1, 2], [len(a), len(b)]).astype(np.uint16)})


def test_detect_joins_only_when_asked():
    cloud = _two_sided_apple_cloud()
    paper = detect(cloud)  # Table A1: the paper's exact steps, two detections
    assert paper.n_detections == 2 and "join" not in paper.timings_s
    joined = detect(cloud, DetectionParams(join="passes"))
    assert joined.n_detections == 1
    # every point of both halves the paper's run kept (its outlier removal drops some) in the one fruit
    assert joined.detections.n_points[0] == paper.detections.n_points.sum()
    # the joined fruit's centroid: the mean of the halves' (y -R/2 and 0.035 + R/2, equal counts), y = 0.0175
    np.testing.assert_allclose(joined.detections.centroid[0], [0, 0.0175, 1.5], atol=2e-3)

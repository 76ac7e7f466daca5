import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.cluster import DBSCAN

from mtls.cluster.dbscan import dbscan


def blobs(seed, n_blobs=30, noise=500):
    rng = np.random.default_rng(seed)
    c = rng.uniform(0, 1.5, (n_blobs, 3))
    parts = [ci + rng.normal(scale=0.015, size=(rng.integers(3, 120), 3)) for ci in c]
    return np.concatenate(parts + [rng.uniform(0, 1.5, (noise, 3))])


def assert_same_as_sklearn(pts, eps, min_points):
    labels, core = dbscan(pts, eps_m=eps, min_points=min_points)
    sk = DBSCAN(eps=eps, min_samples=min_points).fit(pts)
    sk_core = np.zeros(len(pts), bool)
    sk_core[sk.core_sample_indices_] = True
    np.testing.assert_array_equal(core, sk_core)
    np.testing.assert_array_equal(labels[core], sk.labels_[core])  # same partition, same numbering
    np.testing.assert_array_equal(labels == -1, sk.labels_ == -1)  # same noise
    return labels, core


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10**6), eps=st.sampled_from([0.01, 0.03, 0.05]), min_points=st.integers(1, 20))
def test_matches_sklearn(seed, eps, min_points):
    assert_same_as_sklearn(blobs(seed), eps, min_points)


def test_border_goes_to_nearest_core():
    """Every border point carries the label of its nearest core point (brute force check)."""
    pts = blobs(11, n_blobs=60, noise=3000)
    labels, core = dbscan(pts, eps_m=0.03, min_points=12)
    border = np.flatnonzero(~core & (labels >= 0))
    assert border.size > 20
    core_idx = np.flatnonzero(core)
    for i in border:
        d = np.linalg.norm(pts[core_idx] - pts[i], axis=1)
        assert d.min() <= 0.03
        assert labels[i] == labels[core_idx[np.argmin(d)]]
    noise = np.flatnonzero(labels < 0)
    d_noise = np.min(np.linalg.norm(pts[noise][:, None] - pts[core_idx][None], axis=2), axis=1)
    assert (d_noise > 0.03).all()


def test_eps_inclusive_and_min_points_counts_self():
    pts = np.array([[0.0, 0, 0], [0.03, 0, 0]])
    labels, core = dbscan(pts, eps_m=0.03, min_points=2)
    assert core.all() and labels.tolist() == [0, 0]
    labels, core = dbscan(pts[:1], eps_m=0.03, min_points=1)
    assert labels.tolist() == [0]


def test_invariant_to_order_and_shift():
    pts = blobs(7)
    labels, _ = dbscan(pts, eps_m=0.03, min_points=10)
    perm = np.random.default_rng(1).permutation(len(pts))
    moved, _ = dbscan(pts[perm] + [336297.0, 4623494.0, 312.0], eps_m=0.03, min_points=10)
    # same partition (labels may be renumbered): compare co-membership through a mapping
    a, b = labels[perm], moved
    for lab in np.unique(a[a >= 0]):
        assert np.unique(b[a == lab]).size == 1
    assert np.array_equal(a == -1, b == -1)


def test_empty_and_errors():
    labels, core = dbscan(np.zeros((0, 3)), eps_m=0.03, min_points=5)
    assert labels.size == 0
    with pytest.raises(ValueError, match="eps_m"):
        dbscan(np.zeros((3, 3)), eps_m=0, min_points=5)


def dbscan_m(x, k, eps):
    """A line-by-line port of the authors' public dbscan.m (Daszykowski 2004), brute-force distances, 0-based."""
    m = len(x)
    cls = np.zeros(m, np.int64)
    touched = np.zeros(m, bool)
    no = 1
    for i in range(m):
        if touched[i]:
            continue
        ind = list(np.flatnonzero(np.linalg.norm(x - x[i], axis=1) <= eps))
        if 1 < len(ind) < k + 1:
            cls[i] = 0
        if len(ind) == 1:
            cls[i] = -1
            touched[i] = True
        if len(ind) >= k + 1:
            cls[ind] = no
            while ind:
                ob = ind.pop(0)
                touched[ob] = True
                i1 = np.flatnonzero(np.linalg.norm(x - x[ob], axis=1) <= eps)
                if len(i1) > 1:
                    cls[i1] = no
                    for j in i1:
                        if not touched[j]:
                            touched[j] = True
                            ind.append(j)
                            cls[j] = no
            no += 1
    cls[cls == 0] = -1
    return cls


def same_partition(a, b):
    """Equal up to renumbering, noise (-1) included."""
    if not np.array_equal(a < 0, b < 0):
        return False
    pairs = set(zip(a[a >= 0].tolist(), b[b >= 0].tolist()))
    return len(pairs) == len(set(a[a >= 0].tolist())) == len(set(b[b >= 0].tolist()))


@pytest.mark.parametrize("seed", range(6))
def test_daszykowski_variant_equals_the_public_dbscan_m(seed):
    rng = np.random.default_rng(seed)
    blobs = [rng.normal(c, 0.012, (n, 3)) for c, n in zip(rng.uniform(0, 0.4, (6, 3)), rng.integers(5, 60, 6))]
    x = np.concatenate(blobs + [rng.uniform(0, 0.4, (80, 3))])
    for k in (3, 8, 15):
        ours, _ = dbscan(x, eps_m=0.03, min_points=k, core_rule="more_than", growth="connected")
        assert same_partition(ours, dbscan_m(x, k, 0.03)), (seed, k)


def test_where_the_variants_differ_by_hand():
    # a chain: a dense knot of 4 points, then points 2.5 cm apart; eps 3 cm, minPts 3
    knot = np.array([[0, 0, 0], [0.001, 0, 0], [0, 0.001, 0], [0, 0, 0.001]])
    chain = np.array([[0.025 * i, 0, 0] for i in range(1, 5)])
    x = np.concatenate([knot, chain])
    ester, core = dbscan(x, eps_m=0.03, min_points=3)
    # Ester: the knot points are core (4 within eps), the first chain point (0.025) has 5 within eps, core too;
    # 0.05 has 3 (0.025, 0.05, 0.075): core; 0.075 has 3: core; 0.1 has 2: border of 0.075
    assert core.tolist() == [True] * 4 + [True, True, True, False] and (ester >= 0).all()
    # core needs "more than 3" (4 with itself): only the knot and 0.025 (5 points); 0.05, 0.075 are not core
    more, core2 = dbscan(x, eps_m=0.03, min_points=3, core_rule="more_than")
    assert core2.tolist() == [True] * 5 + [False] * 3
    assert (more[:5] == more[0]).all() and more[5] == more[0] and (more[6:] == -1).all()  # 0.05 is a border
    # dbscan.m grows through the non-core chain: all eight points in one cluster
    conn, _ = dbscan(x, eps_m=0.03, min_points=3, core_rule="more_than", growth="connected")
    assert (conn == conn[0]).all() and conn[0] >= 0
    assert same_partition(conn, dbscan_m(x, 3, 0.03))

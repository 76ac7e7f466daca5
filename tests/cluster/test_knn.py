import numba
import numpy as np
import pytest

from mtls.cluster.knn import mean_knn_distance


def brute(pts, k):
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    d.sort(axis=1)
    return d[:, 1:k + 1].mean(axis=1)


def scanned_rows(seed):
    """Dense lines (scan rings on a surface) plus isolated points far from everything."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 1, 1500)
    lines = np.c_[t, 0.01 * rng.integers(0, 8, t.size), 0.2 * np.sin(6 * t)] + rng.normal(0, 0.002, (t.size, 3))
    far = rng.uniform(-3, 3, (40, 3))
    return np.concatenate([lines, far])


@pytest.mark.parametrize("k", [1, 5, 20, 50])
def test_matches_brute_force_on_scan_lines_and_isolated_points(k):
    pts = scanned_rows(k)
    np.testing.assert_allclose(mean_knn_distance(pts, k), brute(pts, k), rtol=0, atol=1e-12)


def test_ties_on_a_lattice_and_duplicates():
    g = np.stack(np.meshgrid(*[np.arange(9.0)] * 3, indexing="ij"), axis=-1).reshape(-1, 3) * 0.01
    pts = np.concatenate([g, g[:50]])  # exact duplicates: distance 0 to another point
    for k in (6, 7, 18, 26, 27):  # k-th distance shared by many neighbours
        np.testing.assert_allclose(mean_knn_distance(pts, k), brute(pts, k), rtol=0, atol=1e-12)


def test_flat_collinear_and_identical_clouds():
    x = np.linspace(0, 1, 300)
    for pts in (np.c_[x, np.zeros_like(x), np.zeros_like(x)], np.c_[x, x ** 2, np.zeros_like(x)]):
        np.testing.assert_allclose(mean_knn_distance(pts + 5e5, 10), brute(pts, 10), rtol=0, atol=1e-9)
    assert mean_knn_distance(np.ones((30, 3)), 5).tolist() == [0.0] * 30


def test_same_bytes_on_one_thread_and_many():
    pts = scanned_rows(3)
    many = mean_knn_distance(pts, 20)
    n = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = mean_knn_distance(pts, 20)
    finally:
        numba.set_num_threads(n)
    assert one.tobytes() == many.tobytes()


@pytest.mark.parametrize("case", ["dense_blob_in_sparse_box", "range_falloff"])
def test_uneven_density_goes_to_the_kd_tree_exactly(case, caplog):
    rng = np.random.default_rng(5)
    if case == "dense_blob_in_sparse_box":
        pts = np.concatenate([rng.normal(0, 0.02, (2500, 3)), rng.uniform(-4, 4, (1500, 3))])
    else:  # points per metre of range constant: density falls as 1/r^2 (a scanner's view)
        r = np.exp(rng.uniform(0, np.log(60), 4000))
        t = rng.uniform(0, 2 * np.pi, r.size)
        pts = np.c_[r * np.cos(t), r * np.sin(t), rng.normal(0, 0.2, r.size)]
    with caplog.at_level("DEBUG", logger="mtls.cluster.knn"):
        got = mean_knn_distance(pts, 20)
    assert "by kd-tree" in caplog.text
    np.testing.assert_allclose(got, brute(pts, 20), rtol=0, atol=1e-12)


def test_a_far_outlier_is_exact():
    """One point kilometres away (its cost is in benchmarks/bench_knn.py: no rings across the whole extent)."""
    pts = scanned_rows(7)
    far = np.concatenate([pts, pts[:1] + [3000.0, 0.0, 0.0]])
    np.testing.assert_allclose(mean_knn_distance(far, 20), brute(far, 20), rtol=0, atol=1e-9)


def test_extent_at_the_grid_limit():
    """A millimetre clump and a point 100 km away: the cell size is held at the grid's limit, not past it."""
    rng = np.random.default_rng(2)
    pts = np.concatenate([rng.normal(0, 0.001, (600, 3)), [[1e5, 0.0, 0.0]]])
    np.testing.assert_allclose(mean_knn_distance(pts, 10), brute(pts, 10), rtol=0, atol=1e-9)

import numpy as np
import pytest

from mtls.cloud import Boxes, Frame, PointCloud, TimeReference
from mtls.errors import DataFormatError
from tests.conftest import make_cloud


def test_xyz_is_float64_and_columns_kept():
    pc = PointCloud(np.arange(6, dtype=np.float32).reshape(2, 3), {"r": np.array([1, 2], np.uint8)})
    assert pc.xyz.dtype == np.float64
    assert pc["r"].dtype == np.uint8
    assert len(pc) == 2 and pc.n_points == 2


@pytest.mark.parametrize(
    "xyz, cols, match",
    [
        (np.zeros((3, 2)), {}, r"shape \(N, 3\)"),
        (np.array([[0, 0, np.nan]]), {}, "non-finite"),
        (np.array([[0, 0, np.inf]]), {}, "non-finite"),
        (np.zeros((3, 3)), {"a": np.zeros(2)}, "2 values for 3 points"),
        (np.zeros((3, 3)), {"a": np.zeros((3, 2))}, "one-dimensional"),
        (np.zeros((3, 3)), {"a": np.array(["a", "b", "c"])}, "dtype"),
    ],
)
def test_validation(xyz, cols, match):
    with pytest.raises(DataFormatError, match=match):
        PointCloud(xyz, cols)


def test_selection_keeps_every_column(cloud):
    mask = cloud["reflectance"] > 50
    sub = cloud[mask]
    assert sub.n_points == int(mask.sum())
    for name in cloud.column_names:
        np.testing.assert_array_equal(sub[name], cloud[name][mask])
    np.testing.assert_array_equal(sub.xyz, cloud.xyz[mask])
    idx = np.array([4, 0, 4])
    picked = cloud.select(idx)
    np.testing.assert_array_equal(picked["time"], cloud["time"][idx])
    assert picked.crs == cloud.crs and picked.frame == Frame.UTM
    assert cloud[10:20].n_points == 10
    assert cloud.select(np.array([], dtype=float)).n_points == 0


def test_bad_mask_length(cloud):
    with pytest.raises(IndexError, match="boolean mask"):
        cloud.select(np.ones(3, bool))


def test_concatenate():
    a, b = make_cloud(10, 1), make_cloud(7, 2)
    c = PointCloud.concatenate([a, b])
    assert c.n_points == 17
    np.testing.assert_array_equal(c["ring"][:10], a["ring"])
    assert c.time_reference == TimeReference.GPS
    with pytest.raises(ValueError, match="columns"):
        PointCloud.concatenate([a, a.without_columns("ring")])
    with pytest.raises(ValueError, match="CRS"):
        PointCloud.concatenate([a, PointCloud(b.xyz, b.columns, crs="EPSG:4326", frame="utm")])
    with pytest.raises(ValueError, match="at least one"):
        PointCloud.concatenate([])


def test_with_columns_validates(cloud):
    assert "flag" in cloud.with_columns(flag=np.zeros(cloud.n_points, bool))
    with pytest.raises(DataFormatError):
        cloud.with_columns(flag=np.zeros(3))


def test_frame_and_time_reference_parse():
    assert Frame.parse("UTM") is Frame.UTM
    with pytest.raises(ValueError, match="sensor"):
        Frame.parse("nope")
    with pytest.raises(ValueError, match="gps"):
        TimeReference.parse("nope")


def test_empty_cloud():
    pc = PointCloud(np.zeros((0, 3)))
    assert pc.n_points == 0 and np.isnan(pc.bounds[0]).all()


def test_boxes_validation_and_contains():
    b = Boxes([1, 2], [[0, 0, 0], [2, 0, 0]], [[1, 1, 1], [3, 1, 1]])
    pts = np.array([[0.5, 0.5, 0.5], [1.0, 1.0, 1.0], [2.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.5, 2, 0.5]])
    np.testing.assert_array_equal(b.contains(pts), [0, 0, 1, -1, -1])
    with pytest.raises(DataFormatError, match="min corner"):
        Boxes([1], [[1, 0, 0]], [[0, 1, 1]])
    with pytest.raises(DataFormatError, match="unique"):
        Boxes([1, 1], [[0, 0, 0]] * 2, [[1, 1, 1]] * 2)
    with pytest.raises(DataFormatError, match="finite"):
        Boxes([1], [[np.nan, 0, 0]], [[1, 1, 1]])


def test_boxes_contains_matches_brute_force():
    rng = np.random.default_rng(3)
    lo = rng.uniform(0, 10, (40, 3))
    b = Boxes(np.arange(40), lo, lo + rng.uniform(0.1, 1.0, (40, 3)))
    pts = rng.uniform(0, 11, (5000, 3))
    inside = (pts[:, None, :] >= b.min_xyz[None]) & (pts[:, None, :] <= b.max_xyz[None])
    inside = inside.all(axis=2)
    expect = np.where(inside.any(axis=1), inside.argmax(axis=1), -1)
    np.testing.assert_array_equal(b.contains(pts), expect)


def test_boxes_with_yaw():
    b = Boxes([7], [[-1, -0.1, -0.1]], [[1, 0.1, 0.1]], yaw_rad=[np.pi / 2])
    pts = np.array([[0.0, 0.9, 0.0], [0.9, 0.0, 0.0]])
    np.testing.assert_array_equal(b.contains(pts), [0, -1])


def test_boxes_from_points():
    b = Boxes.from_points([(3, [[0, 0, 0], [1, 2, 3]]), (5, [[1, 1, 1]])])
    np.testing.assert_array_equal(b.ids, [3, 5])
    np.testing.assert_array_equal(b.max_xyz[0], [1, 2, 3])


def test_select_by_index_gathers_in_parallel_as_numpy_does():
    """mtls.take's compiled gather gives NumPy's fancy-indexing result (values, dtypes, shapes)."""
    from mtls.take import take

    rng = np.random.default_rng(7)
    n = 200_000
    for dtype in (np.float64, np.float32, np.uint8, np.int32, bool):
        v = (rng.random(n) * 100).astype(dtype)
        idx = np.flatnonzero(rng.random(n) < 0.6)
        got = take(v, idx)
        assert got.dtype == v.dtype and np.array_equal(got, v[idx])
    xyz = rng.random((n, 3))
    idx = rng.integers(0, n, 150_000)  # unsorted, repeated
    np.testing.assert_array_equal(take(xyz, idx), xyz[idx])
    idx[3] = -1  # NumPy's wrap-around, through NumPy
    np.testing.assert_array_equal(take(xyz, idx), xyz[idx])
    idx[3] = n
    with pytest.raises(IndexError):
        take(xyz, idx)

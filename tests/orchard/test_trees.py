import numpy as np
import pytest

from mtls.io.yieldmap import write_yield_csv
from mtls.orchard.trees import Row, assign_trees, count_per_tree, row_from_points
from mtls.orchard.yieldmap import yield_grid


def test_assign_and_count():
    row = Row((100.0, 200.0), np.deg2rad(30.0), (0.0, 1.1, 2.2))
    d = np.array([np.cos(np.deg2rad(30)), np.sin(np.deg2rad(30)), 0.0])
    s = np.array([-0.3, 0.5, 0.6, 1.2, 2.5, 3.0, -1.0])
    pts = np.array([100.0, 200.0, 0.0]) + s[:, None] * d
    np.testing.assert_array_equal(assign_trees(row, pts), [0, 0, 1, 1, 2, -1, -1])
    np.testing.assert_array_equal(count_per_tree(row, pts), [2, 2, 1])


def test_row_fit_and_errors():
    pts = np.column_stack([np.linspace(0, 10, 50), 0.5 * np.linspace(0, 10, 50), np.zeros(50)])
    row = row_from_points(pts, [0.0])
    assert abs(np.abs(np.tan(row.heading_rad)) - 0.5) < 1e-9
    with pytest.raises(ValueError):
        assign_trees(Row((0, 0), 0.0, ()), pts)


def test_yield_grid(tmp_path):
    pts = np.array([[0.2, 0.2, 1], [0.8, 0.4, 1], [1.5, 0.2, 1], [-0.5, 3.1, 1]])
    x0, y0, c = yield_grid(pts, cell_m=1.0)
    assert dict(zip(zip(x0.tolist(), y0.tolist()), c.tolist())) == {(0.0, 0.0): 2, (1.0, 0.0): 1, (-1.0, 3.0): 1}
    text = write_yield_csv(tmp_path / "y.csv", x0, y0, c, 1.0).read_text()
    assert text.startswith("x_min_m") and text.count("\n") == 4


def test_count_regression_hand_worked():
    from mtls.orchard.tally import count_regression

    # y = 0.8 x exactly: slope 0.8, R² 1
    slope, r2 = count_regression([10, 20, 30], [8, 16, 24])
    assert slope == pytest.approx(0.8) and r2 == pytest.approx(1.0)
    # x = (1, 2), y = (1, 3): slope = (1 + 6) / (1 + 4) = 1.4; residuals -0.4, 0.2; SS_tot = 2
    slope, r2 = count_regression([1, 2], [1, 3])
    assert slope == pytest.approx(1.4) and r2 == pytest.approx(1 - (0.16 + 0.04) / 2.0)
    assert np.isnan(count_regression([0, 0], [1, 2])[0])


def _row_cloud(sagitta_m: float, n: int = 8, spacing_m: float = 1.0, seed: int = 0):
    """A hand-made row: ground, a 5 cm trunk per tree, an ellipsoid canopy; the trunks on a parabola whose middle
    lies ``sagitta_m`` off the line through the end trunks (0: a straight row)."""
    rng = np.random.default_rng(seed)
    s = np.arange(n) * spacing_m
    half = s[-1] / 2
    off = sagitta_m * (1 - ((s - half) / half) ** 2)
    g = rng.uniform([-1, -3, 0], [s[-1] + 1, 3, 0], (40_000, 3))
    g[:, 2] = rng.normal(0, 0.01, len(g))
    g[:, 1] += np.interp(g[:, 0], s, off)
    pts = [g]
    for x, y in zip(s, off):
        a, z = rng.uniform(0, 2 * np.pi, 1500), rng.uniform(0, 0.9, 1500)
        pts.append(np.column_stack([x + 0.05 * np.cos(a), y + 0.05 * np.sin(a), z]))
        c = rng.normal(size=(4000, 3))
        c /= np.linalg.norm(c, axis=1, keepdims=True)
        pts.append(np.array([x, y, 2.0]) + c * np.array([0.45, 0.6, 0.9]) * rng.uniform(0.5, 1, (4000, 1)))
    base = np.array([336000.0, 4623000.0, 300.0])
    return np.concatenate(pts) + base, np.column_stack([s, off]) + base[:2]


def test_a_row_that_curves_is_refused_with_where_it_bends():
    from mtls.errors import InputError
    from mtls.orchard.trees import find_trees, trees_from_positions

    xyz, trunks = _row_cloud(0.0)
    rows = find_trees(xyz)  # the straight row: every trunk found where it stands
    assert rows.n_trees == 8 and np.abs(rows.trunk_xy - trunks).max() < 0.03
    xyz, trunks = _row_cloud(0.2)  # a slight curve (3° over four trees): still one axis
    assert find_trees(xyz).n_trees == 8
    # 1 m off the line over 7 m: the trunks turn 13.8° (by hand: atan(0.98 x 1.0 / 4)) from the fitted axis
    xyz, trunks = _row_cloud(1.0)
    with pytest.raises(InputError, match=r"the row curves: between trees 0 and 4 .* turns 13\.\d°"):
        find_trees(xyz)
    with pytest.raises(InputError, match="the row curves"):
        trees_from_positions(xyz, trunks)  # known trunks on a curve: the same answer

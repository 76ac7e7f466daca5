"""Pass-to-pass alignment (mtls.georef.align): a known shift recovered, bad input refused with a reason."""

import logging

import numpy as np
import pytest

from mtls.cloud import PointCloud
from mtls.errors import ConfigError
from mtls.georef.align import AlignParams, align_passes, alignment_summary

SHIFT = np.array([0.012, -0.009, 0.015])


def surfaces(seed: int, *, trees_y_m: float = 0.0) -> PointCloud:
    """One pass's points on surfaces both passes see as the same surface: a ground plane 4 x 2 m and thin panels
    (leaves, posts, wires) facing along the row, across it and diagonally; 2 mm noise, drawn with ``seed``."""
    rng = np.random.default_rng(seed)
    parts = [np.column_stack([rng.uniform(0, 4, 12_000), rng.uniform(-1, 1, 12_000), np.zeros(12_000)])]
    for k, x0 in enumerate(np.arange(0.2, 4.0, 0.35)):
        u, v = rng.uniform(-0.15, 0.15, 900), rng.uniform(0.4, 1.6, 900)
        angle = (0.0, np.pi / 2, np.pi / 4, -np.pi / 3)[k % 4]  # the panel's normal, from +x
        along = np.array([-np.sin(angle), np.cos(angle), 0.0])
        centre = np.array([x0, trees_y_m + 0.3 * np.sin(3 * x0), 0.0])
        parts.append(centre + u[:, None] * along + v[:, None] * np.array([0.0, 0.0, 1.0]))
    xyz = np.concatenate(parts) + rng.normal(0, 0.002, (sum(len(p) for p in parts), 3))
    return PointCloud(xyz + np.array([336_000.0, 4_623_000.0, 312.0]), {}, crs="EPSG:25831", frame="utm")


def test_a_shift_between_two_passes_of_the_same_surfaces_is_removed():
    a, b = surfaces(1), surfaces(2)
    across = AlignParams(correct_across_row=True)  # thin panels: both passes see the same surfaces, no bias across
    out, rep = align_passes([a, b.with_xyz(b.xyz + SHIFT)], sigmas_m=[(0.014, 0.02)] * 2, params=across)
    e = rep["passes"][0]
    assert rep["status"] == "aligned" and e["applied"] and e["axes_corrected"] == ["x", "y", "z"]
    assert out[0] is a  # the first pass is the reference: not moved
    # every point of the second pass back where it was drawn, to a millimetre (the shift was 2.1 cm)
    np.testing.assert_allclose(out[1].xyz - b.xyz, 0.0, atol=1e-3)
    np.testing.assert_allclose(e["correction_mean_m"], -SHIFT, atol=1e-3)
    assert e["residual_after_m"] < e["residual_before_m"] / 2 and e["overlap_points"] > 5_000
    assert alignment_summary(rep).split("\n")[1].startswith("  pass 2: corrected by -1.")
    # no shift: nothing moves by more than a millimetre
    out, rep = align_passes([a, b], sigmas_m=[(0.014, 0.02)] * 2, params=across)
    assert np.abs(out[1].xyz - b.xyz).max() < 1e-3
    # by default the correction across the row (here: along y, the panels' row runs along x) is left out
    out, rep = align_passes([a, b.with_xyz(b.xyz + SHIFT)], sigmas_m=[(0.014, 0.02)] * 2)
    np.testing.assert_allclose((out[1].xyz - b.xyz).mean(axis=0), [0.0, SHIFT[1], 0.0], atol=1e-3)


def test_a_correction_beyond_the_gnss_bound_is_a_warning_and_no_correction(caplog):
    a, b = surfaces(1), surfaces(2)
    moved = b.with_xyz(b.xyz + SHIFT)
    with caplog.at_level(logging.WARNING, logger="mtls.georef.align"):
        out, rep = align_passes([a, moved], sigmas_m=[(0.002, 0.002)] * 2)  # 2 mm stated: bound 8.5 mm
    e = rep["passes"][0]
    assert rep["status"] == "not aligned" and not e["applied"] and "beyond the GNSS bound" in e["reason"]
    assert e["bound_m"]["horizontal"] == pytest.approx(3 * np.sqrt(2) * 0.002)
    assert "beyond the GNSS bound" in caplog.text
    np.testing.assert_array_equal(out[1].xyz, moved.xyz)  # the unaligned cloud
    _, rep = align_passes([a, moved], sigmas_m=[(0.002, 0.002)] * 2, params=AlignParams(sigma_h_m=0.02, sigma_v_m=0.02))
    assert rep["passes"][0]["applied"]  # a stated accuracy given as a parameter overrides the tracks'


def test_one_pass_no_overlap_and_passes_of_different_rows(caplog):
    a = surfaces(1)
    with caplog.at_level(logging.WARNING, logger="mtls.georef.align"):
        out, rep = align_passes([a])
    assert rep["status"] == "one pass" and out == [a] and "nothing to align onto" in caplog.text
    far = surfaces(2)
    far = far.with_xyz(far.xyz + [50.0, 0.0, 0.0])
    out, rep = align_passes([a, far])
    assert rep["status"] == "not aligned" and "too little overlap" in rep["passes"][0]["reason"]
    np.testing.assert_array_equal(out[1].xyz, far.xyz)
    # the next row: the same ground between them, its own trees 4 m across
    other_row = surfaces(2, trees_y_m=4.0)
    out, rep = align_passes([a, other_row])
    assert not rep["passes"][0]["applied"] and "share only the ground" in rep["passes"][0]["reason"]
    assert "not corrected: the passes share only the ground" in alignment_summary(rep)


def test_params_are_checked_where_they_are_built():
    with pytest.raises(ConfigError, match="window_m"):
        AlignParams(window_m=0)
    with pytest.raises(ConfigError, match="kernels_m"):
        AlignParams(kernels_m=())

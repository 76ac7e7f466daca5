"""Pass alignment on fruit (mtls.georef.spheres, AlignParams(method="spheres")): a known offset between two passes
that see opposite caps of the same spheres recovered; none where there is none; too few fruit refused."""

import logging

import numpy as np
import pytest

from mtls.cloud import PointCloud
from mtls.errors import ConfigError
from mtls.georef.align import AlignParams, align_passes, alignment_summary
from mtls.georef.spheres import SphereSettings, fit_pair, sphere_offsets

UTM = np.array([336_000.0, 4_623_000.0, 312.0])
SHIFT = np.array([0.011, -0.008, 0.013])


def apples(seed: int = 5, n: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Sphere centres in a 3.5 m row along x (across it y within ±0.25 m, 1-3 m high) and radii 35-42 mm."""
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(0.2, 3.7, n))
    return np.column_stack([x, rng.uniform(-0.25, 0.25, n), rng.uniform(1.0, 3.0, n)]), rng.uniform(0.035, 0.042, n)


def one_pass(side: int, seed: int, centres: np.ndarray, radii: np.ndarray, n_per_cap: int = 400) -> PointCloud:
    """What one side sees: each apple's cap facing it (normals within 75° of the side's direction, bright: 70 %),
    a ground plane and thin leaves (dim: 35 %) both sides see as one surface; 2 mm noise."""
    rng = np.random.default_rng(seed)
    view = np.array([0.0, float(side), 0.0])
    parts, refl = [], []
    for c, r in zip(centres, radii):
        u = rng.normal(size=(4 * n_per_cap, 3))
        u /= np.linalg.norm(u, axis=1)[:, None]
        u = u[u @ view > np.cos(np.radians(75))][:n_per_cap]
        parts.append(c + r * u)
        refl.append(np.full(len(u), 70.0))
    ground = np.column_stack([rng.uniform(0, 4, 12_000), rng.uniform(-1, 1, 12_000), np.zeros(12_000)])
    parts.append(ground)
    refl.append(np.full(len(ground), 20.0))
    for x0 in np.arange(0.1, 4.0, 0.3):  # leaves: thin panels across the row
        leaf = np.column_stack([np.full(600, x0), rng.uniform(-0.5, 0.5, 600), rng.uniform(0.6, 3.2, 600)])
        parts.append(leaf)
        refl.append(np.full(len(leaf), 35.0))
    xyz = np.concatenate(parts)
    xyz = xyz + rng.normal(0, 0.002, xyz.shape)
    return PointCloud(xyz + UTM, {"reflectance": np.concatenate(refl).astype(np.float32)}, crs="EPSG:25831",
                      frame="utm")


def test_one_sphere_through_two_caps_gives_the_translation_between_them():
    rng = np.random.default_rng(1)
    c, r = np.array([0.1, 0.2, 1.5]), 0.038
    u = rng.normal(size=(3000, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    pa, pb = c + r * u[u[:, 1] > 0.3], c + r * u[u[:, 1] < -0.3] - SHIFT  # pass b placed SHIFT short
    got = fit_pair(pa, pb, c + [0.01, -0.01, 0.005], 0.035, np.zeros(3), tukey_m=0.012)
    assert got is not None
    np.testing.assert_allclose(got[0], c, atol=1e-6)  # noise-free: exact
    assert got[1] == pytest.approx(r, abs=1e-6)
    np.testing.assert_allclose(got[2], SHIFT, atol=1e-6)


def test_sphere_offsets_are_the_shift_along_the_whole_row():
    centres, radii = apples()
    a, b = one_pass(1, 1, centres, radii), one_pass(-1, 2, centres, radii)
    fo = sphere_offsets(a.xyz - UTM, a["reflectance"], b.xyz - UTM - SHIFT, b["reflectance"], np.array([1.0, 0.0]))
    assert fo is not None and (fo.weight > 0).sum() >= 50  # nearly every apple paired
    np.testing.assert_allclose(np.median(fo.offset_m, axis=0), SHIFT, atol=5e-4)
    np.testing.assert_allclose(fo.at(np.array([0.5, 2.0, 3.5])), np.tile(SHIFT, (3, 1)), atol=1e-3)
    assert np.percentile(2 * fo.radius_m, 50) == pytest.approx(2 * np.median(radii), abs=0.002)


def test_align_passes_on_fruit_recovers_a_known_offset_and_leaves_none_where_none_is():
    centres, radii = apples()
    a, b = one_pass(1, 1, centres, radii), one_pass(-1, 2, centres, radii)
    params = AlignParams(method="spheres", correct_across_row=True)
    out, rep = align_passes([a, b.with_xyz(b.xyz + SHIFT)], sigmas_m=[(0.014, 0.02)] * 2, params=params)
    e = rep["passes"][0]
    assert rep["status"] == "aligned" and e["applied"] and e["fruit_pairs"] >= 50
    # every point of the second pass back where it was drawn, to under a millimetre (the shift was 1.9 cm)
    assert np.abs(out[1].xyz - b.xyz).max() < 1e-3
    assert e["residual_after_m"] < 1e-3 < 0.01 < e["residual_before_m"]
    assert "fruit pairs" in alignment_summary(rep)
    # by default the across-row part (y here) is left out: along the row and in height only
    out, rep = align_passes([a, b.with_xyz(b.xyz + SHIFT)], sigmas_m=[(0.014, 0.02)] * 2,
                            params=AlignParams(method="spheres"))
    np.testing.assert_allclose((out[1].xyz - b.xyz).mean(axis=0), [0.0, SHIFT[1], 0.0], atol=1e-3)
    # no offset: nothing moves by as much as a millimetre
    out, rep = align_passes([a, b], sigmas_m=[(0.014, 0.02)] * 2, params=params)
    assert rep["passes"][0]["applied"] and np.abs(out[1].xyz - b.xyz).max() < 1e-3


def test_too_few_fruit_or_no_reflectance_is_a_warning_and_the_unaligned_cloud(caplog):
    centres, radii = apples(n=60)
    a = one_pass(1, 1, centres, radii)
    few = one_pass(-1, 2, centres[:5], radii[:5])  # the other pass sees five of them
    few = few.with_xyz(few.xyz + SHIFT)
    with caplog.at_level(logging.WARNING, logger="mtls.georef.align"):
        out, rep = align_passes([a, few], params=AlignParams(method="spheres"))
    e = rep["passes"][0]
    assert rep["status"] == "not aligned" and not e["applied"] and "too few fruit" in e["reason"]
    assert e["fruit_pairs"] < 20 and "too few fruit" in caplog.text
    np.testing.assert_array_equal(out[1].xyz, few.xyz)
    bare = PointCloud(few.xyz, {}, crs="EPSG:25831", frame="utm")
    _, rep = align_passes([a, bare], params=AlignParams(method="spheres"))
    assert "no reflectance" in rep["passes"][0]["reason"]


def test_the_method_is_checked_where_it_is_built():
    with pytest.raises(ConfigError, match="method"):
        AlignParams(method="kiss")
    assert SphereSettings().reflectance_min_pct == 60.0  # the detector's R_th (Table A1)

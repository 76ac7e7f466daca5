"""The twin's pass-long RTK bias and the between-pass offset measured from its truth."""

import dataclasses

import numpy as np
import pytest

from mtls.io.gnss import read_gnss
from mtls.sim.compare import between_pass_offset, between_pass_offsets
from mtls.sim.config import load_twin_config, preset
from mtls.sim.gnss import pass_bias


def two_sided_tiny(**gnss):
    cfg = preset("tiny")
    return dataclasses.replace(cfg, motion=dataclasses.replace(cfg.motion, sides=2),
                               gnss=dataclasses.replace(cfg.gnss, **gnss))


@pytest.fixture(scope="module")
def tiny2(twin_factory):
    return twin_factory(two_sided_tiny(), 5)


def test_pass_bias_moves_each_pass_by_its_own_constant(twin_factory, tiny2):
    cfg = two_sided_tiny(pass_bias_h_m=0.03, pass_bias_v_m=0.04)
    biased = twin_factory(cfg, 5)
    assert load_twin_config(None, preset_name="paper").gnss.pass_bias_h_m == 0.0  # off by default
    for side in (1, 2):
        a = read_gnss(tiny2.out_dir / f"side_{side}.nmea", crs="EPSG:25831")
        b = read_gnss(biased.out_dir / f"side_{side}.nmea", crs="EPSG:25831")
        shift = b.xyz - a.xyz  # the same Gauss-Markov error (same seed): only the bias differs
        bias = pass_bias(cfg.gnss, 5, side)
        # GGA keeps 1e-8 arc-minutes (~0.02 mm) and 4 decimals of height: the bias to a tenth of a millimetre
        np.testing.assert_allclose(shift, np.broadcast_to(bias, shift.shape), atol=1e-4)
    b1, b2 = pass_bias(cfg.gnss, 5, 1), pass_bias(cfg.gnss, 5, 2)
    assert np.linalg.norm(b1 - b2) > 0.005 and not np.allclose(b1, pass_bias(cfg.gnss, 6, 1))  # per pass, per seed


def test_between_pass_offset_is_the_difference_of_the_passes_shifts(tiny2):
    """Passes made of the true returns themselves, each shifted by a known vector: the offset is their difference."""
    import mtls.io as mio

    truth = mio.read(tiny2.out_dir / "truth.las")
    side = truth["side"]
    a = truth[side == 1]
    b = truth[side == 2]
    va, vb = np.array([0.012, -0.004, 0.007]), np.array([-0.003, 0.002, -0.006])
    res = between_pass_offset(a.with_xyz(a.xyz + va), b.with_xyz(b.xyz + vb), truth)
    assert res["pairs"] > 1000  # the ground and the tree, seen from both sides
    np.testing.assert_allclose(res["offset_m"], va - vb, atol=1e-9)
    assert res["offset_norm_m"] == pytest.approx(np.linalg.norm(va - vb), abs=1e-9)
    assert res["rms_m"] == pytest.approx(np.linalg.norm(va - vb), abs=1e-9)
    same = between_pass_offset(a, b, truth)
    assert same["offset_norm_m"] == 0.0


def test_offsets_of_the_same_points_share_their_pairs(tiny2):
    """Two placements of the same passes scored together give what each scored alone gives, to the bit."""
    import mtls.io as mio

    truth = mio.read(tiny2.out_dir / "truth.las")
    a, b = truth[truth["side"] == 1], truth[truth["side"] == 2]
    moved = (a.with_xyz(a.xyz + [0.01, 0.0, -0.002]), b)
    both = between_pass_offsets(truth, [(a, b), moved])
    assert both == [between_pass_offset(a, b, truth), between_pass_offset(*moved, truth)]
    with pytest.raises(ValueError, match="first pair's points"):
        between_pass_offsets(truth, [(a, b), (b, a)])

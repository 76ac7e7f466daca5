"""mtls georef and mtls merge with pass alignment on a two-sided twin: QC, terminal, bad input."""

import dataclasses
import json
import shutil

import numpy as np
import pytest

import mtls.io as mio
from mtls.sim.compare import between_pass_offset
from mtls.sim.config import preset
from tests.conftest import run_mtls

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def twin(twin_factory):
    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, motion=dataclasses.replace(cfg.motion, sides=2))
    return twin_factory(cfg, 4, georeference=True).out_dir


def georef(twin, out, *extra, sides=(1, 2)):
    return run_mtls("georef", "--lidar", *[twin / f"side_{k}.pcap" for k in sides], "--gnss",
                    *[twin / f"side_{k}.nmea" for k in sides], "--rig", twin / "rig.toml", "-o", out,
                    "--gnss-crs", "EPSG:25831", *extra)


def test_georef_aligns_the_second_side_onto_the_first_and_says_so(twin, tmp_path):
    r = georef(twin, tmp_path / "row.las", "--align-passes")
    assert r.returncode == 0, r.stderr
    assert "pass alignment: aligned" in r.stdout and "pass 2: corrected by" in r.stdout
    qc = json.loads((tmp_path / "row.qc.json").read_text())
    al = qc["qc"]["alignment"]
    e = al["passes"][0]
    assert al["status"] == "aligned" and e["applied"] and e["overlap_points"] > 2000
    assert e["residual_after_m"] < e["residual_before_m"]
    # the HTML report and its Markdown twin: the alignment table, the same numbers as qc.json
    from mtls.report.build import build_report
    from tests.report.test_one_truth import html_tables, md_tables

    page, md = build_report(tmp_path)
    tables = html_tables(page)
    assert md_tables(md) == tables
    table = next(t for t in tables if t[0][0] == "pass")
    row = dict(zip(table[0], table[1], strict=True))
    assert row["corrected"] == "yes" and row["overlap points"] == f"{e['overlap_points']:,}"
    assert row["residual after cm"] == f"{e['residual_after_m'] * 100:.2f}"
    # bounded by the tracks' stated accuracy: the twin's GST says 14 mm and 20 mm
    assert e["bound_m"]["sigma_source"] == "gnss"
    assert e["bound_m"]["horizontal"] == pytest.approx(3 * np.sqrt(2) * 0.014, rel=0.01)
    assert qc["params"]["align_passes"] is True
    truth = mio.read(twin / "truth.las")
    row = mio.read(tmp_path / "row.las")
    src = row["point_source_id"]
    raw = [mio.read(twin / f"georef_side_{k}.las") for k in (1, 2)]
    np.testing.assert_allclose(row.xyz[src == 1], raw[0].xyz, atol=1e-4)  # the first pass is the reference
    before = between_pass_offset(raw[0], raw[1], truth)
    after = between_pass_offset(row[src == 1], row[src == 2], truth)
    # the twin's truth: the offset between the sides falls (this tiny twin, seed 4: 5.5 cm -> 2.8 cm, the height
    # 4.8 -> 1.3 cm; its one sparse tree leaves the across-row offset to thick trunks and apples, whose two faces
    # pull together: the across-row part is not corrected)
    assert after["offset_norm_m"] < 0.7 * before["offset_norm_m"]
    assert abs(after["offset_m"][2]) < 0.4 * abs(before["offset_m"][2])


def test_one_pass_and_a_pass_that_does_not_overlap(twin, tmp_path):
    r = georef(twin, tmp_path / "one.las", "--align-passes", sides=(1,))
    assert r.returncode == 0, r.stderr
    assert "nothing to align onto" in r.stderr and "pass alignment: one pass" in r.stdout
    qc = json.loads((tmp_path / "one.qc.json").read_text())["qc"]
    assert qc["alignment"]["status"] == "one pass"
    np.testing.assert_array_equal(mio.read(tmp_path / "one.las").xyz, mio.read(twin / "georef_side_1.las").xyz)
    # mtls merge of a pass and one 50 m away: a warning, the unaligned cloud, the reason printed
    side1 = mio.read(twin / "georef_side_1.las")
    far = side1.with_xyz(side1.xyz + [50.0, 0.0, 0.0])
    mio.write(far, tmp_path / "far.las")
    shutil.copy(twin / "georef_side_1.las", tmp_path / "near.las")
    r = run_mtls("merge", tmp_path / "near.las", tmp_path / "far.las", "-o", tmp_path / "m.las", "--align-passes")
    assert r.returncode == 0, r.stderr
    assert "too little overlap" in r.stderr and "pass 2: not corrected: too little overlap" in r.stdout
    m = mio.read(tmp_path / "m.las")
    np.testing.assert_allclose(m.xyz[m["point_source_id"] == 2], far.xyz, atol=1e-4)


def test_georef_on_fruit_with_too_few_of_them_says_so_and_leaves_the_cloud(twin, tmp_path):
    r = georef(twin, tmp_path / "row.las", "--align-passes", "--align-method", "spheres")
    assert r.returncode == 0, r.stderr
    qc = json.loads((tmp_path / "row.qc.json").read_text())["qc"]
    e = qc["alignment"]["passes"][0]
    assert qc["alignment"]["params"]["method"] == "spheres"
    # one tiny tree of 25 apples (measured: 11 of them paired between the sides, 20 needed): a warning, the reason
    # in the QC and on the terminal, and the second side as its GNSS placed it
    assert qc["alignment"]["status"] == "not aligned" and not e["applied"] and e["fruit_pairs"] < 20
    assert "too few fruit" in e["reason"] and "too few fruit" in r.stderr
    assert "pass 2: not corrected: too few fruit" in r.stdout
    row = mio.read(tmp_path / "row.las")
    np.testing.assert_allclose(row.xyz[row["point_source_id"] == 2], mio.read(twin / "georef_side_2.las").xyz,
                               atol=1e-4)

"""The digital twin: determinism, real file formats, georeferencing accuracy against its truth, fidelity gates."""

import dataclasses
import hashlib

import numpy as np
import pytest

import mtls.io as mio
from mtls.cli.main import main
from mtls.io.boxes import read_boxes_csv
from mtls.io.velodyne import read_velodyne
from mtls.pipeline.georef import georeference_files
from mtls.pipeline.twincheck import CALIBRATION_GATE, ablation_scores, calibration_gate, twin_trees
from mtls.sim.compare import georef_errors
from mtls.sim.config import load_twin_config, preset
from mtls.sim.twin import simulate


def digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def tiny(twin_factory):
    return twin_factory("tiny", 7)


def test_outputs_and_determinism(tiny, tmp_path):
    names = {p.name for p in tiny.out_dir.iterdir()}
    assert {"side_1.pcap", "side_1.nmea", "rig.toml", "truth_boxes.csv", "truth_apples.csv", "truth.las",
            "twin.json"} <= names
    again = simulate(preset("tiny"), 7, tmp_path / "again")
    assert digest(tiny.out_dir) == digest(again.out_dir)
    other = simulate(preset("tiny"), 8, tmp_path / "other")
    assert digest(other.out_dir)["side_1.pcap"] != digest(tiny.out_dir)["side_1.pcap"]


def test_pcap_is_a_real_vlp16_recording(tiny):
    rec = read_velodyne(tiny.out_dir / "side_1.pcap")
    assert rec.return_mode == "strongest" and rec.model_byte == 0x22 and rec.counts["dropped_packets"] == 0
    assert rec.positions and rec.positions[0].nmea.startswith("$GPRMC") and rec.positions[0].pps_status == 2
    vd = pytest.importorskip("velodyne_decoder")
    clouds = list(vd.read_pcap(str(tiny.out_dir / "side_1.pcap"), vd.Config(model=vd.Model.VLP16)))
    n_vd = sum(len(c[1]) for c in clouds)
    assert abs(n_vd - rec.cloud.n_points) / rec.cloud.n_points < 0.05


def test_truth_files(tiny):
    truth = mio.read(tiny.out_dir / "truth.las")
    assert set(np.unique(truth["classification"])) <= {2, 5, 64, 65}
    apples = truth["classification"] == 65
    assert (truth["apple_id"][apples] >= 0).all() and (truth["apple_id"][~apples] == -1).all()
    boxes = read_boxes_csv(tiny.out_dir / "truth_boxes.csv")
    assert len(boxes) == tiny.scene.n_apples
    inside = boxes.contains(truth.xyz[apples])
    assert (inside >= 0).mean() > 0.99


@pytest.mark.parametrize("offset_s", [0.0, 0.0123])
def test_georeferencing_matches_the_truth(tmp_path, offset_s):
    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, motion=dataclasses.replace(cfg.motion, clock_offset_s=offset_s))
    res = simulate(cfg, 3, tmp_path / "twin")
    out, _, qc = georeference_files(res.out_dir / "side_1.pcap", res.out_dir / "side_1.nmea",
                                    res.out_dir / "rig.toml", tmp_path / "geo.las", gnss_crs="EPSG:25831",
                                    time_offset_s="auto")
    # the twin's clock_offset_s is the LiDAR clock minus the GNSS clock: the convention of --time-offset too
    assert abs(qc["clock_offset"]["offset_s"] - offset_s) < 1e-3  # the QC recovers the offset within 1 ms
    assert qc["time_offset_s"] == qc["clock_offset"]["offset_s"]  # and 'auto' applies it
    err = georef_errors(mio.read(out), res.truth)
    assert err["matched_share"] > 0.9
    budget = np.hypot(res.counts["gnss_error_rms_m"]["1"], cfg.scanner.range_noise_m) + 0.005
    assert err["rms_3d_m"] <= budget, (err, budget)
    if offset_s:  # the true offset given by hand: the same cloud; its opposite: a worse one
        given, _, _ = georeference_files(res.out_dir / "side_1.pcap", res.out_dir / "side_1.nmea",
                                         res.out_dir / "rig.toml", tmp_path / "given.las", gnss_crs="EPSG:25831",
                                         time_offset_s=offset_s)
        assert georef_errors(mio.read(given), res.truth)["rms_3d_m"] <= budget
        wrong, _, _ = georeference_files(res.out_dir / "side_1.pcap", res.out_dir / "side_1.nmea",
                                         res.out_dir / "rig.toml", tmp_path / "wrong.las", gnss_crs="EPSG:25831",
                                         time_offset_s=-offset_s)
        # 2 x 12.3 ms off: no point's time is a true return's any more (the truth is matched by time)
        assert georef_errors(mio.read(wrong), res.truth)["matched_share"] == 0.0


def test_config_toml(tmp_path):
    p = tmp_path / "twin.toml"
    p.write_text('preset = "tiny"\n[scene]\napples_per_tree = 10\n[gnss]\ntau_s = 5.0\n')
    cfg = load_twin_config(p)
    assert cfg.scene.apples_per_tree == 10 and cfg.gnss.tau_s == 5.0 and cfg.scene.n_trees == 1
    p.write_text("[scene]\nnope = 1\n")
    with pytest.raises(ValueError, match="unknown key"):
        load_twin_config(p)


def test_cli_simulate(tmp_path):
    assert main(["-q", "simulate", "--preset", "tiny", "--seed", "2", "-o", str(tmp_path / "t")]) == 0
    assert (tmp_path / "t" / "side_1.pcap").is_file()


@pytest.mark.slow
def test_default_twin_fidelity_gates(paper_twin):
    """The paper-sized twin (seed 1): Table 1, Table 4 counts and the detector's band (issue 4, item 5)."""
    from mtls.pipeline.twincheck import run_checks

    res = run_checks(paper_twin(1), preset("paper"))
    assert all(v["ok"] for v in res["table1"].values()), res["table1"]
    assert res["points_per_tree_ok"], res["points_per_tree"]
    d = res["detection"]
    assert d["ok"], {k: (v["success_l"], v["success_id"], v["f1"]) for k, v in d.items() if k != "ok"}


def _calibration_scores(paper_twin, calibrated_model, name, test_seed=2):
    """Train on two trees of the seed-1 twin (once per orchard), score the three trees of a twin from another seed.

    Returns, for S+M2+FPr, the calibrated detector and it with the splitter and with the FP model switched
    off, per-tree F1, precision and recall; the trees; and the calibrated labels.
    """
    test_trees = twin_trees(paper_twin(test_seed, name), preset(name).scene.tree_spacing_m)
    rows, labels = ablation_scores(test_trees, calibrated_model(name))
    return rows, test_trees, labels


def _check_gate(rows, what):
    """The calibrated detector meets the gate on this row; with its splitter or FP model switched off, it does not."""
    print(f"{what}: F1 S+M2+FPr", rows["paper"]["f1"].round(3), "calibrated", rows["calibrated"]["f1"].round(3),
          "splitter off", rows["no_split"]["f1"].round(3), "FP model off", rows["no_fp"]["f1"].round(3),
          "; precision", {k: round(float(v["precision"].mean()), 3) for k, v in rows.items()})
    assert calibration_gate(rows["paper"], rows["calibrated"]), (CALIBRATION_GATE, rows)
    assert not calibration_gate(rows["paper"], rows["no_split"]), rows
    assert not calibration_gate(rows["paper"], rows["no_fp"]), rows


@pytest.mark.slow
@pytest.mark.parametrize("test_seed", [2, 3])
def test_calibrated_detector_on_unseen_twin_rows(paper_twin, calibrated_model, test_seed):
    """Issue 5, item 6, on the paper's orchard: rows from unseen seeds meet :data:`CALIBRATION_GATE`.

    Measured by benchmarks/quality_spread.py (S+M2+FPr -> calibrated per tree): seed 2 0.798/0.784/0.830 ->
    0.870/0.918/0.876; seed 3 0.833/0.849/0.788 -> 0.922/0.917/0.888; over seeds 2-6 the calibrated row mean
    is 0.847-0.909. The sphere fits of the calibrated detections give the LiDAR diameter; its error against
    the twin's truth is bounded.
    """
    import csv

    from mtls.sim.compare import sphere_size_errors

    rows, trees, labels = _calibration_scores(paper_twin, calibrated_model, "paper", test_seed)
    _check_gate(rows, f"paper twin seed {test_seed}")
    with (paper_twin(test_seed) / "truth_apples.csv").open() as fh:
        diameter = {int(r["id"]): float(r["diameter_m"]) for r in csv.DictReader(fh)}
    err = [sphere_size_errors(t.xyz, lab, b, diameter) for (t, b), lab in zip(trees, labels)]
    n = sum(e["n"] for e in err)
    mae = sum(e["mae_m"] * e["n"] for e in err) / n
    bias = sum(e["bias_m"] * e["n"] for e in err) / n
    print(f"sphere-fit diameter against the twin's truth: {n} fruit, MAE {1000 * mae:.1f} mm, "
          f"bias {1000 * bias:+.1f} mm")
    assert n > 200 and mae < 0.025 and abs(bias) < 0.02


@pytest.mark.slow
def test_calibrated_detector_on_another_orchard(paper_twin, calibrated_model):
    """Issue 5, item 6, on the "dense" orchard (denser foliage, smaller fruit, more fruit per cluster).

    Measured (seed 2): S+M2+FPr 0.788/0.731/0.774, calibrated 0.850/0.886/0.860; over seeds 2-6 the
    calibrated row mean is 0.784-0.867 (benchmarks/quality_spread.py).
    """
    rows, _, _ = _calibration_scores(paper_twin, calibrated_model, "dense")
    _check_gate(rows, "dense twin seed 2")


def test_imu_attitude_output_and_use(tmp_path):
    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, gnss=dataclasses.replace(cfg.gnss, imu=True))
    res = simulate(cfg, 5, tmp_path / "twin")
    imu = res.out_dir / "side_1.imu.csv"
    assert imu.read_text().startswith("time,roll_deg,pitch_deg,yaw_deg")
    out, _, qc = georeference_files(res.out_dir / "side_1.pcap", res.out_dir / "side_1.nmea", res.out_dir / "rig.toml",
                                    tmp_path / "geo.las", gnss_crs="EPSG:25831", imu=imu)
    assert qc["heading_source"] == "imu"
    err = georef_errors(mio.read(out), res.truth)
    assert err["rms_3d_m"] < np.hypot(res.counts["gnss_error_rms_m"]["1"], 0.01) + 0.01


def test_cli_presets_are_the_configs():
    import argparse

    from mtls.cli.simulate import add_parser
    from mtls.sim.config import PRESETS

    sub = argparse.ArgumentParser().add_subparsers()
    p = add_parser(sub)
    (action,) = [a for a in p._actions if "--preset" in a.option_strings]
    assert tuple(action.choices) == PRESETS

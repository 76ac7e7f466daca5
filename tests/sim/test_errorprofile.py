"""The error profile's classifier on a hand-built case: every cause known from the construction."""

import numpy as np

from mtls.cloud import Boxes
from mtls.evaluate.metrics import evaluate_points
from mtls.sim.errorprofile import classify_errors, incidence_cosine, repeat_noise

LEAF, APPLE = 5, 65


class Case:
    """Points added group by group, each with its truth and the detector's labels at every stage."""

    def __init__(self) -> None:
        self.rng = np.random.default_rng(3)
        self.cols: dict[str, list] = {k: [] for k in ("xyz", "apple", "cls", "pass", "bright", "inlier", "seg",
                                                       "split", "final")}

    def add(self, n, *, box=None, at=None, apple=-1, cls=APPLE, pas=1, bright=True, inlier=True, seg=-1,
            split=-1, final=-1):
        lo = np.array([10.0 * box, 0, 0]) if box is not None else np.asarray(at, float)
        self.cols["xyz"].append(lo + 0.1 + 0.8 * self.rng.random((n, 3)))
        for k, v in (("apple", apple), ("cls", cls), ("pass", pas), ("bright", bright), ("inlier", inlier),
                     ("seg", seg), ("split", split), ("final", final)):
            self.cols[k].append(np.full(n, v))

    def arrays(self):
        return {k: np.concatenate(v) for k, v in self.cols.items()}


def hand_built():
    c = Case()
    c.add(20, box=1, apple=1, pas=1, seg=0, split=0, final=10)  # apple 1 from pass 1 ...
    c.add(20, box=1, apple=1, pas=2, seg=1, split=1, final=11)  # ... and from pass 2: one duplicate
    c.add(20, box=2, apple=2, seg=2, split=2, final=12)  # apple 2: one DBSCAN cluster cut in two by K-means
    c.add(20, box=2, apple=2, seg=2, split=3, final=13)
    c.add(20, box=3, apple=3, seg=3, split=4, final=14)  # apple 3: two clusters of one pass
    c.add(20, box=3, apple=3, seg=4, split=5, final=15)
    c.add(20, at=(200, 0, 0), cls=LEAF, seg=5, split=6, final=16)  # bright leaves, no fruit
    c.add(10, box=4, apple=4, bright=False, inlier=False)  # apple 4: ten returns only
    c.add(30, box=5, apple=5, bright=False, inlier=False)  # apple 5: 30 returns, 5 bright
    c.add(5, box=5, apple=5, inlier=False)
    c.add(20, box=6, apple=6, inlier=False)  # apple 6: 30 bright returns, 10 past the outlier removal
    c.add(10, box=6, apple=6)
    c.add(20, box=7, apple=7, seg=6, split=7)  # apple 7: its cluster removed by the FP filter (split 7)
    c.add(20, box=8, apple=8, seg=7, split=8, final=17)  # apples 8 and 9 in one detection
    c.add(20, box=9, apple=9, seg=7, split=8, final=17)
    c.add(20, box=10, apple=10, seg=8, split=9, final=18)  # apple 10 under a detection of mostly leaves
    c.add(30, at=(300, 0, 0), cls=LEAF, seg=8, split=9, final=18)
    c.add(20, box=11, apple=11, seg=9, split=10, final=19)  # apple 11: found once (a true positive)
    a = c.arrays()
    ids = np.arange(1, 12)
    boxes = Boxes(ids, np.column_stack([10.0 * ids, np.zeros(11), np.zeros(11)]),
                  np.column_stack([10.0 * ids + 1, np.ones(11), np.ones(11)]))
    return a, boxes


def profile(a, boxes):
    return classify_errors(a["xyz"], boxes, apple_id=a["apple"], point_class=a["cls"], pass_id=a["pass"],
                           bright=a["bright"], inlier=a["inlier"], labels_segmentation=a["seg"],
                           labels_split=a["split"], labels=a["final"], removed_by={7: "psi"})


def test_each_error_gets_the_cause_it_was_built_with():
    a, boxes = hand_built()
    prof = profile(a, boxes)
    assert prof.fp_counts() == {"other_pass": 1, "kmeans_split": 1, "same_pass_fragment": 1, "neighbour": 0,
                                "no_fruit": 1, "fruit_with_leaves": 1, "unlabelled_fruit": 0, "thin": 0}
    causes = {m["apple"]: m["cause"] for m in prof.missed}
    assert {k: v for k, v in causes.items() if k not in (8, 9)} == {
        4: "few_returns", 5: "few_bright", 6: "outlier_removal", 7: "fp_filter", 10: "diluted"}
    assert sorted(v for k, v in causes.items() if k in (8, 9)) == ["in_other_detection"]  # one of the two
    assert [m["removed_by"] for m in prof.missed if m["apple"] == 7] == ["psi"]
    assert prof.miss_counts()["other"] == 0


def test_counts_are_the_scorers():
    a, boxes = hand_built()
    prof = profile(a, boxes)
    s = evaluate_points(a["xyz"], a["final"], boxes)
    # by construction: apples 1, 2, 3, 11 and one of 8/9 identified; FP_L: detections 16 and 18; three duplicates
    assert (s.tp_id, s.fp_l, s.multi_detections) == (5, 2, 3)
    assert (prof.tp_id, prof.fp_l, prof.multi_detections, prof.fp_id) == (s.tp_id, s.fp_l, s.multi_detections,
                                                                         s.fp_id)
    assert len(prof.false_positives) == s.fp_id and len(prof.missed) == s.gt - s.tp_id
    seen = {m["apple"]: m for m in prof.apples}
    assert seen[1]["returns_per_pass"] == {1: 20, 2: 20} and seen[5]["bright"] == 5


def test_incidence_on_a_sphere_seen_square_on_and_at_the_rim():
    # a sphere at the origin seen from the pass y = -2.4 at its height: its nearest point square on (cos 1), its
    # top almost at right angles (the ray rises 0.04 m over 2.4 m); a laser 15° ahead of the scan plane: cos 15°
    c = np.zeros((3, 3))
    q = np.array([[0, -0.04, 0], [0, 0, 0.04], [0, -0.04, 0]])
    cos = incidence_cosine(q, c, [0, 0, 15], [-2.4, -2.4, -2.4], [1, 1, 1], 0.0)
    assert np.allclose(cos, [1.0, 0.04 / np.hypot(2.4, 0.04), np.cos(np.deg2rad(15))], atol=1e-12)


def test_repeat_noise_of_a_hand_built_recording():
    # one laser, two rotations of a still wall 2 m away: the same 50 azimuths, reflectance 50 ± 3 in turn, so
    # the pairs differ by +6 and -6 (sd of the differences 6, per return 6 / √2); a 51st return moved 5 cm: no pair
    az = np.r_[np.arange(50) * 0.2, 20.0]
    e = np.where(np.arange(51) % 2 == 0, 3.0, -3.0)
    rows = dict(laser_id=np.zeros(102), azimuth_deg=np.r_[az, az + 0.01], frame=np.r_[np.zeros(51), np.ones(51)],
                range_m=np.r_[np.full(51, 2.0), np.full(50, 2.0), 2.05], reflectance=np.r_[50 + e, 50 - e])
    out = repeat_noise(**rows)
    assert out["pairs"] == 50
    assert abs(out["sd"] - 6 / np.sqrt(2)) < 1e-12 and abs(out["sd_mad"] - 1.4826 * 6 / np.sqrt(2)) < 1e-12
    (band,) = [b for b in out["by_level"] if b["n"]]
    assert (band["lo"], band["n"]) == (40.0, 50) and abs(band["relative"] - 6 / np.sqrt(2) / 50) < 1e-12


def test_repeat_noise_of_the_grap_recording_is_veloviews(realdata):
    """The real VLP-16 standing still (GRAP sample, frames 0 and 1): mtls's decode and VeloView's export give the
    same pairs and the same noise, a few reflectance units, far below the 13 units the scene's returns spread."""
    import csv
    import gzip

    from mtls.io.velodyne import read_velodyne_cloud

    c = read_velodyne_cloud(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap")
    c = c[c["frame"] <= 1]
    ours = repeat_noise(c["laser_id"], c["azimuth_deg"], c["range_m"], c["reflectance"], c["frame"])
    cols: dict[str, list] = {"laser_id": [], "azimuth": [], "distance_m": [], "intensity": [], "frame": []}
    for f in (0, 1):
        with gzip.open(realdata / "grap_mtls" / "veloview_csv" / f"frame_{f:04d}.csv.gz", "rt") as fh:
            for r in csv.DictReader(fh):
                for k in ("laser_id", "azimuth", "distance_m", "intensity"):
                    cols[k].append(float(r[k]))
                cols["frame"].append(f)
    vv = {k: np.array(v) for k, v in cols.items()}
    theirs = repeat_noise(vv["laser_id"], vv["azimuth"] / 100.0, vv["distance_m"], vv["intensity"], vv["frame"])
    # VeloView's azimuths are rounded to 0.01°: a few pairs at the 0.05° limit differ
    assert theirs["pairs"] > 3000 and abs(ours["pairs"] - theirs["pairs"]) < 0.01 * theirs["pairs"]
    assert abs(ours["sd"] - theirs["sd"]) < 0.02
    assert 1.0 < ours["sd"] < 4.0


def test_blush_adds_its_amplitude_on_the_bright_side_and_takes_it_on_the_other():
    """R = (albedo + blush · n·b) · cos^k with the noises and the albedo spread at 0: +blush facing b, -blush away
    from it, nothing at right angles; a large outward bias turns b onto the outward vector."""
    import dataclasses

    from mtls.sim.config import ScannerConfig
    from mtls.sim.scanner import blush_direction, reflectance_model

    cfg = dataclasses.replace(ScannerConfig(), apple_albedo_pct=50.0, apple_albedo_sd_pct=0.0, apple_rel_noise=0.0,
                              abs_noise_pct=0.0, apple_minnaert_k=0.0, apple_blush_pct=20.0)
    obj = np.array([3, 3, 3, 8])
    b = blush_direction(obj, 11)
    assert np.allclose(np.linalg.norm(b, axis=1), 1.0) and not np.allclose(b[0], b[3])
    side = np.cross(b[0], [0.0, 0.0, 1.0])
    normals = np.array([b[0], -b[0], side / np.linalg.norm(side), b[3]])
    r = reflectance_model(np.full(4, APPLE), obj, np.ones(4), cfg, np.random.default_rng(0), 11, normals)
    assert r.tolist() == [70.0, 30.0, 50.0, 70.0]
    out = np.tile([0.0, 1.0, 0.0], (4, 1))
    assert np.allclose(blush_direction(obj, 11, out, 1e9), out)
    assert reflectance_model(np.full(4, APPLE), obj, np.ones(4), dataclasses.replace(cfg, apple_blush_pct=0.0),
                             np.random.default_rng(0), 11).tolist() == [50.0] * 4


def test_paper_skin_is_the_paper_twin_with_the_documented_scanner():
    import dataclasses

    from mtls.sim.config import PAPER_SKIN, preset

    paper, skin = preset("paper"), preset("paper-skin")
    assert paper.scanner.apple_blush_pct == 0.0 and paper.scanner.apple_rel_noise == 0.32
    assert skin.scanner == dataclasses.replace(paper.scanner, **PAPER_SKIN)
    assert (skin.scene, skin.motion, skin.gnss) == (paper.scene, paper.motion, paper.gnss)
    assert PAPER_SKIN == {"apple_rel_noise": 0.15, "apple_blush_pct": 20.0, "apple_blush_outward": 1.5,
                          "apple_albedo_pct": 52.0}

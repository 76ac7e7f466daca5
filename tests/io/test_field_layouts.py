"""Issue 14, item 6: the field's own layouts, each on a small file written in that layout.

- LFuji-air: a tree's point cloud as headerless text ``x y z reflectance extra`` and its ground truth as a
  folder with one text file per apple (the points of the apple's box corners); the paper's evaluation
  (mtls detect, then mtls evaluate against the folder) gives the scores the boxes give directly.
- The GRAP rig's track text: tab-separated UTC ``hhmmss.ss``, PC clock, E, N, h, PC clock.
"""

import datetime as dt
import json

import numpy as np

import mtls.io as mio
from mtls.cluster.detect import detect
from mtls.evaluate.metrics import evaluate_points
from mtls.io.gnss import read_gnss
from tests.cluster.scene import apple_scene
from tests.conftest import run_mtls


def cli(*args):
    return run_mtls(*args)


def test_lfuji_air_cloud_and_ground_truth_folder_through_detect_and_evaluate(tmp_path):
    cloud, truth = apple_scene(seed=51, n_apples=20, pairs=4, leaves=20_000)
    tree = tmp_path / "Fuji_tree3.txt"  # x y z R(%) and one more column, no header, as LFuji-air
    r = np.asarray(cloud["reflectance"], np.float64)
    tree.write_text("".join(f"{x:.4f} {y:.4f} {z:.4f} {v:.2f} 0\n" for (x, y, z), v in zip(cloud.xyz, r)))
    gt = tmp_path / "ground_truth" / "Fuji_tree3"
    gt.mkdir(parents=True)
    for i, lo, hi in zip(truth.ids, truth.min_xyz, truth.max_xyz):  # one file per apple: its box's two corners
        (gt / f"apple_{i + 1:03d}.txt").write_text(f"{lo[0]:.4f} {lo[1]:.4f} {lo[2]:.4f}\n"
                                                   f"{hi[0]:.4f} {hi[1]:.4f} {hi[2]:.4f}\n")
    assert cli("-q", "detect", tree, "-o", tmp_path / "out").returncode == 0
    scores = tmp_path / "scores.json"
    run = cli("evaluate", tmp_path / "out" / "Fuji_tree3.labels.las", "--truth", gt, "-o", scores)
    assert run.returncode == 0, run.stderr
    got = json.loads(scores.read_text())
    # the detector on the text cloud, scored in memory against the scene's own boxes (to the 0.1 mm the files hold)
    from mtls.cloud import Boxes

    mem = mio.read(tree)
    assert mem.n_points == cloud.n_points and np.abs(mem.xyz - cloud.xyz).max() < 6e-5
    boxes = Boxes(truth.ids + 1, np.round(truth.min_xyz, 4), np.round(truth.max_xyz, 4))
    want = evaluate_points(mem.xyz, detect(mem).labels, boxes)
    assert got["gt"] == 20 and (got["tp_id"], got["fp_id"], got["tp_l"], got["fp_l"]) == \
        (want.tp_id, want.fp_id, want.tp_l, want.fp_l)
    assert got["f1"] > 0.8  # the scene's apples are found


def test_grap_track_text(tmp_path):
    p = tmp_path / "GNSS_Track_data.txt"  # the layout of the GRAP sample: no header, tabs, hhmmss.ss without zeros
    p.write_text("80150.95000000\t100204.86118031\t288334.55000000\t4615913.83800000\t283.90800000\t100204.94418478\n"
                 "80151.10000000\t100205.01118851\t288334.55000000\t4615913.83900000\t283.91000000\t100205.14419603\n"
                 "235959.90000000\t15959.90000000\t288334.60000000\t4615914.00000000\t284.00000000\t15959.95000000\n"
                 "0.10000000\t20000.10000000\t288334.70000000\t4615914.10000000\t284.10000000\t20000.15000000\n")
    tr = read_gnss(p, date=dt.date(2018, 8, 1))  # the layout is recognised by itself
    # by hand: 08:01:50.95 UTC on 2018-08-01 in GPS seconds = Unix time - 315964800 + 18 leap seconds
    unix = dt.datetime(2018, 8, 1, 8, 1, 50, 950000, tzinfo=dt.timezone.utc).timestamp()
    assert abs(tr.time_s[0] - (unix - 315964800 + 18)) < 1e-6
    assert abs(tr.time_s[1] - tr.time_s[0] - 0.15) < 1e-6
    assert abs(tr.time_s[3] - tr.time_s[2] - 0.2) < 1e-6  # across midnight UTC: the next day
    np.testing.assert_array_equal(tr.xyz[0], [288334.55, 4615913.838, 283.908])
    assert str(tr.crs.to_epsg()) == "25831"
    # the PC clock (local time, UTC+2) becomes the host time: 10:02:04.86 local is 13.91 s after the fix
    assert abs(tr.host_time_s[0] - (unix + 13.91118031)) < 1e-6

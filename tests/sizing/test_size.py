"""Issue 15, items 3 and 8: fruit diameters from masks matched to the LiDAR fruit, ``mtls size``.

The twin is the paper's first side with the ``paper-camera`` camera (960 x 1280, fx 700 px): georeferenced,
detected (S+M2+FPr) and sized with the true masks, then compared with the true diameters of the apples the
detections sit on (nearest true centre within 5 cm). Measured (seed 2): 212 fruit, MAE 1.27 mm, MBE -0.89 mm
(the seed paper: 2.93 mm with RGB-D at visibility > 60 %); chromaticity masks 104 fruit, MAE 4.08 mm.
"""


import numpy as np
import pytest
from scipy.spatial import cKDTree

from mtls.errors import DataFormatError
from mtls.sim.camera import _sphere_mask
from mtls.sim.config import preset
from mtls.sizing.silhouette import diameter_from_silhouette, diameter_pinhole, silhouette_area
from mtls.sizing.size import fit_correction
from tests.conftest import run_mtls
from tests.sizing.conftest import CAMERA_OFFSET_S as OFFSET


def cli(*args):
    return run_mtls(*args)


def first_side(d, frames):
    """mtls size's inputs for the first side: its detections, camera folder and track, the clock offset."""
    return ["--detections", d / "det" / "georef_side_1.detections.csv", "--frames", frames, "--gnss",
            d / "side_1.nmea", "--time-offset", OFFSET]


def test_silhouette_area_is_the_rendered_one():
    """The ellipse's area against the renderer's ray-sphere pixel count, on the axis and 40 degrees off it;
    inverted, the diameter comes back within the pixels' quantisation."""
    cam = preset("paper-camera").camera
    for cc in ([0.0, 0.0, 2.4], [0.8, 0.5, 2.0], [1.2, -1.2, 2.0], [0.2, 0.1, 3.1]):
        cc = np.array(cc)
        r0, c0, mask = _sphere_mask(cc, 0.0385, cam)
        assert 0 < r0 and 0 < c0 and r0 + mask.shape[0] < cam.height_px and c0 + mask.shape[1] < cam.width_px
        area = silhouette_area(0.0385, cc) * cam.fx_px * cam.fy_px
        assert mask.sum() == pytest.approx(area, rel=0.02)
        assert diameter_from_silhouette(mask.sum(), cc, cam.fx_px, cam.fy_px) == pytest.approx(0.077, abs=0.0015)
    # the pinhole formula on the axis: the seed's, within 2 %; 40 degrees off it: 20 % large
    on, off = np.array([0.0, 0.0, 2.4]), np.array([1.3, -1.3, 2.2])
    a_on, a_off = (silhouette_area(0.0385, c) * 700 * 700 for c in (on, off))
    assert diameter_pinhole(a_on, 2.4, 700) == pytest.approx(0.077, rel=0.02)
    assert diameter_pinhole(a_off, np.linalg.norm(off), 700) > 1.2 * 0.077


def test_diameter_metrics_by_hand():
    """Estimates 72, 80, 75 mm of fruit 70, 80, 78 mm: errors +2, 0, -3 mm."""
    from mtls.sizing.metrics import diameter_metrics

    m = diameter_metrics([0.072, 0.080, 0.075, np.nan], [0.070, 0.080, 0.078, 0.077])
    assert m["n"] == 3 and m["mae_mm"] == pytest.approx(5 / 3) and m["mbe_mm"] == pytest.approx(-1 / 3)
    assert m["mape_pct"] == pytest.approx(100 * (2 / 70 + 3 / 78) / 3)
    assert m["rmse_mm"] == pytest.approx(np.sqrt(13 / 3))
    assert m["r2"] == pytest.approx(1 - 13e-6 / (0.070 ** 2 + 0.080 ** 2 + 0.078 ** 2 - 3 * (0.228 / 3) ** 2))


def test_correction_factor():
    est = np.array([0.070, 0.072, np.nan, 0.069, 0.075])
    meas = est * 1.05
    meas[4] = 0.2  # one bad measurement does not move the median
    assert fit_correction(est, meas) == pytest.approx(1.05)


@pytest.fixture(scope="module")
def sized(camera_twin):
    d = camera_twin
    r = cli("size", "--detections", d / "det" / "georef_side_1.detections.csv", "--frames", d / "camera_1", "--gnss",
            d / "side_1.nmea", "--cloud", d / "det" / "georef_side_1.labels.las", "--segment", "chromaticity",
            "--time-offset", OFFSET, "-o", d / "sizes.csv")
    assert r.returncode == 0, r.stderr
    return d, r.stdout


def _errors(d, csv, column="diameter_mask_m"):
    sz = np.genfromtxt(csv, delimiter=",", names=True)
    tr = np.genfromtxt(d / "truth_apples.csv", delimiter=",", names=True)
    dist, idx = cKDTree(np.column_stack([tr["x_m"], tr["y_m"], tr["z_m"]])).query(
        np.column_stack([sz["x_m"], sz["y_m"], sz["z_m"]]))
    e = (sz[column] - tr["diameter_m"][idx])[dist < 0.05]
    return e[np.isfinite(e)], sz


def test_true_masks_with_lidar_depth(sized):
    d, out = sized
    e, sz = _errors(d, d / "sizes.csv")
    assert e.size > 150
    assert np.abs(e).mean() <= 0.0025, (np.abs(e).mean(), e.mean())
    from mtls.sizing.metrics import diameter_metrics

    tr = np.genfromtxt(d / "truth_apples.csv", delimiter=",", names=True)
    dist, idx = cKDTree(np.column_stack([tr["x_m"], tr["y_m"], tr["z_m"]])).query(
        np.column_stack([sz["x_m"], sz["y_m"], sz["z_m"]]))
    m = diameter_metrics(sz["diameter_mask_m"], np.where(dist < 0.05, tr["diameter_m"][idx], np.nan))
    # measured: MAE 1.27 mm, MBE -0.89, MAPE 1.6 %, RMSE 1.78 mm, R² 0.91 (212 fruit)
    assert m["n"] == e.size and m["mae_mm"] == pytest.approx(np.abs(e).mean() * 1e3)
    assert m["rmse_mm"] < 2.5 and m["mape_pct"] < 3.5 and m["r2"] > 0.8
    assert (sz["visibility"][np.isfinite(sz["diameter_mask_m"])] >= 0.6).all()
    assert (sz["n_frames"][np.isfinite(sz["diameter_mask_m"])] >= 1).all()
    assert "fruit sized from" in out
    prov = (d / "sizes.json").read_text()
    assert '"command": "size"' in prov and "sha256" in prov and '"min_visibility": 0.6' in prov


def test_chromaticity_masks(sized):
    """Item 4: r-g chromaticity masks, thresholds calibrated on the middle frame's true masks, single fruit by
    the shape area factor; sized as the true masks are. MAE <= 5 mm (measured 4.08 mm, 104 fruit)."""
    import json

    d, _ = sized
    e, _ = _errors(d, d / "sizes.csv", "diameter_chromaticity_m")
    assert e.size > 80 and np.abs(e).mean() <= 0.005, (e.size, np.abs(e).mean())
    cal = json.loads((d / "sizes.json").read_text())["summary"]["chromaticity_calibration"]
    assert cal["pixel_f1"] > 0.9 and cal["frame"] == "frame_0010.png"


def test_segmentation_by_hand():
    """Two red discs on green: one whole (SAF ~1, single), one cut by a green bar into a bite (SAF < 0.75);
    the thresholds fitted on the image's own truth."""
    from mtls.sizing.chromaticity import calibrate_thresholds, segment

    img = np.zeros((120, 200, 3), np.uint8)
    img[:] = (50, 140, 40)
    yy, xx = np.mgrid[:120, :200]
    a = (xx - 50) ** 2 + (yy - 60) ** 2 <= 20 ** 2
    b = ((xx - 140) ** 2 + (yy - 60) ** 2 <= 20 ** 2) & ~((xx > 128) & (xx < 152) & (yy < 62))
    img[a | b] = (190, 40, 35)
    t1, t2, f1 = calibrate_thresholds(img, a | b)
    assert f1 == 1.0
    regions = sorted(segment(img, t1, t2), key=lambda r: r.centroid_px[0])
    assert len(regions) == 2
    whole, bitten = regions
    assert whole.single and whole.major_px == pytest.approx(40, abs=1.5) and whole.area_px == pytest.approx(a.sum(),
                                                                                                            rel=0.03)
    assert not bitten.single


def test_scanline_sizing_against_the_sphere_fit(sized):
    """Item 5: the scan-line chords' 0.9 quantile (measured MAE 9.8 mm, MBE -8.8 mm) beats the RANSAC sphere fit
    of the same fruit (32.7 mm); a correction factor fitted on 10 measured fruit takes most of the bias away."""
    d, _ = sized
    scan, sz = _errors(d, d / "sizes.csv", "diameter_scanline_m")
    sphere, _ = _errors(d, d / "sizes.csv", "diameter_sphere_m")
    assert scan.size > 150 and np.abs(scan).mean() < 0.5 * np.abs(sphere).mean() and np.abs(scan).mean() < 0.015
    tr = np.genfromtxt(d / "truth_apples.csv", delimiter=",", names=True)
    dist, idx = cKDTree(np.column_stack([tr["x_m"], tr["y_m"], tr["z_m"]])).query(
        np.column_stack([sz["x_m"], sz["y_m"], sz["z_m"]]))
    est, true = sz["diameter_scanline_m"], np.where(dist < 0.05, tr["diameter_m"][idx], np.nan)
    known = np.flatnonzero(np.isfinite(est) & np.isfinite(true))
    factor = fit_correction(est[known[:10]], true[known[:10]])
    rest = known[10:]
    assert 1.02 < factor < 1.3
    assert np.abs(est[rest] * factor - true[rest]).mean() < np.abs(est[rest] - true[rest]).mean() - 0.002


def test_pinhole_model_is_worse_on_a_wide_camera(sized):
    d, _ = sized
    r = cli("-q", "size", *first_side(d, d / "camera_1"),
            "--model", "pinhole", "-o", d / "pinhole.csv")
    assert r.returncode == 0, r.stderr
    sphere, _ = _errors(d, d / "sizes.csv")
    pinhole, _ = _errors(d, d / "pinhole.csv")
    assert np.abs(pinhole).mean() > 1.5 * np.abs(sphere).mean() and pinhole.mean() > 0.002


def test_label_images_and_bad_inputs(sized, tmp_path):
    d, _ = sized
    cam = d / "camera_1"
    # label images (ids > 0) in a folder of their own: visible masks only
    masks = tmp_path / "labels"
    masks.mkdir()
    frames = sorted(cam.glob("frame_*.npz"))
    for f in frames:
        np.save(masks / f.name.replace(".npz", ".npy"), np.load(f)["modal"].astype(np.int64) + 1)
    r = cli("-q", "size", *first_side(d, cam), "--masks", masks,
            "-o", tmp_path / "labels.csv")
    assert r.returncode == 0, r.stderr
    sz = np.genfromtxt(tmp_path / "labels.csv", delimiter=",", names=True)
    ok = np.isfinite(sz["diameter_mask_m"])
    assert ok.sum() > 100 and (sz["visibility"][ok] == 1).all()
    # a mask of the wrong size names its file
    np.save(masks / frames[0].name.replace(".npz", ".npy"), np.zeros((10, 10), np.int64))
    r = cli("-q", "size", *first_side(d, cam), "--masks", masks,
            "-o", tmp_path / "bad.csv")
    assert r.returncode == 2 and frames[0].name.replace(".npz", ".npy") in r.stderr and "960 x 1280" in r.stderr
    # a camera file without frame times
    bad = tmp_path / "camera.toml"
    bad.write_text("\n".join(line for line in (cam / "camera.toml").read_text().splitlines()
                             if not line.startswith(("[frames]", "time_gps_s"))) + "\n")
    r = cli("-q", "size", *first_side(d, cam), "--camera", bad,
            "-o", tmp_path / "bad.csv")
    assert r.returncode == 2 and "camera.toml" in r.stderr and "frame times" in r.stderr
    with pytest.raises(DataFormatError, match="frames"):
        from mtls.pipeline.frames import load_frames
        from mtls.pipeline.rigfiles import load_camera_toml

        load_frames(cam, [0.0], load_camera_toml(cam / "camera.toml")[0])


def test_sizes_in_the_report(sized):
    """Item 5 and 7's report: a table per sizes file (fruit, mean and spread per method, each against the masks')
    and the plot of every method against the masks."""
    d, _ = sized
    r = cli("-q", "report", d, "-o", d / "report.html", "--markdown", d / "report.md")
    assert r.returncode == 0, r.stderr
    md = (d / "report.md").read_text()
    assert "## Fruit sizes" in md and "| scanline |" in md and "| chromaticity |" in md
    # the twin's truth beside the sizes: the metrics table, the masks' MAE as test_true_masks_with_lidar_depth's
    truth_part = md.split("### sizes.csv", 1)[1].split("Against the true diameters", 1)[1]
    row = next(line for line in truth_part.splitlines() if line.startswith("| mask |"))
    e, _ = _errors(d, d / "sizes.csv")
    assert float(row.split("|")[3]) == pytest.approx(np.abs(e).mean() * 1e3, abs=0.01)
    assert "Diameters by method against the masks'" in (d / "report.html").read_text()
    part = md.split("### sizes.csv", 1)[1]
    row = next(line for line in part.splitlines() if line.startswith("| mask |"))
    assert float(row.split("|")[3]) == pytest.approx(76.0, abs=3.0)  # the paper's 77 mm Fuji
    if "### pinhole.csv" in md:  # the pinhole model's run of the test above reads large on this camera
        row = next(line for line in md.split("### pinhole.csv", 1)[1].splitlines() if line.startswith("| mask |"))
        assert float(row.split("|")[3]) > 80


def test_coco_rle_masks_size_as_the_twin_masks(sized, tmp_path):
    """Item 3: the twin's masks written as COCO annotations (pycocotools' compressed RLE, the visible mask as
    ``segmentation``, the whole as ``amodal_segmentation``) give the same diameters as the npz masks; a polygon
    decodes to its area; a mask of another size names the file."""
    import json

    from mtls.io.masks import read_coco_json
    from mtls.sizing.coco import coco_masks, encode_rle
    from mtls.sizing.masks import unpack_masks

    d, _ = sized
    cam = d / "camera_1"
    images, anns = [], []
    for k, f in enumerate(sorted(cam.glob("frame_*.npz"))):
        z = np.load(f)
        modal = z["modal"]
        images.append({"id": k, "file_name": f"images/{f.stem}.png", "width": 960, "height": 1280})
        for m in unpack_masks(z):
            vis = modal == m.fruit_id
            anns.append({"id": len(anns), "image_id": k, "category_id": 1, "segmentation": encode_rle(vis),
                         "amodal_segmentation": encode_rle(m.full(modal.shape))})
    coco = tmp_path / "masks.json"
    coco.write_text(json.dumps({"images": images, "annotations": anns, "categories": [{"id": 1, "name": "apple"}]}))
    r = cli("-q", "size", *first_side(d, cam), "--masks", coco,
            "-o", tmp_path / "coco.csv")
    assert r.returncode == 0, r.stderr
    a = np.genfromtxt(d / "sizes.csv", delimiter=",", names=True)
    b = np.genfromtxt(tmp_path / "coco.csv", delimiter=",", names=True)
    np.testing.assert_array_equal(a["diameter_mask_m"], b["diameter_mask_m"])
    np.testing.assert_array_equal(a["n_frames"], b["n_frames"])
    # a polygon: the 10 x 20 px rectangle covers 200 pixels
    poly = tmp_path / "poly.json"
    poly.write_text(json.dumps({"images": [{"id": 1, "file_name": "frame_0000.png", "width": 64, "height": 48}],
                                "annotations": [{"image_id": 1, "segmentation": [[10, 5, 30, 5, 30, 15, 10, 15]]}]}))
    modal, whole = coco_masks(read_coco_json(poly), 64, 48, path=poly)["frame_0000"]
    assert (modal == 0).sum() == 200 and whole[0].area_px == 200
    with pytest.raises(DataFormatError, match="poly.json.*64 x 48 px; the camera's is 960 x 1280"):
        coco_masks(read_coco_json(poly), 960, 1280, path=poly)

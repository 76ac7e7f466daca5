"""HTML reports rendered by a real browser (headless Chromium): every plot drawn, the 3D canvas there, no JavaScript
error, a screenshot that is not blank; one test per kind of output folder (pipeline, georef, detect, evaluate,
steps, sweep)."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

import mtls
import mtls.io as mio
from tests.cluster.scene import apple_scene
from tests.conftest import run_mtls


def cli(*args, cwd=None):
    return run_mtls(*args, cwd=cwd)


def _chromium(browser, *args, timeout=120):
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--hide-scrollbars",
             "--no-first-run", "--virtual-time-budget=15000", "--enable-logging=stderr", "--v=0"]
    return subprocess.run([browser, *flags, *args], capture_output=True, text=True, timeout=timeout)


def render(browser, page: Path, tmp_path: Path):
    """(DOM after the scripts ran, the browser's log, the screenshot of the first figure's area as an array)."""
    url = page.resolve().as_uri()
    dom = _chromium(browser, "--dump-dom", url)
    assert dom.returncode == 0, dom.stderr[-2000:]
    shot = tmp_path / f"{page.parent.name}.png"
    r = _chromium(browser, "--window-size=1400,900", f"--screenshot={shot}", url)
    assert r.returncode == 0 and shot.is_file(), r.stderr[-2000:]
    from PIL import Image

    return dom.stdout, dom.stderr + r.stderr, np.asarray(Image.open(shot).convert("RGB"), dtype=np.float64)


def check_page(browser, page: Path, tmp_path: Path, *, titles: list[str], view3d: bool) -> str:
    assert page.is_file() and page.stat().st_size < 20e6
    text = page.read_text()
    assert "<script src=" not in text and "http://" not in text.split("<script>", 2)[0]  # nothing fetched
    dom, log, img = render(browser, page, tmp_path)
    body = dom[dom.index("<body"):dom.index(">", dom.index("<body"))]
    n = int(body.split('data-plots="')[1].split('"')[0])
    assert n >= len(titles) and f'data-plots-drawn="{n}"' in body, body
    assert 'data-js-errors="0"' in body, dom[dom.index('id="js-errors"'):][:500]
    assert "Uncaught" not in log and "SyntaxError" not in log
    assert dom.count("js-plotly-plot") >= n  # plotly turned every plot div into a plot
    for t in titles:
        assert f'data-title="{t}' in dom, t
    if view3d:  # the 3D view: a WebGL canvas inside the view's element
        view = dom[dom.index('id="view3d"'):]
        assert "<canvas" in view[:20000]
    assert img.shape[:2] == (900, 1400)
    assert img.std() > 10  # not blank
    plot = img[450:900, 50:1350]  # the first figure sits in the lower half of the first screen
    assert len(np.unique(plot.reshape(-1, 3), axis=0)) > 20 and plot.std() > 5  # the plot area is not one colour
    return dom


@pytest.fixture(scope="module")
def pipeline_out(tmp_path_factory, twin_factory):
    twin = twin_factory("tiny", 4).out_dir  # shared with the pipeline tests: read only
    assert (twin / "side_1.pcap").is_file()
    toml = tmp_path_factory.mktemp("pipeline") / "p.toml"
    toml.write_text(f'out = "out"\n[input]\nlidar = ["{twin}/side_1.pcap"]\ngnss = ["{twin}/side_1.nmea"]\n'
                    f'rig = "{twin}/rig.toml"\ntruth = "{twin}/truth_boxes.csv"\n[georef]\ntime_offset_s = "auto"\n'
                    f'[steps]\nenabled = true\n[evaluate]\nmin_truth_points = 5\n')
    r = cli("run", toml)
    assert r.returncode == 0, r.stderr
    return toml.parent / "out"


def test_pipeline_report(browser, pipeline_out, tmp_path):
    page = pipeline_out / "report.html"
    dom = check_page(browser, page, tmp_path,
                     titles=["Detections per input", "F1 per step", "Trajectory over the cloud",
                             "Reflectance per class", "V against P", "Detections over the cloud"],
                     view3d=True)
    assert 'id="scores-table"' in dom and 'id="steps-table"' in dom and 'id="qc-table"' in dom


def test_georef_detect_evaluate_steps_reports(browser, pipeline_out, tmp_path):
    for sub, titles, view3d in (("georef", ["Trajectory over the cloud"], False),
                                ("detect", ["Detections per input", "V against P", "Reflectance per class"], True),
                                ("evaluate", [], False), ("steps", ["F1 per step"], False)):
        out = tmp_path / f"{sub}.html"
        r = cli("report", pipeline_out / sub, "-o", out)
        assert r.returncode == 0, r.stderr
        if titles:
            check_page(browser, out, tmp_path, titles=titles, view3d=view3d)
        else:  # the scores alone: a table, no plot
            assert 'id="scores-table"' in out.read_text()
        if sub == "detect":  # no orchard tables in a detect folder: the report says so and finds no trees itself
            text = out.read_text()
            assert "No per-tree counts: this folder holds no tables of mtls orchard" in text
            assert 'data-title="Fruit per tree' not in text


def test_sweep_report(browser, tmp_path):
    for s in (41, 42):
        c, b = apple_scene(seed=s, n_apples=20, pairs=5, leaves=20_000)
        mio.write(c, tmp_path / f"t{s}.las")
        mtls.write_boxes(b, tmp_path / f"t{s}.csv")
    r = cli("sweep", tmp_path / "t41.las", tmp_path / "t42.las", "--truth", tmp_path / "t41.csv", tmp_path / "t42.csv",
            "-o", tmp_path / "sweep", "--param", "detect.reflectance_min_pct=50:70:10", "--param", "split=m1,m2",
            "--workers", "1")
    assert r.returncode == 0, r.stderr
    dom = check_page(browser, tmp_path / "sweep" / "report.html", tmp_path,
                     titles=["Metrics against detect.reflectance_min_pct", "Metrics against split",
                             "Precision-recall front"], view3d=False)
    assert 'id="sweep-table"' in dom and '<tr class="best">' in dom


def test_the_fallback_images_show_without_scripts(pipeline_out):
    text = (pipeline_out / "report.html").read_text()
    text = text[text.index("</head>"):]  # the page's own elements (plotly.js, inlined in the head, has images too)
    n_plots = text.count('<div class="plot')
    assert n_plots >= 6 and text.count('<img class="fallback"') == n_plots
    assert text.count('src="data:image/png;base64,') == n_plots


def test_a_folder_without_results_or_of_an_older_format_is_a_usage_error(tmp_path):
    (tmp_path / "empty").mkdir()
    r = cli("report", tmp_path / "empty")
    assert r.returncode == 2 and "no mtls results" in r.stderr and "empty" in r.stderr
    old = tmp_path / "old"
    old.mkdir()
    (old / "sweep.json").write_text(json.dumps({"format": "mtls-sweep-0", "combinations": [], "inputs": {},
                                                "software": {}}))
    r = cli("report", old)
    assert r.returncode == 2 and "sweep.json" in r.stderr and "'format'" in r.stderr
    (old / "sweep.json").unlink()
    (old / "t.run.json").write_text(json.dumps({"inputs": {}, "params": {}, "software": {}}))
    r = cli("report", old)
    assert r.returncode == 2 and "t.run.json" in r.stderr and "'counts'" in r.stderr


def test_orchard_report(browser, pipeline_out, tmp_path):
    """Per-tree counts, the yield map over the cloud's top view, the block's map per UTM cell and the fruit height
    histogram of mtls orchard's tables."""
    r = cli("-q", "orchard", pipeline_out / "georef" / "row.las", "--detections", pipeline_out / "detect", "-o",
            tmp_path / "orchard")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "orchard.html"
    assert cli("report", tmp_path / "orchard", "-o", out).returncode == 0
    check_page(browser, out, tmp_path, titles=["Fruit per tree", "Yield map: fruit per tree at its trunk",
                                               "Yield map: fruit per 1 m cell", "Fruit height"], view3d=False)


def test_the_block_map_is_the_yield_tables_of_mtls_orchard(pipeline_out, tmp_path):
    """The report draws the cells mtls orchard wrote (<stem>.yield.csv): the cells' centres and counts on the page
    are the file's, which count each detection once in its 1 m cell (floor of x and y, by hand here); without the
    file the page says the table is missing and draws no map."""
    import csv as csv_mod

    orch = tmp_path / "orchard"
    assert cli("-q", "orchard", pipeline_out / "georef" / "row.las", "--detections", pipeline_out / "detect", "-o",
               orch).returncode == 0
    rows = list(csv_mod.DictReader((orch / "row.yield.csv").open()))
    dets = list(csv_mod.DictReader((pipeline_out / "detect" / "row.detections.csv").open()))
    by_hand: dict = {}
    for d in dets:
        key = (float(np.floor(float(d["x_m"]))), float(np.floor(float(d["y_m"]))))
        by_hand[key] = by_hand.get(key, 0) + 1
    assert {(float(r["x_min_m"]), float(r["y_min_m"])): int(r["fruit"]) for r in rows} == by_hand
    assert all(float(r["x_max_m"]) - float(r["x_min_m"]) == 1.0 for r in rows)
    out = tmp_path / "orchard.html"
    assert cli("report", orch, "-o", out).returncode == 0
    text = out.read_text()
    assert 'data-title="Yield map: fruit per 1 m cell (UTM), 1 row(s)"' in text
    for x, y in list(by_hand)[:3]:  # the cell centres as the figure's data
        assert repr(x + 0.5) in text and repr(y + 0.5) in text
    (orch / "row.yield.csv").unlink()
    assert cli("report", orch, "-o", out).returncode == 0
    text = out.read_text()
    assert "No yield table row.yield.csv beside the trees table" in text
    assert 'data-title="Yield map: fruit per 1 m cell' not in text

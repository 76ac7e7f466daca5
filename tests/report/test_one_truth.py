"""One truth in the report (issue 24, item 6): the Markdown and the HTML show the same tables, drawn from the tables
the commands wrote; tree ids are trees.csv's (from 0) everywhere; the 3D legend counts the detections; the
georeferencing QC shows the time offset applied and the one measured as two labelled values; the maps show the
cloud with the track clipped to it; UTM ticks are full metres."""

import csv
import dataclasses
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

import mtls
import mtls.io as mio
from mtls.report.build import build_markdown, build_report
from mtls.report.figure import Figure, Trace, clip_to, metre_step, to_matplotlib, to_plotly
from mtls.report.sections.georef import MAP_MARGIN_M
from tests.cluster.scene import apple_scene
from tests.conftest import run_mtls as cli
from tests.report import test_browser as browser_tests


class _Tables(HTMLParser):
    """Every <table> of a page as rows of cell texts (the header row first)."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self._row: list[str] | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None and self._row is not None:
            self._row.append("".join(self._cell))
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self.tables[-1].append(self._row)
            self._row = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def html_tables(page: str) -> list[list[list[str]]]:
    p = _Tables()
    p.feed(page[page.index("</head>"):])  # plotly.js in the head holds no tables of ours
    return p.tables


def md_tables(text: str) -> list[list[list[str]]]:
    """Every Markdown table as rows of cell texts (the header row first, the |---| line left out)."""
    out, cur = [], None
    for line in text.splitlines():
        if line.startswith("|") and line.endswith("|"):
            cells = [c.strip() for c in line[1:-1].split(" | ")]
            if cur is None:
                cur = []
                out.append(cur)
            if not all(set(c) <= set("-:|") for c in cells):
                cur.append(cells)
        else:
            cur = None
    return out


def figures(page: str) -> dict[str, dict]:
    """The plotly spec of every figure on a page, by its title."""
    body = page[page.index("</head>"):]
    out = {}
    for m in re.finditer(r'data-title="([^"]*)"><div class="[^"]*" id="([^"]+)"', body):
        spec = re.search(rf'id="{m.group(2)}-spec">(.*?)</script>', body).group(1)
        out[m.group(1)] = json.loads(spec.replace("<\\/", "</"))
    return out


# --- maps: ticks in full metres, the view on the cloud, the track clipped -------------------------------------------

def test_metre_step_is_one_two_or_five_times_a_power_of_ten_and_at_least_a_metre():
    # by hand: span / 6 rounded up to 1, 2, 5 x 10^k, never under 1 m
    assert [metre_step(s) for s in (0.5, 6.0, 10.7, 13.0, 80.0, 600.0, 2000.0)] == [1, 1, 2, 5, 20, 100, 500]


def test_utm_ticks_are_full_metres_in_plotly_and_in_the_png():
    x = [288328.6, 288334.5, 288339.3]
    y = [4615910.7, 4615913.7, 4615916.9]
    fig = Figure("map", "E [m]", "N [m]", traces=[Trace("scatter", x, y)], equal_axes=True,
                 x_range=(288328.6, 288339.3), y_range=(4615910.7, 4615916.9), metre_ticks=True)
    lay = to_plotly(fig)["layout"]
    for ax, rng in (("xaxis", [288328.6, 288339.3]), ("yaxis", [4615910.7, 4615916.9])):
        # "d": d3's integer format (no SI prefix: "4615914", never "4.615914M"), a tick every whole metre or more
        assert lay[ax]["tickformat"] == "d" and lay[ax]["tickmode"] == "linear" and lay[ax]["tick0"] == 0
        assert lay[ax]["dtick"] == 2.0 and lay[ax]["range"] == rng  # 10.7 m and 6.2 m spans: 2 m by hand
    import matplotlib.pyplot as plt

    mfig = to_matplotlib(fig)
    try:
        mfig.canvas.draw()
        ax = mfig.axes[0]
        for axis in (ax.xaxis, ax.yaxis):
            labels = [t.get_text() for t in axis.get_ticklabels()]
            locs = axis.get_ticklocs()
            assert len(labels) >= 3 and all(re.fullmatch(r"\d{6,7}", s) for s in labels), labels  # full metres
            assert [int(s) for s in labels] == [round(v) for v in locs] and np.all(np.diff(locs) == 2.0)
            assert axis.get_offset_text().get_text() == ""  # no "+4.615e6" offset
        assert ax.get_xlim() == pytest.approx((288328.6, 288339.3))  # the range as given
    finally:
        plt.close(mfig)


def test_a_clipped_track_keeps_its_order_and_breaks_where_it_leaves_the_map():
    x = [0.0, 1.0, 5.0, 9.0, 2.0, 3.0]
    y = [0.0, 0.0, 0.0, 0.0, 1.0, 1.0]
    cx, cy = clip_to(x, y, (-0.5, 4.0), (-1.0, 2.0))
    assert cx == [0.0, 1.0, None, 2.0, 3.0] and cy == [0.0, 0.0, None, 1.0, 1.0]


# --- the 3D legend ---------------------------------------------------------------------------------------------------

def test_the_3d_legend_counts_the_detections_not_the_csv_columns(tmp_path):
    c, _ = apple_scene(seed=41, n_apples=20, pairs=5, leaves=20_000)
    mio.write(c, tmp_path / "t.las")
    assert cli("-q", "detect", tmp_path / "t.las", "-o", tmp_path / "det").returncode == 0
    with (tmp_path / "det" / "t.detections.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) > 5 and len(rows) != len(rows[0])  # detections, not columns
    page, md = build_report(tmp_path / "det")
    view = figures(page)["Detections over the cloud: t.labels.las"]
    names = [d["name"] for d in view["data"]]
    assert f"detections ({len(rows)})" in names
    det = next(d for d in view["data"] if d["name"].startswith("detections"))
    assert len(det["x"]) == len(rows)
    assert md_tables(md) == html_tables(page)


# --- georeferencing QC of the real GRAP recording --------------------------------------------------------------------

@pytest.fixture(scope="module")
def grap(realdata, tmp_path_factory):
    """The GRAP sample georeferenced twice: with the default offset (0, applied) and with --time-offset-s auto."""
    g = realdata / "grap_mtls"
    rig = Path(mtls.__file__).parents[1] / "examples" / "rig_grap.toml"
    out = {}
    for name, extra in (("zero", []), ("auto", ["--time-offset-s", "auto"])):
        d = tmp_path_factory.mktemp(f"grap_{name}")
        r = cli("-q", "georef", "--lidar", g / "velodyne_data_20frames_sample.pcap", "--gnss",
                g / "GNSS_Track_data_sample.txt", "--rig", rig, "-o", d / "grap.las", *extra)
        assert r.returncode == 0, r.stderr
        out[name] = d
    return out


def _qc_row(page: str, md: str) -> dict[str, str]:
    tables = html_tables(page)
    assert md_tables(md) == tables
    qc = next(t for t in tables if t[0][0] == "recording")
    return dict(zip(qc[0], qc[1], strict=True))


def test_qc_shows_the_offset_applied_and_the_offset_measured(grap):
    page, md = build_report(grap["zero"])
    row = _qc_row(page, md)
    qc = json.loads((grap["zero"] / "grap.qc.json").read_text())["qc"]
    # applied: mtls georef's default, 0; measured: +10.92 s through the PC clocks, the LiDAR clock minus the GNSS
    # clock (the issue's -10.92 s was GNSS minus LiDAR, mtls georef's convention then)
    assert row["time offset applied s"] == "+0.0000" and qc["time_offset_s"] == 0
    assert row["time offset measured s"] == f"{qc['clock_offset']['offset_s']:+.4f}"
    assert float(row["time offset measured s"]) == pytest.approx(10.92, abs=0.005)
    assert "Time offset applied: the LiDAR clock minus the GNSS clock" in md
    page, md = build_report(grap["auto"])
    row = _qc_row(page, md)  # 'auto' applies the measured offset: the two columns agree
    assert row["time offset applied s"] == row["time offset measured s"]
    assert float(row["time offset applied s"]) == pytest.approx(10.92, abs=0.005)


def test_the_track_map_shows_the_cloud_with_the_track_clipped_to_it(grap):
    import laspy

    page, _ = build_report(grap["zero"])
    fig = figures(page)["Trajectory over the cloud: grap.qc.json"]
    hdr = laspy.read(grap["zero"] / "grap.las").header  # the cloud's extent, read by laspy
    lay = fig["layout"]
    for ax, k in (("xaxis", 0), ("yaxis", 1)):
        lo, hi = lay[ax]["range"]
        assert lo == pytest.approx(hdr.mins[k] - MAP_MARGIN_M, abs=0.01)
        assert hi == pytest.approx(hdr.maxs[k] + MAP_MARGIN_M, abs=0.01)
        assert lay[ax]["tickformat"] == "d" and lay[ax]["dtick"] >= 1
    assert hi - lo < 20  # the 2-second cloud, not the 40-minute track's 80 m
    track = next(d for d in fig["data"] if d["name"] == "antenna track 1")
    (x0, x1), (y0, y1) = lay["xaxis"]["range"], lay["yaxis"]["range"]
    pts = [(a, b) for a, b in zip(track["x"], track["y"], strict=True) if a is not None]
    assert pts and all(x0 <= a <= x1 and y0 <= b <= y1 for a, b in pts)
    qc = json.loads((grap["zero"] / "grap.qc.json").read_text())["qc"]
    full = qc["antenna_track"]
    assert len(full["x_m"]) > len(pts)  # the rest of the track is cut ...
    assert f"{len(full['x_m']) - len(pts)} fixes of the antenna track outside it are not drawn" in page
    assert None in track["x"]  # ... with a gap where it leaves the map, not a line across it
    during = next(d for d in fig["data"] if d["name"].startswith("antenna during recording 1"))
    assert all(x0 <= a <= x1 and y0 <= b <= y1 for a, b in zip(during["x"], during["y"], strict=True))
    t = qc["time"]
    assert f"({t['end_gps_s'] - t['start_gps_s']:.1f} s)" in during["name"] and "(2.0 s)" in during["name"]


@pytest.mark.browser
def test_the_browser_draws_the_track_map_s_ticks_in_full_metres(browser, grap, tmp_path):
    """plotly's own tick labels, as Chromium drew them: whole metres ('4615914'), no SI suffix ('4.615914M')."""
    page = tmp_path / "grap.html"
    assert cli("-q", "report", grap["zero"], "-o", page).returncode == 0
    dom, _, _ = browser_tests.render(browser, page, tmp_path)
    assert 'data-plots-drawn="1"' in dom
    (x0, x1), (y0, y1) = (figures(page.read_text())["Trajectory over the cloud: grap.qc.json"]["layout"][a]["range"]
                          for a in ("xaxis", "yaxis"))
    for cls, lo, hi in (("xtick", x0, x1), ("ytick", y0, y1)):
        ticks = re.findall(rf'class="{cls}"><text[^>]*>([^<]*)</text>', dom)
        assert len(ticks) >= 2 and all(re.fullmatch(r"\d{6,7}", t) for t in ticks), ticks
        assert all(lo - 5 <= int(t) <= hi + 5 for t in ticks)  # on the cloud, not 80 m around it


# --- the pipeline's report.md and report.html, the per-tree counts ---------------------------------------------------

@pytest.fixture(scope="module")
def row3(twin_factory, tmp_path_factory):
    """The tiny twin with three trees: mtls run (georef, detect, evaluate, steps), the trees and their counts with
    the truth (what mtls orchard runs), then mtls run again: report.md and report.html drawn with the trees."""
    from mtls.pipeline.orchard import orchard_file
    from mtls.sim.config import preset

    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, n_trees=3))
    tw = twin_factory(cfg, 4).out_dir
    d = tmp_path_factory.mktemp("row3")
    (d / "p.toml").write_text(f'out = "out"\n[input]\nlidar = ["{tw}/side_1.pcap"]\ngnss = ["{tw}/side_1.nmea"]\n'
                              f'rig = "{tw}/rig.toml"\ntruth = "{tw}/truth_boxes.csv"\n[steps]\nenabled = true\n'
                              '[evaluate]\nmin_truth_points = 5\n')
    assert cli("-q", "run", d / "p.toml").returncode == 0
    out = d / "out"
    orchard_file(out / "georef" / "row.las", out / "detect" / "row.detections.csv", out / "orchard",
                 truth=tw / "truth_boxes.csv")
    r = cli("-q", "run", d / "p.toml")
    assert r.returncode == 0, r.stderr
    return out, tw


@pytest.mark.slow
def test_report_md_and_report_html_show_the_same_tables(row3):
    out, _ = row3
    page = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    mt, ht = md_tables(md), html_tables(page)
    assert mt[0][0] == ["input", "SHA-256"]  # the pipeline's own header: its inputs ...
    for name, sha in mt[0][1:]:
        assert sha.strip("`…") in page, name  # ... whose SHA-256 the page's provenance shows too
    assert mt[1:] == ht  # then every table of the page, cell for cell, in order
    assert len(ht) >= 6
    assert build_markdown(out).split("\n## ", 1)[1] in md  # the sections of `mtls report --markdown`, verbatim
    n = int(re.search(r"(\d+) detections by", md).group(1))
    counts = next(t for t in ht if t[0][0] == "input")
    with (out / "detect" / "row.detections.csv").open() as fh:
        assert n == int(counts[1][-1]) == sum(1 for _ in csv.DictReader(fh))


@pytest.mark.slow
def test_tree_ids_and_counts_are_trees_csv_s_in_every_output(row3):
    out, tw = row3
    page = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    with (out / "orchard" / "row.trees.csv").open() as fh:
        trees = list(csv.DictReader(fh))
    with (out / "orchard" / "row.fruit.csv").open() as fh:
        fruit_tree = np.array([int(r["tree_id"]) for r in csv.DictReader(fh)])
    with (tw / "truth_boxes.csv").open() as fh:
        n_boxes = sum(1 for _ in csv.DictReader(fh))
    rec = json.loads((out / "orchard" / "row.orchard.json").read_text())
    ids = [int(t["tree_id"]) for t in trees]
    assert ids == list(range(len(trees))) and len(trees) == 3  # from 0 along the row
    by_fruit = np.bincount(fruit_tree[fruit_tree >= 0], minlength=3).tolist()  # the fruit table, counted by hand
    assert [int(t["fruit"]) for t in trees] == by_fruit
    labelled = [int(t["truth_fruit"]) for t in trees]
    assert sum(labelled) + rec["counts"]["truth_fruit_outside_trees"] == n_boxes == rec["counts"]["truth_fruit"]
    for tables in (html_tables(page), md_tables(md)):
        tab = next(t for t in tables if t[0][:3] == ["tree", "detections", "labelled fruit"])
        assert [[int(c) for c in r[:3]] for r in tab[1:]] == [[i, f, n] for i, f, n in
                                                             zip(ids, by_fruit, labelled, strict=True)]
    assert "Tree ids count from 0 along the row axis" in md and "Tree ids count from 0 along the row axis" in page
    bars = figures(page)["Fruit per tree"]["data"]
    assert [b["name"] for b in bars] == ["detections", "labelled fruit"]
    assert bars[0]["x"] == [f"tree {i}" for i in ids] and bars[0]["y"] == by_fruit and bars[1]["y"] == labelled
    view = figures(page)["Detections over the cloud: row.labels.las"]
    assert f"detections ({len(fruit_tree)})" in [d["name"] for d in view["data"]]

"""mtls label in a real browser: headless Chromium (Debian's, driven by Playwright; nothing downloaded) and a
scripted labeller who knows the twin's truth. It reviews every detection by keys (accept, reject, split, merge,
a slip taken back with undo), the server is killed halfway (SIGKILL) and started again, it adds the missed fruit
by clicks (in the crop of the "look for misses" view and in the top view), fixes boxes in the box form, and at
the end the exported boxes are the truth (mtls evaluate: F1 1.0), no action was lost, a second tab left behind
is refused and told, and the page had no JavaScript error (caught in the page, and in Chromium's console). The
time the page takes to answer each action (the request, the next crop fetched and drawn) is measured and
reported, not asserted."""

from __future__ import annotations

import json
import signal
import statistics
import time

import numpy as np
import pytest

from mtls.io.labels import labelled_cloud
from tests.conftest import run_mtls
from tests.label.labeller import Truth, decide, fixes, uncovered

pytestmark = pytest.mark.slow  # the tiny twin (built once per run) and about 35 s of labelling
VIEW = (640, 520)  #: the crop canvas (page.html)


class Page:
    """The page as the labeller sees it: its body's data attributes, keys, clicks."""

    def __init__(self, page, server):
        self.page = page
        self.server = server

    def attr(self, name: str) -> str:
        return self.page.get_attribute("body", f"data-{name}") or ""

    def idle(self, rev: int | None = None, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.attr("busy") == "0" and (rev is None or self.attr("rev") == str(rev)):
                return
            time.sleep(0.02)
        raise AssertionError(f"the page did not settle at revision {rev}: {self.attr('rev')}, "
                             f"{self.page.inner_text('#msg')!r}")

    def open(self, server) -> None:
        self.server = server
        self.page.goto(server.url)
        self.idle()

    def state(self) -> dict:
        return self.server.request("/api/state")[1]


def test_a_scripted_labeller_in_a_real_browser(browser, twin_review, server_factory, tmp_path):
    from playwright.sync_api import sync_playwright

    cloud, det, truth_las = twin_review
    truth = Truth.of(cloud, truth_las)
    det_id = np.asarray(labelled_cloud(det / "georef_side_1.labels.las", whole=True)["detection_id"])  # per point
    out = tmp_path / "labels"
    server = server_factory(cloud, det, out)
    errors: list[str] = []
    sent = 0  # actions the labeller made (each must be in the journal)
    ops: dict[str, int] = {}
    timings: list[float] = []  # ms per action, as the page measured them
    net: list[float] = []  # of which waiting for the server's answers (the requests one after another, summed)
    ways: dict[str, int] = {"misses view": 0, "top view": 0}  # where the missed fruit were clicked
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=browser, headless=True,
                               args=["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"])
        try:
            raw = b.new_page(viewport={"width": 1400, "height": 1000})
            raw.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
            raw.on("console", lambda m: errors.append(f"console: {m.text}") if m.type == "error" else None)
            page = Page(raw, server)
            page.open(server)

            def press(key: str, op: str) -> None:
                nonlocal sent
                raw.keyboard.press(key)
                sent += 1
                ops[op] = ops.get(op, 0) + 1
                page.idle(sent)

            def set_box(fid: int, box: list[float]) -> None:
                nonlocal sent
                raw.fill("#e-id", str(fid))
                for k in range(6):
                    raw.fill(f"#e{k}", repr(box[k]))
                raw.click("#b-resize")
                sent += 1
                ops["resize"] = ops.get("resize", 0) + 1
                page.idle(sent)

            def fix_new(before: set[int], apples: list[int]) -> None:
                made = [f for f in page.state()["fruit"] if f["id"] not in before]
                for fid, box in fixes(truth, made, apples):
                    set_box(fid, box)

            claimed: dict[int, int] = {}
            total = page.state()["total"]
            slipped = restarted = False
            while page.attr("cand"):
                cand = int(page.attr("cand"))
                st = page.state()
                if not restarted and st["reviewed"] >= total // 2:  # halfway: the server is killed, then restarted
                    timings += json.loads(page.attr("timings") or "[]")
                    net += json.loads(page.attr("net-timings") or "[]")
                    assert server.stop(signal.SIGKILL) == -signal.SIGKILL
                    server = server_factory(cloud, det, out)
                    page.open(server)
                    assert page.attr("rev") == str(sent)  # nothing lost
                    tab2 = Page(b.new_page(viewport={"width": 1400, "height": 1000}), server)  # a second tab
                    tab2.page.on("pageerror", lambda e: errors.append(f"pageerror (tab 2): {e}"))
                    tab2.open(server)
                    restarted = True
                    continue
                points = np.flatnonzero(det_id == cand)
                op, arg = decide(truth, points, claimed)
                if op == "merge":
                    info = server.request(f"/api/candidate?id={cand}")[1]
                    op = "merge" if info["neighbour"] == arg and st["status"][str(arg)] == "accepted" else "reject"
                before = {f["id"] for f in st["fruit"]}
                if op == "accept" and not slipped:  # a slip: rejected by mistake, taken back
                    press("r", "reject")
                    press("u", "undo")
                    assert page.attr("cand") == str(cand)
                    slipped = True
                key = {"accept": "a", "reject": "r", "merge": "m"}.get(op) or str(arg)
                press(key, op)
                if op in ("accept", "split"):
                    apples = [a for a in truth.apples_in(points) if a not in claimed]
                    fix_new(before, apples)
                    for a in apples:
                        claimed.setdefault(a, cand)
            assert restarted and page.state()["reviewed"] == total
            # the second tab, left at the revision of the restart, takes back an action: refused, and told
            stale = tab2.attr("rev")
            tab2.page.keyboard.press("u")
            tab2.idle(sent)
            assert int(stale) < sent and "another tab or window changed these labels" in tab2.page.inner_text("#msg")
            assert page.state()["revision"] == sent  # the stale undo did not reach the journal

            # the misses view: a click at the middle of each site's crop adds the fruit there
            press_f = raw.keyboard.press
            press_f("f")
            page.idle()
            seen = set()
            while page.attr("site") and page.attr("site") not in seen and len(seen) < 12:
                site = json.loads(page.attr("site"))
                seen.add(page.attr("site"))
                left = uncovered(truth, page.state()["fruit"])
                near = [a for a in left if np.linalg.norm(truth.centre_point(a) - site) < 0.03]
                if near:
                    before = {f["id"] for f in page.state()["fruit"]}
                    raw.mouse.click(*_canvas_centre(raw))
                    ways["misses view"] += 1
                    sent += 1
                    ops["add"] = ops.get("add", 0) + 1
                    page.idle(sent)
                    fix_new(before, near[:1])
                raw.keyboard.press("n")
                page.idle()
            press_f("f")
            page.idle()
            # the rest: a click in the top view at each apple left
            ov = server.request("/api/overview")[1]
            for a in uncovered(truth, page.state()["fruit"]):
                before = {f["id"] for f in page.state()["fruit"]}
                raw.click("#overview", position=_overview_xy(ov, truth.centre_point(a)))
                ways["top view"] += 1
                sent += 1
                ops["add"] = ops.get("add", 0) + 1
                page.idle(sent)
                fix_new(before, [a])
            assert uncovered(truth, page.state()["fruit"]) == []
            raw.click("#b-save")
            page.idle()
            assert page.attr("js-errors") == "0", raw.inner_text("#js-errors")
            timings += json.loads(page.attr("timings") or "[]")
            net += json.loads(page.attr("net-timings") or "[]")
            shot = tmp_path / "label.png"
            raw.screenshot(path=str(shot))
        finally:
            b.close()
    assert server.stop(signal.SIGTERM) == 143
    assert errors == []
    assert {"accept", "reject", "undo", "add"} <= set(ops) and ("split" in ops or "2" in ops), ops
    from mtls.label.journal import read_journal

    journal = read_journal(out / "journal.jsonl")
    assert journal.revision == sent  # every action of the labeller, none lost across the kill
    perfect = truth.labelled_cloud(cloud, tmp_path / "perfect.labels.las")
    r = run_mtls("evaluate", perfect, "--truth", out / "boxes.csv", "-o", tmp_path / "scores.json")
    assert r.returncode == 0, r.stderr
    scores = json.loads((tmp_path / "scores.json").read_text())
    assert scores["f1"] == 1.0 and scores["gt"] == len(truth.members), scores
    assert timings, "the page recorded no timing"
    print(f"\nmtls label in Chromium: {sent} actions for {len(truth.members)} apples ({ops}); answer per action "
          f"median {statistics.median(timings):.0f} ms, max {max(timings):.0f} ms ({len(timings)} timed; waiting "
          f"for the server {statistics.median(net):.0f} ms median, the rest drawing); missed fruit "
          f"added in the {ways}")


def _canvas_centre(raw) -> tuple[float, float]:
    box = raw.locator("#view").bounding_box()
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2


def _overview_xy(ov: dict, xyz) -> dict:
    """Where the page draws world (x, y) in the top view (page.html's ovScale: 5 px margins, one scale)."""
    w, h = 440, 300
    e, o = ov["extent"], ov["origin"]
    s = min((w - 10) / max(e[0], 1e-3), (h - 10) / max(e[1], 1e-3))
    return {"x": 5 + (xyz[0] - o[0]) * s, "y": h - 5 - (xyz[1] - o[1]) * s}

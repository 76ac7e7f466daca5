"""How fast a person labels with ``mtls label``: actions per true apple for the scripted labeller, 2 cores.

On the default twin (the paper preset, seed 1: three trees, both sides), the held-out third tree (the calibrated
model is trained on the first two, as ``mtls train`` would be on two labelled trees) is labelled by the scripted
labeller of ``tests/label/labeller.py`` (it knows the twin's truth; it accepts, rejects, splits, merges, fixes
boxes that do not cover their apple, and adds the apples no detection found), starting from:

- the paper's detector (S+M2+FPr, Table A1);
- the calibrated model (``mtls train`` on trees 1 and 2, ``mtls detect --model``);
- nothing: every box drawn from scratch (one add per apple plus its fixes), the work of a box-drawing tool.

Each run is checked: the labels score the twin's truth F1 1.0 (a perfect detector, each return labelled with its
apple, scored against the boxes). Printed: actions per visible apple (target: at most 1.3 from the calibrated
model) and the actions by kind. Then the server's time per action on the three-tree cloud (the action journalled
and applied, the labels set written, the next crop cut out: what the page waits for before it draws), median and
95th percentile over the labeller's actions; and the page's own time per action in headless Chromium (Debian's,
through Playwright, software WebGL) on the same cloud, its requests, decoding and drawing (target: under 100 ms).
``tests/label/test_browser.py`` prints the same on the tiny twin.

Run: ``python benchmarks/bench_label.py`` (simulates the twin into bench_out/ the first time, as bench_detect).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the scripted labeller lives with the tests

from mtls.cloud import PointCloud  # noqa: E402
from mtls.io import read, write  # noqa: E402

TWIN = ROOT / "bench_out" / "twin"
WORK = ROOT / "bench_out" / "label"


def twin_trees() -> list[tuple[PointCloud, object]]:
    from mtls.pipeline.twincheck import georeference_twin, twin_trees
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    cfg = preset("paper")
    if not (TWIN / "georef_side_2.las").is_file():
        simulate(cfg, 1, TWIN)
        georeference_twin(TWIN)
    return twin_trees(TWIN, cfg.scene.tree_spacing_m)


def model_file(trees) -> Path:
    from mtls.calibrate.learn import save_model, train

    path = WORK / "model.skops"
    if not path.is_file():
        t = time.perf_counter()
        save_model(train([c for c, _ in trees[:2]], [b for _, b in trees[:2]]), path)
        print(f"trained the calibrated model on trees 1 and 2 in {time.perf_counter() - t:.0f} s")
    return path


def detections(cloud_path: Path, name: str, model: Path | None) -> Path:
    from mtls.calibrate.learn import load_model
    from mtls.pipeline.files import detect_file

    out = WORK / f"det_{name}"
    if not (out / f"{cloud_path.stem}.run.json").is_file():
        detect_file(cloud_path, out, model=load_model(model) if model is not None else None)
    return out


def nothing(cloud_path: Path) -> Path:
    """A detections folder without a detection: every fruit is drawn from scratch."""
    out = WORK / "det_none"
    out.mkdir(parents=True, exist_ok=True)
    pc = read(cloud_path)
    write(pc.with_columns(detection_id=np.full(pc.n_points, -1, np.int32)), out / f"{cloud_path.stem}.labels.las")
    return out


def label(cloud_path: Path, det: Path, name: str, truth) -> tuple[dict[str, int], float, list[float], list[float]]:
    """(actions by kind, F1 of the truth against the labels, server seconds per action, seconds per labels set)."""
    from mtls.evaluate.metrics import evaluate_points
    from mtls.label.export import fruit_boxes
    from mtls.label.session import Session
    from tests.label.labeller import label_by_api

    out = WORK / f"labels_{name}"
    shutil.rmtree(out, ignore_errors=True)
    session = Session(cloud_path, det, out)
    seconds: list[float] = []
    saves: list[float] = []
    act = session.act

    def timed(body, **kw):  # the action and the crop the page fetches next, as the server answers them; then the
        t = time.perf_counter()  # labels set, which the server writes once the user pauses
        s = act(body, save=False)
        nxt = s.get("next")
        if nxt is not None:
            session.crop(session.state.candidates[nxt].centroid, nxt)
        seconds.append(time.perf_counter() - t)
        t = time.perf_counter()
        session.save_now()
        saves.append(time.perf_counter() - t)
        return s

    session.act = timed  # type: ignore[method-assign]
    try:
        counts = label_by_api(session, truth)
        boxes = fruit_boxes(session.state)
    finally:
        session.close()
    scores = evaluate_points(truth.xyz, truth.apple, boxes)
    return counts, scores.f1, seconds, saves


def main() -> None:
    from tests.label.labeller import Truth

    WORK.mkdir(parents=True, exist_ok=True)
    trees = twin_trees()
    tree3 = write(trees[2][0], WORK / "tree3.las")
    row = write(PointCloud.concatenate([c for c, _ in trees]), WORK / "trees.las")
    model = model_file(trees)
    truth = Truth.of(tree3, TWIN / "truth.las")
    n = len(truth.members)
    print(f"tree 3 of the paper twin (seed 1): {trees[2][0].n_points:,} points, {n} visible apples "
          f"(>= 10 returns)")
    print(f"{'start':<22} {'candidates':>10} {'actions':>8} {'per apple':>10}  F1   by kind")
    results = {}
    for name, det in (("paper detector", detections(tree3, "paper", None)),
                      ("calibrated model", detections(tree3, "model", model)),
                      ("nothing (scratch)", nothing(tree3))):
        counts, f1, _, _ = label(tree3, det, name.split()[0], truth)
        total = sum(counts.values())
        n_det = len(np.unique(np.asarray(read(det / "tree3.labels.las")["detection_id"]))) - 1
        results[name] = total / n
        print(f"{name:<22} {n_det:>10} {total:>8} {total / n:>10.2f}  {f1:.2f} {json.dumps(counts)}")
    print(f"target: at most 1.3 actions per apple from the calibrated model: "
          f"{'met' if results['calibrated model'] <= 1.3 else 'NOT met'} ({results['calibrated model']:.2f}); "
          f"from scratch {results['nothing (scratch)']:.2f}")
    truth3 = Truth.of(row, TWIN / "truth.las")
    counts, f1, sec, saves = label(row, detections(row, "paper", None), "row", truth3)
    ms, save_ms = np.array(sec) * 1e3, np.array(saves) * 1e3
    print(f"three trees ({read(row).n_points:,} points, {len(truth3.members)} apples, F1 {f1:.2f}): the server "
          f"answers an action and cuts the next crop in {np.median(ms):.0f} ms median, {np.percentile(ms, 95):.0f} ms "
          f"95th percentile, {ms.max():.0f} ms max ({ms.size} actions); the labels set, written once the user "
          f"pauses, takes {np.median(save_ms):.0f} ms median")
    page_timings(row, detections(row, "paper", None), truth3)


def page_timings(cloud: Path, det: Path, truth, n_actions: int = 40, think_s: float = 0.5) -> None:
    """The page in headless Chromium on the three-tree cloud: the labeller's first actions by keys, a pause between
    them as a person makes; the page's own time per action (its requests, decoding and drawing)."""
    import shutil as sh
    import signal

    from tests.label.conftest import start_server
    from tests.label.labeller import decide

    chromium = sh.which("chromium")
    if chromium is None:
        print("the page's timings need Debian's chromium (not installed)")
        return
    from playwright.sync_api import sync_playwright

    out = WORK / "labels_page"
    sh.rmtree(out, ignore_errors=True)
    det_id = np.asarray(read(det / f"{cloud.stem}.labels.las")["detection_id"])
    server = start_server(cloud, det, out)
    try:
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path=chromium, headless=True,
                                   args=["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"])
            try:
                page = b.new_page(viewport={"width": 1400, "height": 1000})
                t = time.perf_counter()
                page.goto(server.url)
                _wait(page, 0)
                load_s = time.perf_counter() - t
                claimed: dict[int, int] = {}
                for rev in range(1, n_actions + 1):
                    cand = int(page.get_attribute("body", "data-cand"))
                    op, _ = decide(truth, np.flatnonzero(det_id == cand), claimed)
                    page.keyboard.press("a" if op == "accept" else "r")  # accepts and rejects: the review's bulk
                    _wait(page, rev)
                    time.sleep(think_s)
                ms = np.array(json.loads(page.get_attribute("body", "data-timings")))
                net = np.array(json.loads(page.get_attribute("body", "data-net-timings")))
                phases = json.loads(page.get_attribute("body", "data-phase-timings"))
            finally:
                b.close()
    finally:
        server.stop(signal.SIGKILL)
    print(f"the page on the three trees (headless Chromium, software WebGL): loaded in {load_s:.1f} s; answers an "
          f"action in {np.median(ms):.0f} ms median, {np.percentile(ms, 95):.0f} ms 95th percentile ({ms.size} "
          f"actions, {think_s} s apart; of which waiting for the server {np.median(net):.0f} ms median)")
    print("  the page's own work per action, median ms: " + ", ".join(
        f"{k} {np.median([p[k] for p in phases]):.1f}" for k in ("decode", "scene", "overview")))


def _wait(page, rev: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if page.get_attribute("body", "data-busy") == "0" and page.get_attribute("body", "data-rev") == str(rev):
            return
        time.sleep(0.01)
    raise TimeoutError(f"the page did not reach revision {rev}")


if __name__ == "__main__":
    main()

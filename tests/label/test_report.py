"""``mtls report LABELS_DIR``: the review's counts and every detection's status, each row a link target."""

import re

from mtls.label.session import Session
from tests.conftest import run_mtls


def test_the_report_of_a_labels_folder_lists_each_detection_with_its_status(scene, tmp_path):
    cloud, det, _ = scene
    out = tmp_path / "labels"
    s = Session(cloud, det, out)
    try:
        order = s.state.order
        s.act({"op": "accept", "cand": order[0], "rev": 0})
        s.act({"op": "reject", "cand": order[1], "rev": 1})
    finally:
        s.close()
    r = run_mtls("report", out, "--markdown", tmp_path / "report.md")
    assert r.returncode == 0, r.stderr
    page = (out / "report.html").read_text()
    assert "Reviewed detections (mtls label)" in page
    n = len(order)
    summary = f"1 fruit labelled; of {n} detections 2 reviewed: 1 accepted, 1 rejected, 0 split, 0 merged, {n - 2}"
    assert summary in page
    statuses = {int(i): c for c, i in re.findall(r'<tr class="(\w+)" id="det-(\d+)"', page)}
    assert len(statuses) == n and statuses[order[0]] == "accepted" and statuses[order[1]] == "rejected"
    md = (tmp_path / "report.md").read_text()
    assert "1 fruit labelled" in md and "| detection | x_m |" in md

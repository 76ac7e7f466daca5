"""examples/fig7a.toml on the paper twin: the curves of Fig. 7a (Gené-Mola et al. 2019)."""

import csv
from pathlib import Path

import numpy as np

import mtls
import mtls.io as mio
from mtls.sim.compare import label_boxes
from tests.conftest import run_mtls

ROOT = Path(__file__).resolve().parents[2]


def test_fig7a_example_on_the_paper_twin(paper_twin, tmp_path):
    """Both row sides, each labelled as a person would: precision rises and recall falls with R_th, and the pooled F1
    is best near the paper's R_th of 60 % (Fig. 7a), inside the range, not at its ends."""
    twin = paper_twin(1)
    truth = mio.read(twin / "truth.las")
    for k in (1, 2):
        mtls.write_boxes(label_boxes(mio.read(twin / f"georef_side_{k}.las"), truth), tmp_path / f"georef_side_{k}.csv")
    r = run_mtls("sweep", twin / "georef_side_1.las", twin / "georef_side_2.las", "--truth", tmp_path, "--grid",
                 ROOT / "examples" / "fig7a.toml", "-o", tmp_path / "fig7a", "--workers", "1")
    assert r.returncode == 0, r.stderr
    rows = [r for r in csv.DictReader((tmp_path / "fig7a" / "results.csv").open()) if r["input"] == "pooled"]
    th = np.array([float(r["detect.reflectance_min_pct"]) for r in rows])
    assert th.tolist() == [40.0 + 2.5 * k for k in range(17)] and {r["fp_filter"] for r in rows} == {"false"}
    p, rec, f1 = (np.array([float(r[c]) for r in rows]) for c in ("precision", "recall", "f1"))
    print("R_th, precision, recall, F1:", [(t, round(a, 3), round(b, 3), round(c, 3)) for t, a, b, c in
                                           zip(th, p, rec, f1)])
    assert p[th == 70][0] > p[th == 50][0] > p[0] and rec[0] > rec[th == 60][0] > rec[th == 70][0]
    best = th[int(np.argmax(f1))]
    assert 55.0 <= best <= 65.0 and f1.max() > max(f1[0], f1[-1]) + 0.1
    assert "Metrics against detect.reflectance_min_pct" in (tmp_path / "fig7a" / "report.html").read_text()

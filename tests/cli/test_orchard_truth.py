"""``mtls orchard --truth BOXES`` is one row's labelled fruit: with two rows it is a usage error, before any work."""

import mtls.io as mio
from tests.conftest import make_cloud, run_mtls


def test_truth_with_two_rows_is_a_usage_error(tmp_path):
    a = mio.write(make_cloud(50, seed=1), tmp_path / "a.las")
    b = mio.write(make_cloud(50, seed=2), tmp_path / "b.las")
    (tmp_path / "boxes.csv").write_text("id,xmin,ymin,zmin,xmax,ymax,zmax\n")
    r = run_mtls("orchard", a, b, "--detections", tmp_path / "det", "-o", tmp_path / "out", "--truth",
                 tmp_path / "boxes.csv")
    assert r.returncode == 2 and "--truth gives the labelled fruit of one row" in r.stderr
    assert not (tmp_path / "out").exists()

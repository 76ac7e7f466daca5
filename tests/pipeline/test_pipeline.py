"""One pipeline from raw files to results (mtls run, mtls.Pipeline): the same answers as the separate commands,
each stage cached by the hash of its inputs and parameters."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import run_mtls

ROOT = Path(__file__).resolve().parents[2]


def cli(*args, cwd=None):
    return run_mtls(*args, cwd=cwd)


@pytest.mark.slow
def test_quickstart_example_runs(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "quickstart.py"), str(tmp_path / "qs")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "georef: unchanged, not redone" in r.stdout and "detect: unchanged, not redone" in r.stdout
    assert "F1 " in r.stdout and (tmp_path / "qs" / "report.md").is_file()
    # the pipeline's scores are those of mtls evaluate on the same files
    ref = tmp_path / "ref.json"
    assert cli("-q", "evaluate", tmp_path / "qs" / "detect" / "row.labels.las",
               "--truth", tmp_path / "qs" / "labels.csv", "-o", ref).returncode == 0
    mine = json.loads((tmp_path / "qs" / "evaluate" / "scores.json").read_text())
    assert {k: mine[k] for k in ("gt", "tp_l", "fp_l", "tp_id", "fp_id", "f1")} == \
        {k: json.loads(ref.read_text())[k] for k in ("gt", "tp_l", "fp_l", "tp_id", "fp_id", "f1")}


@pytest.fixture(scope="module")
def twin(twin_factory):
    d = twin_factory("tiny", 4).out_dir  # shared with the report tests: read only
    assert (d / "side_1.pcap").is_file()
    return d


def _toml(path: Path, twin: Path, **detect) -> Path:
    extra = "".join(f"{k} = {json.dumps(v)}\n" for k, v in detect.items())
    path.write_text(f'out = "out"\n[input]\nlidar = ["{twin}/side_1.pcap"]\ngnss = ["{twin}/side_1.nmea"]\n'
                    f'rig = "{twin}/rig.toml"\ntruth = "{twin}/truth_boxes.csv"\n'
                    f'[georef]\ntime_offset_s = "auto"\n[detect]\n{extra}[evaluate]\nmin_truth_points = 5\n')
    return path


@pytest.mark.slow
def test_mtls_run_caches_each_stage_and_equals_the_separate_commands(twin, tmp_path):
    p = _toml(tmp_path / "p.toml", twin)
    first = cli("run", p)
    assert first.returncode == 0, first.stderr
    assert "georef ..." in first.stderr and "detect ..." in first.stderr and "evaluate ..." in first.stderr
    again = cli("run", p)
    assert again.returncode == 0
    for stage in ("georef", "detect", "evaluate"):
        assert f"{stage}: unchanged, not redone" in again.stderr
    assert first.stdout == again.stdout  # the same summary line: detections and scores
    # a detector parameter changes: georef stays cached, detect and evaluate run again
    _toml(p, twin, reflectance_min_pct=55.0)
    third = cli("run", p)
    assert "georef: unchanged, not redone" in third.stderr and "detect ..." in third.stderr
    assert "evaluate ..." in third.stderr
    # the same as mtls georef + mtls detect + mtls evaluate by hand
    sep = tmp_path / "sep"
    assert cli("-q", "georef", "--lidar", twin / "side_1.pcap", "--gnss", twin / "side_1.nmea", "--rig",
               twin / "rig.toml", "-o", sep / "row.las", "--time-offset-s", "auto").returncode == 0
    cfg = tmp_path / "d.toml"
    cfg.write_text("[detect]\nreflectance_min_pct = 55.0\n")
    assert cli("-q", "detect", sep / "row.las", "-o", sep / "det", "--config", cfg).returncode == 0
    assert (sep / "det" / "row.detections.csv").read_bytes() == \
        (tmp_path / "out" / "detect" / "row.detections.csv").read_bytes()
    rep = (tmp_path / "out" / "report.md").read_text()
    assert "## Scores (Section 2.4)" in rep and "R_th 55 %" in rep


def test_a_bad_pipeline_file_is_a_usage_error_naming_it(twin, tmp_path):
    p = _toml(tmp_path / "p.toml", twin, no_such_key=1)
    r = cli("run", p)
    assert r.returncode == 2 and "p.toml" in r.stderr and "no_such_key" in r.stderr
    q = tmp_path / "q.toml"
    q.write_text('[input]\ncloud = ["a.las"]\nlidar = ["b.pcap"]\n')
    r = cli("run", q)
    assert r.returncode == 2 and "one of the two" in r.stderr

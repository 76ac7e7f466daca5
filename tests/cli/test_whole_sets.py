"""Whole sets or nothing (issue 24, item 4): a command's outputs for one input appear together; after SIGINT or
SIGTERM at any point the folder holds no half set, and the next run redoes that input.

Each command runs in this process (``run_mtls``: the command line's own signal handlers) with a real signal
sent to this process just before its k-th rename of an output (:mod:`mtls.io.atomic` is handed an ``os`` whose
``replace`` sends it): before the set's first staged file, before its last, at the first rename of the commit
and at its marker. A clean run of the same command gives the renames to choose from and the bytes the run
after the interruption must reproduce. One test sends SIGTERM from outside to a real ``mtls simulate``
process while it writes the twin.
"""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import mtls.io.atomic as atomic
from tests.conftest import run_mtls

pytestmark = pytest.mark.slow

TWIN_TOML = """preset = "tiny"
[camera]
enabled = true
width_px = 320
height_px = 400
fx_px = 220.0
fy_px = 220.0
frame_rate_hz = 1.0
height_m = 1.2
"""


class SignalAt:
    """An ``os`` for mtls.io.atomic whose ``replace`` sends ``sig`` to this process before its k-th call."""

    def __init__(self, k: int, sig: int = signal.SIGINT) -> None:
        self.k, self.sig, self.calls = k, sig, []

    def __getattr__(self, name):
        return getattr(os, name)

    def replace(self, src, dst):
        self.calls.append(Path(dst))
        if len(self.calls) == self.k:
            os.kill(os.getpid(), self.sig)  # handled at once: the rename below does not happen outside a commit
        return os.replace(src, dst)


@pytest.fixture(scope="module")
def row(tmp_path_factory):
    """A tiny twin with a small camera, its side georeferenced (geo/row.las, and a copy geo2/row2.las) and
    detected (det/)."""
    d = tmp_path_factory.mktemp("whole_sets")
    (d / "twin.toml").write_text(TWIN_TOML)
    assert run_mtls("-q", "simulate", "--config", d / "twin.toml", "--seed", "3", "-o", d / "twin").returncode == 0
    t = d / "twin"
    r = run_mtls("-q", "georef", "--lidar", t / "side_1.pcap", "--gnss", t / "side_1.nmea", "--rig", t / "rig.toml",
                 "-o", d / "geo" / "row.las")
    assert r.returncode == 0, r.stderr
    (d / "geo2").mkdir()
    shutil.copy(d / "geo" / "row.las", d / "geo2" / "row2.las")
    assert run_mtls("-q", "detect", d / "geo" / "row.las", "-o", d / "det").returncode == 0
    return d


#: command -> (argv for an output folder o, the sets: (marker, members) in o)
CASES = {
    "simulate": (lambda d, o: ["simulate", "--config", d / "twin.toml", "--seed", "3", "-o", o], None),
    "georef": (lambda d, o: ["georef", "--lidar", d / "twin" / "side_1.pcap", "--gnss", d / "twin" / "side_1.nmea",
                             "--rig", d / "twin" / "rig.toml", "-o", o / "row.las"],
               [("row.qc.json", ["row.las"])]),
    "detect": (lambda d, o: ["detect", d / "geo" / "row.las", d / "geo2" / "row2.las", "-o", o, "--workers", "1"],
               [(f"{s}.run.json", [f"{s}.detections.csv", f"{s}.detections.geojson", f"{s}.labels.las"])
                for s in ("row", "row2")]),
    "orchard": (lambda d, o: ["orchard", d / "geo" / "row.las", "--detections", d / "det", "-o", o, "--workers", "1"],
                [("row.orchard.json", [f"row{s}" for s in (".trees.csv", ".trees.geojson", ".fruit.csv",
                                                           ".fruit.geojson", ".yield.csv")])]),
    "size": (lambda d, o: ["size", "--detections", d / "det", "--frames", d / "twin" / "camera_1", "--gnss",
                           d / "twin" / "side_1.nmea", "-o", o / "sizes.csv"], [("sizes.json", ["sizes.csv"])]),
    "sweep": (lambda d, o: ["sweep", d / "det" / "row.labels.las", "--truth", d / "twin" / "truth_boxes.csv",
                            "--param", "detect.reflectance_min_pct=50,60", "-o", o, "--workers", "1"],
              [("sweep.json", ["results.csv", "best.toml", "report.md", "report.html"])]),
}


def sets_of(command, out):
    """The sets a command writes in ``out``; a twin's is every file of its folder (from a clean run)."""
    sets = CASES[command][1]
    if sets is None:
        sets = [("twin.json", sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()
                                     and p.name != "twin.json"))]
    return sets


def run(monkeypatch, argv, k=0, sig=signal.SIGINT):
    hook = SignalAt(k, sig)
    monkeypatch.setattr(atomic, "os", hook)
    try:
        r = run_mtls("-q", *argv)
    finally:
        monkeypatch.setattr(atomic, "os", os)
    return r, hook.calls


def states(out, sets):
    """Per set: "whole", "none", or what a half set holds; and the hidden names left anywhere in ``out``."""
    got = []
    for marker, members in sets:
        names = [marker, *members]
        have = [n for n in names if (out / n).exists()]
        got.append("whole" if len(have) == len(names) else "none" if not have else f"half: {have}")
    hidden = [str(p) for p in out.rglob(".*")] if out.exists() else []
    return got, hidden


def digest(out, sets):
    """The bytes of every member (the markers hold timings and paths; a sweep's reports name its folder)."""
    return {m: hashlib.sha256((out / m).read_bytes()).hexdigest() for _, members in sets for m in members
            if not m.startswith("report.")}


@pytest.mark.parametrize("command", list(CASES))
def test_a_signal_at_any_point_leaves_whole_sets_and_the_next_run_redoes_the_rest(row, tmp_path, monkeypatch,
                                                                                  command):
    argv = CASES[command][0]
    ref = tmp_path / "ref"
    r, calls = run(monkeypatch, argv(row, ref))
    assert r.returncode == 0, r.stderr
    sets = sets_of(command, ref)
    assert states(ref, sets) == (["whole"] * len(sets), [])
    want = digest(ref, sets)
    # the renames: into a staging folder (a hidden part of the path), or the commit's into the folder itself
    staged = [k for k, p in enumerate(calls, 1) if any(part.startswith(".") for part in p.relative_to(ref).parts)]
    commit = [k for k, p in enumerate(calls, 1) if k not in staged]
    first_commit = commit[0]
    marker = next(k for k in commit if calls[k - 1].name == sets[0][0])
    points = sorted({*staged[:1], *staged[-1:], first_commit, marker})  # first and last staged file, the commit
    assert len(points) >= (3 if command in ("simulate", "detect", "orchard", "sweep") else 2), (points, calls)
    for n, k in enumerate(points):
        sig, code = (signal.SIGINT, 130) if n % 2 == 0 else (signal.SIGTERM, 143)
        out = tmp_path / f"k{k}"
        r, _ = run(monkeypatch, argv(row, out), k, sig)
        assert r.returncode == code, (k, r.returncode, r.stderr)
        got, hidden = states(out, sets)
        assert hidden == [], (k, hidden)  # no staging folder, no temporary file
        assert got[0] == ("whole" if k >= first_commit else "none"), (k, got)  # the commit is never cut
        assert all(g in ("whole", "none") for g in got), (k, got)
        again = run_mtls("-q", *argv(row, out))
        assert again.returncode == 0, again.stderr
        assert states(out, sets) == (["whole"] * len(sets), [])
        assert digest(out, sets) == want
        if (out / "batch.json").is_file():  # a batch: what was whole is skipped, the rest is redone
            items = json.loads((out / "batch.json").read_text())["items"]
            assert [i["status"] for i in items] == ["skipped" if g == "whole" else "ok" for g in got], (k, got)


def test_an_interrupted_run_leaves_the_earlier_set_whole(row, tmp_path, monkeypatch):
    """Replacing a set (other parameters): interrupted before its commit, the earlier set is there, byte for byte."""
    out = tmp_path / "det"
    argv = ["detect", row / "geo" / "row.las", "-o", out]
    assert run_mtls("-q", *argv, "--no-fp-filter").returncode == 0
    sets = CASES["detect"][1][:1]
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    r, calls = run(monkeypatch, argv, 3, signal.SIGTERM)  # the third rename: the labelled cloud, staged
    assert r.returncode == 143 and any(part.startswith(".") for part in calls[2].relative_to(out).parts)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert states(out, sets) == (["whole"], [])
    again = run_mtls("-q", *argv)
    assert again.returncode == 0
    assert json.loads((out / "batch.json").read_text())["items"][0]["status"] == "ok"  # other parameters: redone
    assert json.loads((out / "row.run.json").read_text())["fp_filter"] is True


def test_sigterm_from_outside_while_simulate_writes_leaves_no_half_twin(row, tmp_path):
    out = tmp_path / "twin"
    proc = subprocess.Popen([sys.executable, "-m", "mtls.cli.main", "-q", "simulate", "--config", row / "twin.toml",
                             "--seed", "3", "-o", out], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not list(out.glob(".twin.json.*.part/side_1.pcap")):  # the pcap written, the twin still staged
        assert proc.poll() is None and time.monotonic() - t0 < 300, proc.communicate()
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert list(out.iterdir()) == []  # neither side_1.pcap nor .nmea without twin.json: nothing
    again = subprocess.run([sys.executable, "-m", "mtls.cli.main", "-q", "simulate", "--config", row / "twin.toml",
                            "--seed", "3", "-o", out], capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    ref = row / "twin"
    for p in ref.rglob("*"):
        if p.is_file():
            assert (out / p.relative_to(ref)).read_bytes() == p.read_bytes(), p
    assert not list(out.rglob(".*"))


def test_a_twin_that_replaces_another_leaves_nothing_of_it(row, tmp_path):
    """A smaller twin (no camera) over a twin with one: the camera folder and the checks of the old one go."""
    out = tmp_path / "twin"
    shutil.copytree(row / "twin", out)
    (out / "checks.json").write_text("{}")
    (out / "notes.txt").write_text("mine")  # not the twin's: left alone
    (tmp_path / "plain.toml").write_text('preset = "tiny"\n')
    assert run_mtls("-q", "simulate", "--config", tmp_path / "plain.toml", "--seed", "3", "-o", out).returncode == 0
    meta = json.loads((out / "twin.json").read_text())
    assert sorted(p.name for p in out.iterdir()) == sorted([*meta["files"].values(), "twin.json", "notes.txt"])
    assert not (out / "camera_1").exists()


def test_a_signal_at_any_rename_of_a_streamed_run_leaves_whole_sets(row, tmp_path, monkeypatch):
    """``mtls run`` writes the row on a background thread while the detector runs (mtls.pipeline.stream): a signal
    at any rename of either thread leaves the georef set and the detect set each whole or absent, no temporary
    name, and the next run writes the same bytes."""
    t = row / "twin"
    toml = tmp_path / "p.toml"
    toml.write_text(f'[input]\nlidar = ["{t}/side_1.pcap"]\ngnss = ["{t}/side_1.nmea"]\nrig = "{t}/rig.toml"\n')
    sets = [("georef/row.qc.json", ["georef/row.las"]),
            ("detect/row.run.json", ["detect/row.detections.csv", "detect/row.detections.geojson",
                                     "detect/row.labels.las"])]
    ref = tmp_path / "ref"
    r, calls = run(monkeypatch, ["run", toml, "--out", ref])
    assert r.returncode == 0, r.stderr
    assert states(ref, sets) == (["whole", "whole"], [])
    # the labels name their source cloud by its absolute path, here inside each run's own folder: not compared
    bytes_of = [(m, [n for n in ms if not n.endswith(".labels.las")]) for m, ms in sets]
    want = digest(ref, bytes_of)
    names = [str(p.relative_to(ref)) for p in calls]
    points = sorted({names.index(n) + 1 for n in names if n in ("georef/row.las", "georef/row.qc.json",
                                                                "detect/row.labels.las", "detect/row.run.json")}
                    | {1})  # the row staged (first rename), each set's first commit rename and marker
    assert len(points) >= 4, names
    for n, k in enumerate(points):
        sig, code = (signal.SIGINT, 130) if n % 2 == 0 else (signal.SIGTERM, 143)
        out = tmp_path / f"k{k}"
        r, _ = run(monkeypatch, ["run", toml, "--out", out], k, sig)
        assert r.returncode == code, (k, r.returncode, r.stderr)
        got, hidden = states(out, sets)
        assert hidden == [] and all(g in ("whole", "none") for g in got), (k, got, hidden)
        again = run_mtls("-q", "run", toml, "--out", out)
        assert again.returncode == 0, again.stderr
        assert states(out, sets) == (["whole", "whole"], [])
        assert digest(out, bytes_of) == want

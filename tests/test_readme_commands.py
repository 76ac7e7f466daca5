"""Issue 24, item 7: every ``mtls`` command line of the README runs, as a newcomer would run it.

The command lines are read from the README's fenced blocks (```` ```sh ```` and plain ones): a line that
starts with ``mtls`` (``\\`` continuations joined, ``&&`` chains split, the ``# ...`` comment dropped). They run
in README order, in this process (``run_mtls``), in one scratch folder prepared with the files they name:
:data:`INPUTS` maps each placeholder name to a file of a small digital twin (the ``tiny`` preset with two sides,
two trees and a camera: seconds to simulate) or of the real GRAP recording (``$MTLS_REALDATA``). A line with
optional parts (``[--force]``, ``[--workers 4 | --scheduler ADDR]``, ``--split none|m1|...``) runs twice:
with every optional part (its first alternative) and without any. Each run must exit 0 and leave the outputs
the README promises for it (:data:`PROMISES`: the ``-o`` target and the files named in the README's text).

:data:`NOT_RUN` lists the parts this machine cannot run, with the reason; the test asserts the README holds
exactly the command lines of :data:`PROMISES`, so a new README line fails here until it is added to the table.
"""

from __future__ import annotations

import dataclasses
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT, realdata_dir, run_mtls

README = ROOT / "README.md"

#: what a placeholder token of a README line stands for when it is run
TOKENS = {"N": "2", "ADDR": "tcp://127.0.0.1:1"}  # ADDR is in NOT_RUN: only the --workers alternative runs

#: alternatives a run leaves out, and why: the machine has no Dask cluster (``tests/pipeline/test_batch.py``
#: starts a real one on 127.0.0.1 for the same code path)
NOT_RUN = {
    "--scheduler tcp://10.0.0.5:8786": "needs a running dask.distributed scheduler at that address",
    "--scheduler ADDR": "needs a running dask.distributed scheduler",
}

#: placeholder name in the README -> how the scratch folder gets it. ``twin:NAME`` is a file of the twin's folder
#: (``georef_side_<k>.las``: that side georeferenced), ``grap:NAME`` a file of $MTLS_REALDATA/grap_mtls,
#: ``laz:NAME`` the twin's NAME written as LAZ, ``pcd:NAME`` as PCD, ``copy:PATH`` a file of the repository;
#: folders are built by :func:`_prepare`.
INPUTS = {
    "cloud.laz": "laz:georef_side_1.las",
    "tree.pcd": "pcd:georef_side_1.las",
    "rec.pcap": "grap:velodyne_data_20frames_sample.pcap",  # the GRAP recording: its track and rig are at hand
    "track.txt": "grap:GNSS_Track_data_sample.txt",
    "track.nmea": "twin:side_1.nmea",
    "side_1.pcap": "twin:side_1.pcap",
    "side_2.pcap": "twin:side_2.pcap",
    "side_1.nmea": "twin:side_1.nmea",
    "side_2.nmea": "twin:side_2.nmea",
    "rig.toml": "twin:rig.toml",
    "side_1.las": "twin:georef_side_1.las",
    "side_2.las": "twin:georef_side_2.las",
    "tree3.laz": "laz:georef_side_1.las",
    "row.laz": "laz:merged.las",
    "boxes.csv": "twin:truth_boxes.csv",
    "truth_boxes.csv": "twin:truth_boxes.csv",  # named by pipeline.toml (examples/quickstart.toml)
    "truth.las": "twin:truth.las",
    "t1.laz": "laz:georef_side_1.las",
    "t2.laz": "laz:georef_side_2.las",
    "tree1.laz": "laz:georef_side_1.las",
    "tree2.laz": "laz:georef_side_2.las",
    "t1.csv": "twin:truth_boxes.csv",
    "t2.csv": "twin:truth_boxes.csv",
    "georef_side_1.las": "twin:georef_side_1.las",
    "georef_side_2.las": "twin:georef_side_2.las",
    "trunks.csv": "twin:trunks.csv",
    "pipeline.toml": "copy:examples/quickstart.toml",
    "detect.toml": "copy:examples/detect_ester.toml",
    "sweep.toml": "copy:examples/fig7a.toml",
    # folders: recordings.csv, rows/, truth/, boxes/, camera_1/, camera_2/, LFuji-air/ and examples/ (_prepare)
}

#: a line whose placeholder means another file than INPUTS says: (line, name) -> source
OVERRIDES = {
    # LiDAR odometry on the twin's side 1 (its NMEA log and rig); the GRAP sample's track is not NMEA
    ("mtls georef --lidar rec.pcap --gnss track.nmea --rig rig.toml -o cloud.las --odometry icp", "rec.pcap"):
        "twin:side_1.pcap",
}

#: every README command line -> the outputs it promises (paths in the scratch folder; a folder must hold files),
#: and text its stdout must hold. The README's line is the key, exactly.
PROMISES: dict[str, dict] = {
    "mtls simulate --preset tiny --seed 7 -o twin/": {"files": ["twin/side_1.pcap", "twin/truth_boxes.csv"]},
    "mtls run twin/quickstart.toml": {"files": ["twin/out/report.md", "twin/out/report.html"],
                                      "stdout": ["F1", "Success_L"]},
    "mtls simulate --preset paper --seed 1 -o paper/": {"copy_twin": "the paper twin takes minutes (tests/sim "
                                                        "simulates it): the two-sided tiny twin stands in"},
    "mtls run paper/demo.toml": {"files": ["paper/run/report.md", "paper/run/report.html"], "stdout": ["F1"]},
    "mtls info cloud.laz tree.pcd rec.pcap": {"stdout": ["cloud.laz", "tree.pcd", "rec.pcap", "reflectance"]},
    "mtls convert tree.pcd tree.las": {"files": ["tree.las"]},
    "mtls convert rec.pcap sensor.las": {"files": ["sensor.las"]},
    "mtls georef --lidar rec.pcap --gnss track.txt --rig examples/rig_grap.toml -o cloud.las [--crs EPSG:25831]":
        {"files": ["cloud.las", "cloud.qc.json"]},
    "mtls georef --lidar side_1.pcap side_2.pcap --gnss side_1.nmea side_2.nmea --rig rig.toml -o row.las":
        {"files": ["row.las", "row.qc.json"]},
    "mtls georef --manifest recordings.csv --rig rig.toml -o row.las": {"files": ["row.las", "row.qc.json"]},
    "mtls georef --lidar rec.pcap --gnss track.nmea --rig rig.toml -o cloud.las --odometry icp":
        {"files": ["cloud.las", "cloud.qc.json"], "text": {"cloud.qc.json": '"per_rotation"'}},
    "mtls merge side_1.las side_2.las -o row.las [--columns common]": {"files": ["row.las"]},
    "mtls simulate --preset paper --seed 1 -o twin/ [--check]": {
        # the paper twin takes minutes: the same command with --preset tiny runs instead, without --check, whose
        # fidelity gates are the paper twin's (tests/sim/test_twin.py runs them on it)
        "replace": ("--preset paper", "--preset tiny"), "bare_only": True,
        "files": ["twin/side_1.pcap", "twin/side_1.nmea", "twin/rig.toml", "twin/truth_boxes.csv",
                  "twin/truth_apples.csv", "twin/truth.las", "twin/twin.json"]},
    "mtls detect tree3.laz -o out/ [--config detect.toml] [--split none|m1|m2|m3] [--no-fp-filter] [--sphere-fit] "
    "[--labels all]": {"files": ["out/tree3.labels.las", "out/tree3.detections.csv", "out/tree3.run.json"]},
    "mtls evaluate out/tree3.labels.las --truth boxes.csv [-o scores.json] "
    "[--assignment paper|public_code|one_to_one]": {"files": [], "full_files": ["scores.json"]},
    "mtls labels expand out/tree3.labels.las -o tree3.full.las": {"files": ["tree3.full.las"]},
    "mtls detect rows/ -r -o out/ [--workers 4 | --scheduler tcp://10.0.0.5:8786] [--force]":
        {"files": ["out/a.labels.las", "out/b.labels.las", "out/batch.json"]},
    "mtls detect row.laz -o out/ --tile-m 10": {"files": ["out/row.labels.las", "out/row.detections.csv"]},
    "mtls run pipeline.toml [-o out/] [--force]": {"files": ["out/report.md", "out/report.html"]},
    "mtls orchard row.las --detections out/ -o orchard/": {"files": ["orchard/row.trees.csv", "orchard/row.fruit.csv",
                                                                      "orchard/block.csv"]},
    "mtls evaluate out/ --truth truth/": {"stdout": ["tree3", "row"]},
    "mtls convert rows/ -o laz/ --to laz": {"files": ["laz/a.laz"]},  # rows/sub/b.laz: only with -r
    "mtls steps tree3.laz --truth boxes.csv": {"stdout": ["S+M1", "S+M2", "S+M3"]},
    "mtls reflectance truth.las -o refl/": {"files": ["refl/"], "glob": ["refl/*.csv", "refl/*.png"]},
    "mtls sweep t1.laz t2.laz --truth boxes/ --grid sweep.toml -o sweep/ [--workers N | --scheduler ADDR]":
        {"files": ["sweep/results.csv", "sweep/best.toml", "sweep/sweep.json", "sweep/report.html"]},
    "mtls sweep tree3.laz --truth boxes.csv --grid examples/fig7a.toml -o fig7a/":
        {"files": ["fig7a/results.csv", "fig7a/best.toml", "fig7a/report.html"]},
    "mtls sweep tree3.laz --truth boxes.csv --param detect.dbscan_eps_m=0.02:0.05:0.005 --param split=m1,m2 -o s/":
        {"files": ["s/results.csv", "s/best.toml"]},
    "mtls report out/ [-o report.html]": {"files": ["out/report.html"], "full_files": ["report.html"]},
    "mtls size --detections det/ --frames camera_1 --gnss side_1.nmea [--labels det/x.labels.las] "
    "[--segment chromaticity] -o sizes.csv": {"files": ["sizes.csv", "sizes.json"],  # det/: _prepare
                                              "replace": ("det/x.labels.las", "det/georef_side_1.labels.las")},
    "mtls count-views --frames camera_1 camera_2 --gnss side_1.nmea side_2.nmea --detections det/ --trees trunks.csv "
    "--time-offset estimate -o tracks.csv": {"files": ["tracks.csv", "tracks.json", "tracks.tree_counts.csv"]},
    "mtls train tree1.laz tree2.laz --truth t1.csv t2.csv -o model.skops": {"files": ["model.skops"]},
    "mtls detect tree3.laz -o out/ --model model.skops": {"files": ["out/tree3.labels.las"]},
    "mtls train --convert old_model.pkl -o model.skops": {"files": ["model.skops"]},
    # Sizing fruit and Counting across views
    "mtls detect georef_side_1.las -o det --sphere-fit": {"files": ["det/georef_side_1.labels.las"]},
    "mtls size --detections det --frames camera_1 --gnss side_1.nmea --labels det/georef_side_1.labels.las "
    "-o sizes.csv": {"files": ["sizes.csv", "sizes.json"]},
    "mtls merge georef_side_1.las georef_side_2.las -o merged.las": {"files": ["merged.las"]},
    "mtls detect merged.las -o detm": {"files": ["detm/merged.labels.las"]},
    "mtls count-views --frames camera_1 camera_2 --gnss side_1.nmea side_2.nmea --detections detm "
    "--trees trunks.csv --time-offset estimate -o tracks.csv": {"files": ["tracks.csv", "tracks.tree_counts.csv"]},
    # labelling a new orchard: a line that serves the page runs with --export (the page itself is driven in headless
    # Chromium by tests/label/test_browser.py); the journals of tree1 and tree2 are the scripted labeller's, made
    # by _prepare through the session's API, so the boxes train reads are real labels
    "mtls detect tree1.laz tree2.laz -o review/": {"files": ["review/tree1.labels.las", "review/tree2.labels.las"]},
    "mtls label tree1.laz --detections review/ -o labels/tree1/": {
        "replace": ("-o labels/tree1/", "-o labels/tree1/ --export"), "stdout": ["fruit", "of"],
        "files": ["labels/tree1/boxes.csv", "labels/tree1/reviewed.csv", "labels/tree1/ground_truth/tree1",
                  "labels/tree1/label.json"]},
    "mtls label tree2.laz --detections review/ -o labels/tree2/": {
        "replace": ("-o labels/tree2/", "-o labels/tree2/ --export"), "files": ["labels/tree2/boxes.csv"]},
    "mtls train tree1.laz tree2.laz --truth labels/tree1/boxes.csv labels/tree2/boxes.csv -o orchard.skops":
        {"files": ["orchard.skops"]},
    "mtls detect rows/ -r -o season/ --model orchard.skops": {"files": ["season/a.labels.las", "season/b.labels.las"]},
    "mtls detect tree3.laz -o check/ --model orchard.skops": {"files": ["check/tree3.labels.las"]},
    "mtls label tree3.laz --detections check/ -o labels/tree3/ --model orchard.skops": {
        "replace": ("--model orchard.skops", "--model orchard.skops --export"),
        "files": ["labels/tree3/journal.jsonl", "labels/tree3/reviewed.csv"]},
    "mtls evaluate check/tree3.labels.las --truth labels/tree3/boxes.csv": {"stdout": ["F1"]},
    "mtls label tree1.laz --detections review/ -o labels/tree1/ --export": {"files": ["labels/tree1/boxes.csv"],
                                                                            "stdout": ["fruit"]},
    # the paper's evaluation on LFuji-air
    "mtls detect LFuji-air/pointclouds/ -o lfuji/": {"files": ["lfuji/Fuji_tree3.labels.las"]},
    "mtls evaluate lfuji/ --truth LFuji-air/ground_truth/": {"stdout": ["F1"]},
    "mtls steps LFuji-air/pointclouds/Fuji_tree3.txt --truth LFuji-air/ground_truth/Fuji_tree3/":
        {"stdout": ["S+M2"]},
    "mtls sweep LFuji-air/pointclouds/ --truth LFuji-air/ground_truth/ --grid examples/fig7a.toml -o fig7a/":
        {"files": ["fig7a/results.csv", "fig7a/best.toml"]},
    "mtls report lfuji/": {"files": ["lfuji/report.html"]},
}


def readme_commands(text: str) -> list[str]:
    """The README's ``mtls`` command lines, in order: from every fenced block that is ``sh`` or plain."""
    cmds, block = [], None
    lines = iter(text.splitlines())
    for line in lines:
        if line.startswith("```"):
            block = None if block is not None else line[3:].strip()
            continue
        if block not in ("sh", ""):
            continue
        while line.endswith("\\"):
            line = line[:-1] + " " + next(lines).strip()
        code = re.split(r"\s+#\s", line, maxsplit=1)[0].strip()
        chain = [c.strip() for c in code.split(" && ")]
        if any(c.startswith("mtls ") for c in chain):
            cmds += chain  # a chain's other commands (cp) run too, in order
    return [re.sub(r"\s+", " ", c) for c in cmds]


def variants(cmd: str) -> list[tuple[str, list[str]]]:
    """``("full", argv)`` with every optional part (its first alternative) and ``("bare", argv)`` without any;
    one ``("only", argv)`` when the line has none."""
    groups = re.findall(r"\[([^\]]*)\]", cmd)
    bare = re.sub(r"\s*\[[^\]]*\]", "", cmd)
    if not groups:
        return [("only", _argv(cmd))]
    full = re.sub(r"\[([^\]]*)\]", lambda m: m.group(1).split(" | ")[0], cmd)
    return [("full", _argv(full)), ("bare", _argv(bare))]


def _argv(cmd: str) -> list[str]:
    toks = shlex.split(cmd)[1:]
    return [TOKENS.get(t, t.split("|")[0] if "|" in t and not t.startswith("tcp") else t) for t in toks]


def test_every_readme_command_line_is_in_the_table():
    cmds = [c for c in readme_commands(README.read_text()) if c.startswith("mtls ")]
    missing = [c for c in cmds if c not in PROMISES]
    stale = [c for c in PROMISES if c not in cmds]
    assert not missing, f"README command lines missing from PROMISES in {__file__}: {missing}"
    assert not stale, f"PROMISES lines no longer in the README: {stale}"
    # the parts not run are exactly the README's scheduler addresses
    parts = {p for c in cmds for g in re.findall(r"\[([^\]]*)\]", c) for p in g.split(" | ")
             if p.startswith("--scheduler")}
    assert parts == set(NOT_RUN)


# ---------------------------------------------------------------------------------------------------------------
# the scratch folder

def _twin(root: Path) -> Path:
    """The tiny twin with two sides, two trees and a 640 x 480 camera, georeferenced; its trunks in trunks.csv."""
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate
    from tests.sizing.conftest import write_trunks

    cfg = preset("tiny")
    cfg = dataclasses.replace(
        cfg, scene=dataclasses.replace(cfg.scene, n_trees=2), motion=dataclasses.replace(cfg.motion, sides=2),
        camera=dataclasses.replace(cfg.camera, enabled=True, width_px=640, height_px=480, fx_px=500.0, fy_px=500.0,
                                   frame_rate_hz=2.0, time_offset_s=0.11))
    d = root / "twin_kit"
    simulate(cfg, 4, d)
    georeference_twin(d)
    assert run_mtls("-q", "merge", d / "georef_side_1.las", d / "georef_side_2.las", "-o", d / "merged.las"
                    ).returncode == 0
    write_trunks(d)
    return d


def _source(spec: str, twin: Path, work: Path, name: str) -> None:
    import mtls.io as mio

    kind, _, rel = spec.partition(":")
    dst = work / name
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists() or dst.is_symlink():
        dst.unlink()
    if kind == "twin":
        shutil.copyfile(twin / rel, dst)
    elif kind == "grap":
        shutil.copyfile(realdata_dir() / "grap_mtls" / rel, dst)
    elif kind == "copy":
        shutil.copyfile(ROOT / rel, dst)
    elif kind in ("laz", "pcd"):
        mio.write(mio.read(twin / rel), dst)
    else:
        raise AssertionError(spec)


def _prepare(twin: Path, work: Path) -> None:
    for name, spec in INPUTS.items():
        _source(spec, twin, work, name)
    shutil.copytree(ROOT / "examples", work / "examples")
    (work / "recordings.csv").write_text("lidar,gnss\nside_1.pcap,side_1.nmea\nside_2.pcap,side_2.nmea\n")
    _source("laz:georef_side_1.las", twin, work, "rows/a.laz")
    _source("laz:georef_side_2.las", twin, work, "rows/sub/b.laz")
    for stem in ("tree3", "row", "a", "b"):
        _source("twin:truth_boxes.csv", twin, work, f"truth/{stem}.csv")
    for stem in ("t1", "t2"):
        _source("twin:truth_boxes.csv", twin, work, f"boxes/{stem}.csv")
    for k in (1, 2):
        shutil.copytree(twin / f"camera_{k}", work / f"camera_{k}")
    # det/: side 1's detections, as the Sizing section's first line makes them (the Command line's size and
    # count-views lines take that folder; size's --labels is the labelled cloud of each detections file in it)
    assert run_mtls("-q", "detect", "georef_side_1.las", "-o", "det/", "--sphere-fit", cwd=work).returncode == 0
    # labels/tree1/, labels/tree2/: the scripted labeller's journals on review/ (the Labelling section's detections)
    _label_trees(twin, work)
    # LFuji-air: a tree cloud as headerless text x y z R extra, its truth a folder of one file per apple
    import mtls.io as mio
    from mtls.io.boxes import read_truth

    lf = work / "LFuji-air"
    (lf / "pointclouds").mkdir(parents=True)
    c = mio.read(twin / "georef_side_1.las")
    origin = np.floor(c.xyz.min(axis=0))  # LFuji-air's clouds are in a local metric frame
    r = np.asarray(c["reflectance"], np.float64)
    (lf / "pointclouds" / "Fuji_tree3.txt").write_text(
        "".join(f"{x:.4f} {y:.4f} {z:.4f} {v:.2f} 0\n" for (x, y, z), v in zip(c.xyz - origin, r, strict=True)))
    gt = lf / "ground_truth" / "Fuji_tree3"
    gt.mkdir(parents=True)
    boxes = read_truth(twin / "truth_boxes.csv")
    for i, lo, hi in zip(boxes.ids, boxes.min_xyz - origin, boxes.max_xyz - origin, strict=True):
        (gt / f"apple_{int(i) + 1:03d}.txt").write_text(f"{lo[0]:.4f} {lo[1]:.4f} {lo[2]:.4f}\n"
                                                         f"{hi[0]:.4f} {hi[1]:.4f} {hi[2]:.4f}\n")


def _label_trees(twin: Path, work: Path) -> None:
    """The journals of labels/tree1/ and labels/tree2/: the scripted labeller who knows the twin's truth reviews
    review/'s detections of tree1.laz and tree2.laz (sides 1 and 2) through the session's API."""
    from mtls.label.session import Session
    from tests.label.labeller import Truth, label_by_api

    assert run_mtls("-q", "detect", "tree1.laz", "tree2.laz", "-o", "review/", cwd=work).returncode == 0
    for name in ("tree1", "tree2"):
        session = Session(work / f"{name}.laz", work / "review", work / "labels" / name)
        try:
            label_by_api(session, Truth.of(work / f"{name}.laz", twin / "truth.las"))
        finally:
            session.close()


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    root = tmp_path_factory.mktemp("readme")
    twin = _twin(root)
    work = root / "newcomer"
    work.mkdir()
    _prepare(twin, work)
    return twin, work


def _check(cmd: str, how: str, work: Path, run: subprocess.CompletedProcess) -> None:
    promise = PROMISES[cmd]
    assert run.returncode == 0, f"{cmd} ({how}): exit {run.returncode}\n{run.stderr[-3000:]}"
    for f in promise.get("files", []) + (promise.get("full_files", []) if how == "full" else []):
        p = work / f
        assert p.exists(), f"{cmd} ({how}): {f} not written"
        assert (any(p.iterdir()) if p.is_dir() else p.stat().st_size > 0), f"{cmd} ({how}): {f} is empty"
    for pattern in promise.get("glob", []):
        assert list(work.glob(pattern)), f"{cmd} ({how}): nothing matches {pattern}"
    for text in promise.get("stdout", []):
        assert text in run.stdout, f"{cmd} ({how}): {text!r} not in its output\n{run.stdout[-2000:]}"
    for f, text in promise.get("text", {}).items():
        assert text in (work / f).read_text(), f"{cmd} ({how}): no {text!r} in {f}"


@pytest.mark.slow
@pytest.mark.realdata
def test_every_readme_command_line_runs(scratch):
    twin, work = scratch
    done, failed = [], []
    for cmd in readme_commands(README.read_text()):
        if not cmd.startswith("mtls "):
            assert cmd.split()[0] == "cp", f"a README command line runs {cmd!r}: add it to {__file__}"
            subprocess.run(cmd, shell=True, cwd=work, check=True)
            continue
        promise = PROMISES[cmd]
        if "copy_twin" in promise:
            shutil.copytree(twin, work / cmd.split()[-1])
            done.append(cmd)
            continue
        line = cmd.replace(*promise["replace"]) if "replace" in promise else cmd
        for (key, name), spec in OVERRIDES.items():
            if key == cmd:
                _source(spec, twin, work, name)
        runs = variants(line)
        for how, argv in sorted(runs, key=lambda r: r[0] == "bare"):  # the bare form last: the defaults stay
            if "--scheduler" in argv or (how == "full" and promise.get("bare_only")):
                continue
            if cmd == "mtls train --convert old_model.pkl -o model.skops":
                _old_pickle(work)
            r = run_mtls(*argv, cwd=work)
            try:
                _check(cmd, how, work, r)
            except AssertionError as exc:  # every failing line is reported, not only the first
                failed.append(str(exc))
        for key, name in OVERRIDES:
            if key == cmd:  # back to what the other lines mean by that name
                _source(INPUTS[name], twin, work, name)
        done.append(cmd)
    assert not failed, "\n\n".join(failed)
    assert done == [c for c in readme_commands(README.read_text()) if c.startswith("mtls ")]


def _old_pickle(work: Path) -> None:
    """``old_model.pkl``: the model just trained (``model.skops``) in mtls 0.1's pickle format."""
    import pickle

    from mtls.calibrate.learn import load_model

    doc = {"mtls_model": 2, "model": load_model(work / "model.skops")}
    (work / "old_model.pkl").write_bytes(pickle.dumps(doc))

"""mtls never overwrites its own outputs by accident (issue 24, item 3): inputs that would write the same output
are a usage error naming both, an output folder inside the input tree is never read back as input (every output
kind is recognised), and an input that is an output of the run's destination is refused."""

import hashlib
import json
from pathlib import Path

import pytest

import mtls.io as mio
from mtls.errors import UsageError
from mtls.pipeline.detect import DetectJob
from mtls.pipeline.inputs import MTLS_OUTPUTS, expand_inputs, is_mtls_output
from mtls.pipeline.orchard import OUTPUTS as ORCHARD_OUTPUTS
from tests.cluster.scene import apple_scene
from tests.conftest import run_mtls


def small_cloud(path, seed=0):
    cloud, _ = apple_scene(seed=seed, n_apples=8, pairs=2, leaves=3_000)
    return mio.write(cloud, path)


def digests(folder):
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and not p.name.endswith(".run.json")
            and p.name != "batch.json"}


def test_two_inputs_with_one_stem_are_a_usage_error_naming_both(tmp_path):
    a = small_cloud((tmp_path / "rows" / "a").mkdir(parents=True) or tmp_path / "rows" / "a" / "x.las", 0)
    b = small_cloud((tmp_path / "rows" / "b").mkdir(parents=True) or tmp_path / "rows" / "b" / "x.las", 1)
    r = run_mtls("detect", tmp_path / "rows", "-r", "-o", tmp_path / "out")
    assert r.returncode == 2, r.stderr
    assert str(a) in r.stderr and str(b) in r.stderr and "would both write x.detections.csv" in r.stderr
    assert not (tmp_path / "out").exists()  # refused before any work
    # x.las and x.labels.las have one stem too (the labelled cloud's outputs are x.*)
    c = small_cloud(tmp_path / "x.labels.las", 2)
    with pytest.raises(UsageError, match="both write"):
        from mtls.pipeline.batch import run_batch

        run_batch([a, c], DetectJob(out_dir=str(tmp_path / "o2")), out_dir=tmp_path / "o2", workers=1)


def test_an_output_folder_inside_the_input_tree_is_never_read_back(tmp_path):
    rows = tmp_path / "rows"
    inputs = [small_cloud((rows / "r1").mkdir(parents=True) or rows / "r1" / "t1.las", 0),
              small_cloud(rows / "t2.las", 1)]
    out = rows / "out"
    first = run_mtls("detect", rows, "-r", "-o", out, "--workers", "1")
    assert first.returncode == 0, first.stderr
    before = digests(out)
    assert sorted(before) == sorted(f"t{k}{s}" for k in (1, 2) for s in (".detections.csv", ".detections.geojson",
                                                                          ".labels.las"))
    assert sorted(map(str, expand_inputs([rows], recursive=True))) == sorted(map(str, inputs))
    again = run_mtls("detect", rows, "-r", "-o", out, "--workers", "1")  # the README's way to resume
    assert again.returncode == 0, again.stderr
    items = json.loads((out / "batch.json").read_text())["items"]
    assert sorted(i["input"] for i in items) == sorted(map(str, inputs))
    assert [i["status"] for i in items] == ["skipped", "skipped"]
    assert digests(out) == before
    # outputs beside their inputs (-o the input folder): run again, nothing read back, nothing rewritten
    assert run_mtls("detect", rows / "r1", "-o", rows / "r1").returncode == 0
    beside = digests(rows / "r1")
    assert run_mtls("detect", rows / "r1", "-o", rows / "r1").returncode == 0
    assert digests(rows / "r1") == beside
    # a folder that holds only outputs gives no input: `mtls detect out/ -o out/` cannot overwrite its input
    r = run_mtls("detect", out, "-o", out)
    assert r.returncode == 2 and "no cloud file" in r.stderr
    assert digests(out) == before


def test_an_input_that_is_an_output_of_the_destination_is_refused(tmp_path):
    src = small_cloud(tmp_path / "t.las")
    out = tmp_path / "out"
    assert run_mtls("detect", src, "-o", out).returncode == 0
    before = digests(out)
    for name in ("t.labels.las", "t.detections.csv"):  # its own output; another output of the same kind
        r = run_mtls("detect", out / name, "-o", out)
        assert r.returncode == 2, r.stderr
        assert f"{out / name} is an output of mtls detect" in r.stderr
    assert digests(out) == before
    # the labelled cloud into another folder is a fine input (a labelled cloud detected again)
    assert run_mtls("detect", out / "t.labels.las", "-o", tmp_path / "again").returncode == 0
    assert (tmp_path / "again" / "t.run.json").is_file()


def test_every_output_kind_is_recognised(twin_factory, tmp_path):
    """What the commands write, listed from their runs: each file is a kind of MTLS_OUTPUTS, and the folders
    yield nothing but the inputs put there."""
    twin = twin_factory("tiny", 7).out_dir
    written = {p.relative_to(twin) for p in twin.rglob("*") if p.is_file()}
    assert written and all(is_mtls_output(p, ["simulate"]) for p in written), sorted(written)
    with pytest.raises(UsageError, match="no cloud file"):
        expand_inputs([twin], recursive=True)  # truth.las, truth_boxes.csv, ... are the twin's, not inputs
    runs = tmp_path / "runs"
    src = small_cloud(runs.mkdir() or runs / "row.las")
    det, sw, refl = runs / "det", runs / "sw", runs / "refl"
    assert run_mtls("detect", src, "-o", det, "--sphere-fit").returncode == 0
    from mtls.io.boxes import write_boxes_csv

    _, boxes = apple_scene(seed=0, n_apples=8, pairs=2, leaves=3_000)
    write_boxes_csv(boxes, tmp_path / "truth" / "row.csv")
    r = run_mtls("sweep", det / "row.labels.las", "--truth", tmp_path / "truth", "--param",
                 "detect.reflectance_min_pct=55,65", "-o", sw, "--workers", "1")
    assert r.returncode == 0, r.stderr
    r = run_mtls("reflectance", twin / "truth.las", "-o", refl)
    assert r.returncode == 0, r.stderr
    for folder, command in ((det, "detect"), (sw, "sweep"), (refl, "reflectance")):
        names = [p.relative_to(folder) for p in folder.rglob("*") if p.is_file()]
        assert names, folder
        assert all(is_mtls_output(n, [command, "batch"]) for n in names), (command, names)
    assert expand_inputs([runs], recursive=True) == [src]
    # the writers' own lists are those of MTLS_OUTPUTS
    assert {f"*{s}" for s in ORCHARD_OUTPUTS.values()} <= set(MTLS_OUTPUTS["orchard"])
    detect_names = {p.name.replace("x", "*", 1) for p in DetectJob(out_dir="o").outputs(Path("x.las")).values()}
    assert detect_names <= set(MTLS_OUTPUTS["detect"]) and len(detect_names) == 4
    assert not is_mtls_output("row.las") and not is_mtls_output("georef_side_1.las")  # georef clouds are inputs

"""One convention: every command's options against the table of shared options (mtls.cli.options.SHARED_OPTIONS).

The same name has the same meaning, type and metavar in every command; no option is spelled two ways;
every command takes -q and -v, and -q leaves only errors; an old spelling still works, with a warning that
names the new one; ``-o dir/`` prints and writes no ``//``; numba's TBB warning is not shown.
"""

from __future__ import annotations

import argparse
import json
import os
import warnings
from collections import defaultdict

import numpy as np
import pytest

import mtls.io as mio
from mtls.cli.main import COMMANDS, build_parser
from mtls.cli.options import SHARED_OPTIONS, out_path
from mtls.cloud import PointCloud
from tests.conftest import run_mtls

SUFFIXES = ("-s", "-m", "-deg", "-pct", "-px")  # units a name must not carry in one command and not in another


def subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def visible_options(p: argparse.ArgumentParser) -> list[argparse.Action]:
    """The options a command shows (deprecated spellings are hidden, help=SUPPRESS)."""
    return [a for a in p._actions if a.option_strings and a.help is not argparse.SUPPRESS
            and not isinstance(a, argparse._HelpAction)]


def long_name(action: argparse.Action) -> str:
    return next(s for s in action.option_strings if s.startswith("--"))


def test_every_command_is_parsed():
    assert set(subparsers()) == set(COMMANDS) and len(COMMANDS) == 18


def test_an_option_of_several_commands_is_in_the_table_and_added_from_it():
    users = defaultdict(list)
    for command, p in subparsers().items():
        for a in visible_options(p):
            users[long_name(a)].append((command, a))
    for name, uses in users.items():
        if name in ("--verbose", "--quiet"):
            continue
        if len(uses) > 1:
            assert name in SHARED_OPTIONS, f"{name} is taken by {[c for c, _ in uses]} but not in the table"
        if name not in SHARED_OPTIONS:
            continue
        spec = SHARED_OPTIONS[name]
        for command, a in uses:
            assert getattr(a, "shared", None) == name, f"mtls {command} {name} is not added from the table"
            flags = spec.flags
            if spec.action is argparse.BooleanOptionalAction:  # --x and its --no-x
                flags += tuple("--no-" + f[2:] for f in spec.flags if f.startswith("--"))
            assert tuple(a.option_strings) == flags, (command, a.option_strings)
            assert a.type is spec.type, (command, name, a.type)
            if spec.action == "store_true":
                assert isinstance(a, argparse._StoreTrueAction), (command, name)
            elif spec.metavars:
                assert a.metavar in spec.metavars, (command, name, a.metavar)
            else:
                assert a.metavar == spec.metavar, (command, name, a.metavar)


def test_the_same_destination_has_one_spelling_in_every_command():
    spellings = defaultdict(set)
    for p in subparsers().values():
        for a in visible_options(p):
            spellings[long_name(a)].add(a.dest)
    # and no name is another's with a unit suffix or an in- prefix (--time-offset-s against --time-offset)
    names = set(spellings)
    for name in names:
        for suffix in SUFFIXES:
            if name.endswith(suffix):
                assert name[: -len(suffix)] not in names, f"{name} and {name[: -len(suffix)]}"
        if name.startswith("--in-"):
            assert "--" + name[len("--in-"):] not in names, name


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_takes_q_and_v(command):
    p = subparsers()[command]
    flags = {s for a in p._actions for s in a.option_strings}
    assert {"-q", "--quiet", "-v", "--verbose"} <= flags


def test_the_renamed_options_are_the_tables_with_their_old_spelling_hidden():
    cmds = subparsers()
    georef = {s: a for a in cmds["georef"]._actions for s in a.option_strings}
    assert georef["--time-offset"].dest == georef["--time-offset-s"].dest == "time_offset_s"
    assert georef["--time-offset-s"].help is argparse.SUPPRESS
    assert "--time-offset-s" not in cmds["georef"].format_help()
    convert = {s: a for a in cmds["convert"]._actions for s in a.option_strings}
    assert convert["--format"].dest == convert["--in-format"].dest
    size = {s: a for a in cmds["size"]._actions for s in a.option_strings}
    assert size["--diameter-model"].dest == size["--model"].dest == "model"
    assert size["--labels"].dest == size["--cloud"].dest == "cloud"
    for command in ("steps", "report"):
        md = {s: a for a in cmds[command]._actions for s in a.option_strings}["--markdown"]
        assert md.metavar == "FILE"


def test_an_old_spelling_does_what_the_new_one_does_and_warns_naming_it(tmp_path):
    args = ["georef", "--lidar", tmp_path / "missing.pcap", "--gnss", tmp_path / "missing.nmea", "--rig",
            tmp_path / "rig.toml", "-o", tmp_path / "out.las"]
    new = build_parser().parse_args([str(a) for a in [*args, "--time-offset", "0.25"]])
    old = build_parser().parse_args([str(a) for a in [*args, "--time-offset-s", "0.25"]])
    assert new.time_offset_s == old.time_offset_s == 0.25
    assert not hasattr(new, "_deprecated")
    assert old._deprecated == ["--time-offset-s is deprecated and goes in the next release: use --time-offset"]
    r = run_mtls(*args, "--time-offset-s", "0.25")  # the run itself fails (no files): the warning comes first
    assert "WARNING mtls.cli: --time-offset-s is deprecated and goes in the next release: use --time-offset" in r.stderr
    assert run_mtls("-q", *args, "--time-offset-s", "0.25").stderr.count("deprecated") == 0  # -q: only errors


def test_time_offset_words_are_each_commands_own(tmp_path):
    r = run_mtls("count-views", "--frames", tmp_path, "--gnss", tmp_path / "x.nmea", "-o", tmp_path / "t.csv",
                 "--time-offset", "auto")
    assert r.returncode == 2
    assert "argument --time-offset: expected seconds or 'estimate'; got 'auto'" in r.stderr
    r = run_mtls("size", "--detections", tmp_path, "--frames", tmp_path, "--gnss", tmp_path / "x.nmea",
                 "-o", tmp_path / "s.csv", "--time-offset", "estimate")
    assert r.returncode == 2 and "argument --time-offset: expected seconds; got 'estimate'" in r.stderr


def test_out_path_drops_repeated_and_trailing_slashes():
    assert out_path("dir/") == "dir"
    assert out_path("a//b///") == "a/b"
    assert out_path("/") == "/"
    assert out_path("-") == "-"
    assert out_path("./x.las") == "./x.las"


BASE = np.array([336297.0, 4623494.0, 312.0])


def write_pair(tmp_path):
    """A cloud of two apple-like blobs (R 70 %) in leaves (R 20 %), and a truth box around the first blob."""
    rng = np.random.default_rng(0)
    blob_a = rng.normal(scale=0.015, size=(200, 3))
    blob_b = rng.normal(scale=0.015, size=(200, 3)) + [1.0, 0, 0]
    leaves = rng.uniform(-1, 2, (400, 3))
    xyz = BASE + np.vstack([blob_a, blob_b, leaves])
    refl = np.r_[np.full(400, 70.0), np.full(400, 20.0)].astype(np.float32)
    ids = np.r_[np.full(200, 1), np.full(200, 2), np.full(400, -1)].astype(np.int32)
    cloud = PointCloud(xyz, {"reflectance": refl}, crs="EPSG:25831", frame="utm")
    mio.write(cloud, tmp_path / "row.las")
    mio.write(cloud.with_columns(detection_id=ids), tmp_path / "row.labels.las")
    lo, hi = BASE - 0.06, BASE + 0.06
    truth = tmp_path / "truth.csv"
    truth.write_text("id,xmin,ymin,zmin,xmax,ymax,zmax\n1," + ",".join(f"{v:.3f}" for v in [*lo, *hi]) + "\n")
    return tmp_path / "row.las", tmp_path / "row.labels.las", truth


@pytest.fixture()
def labelled(tmp_path):
    """The labelled cloud (two detections, one in the one box: TP 1, FP 1 by construction) and its truth."""
    _, labels, truth = write_pair(tmp_path)
    return labels, truth


def test_q_silences_evaluate_and_report(labelled, tmp_path):
    path, truth = labelled
    loud = run_mtls("evaluate", path, "--truth", truth, "-o", tmp_path / "ev" / "scores.json")
    assert loud.returncode == 0, loud.stderr
    scores = json.loads((tmp_path / "ev" / "scores.json").read_text())
    assert (scores["tp_id"], scores["fp_id"]) == (1, 1), scores
    quiet = run_mtls("-q", "evaluate", path, "--truth", truth, "-o", tmp_path / "ev" / "scores.json")
    assert quiet.returncode == 0 and quiet.stdout == "" and quiet.stderr == ""
    assert (tmp_path / "ev" / "scores.json").is_file()  # -q drops the report, not the outputs
    loud = run_mtls("report", tmp_path / "ev", "-o", tmp_path / "r.html")
    assert loud.returncode == 0 and "report:" in loud.stdout, loud.stderr
    quiet = run_mtls("report", tmp_path / "ev", "-o", tmp_path / "r2.html", "-q")
    assert quiet.returncode == 0 and quiet.stdout == "" and quiet.stderr == ""
    assert (tmp_path / "r2.html").stat().st_size > 0


def test_q_silences_sweep_and_o_dir_slash_prints_no_double_slash(tmp_path):
    cloud, _, truth = write_pair(tmp_path)
    out = f"{tmp_path}/sweep/"
    loud = run_mtls("sweep", cloud, "--truth", truth, "-o", out, "--param", "detect.reflectance_min_pct=50,60",
                    "--workers", "1")
    assert loud.returncode in (0, 1), loud.stderr
    assert "//" not in loud.stdout + loud.stderr
    assert f"{tmp_path}/sweep/best.toml" in loud.stdout
    assert "//" not in (tmp_path / "sweep" / "sweep.json").read_text()
    quiet = run_mtls("-q", "sweep", cloud, "--truth", truth, "-o", out, "--param",
                     "detect.reflectance_min_pct=50,60", "--workers", "1")
    assert quiet.returncode == loud.returncode and quiet.stdout == ""


def test_the_command_line_hides_numbas_tbb_warning(monkeypatch):
    from numba.core.errors import NumbaWarning
    from numba.np.ufunc import parallel

    class OldTbb:  # a TBB older than numba accepts, as some machines carry (interface 12050 < 12060)
        def __init__(self, name):
            self.TBB_runtime_interface_version = lambda: 12050

    monkeypatch.setattr(parallel, "CDLL", OldTbb)
    with pytest.warns(NumbaWarning, match="TBB threading layer requires TBB"), pytest.raises(ImportError):
        parallel._check_tbb_version_compatible()  # outside the command line: the warning is there

    def probe_tbb(args):
        try:
            parallel._check_tbb_version_compatible()
        except ImportError:
            pass
        return 0

    import mtls.cli.info

    monkeypatch.delenv("PYTHONWARNINGS", raising=False)
    seen = {}
    monkeypatch.setattr(mtls.cli.info, "run", lambda args: seen.setdefault("env", os.environ.get("PYTHONWARNINGS"))
                        and probe_tbb(args))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = run_mtls("info", "anything.las")
    assert seen["env"] == "ignore:The TBB threading layer requires TBB"  # the command's worker processes too
    assert "PYTHONWARNINGS" not in os.environ  # restored
    assert r.returncode == 0
    assert "NumbaWarning" not in r.stderr and "TBB" not in r.stderr
    assert not [w for w in caught if issubclass(w.category, NumbaWarning)]


def test_steps_markdown_is_a_file_as_reports_and_the_bare_flag_still_prints_it(tmp_path):
    cloud, _, truth = write_pair(tmp_path)
    r = run_mtls("steps", cloud, "--truth", truth, "--markdown", tmp_path / "md" / "steps.md")
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "md" / "steps.md").read_text()
    assert md.startswith("|") and md.endswith("\n") and "|" not in r.stdout.splitlines()[0]  # stdout: the plain table
    old = run_mtls("steps", cloud, "--truth", truth, "--markdown")
    def cells(text):  # the rows of a Markdown table without their last cell (the seconds each step took)
        return [line.rsplit("|", 2)[0] for line in text.strip().splitlines()]

    assert old.returncode == 0 and cells(old.stdout) == cells(md)  # the same Markdown, printed
    assert "--markdown without FILE is deprecated" in old.stderr
    r = run_mtls("steps", "--markdown", cloud, "--truth", truth)  # the one cloud taken as FILE: none left
    assert r.returncode == 2 and "the following arguments are required: CLOUD" in r.stderr
    r = run_mtls("steps", "--markdown", cloud, cloud, "--truth", truth)  # a cloud taken as FILE: refused
    assert r.returncode == 2 and "looks like a cloud: put --markdown FILE after the clouds" in r.stderr
    assert mio.read(cloud).n_points == 800


def test_every_time_offset_is_the_sensor_clock_minus_the_gnss_clock():
    """One meaning of --time-offset in every command that takes it (georef: the LiDAR's; size and count-views: the
    camera's), as camera.toml's ``[mount] time_offset_s`` and the twin's clock offsets are: sensor minus GNSS.
    The behaviour is tested on the twin (tests/sim/test_twin.py: the twin's LiDAR clock_offset_s, given by hand,
    georeferences as 'auto' does; tests/sizing/test_count_views.py: the camera's 0.11 s)."""
    cmds = subparsers()
    helps = {c: a.help for c, p in cmds.items() for a in p._actions if "--time-offset" in a.option_strings}
    assert set(helps) == {"georef", "size", "count-views"}, helps
    sensor = {"georef": "the LiDAR clock", "size": "the camera clock", "count-views": "the camera clock"}
    for command, text in helps.items():
        assert f"{sensor[command]} minus the GNSS clock, in seconds" in text, (command, text)

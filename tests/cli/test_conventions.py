"""One convention for every command: help text, exit codes, internal errors, closed pipes."""

import argparse
import subprocess
import sys

import numpy as np
import pytest

import mtls.io as mio
from mtls.cli import main as cli_main
from mtls.cli.main import COMMANDS, build_parser, main
from tests.conftest import make_cloud, run_mtls


def run(*args):
    return run_mtls(*args)


def subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


@pytest.mark.parametrize("command", COMMANDS)
def test_help_of_every_command_is_plain_text_with_a_line_per_option(command, capsys):
    assert main([command, "--help"]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: mtls {command}")
    assert "``" not in text and ":func:" not in text and ":mod:" not in text  # no raw reST
    p = subparsers()[command]
    for action in p._actions:
        if getattr(action, "target", None) is not None:  # a deprecated old spelling: hidden, the new one has help
            assert action.target in p._actions and action.target.help not in (None, argparse.SUPPRESS)
            continue
        if action.option_strings or action.dest != "help":
            assert action.help and action.help != argparse.SUPPRESS, f"{command} {action.option_strings or action.dest}"


def test_every_dash_o_says_whether_it_is_a_file_or_a_folder():
    for name, p in subparsers().items():
        out = [a for a in p._actions if "-o" in a.option_strings]
        for a in out:
            assert a.metavar in ("FILE", "OUTDIR", "MODEL"), (name, a.metavar)
            assert ("folder" in a.help) == (a.metavar == "OUTDIR"), (name, a.help)


def bad_file(tmp_path, name="bad.las"):
    p = tmp_path / name
    p.write_bytes(b"LASF" + b"\x00" * 10)
    return p


def single_bad_input_args(command, tmp_path):
    bad = bad_file(tmp_path)
    boxes = tmp_path / "b.csv"
    boxes.write_text("id,xmin,ymin,zmin,xmax,ymax,zmax\n0,0,0,0,1,1,1\n")
    return {
        "run": [bad],  # not a TOML file
        "info": [bad],
        "convert": [bad, tmp_path / "o.pcd"],
        "merge": [bad, "-o", tmp_path / "m.las"],
        "georef": ["--lidar", bad, "--gnss", tmp_path / "none.nmea", "--rig", tmp_path / "none.toml",
                   "-o", tmp_path / "g.las"],
        "simulate": ["--config", bad, "-o", tmp_path / "twin"],
        "detect": [bad, "-o", tmp_path / "d"],
        "evaluate": [bad, "--truth", boxes],
        "steps": [bad, "--truth", boxes],
        "reflectance": [bad, "-o", tmp_path / "r"],
        "sweep": [bad, "--truth", boxes, "-o", tmp_path / "s"],
        "train": [bad, "--truth", boxes, "-o", tmp_path / "m.skops"],
        "orchard": [bad, "--detections", tmp_path, "-o", tmp_path / "o"],
        "report": [bad],  # a file, not an output folder
        "size": ["--detections", bad, "--frames", tmp_path, "--gnss", tmp_path / "none.nmea", "-o", tmp_path / "s.csv"],
        "count-views": ["--frames", tmp_path, "--gnss", tmp_path / "none.nmea", "-o", tmp_path / "t.csv"],
        "label": [bad, "--detections", bad, "-o", tmp_path / "labels", "--no-browser"],
        "labels": ["expand", bad, "-o", tmp_path / "full.las"],
    }[command]


@pytest.mark.parametrize("command", COMMANDS)
def test_a_single_bad_input_exits_2_with_one_line(command, tmp_path):
    r = run(command, *single_bad_input_args(command, tmp_path))
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("mtls: error: ") and "Traceback" not in r.stderr
    assert "internal error" not in r.stderr


def test_usage_errors_exit_2(tmp_path):
    assert run("detect").returncode == 2  # missing arguments (argparse)
    assert run("nope").returncode == 2
    r = run("train", "--convert", tmp_path / "a.pkl", "x.las", "-o", tmp_path / "m.skops")
    assert r.returncode == 2 and "--convert takes no clouds" in r.stderr


@pytest.mark.parametrize("command", ["info", "detect"])
def test_some_of_several_inputs_failing_exits_1(command, tmp_path):
    from tests.cluster.scene import apple_scene

    good = mio.write(apple_scene(seed=1, n_apples=10, pairs=0, leaves=2000)[0], tmp_path / "good.las")
    args = [bad_file(tmp_path), good] + (["-o", tmp_path / "out"] if command == "detect" else [])
    r = run(command, *args)
    assert r.returncode == 1 and "1 of 2 input(s) failed" in r.stderr
    if command == "detect":
        assert (tmp_path / "out" / "good.detections.csv").is_file()


def test_a_bug_is_an_internal_error_not_an_input_error(monkeypatch, capsys):
    def broken(args):
        raise ValueError("a bug: this ValueError did not come from the input")

    monkeypatch.setattr("mtls.cli.info.run", broken)
    assert main(["info", "x.las"]) == 70
    err = capsys.readouterr().err
    assert "internal error (please report): ValueError: a bug" in err and "Traceback" not in err
    assert main(["-v", "info", "x.las"]) == 70
    assert "Traceback" in capsys.readouterr().err


def test_exit_codes_are_documented():
    doc = cli_main.__doc__
    for code in ("0:", "1:", "2:", "70:", "130:", "143:", "141:"):
        assert code in doc


def test_a_closed_pipe_stops_quietly(tmp_path):
    files = [mio.write(make_cloud(20, seed=i), tmp_path / f"c{i}.npz") for i in range(40)]
    proc = subprocess.Popen([sys.executable, "-m", "mtls.cli.main", "info", *map(str, files)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.readline()
    proc.stdout.close()  # as `| head -1` does
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141
    assert "Broken pipe" not in err and "Traceback" not in err and "Exception ignored" not in err


def test_retro_reflector_values_are_accepted_with_reflectance_max(tmp_path):
    from tests.cluster.scene import apple_scene

    cloud, _ = apple_scene(seed=2, n_apples=10, pairs=0, leaves=3000)
    r = np.asarray(cloud["reflectance"]).copy()
    r[:200] = 180  # 101-255: VLP-16 retro-reflector codes
    src = mio.write(cloud.with_columns(reflectance=r), tmp_path / "retro.las")
    refused = run("detect", src, "-o", tmp_path / "a")
    assert refused.returncode == 2 and "--reflectance-max 255" in refused.stderr
    ok = run("detect", src, "-o", tmp_path / "b", "--reflectance-max", "255")
    assert ok.returncode == 0 and "clipped to 100" in ok.stderr
    intensity = mio.write(cloud.with_columns(intensity=(np.asarray(cloud["reflectance"]) * 2.55).astype(np.uint16))
                          .without_columns("reflectance"), tmp_path / "int.las")
    assert run("detect", intensity, "-o", tmp_path / "c").returncode == 2
    mapped = run("detect", intensity, "-o", tmp_path / "d", "--reflectance-from", "intensity",
                 "--reflectance-scale", str(100 / 255))
    assert mapped.returncode == 0, mapped.stderr
    same = (tmp_path / "d" / "int.detections.csv").read_text().count("\n")
    assert abs(same - 10) <= 2  # the ten apples are found from the mapped intensity

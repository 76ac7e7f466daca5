"""Every command end to end in a temporary folder, through the console entry point."""

import json

import numpy as np
import pytest

import mtls.io as mio
from mtls.cli.main import main
from tests.conftest import make_cloud, run_mtls


def run(*args):
    return run_mtls(*args)


def test_help_lists_every_command_the_readme_documents():
    import re
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    block = readme.split("## Command line", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    documented = set(re.findall(r"^mtls (\w[\w-]*)", block, flags=re.M))
    r = run("--help")
    listed = set(re.findall(r"^    (\w[\w-]*)\s", r.stdout, flags=re.M))
    assert r.returncode == 0 and len(documented) >= 10
    assert documented <= listed, documented - listed


def test_info_real_files(realdata, capsys):
    files = [realdata / "laspy" / n for n in ("autzen_trim.laz", "vegetation_1_3.las")]
    assert main(["info", *map(str, files)]) == 0
    out = capsys.readouterr().out
    assert "110,000" in out and "10,683" in out and "Lambert" in out and "intensity" in out


def test_info_json(tmp_path, capsys):
    p = mio.write(make_cloud(50), tmp_path / "c.las")
    assert main(["info", "--json", str(p)]) == 0
    d = json.loads(capsys.readouterr().out)[0]
    assert d["n_points"] == 50 and d["reflectance_scale"] == "percent" and d["crs"] == "EPSG:25831"
    assert d["time"]["reference"] == "gps" and "GPS time scale" in d["time"]["start_gps_iso"]
    assert set(d["columns"]) >= {"reflectance", "ring", "time"}


def test_info_continues_after_a_bad_file(tmp_path):
    good = mio.write(make_cloud(10), tmp_path / "good.pcd")
    bad = tmp_path / "bad.las"
    bad.write_bytes(b"LASF" + b"\x00" * 10)
    r = run("info", bad, good)
    assert r.returncode == 1
    assert "good.pcd" in r.stdout and "bad.las" in r.stderr and "1 of 2 input(s) failed" in r.stderr


@pytest.mark.parametrize("src_ext, dst_ext", [(".las", ".pcd"), (".pcd", ".laz"), (".ply", ".txt"), (".npz", ".ply")])
def test_convert_keeps_every_column(tmp_path, src_ext, dst_ext):
    cloud = make_cloud(100)
    src = mio.write(cloud, tmp_path / f"in{src_ext}")
    dst = tmp_path / f"out{dst_ext}"
    r = run("convert", src, dst)
    assert r.returncode == 0, r.stderr
    back = mio.read(dst)
    assert back.column_names == cloud.column_names
    np.testing.assert_allclose(back.xyz, cloud.xyz, atol=1e-4, rtol=0)
    np.testing.assert_array_equal(back["reflectance"].astype(np.float32), cloud["reflectance"])


def test_convert_real_laz_to_pcd_compressed(realdata, tmp_path):
    out = tmp_path / "autzen.pcd"
    assert main(["convert", str(realdata / "laspy" / "autzen_trim.laz"), str(out), "--pcd-data",
                 "binary_compressed"]) == 0
    assert mio.read(out).n_points == 110000


def test_errors_are_one_line_and_nonzero(tmp_path):
    r = run("convert", tmp_path / "missing.las", tmp_path / "o.pcd")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "no such file" in r.stderr
    p = tmp_path / "x.e57"
    p.write_bytes(b"1")
    r = run("info", p)
    assert r.returncode == 2 and "unknown extension" in r.stderr and "Traceback" not in r.stderr


def test_verbosity_flags(tmp_path):
    src = mio.write(make_cloud(5), tmp_path / "a.npz")
    loud = run("-v", "convert", src, tmp_path / "b.las")
    assert "wrote 5 points" in loud.stderr
    quiet = run("convert", "-q", src, tmp_path / "c.las")
    assert quiet.returncode == 0 and quiet.stderr == ""

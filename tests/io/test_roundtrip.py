"""Every column, reflectance first, survives a round trip through every writable format."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mtls.io as mio
from mtls.cloud import PointCloud
from mtls.testing import assert_clouds_equal
from tests.conftest import make_cloud, run_mtls

# (extension, writer options, exact dtypes, exact xyz, keeps CRS)
TARGETS = [
    (".las", {}, True, False, True),
    (".laz", {}, True, False, True),
    (".pcd", {"data": "binary"}, True, True, True),
    (".pcd", {"data": "ascii"}, True, True, True),
    (".pcd", {"data": "binary_compressed"}, True, True, True),
    (".ply", {"binary": True}, True, True, True),
    (".ply", {"binary": False}, True, True, True),
    (".txt", {}, False, True, False),
    (".csv", {}, False, True, False),
    (".xyz", {}, False, True, False),
    (".npz", {}, True, True, True),
]

DTYPES = [np.float32, np.float64, np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32,
          np.uint64, np.bool_]


@st.composite
def clouds(draw):
    n = draw(st.integers(0, 60))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    scale = draw(st.sampled_from([1.0, 100.0, 1e5]))
    xyz = rng.normal(size=(n, 3)) * scale + draw(st.sampled_from([0.0, 4.6e6]))
    cols = {"reflectance": rng.uniform(0, 120, n).astype(np.float32)}
    n_extra = draw(st.integers(0, 4))
    for k in range(n_extra):
        dt = np.dtype(draw(st.sampled_from(DTYPES)))
        if dt.kind == "f":
            vals = (rng.normal(size=n) * 10.0 ** rng.integers(-3, 9)).astype(dt)
        elif dt.kind == "b":
            vals = rng.random(n) > 0.5
        else:
            info = np.iinfo(dt)
            vals = rng.integers(info.min, info.max, n, dtype=dt, endpoint=True)
        cols[f"col_{k}"] = vals
    if draw(st.booleans()):
        cols["time"] = rng.uniform(1.0e9, 1.9e9, n)
    if draw(st.booleans()):
        cols["intensity"] = rng.integers(0, 65536, n).astype(np.uint16)
    crs = draw(st.sampled_from([None, "EPSG:25831", "EPSG:32631"]))
    return PointCloud(xyz, cols, crs=crs, frame="utm" if crs else "local", time_reference="gps")


@pytest.mark.parametrize("ext, options, exact_dtype, exact_xyz, keeps_crs", TARGETS,
                         ids=[f"{t[0]}-{'-'.join(map(str, t[1].values())) or 'default'}" for t in TARGETS])
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pc=clouds())
def test_round_trip(tmp_path, ext, options, exact_dtype, exact_xyz, keeps_crs, pc):
    path = tmp_path / f"cloud{ext}"
    mio.write(pc, path, **options)
    back = mio.read(path)
    atol = 0.0
    if not exact_xyz:  # LAS stores scaled integers: half the scale the writer chose
        import laspy

        with laspy.open(path) as f:
            atol = float(f.header.scales.max()) / 2 * (1 + 1e-6) + 1e-9
    assert_clouds_equal(back, pc, xyz_atol=atol, check_dtype=exact_dtype, check_crs=keeps_crs)
    if exact_dtype:
        assert back.frame == pc.frame and back.time_reference == pc.time_reference
    assert not list(tmp_path.glob(".*.part")), "temporary file left behind"


def test_reflectance_values_bit_exact(tmp_path, cloud):
    for ext in (".las", ".laz", ".pcd", ".ply", ".txt", ".npz"):
        back = mio.read(mio.write(cloud, tmp_path / f"c{ext}"))
        assert np.array_equal(back["reflectance"].astype(np.float32), cloud["reflectance"]), ext


def test_explicit_format_override(tmp_path, cloud):
    path = tmp_path / "cloud.bin"
    mio.write(cloud, path, format="laz")
    assert path.read_bytes()[:4] == b"LASF"
    back = mio.read(path, format="las")
    assert back.n_points == cloud.n_points


def test_failed_write_keeps_existing_file(tmp_path, cloud):
    path = tmp_path / "c.pcd"
    mio.write(cloud, path)
    before = path.read_bytes()
    bad = cloud.with_columns(**{"bad name": np.zeros(cloud.n_points)})
    with pytest.raises(ValueError):
        mio.write(bad, path)
    assert path.read_bytes() == before
    assert not list(tmp_path.glob(".*.part"))


@pytest.mark.parametrize("src_ext", [".pcd", ".ply", ".txt"])
def test_values_a_las_bit_field_cannot_hold_become_extra_dimensions(tmp_path, src_ext):
    """A 250 in `scan_direction_flag` (1 bit in LAS) or a 300 in `classification` (8 bits) is kept, not refused."""
    cloud = make_cloud(40)
    cloud = cloud.with_columns(scan_direction_flag=np.full(40, 250, np.uint8),
                               classification=np.arange(280, 320).astype(np.int32))
    src = mio.write(cloud, tmp_path / f"in{src_ext}")
    out = tmp_path / "out.las"
    r = run_mtls("convert", src, out)
    assert r.returncode == 0, r.stderr
    back = mio.read(out)
    np.testing.assert_array_equal(back["scan_direction_flag"], 250)
    np.testing.assert_array_equal(back["classification"], np.arange(280, 320))
    import laspy

    las = laspy.read(out)
    assert not np.asarray(las.scan_direction_flag).any()  # the standard bit field is untouched
    extra = set(las.point_format.extra_dimension_names)
    assert any("scan_direction_flag" in d for d in extra) and any("classification" in d for d in extra)


@pytest.mark.parametrize("bit_dims", [False, True])
def test_packed_records_equal_laspys_own_setters(tmp_path, bit_dims, monkeypatch):
    """write_las packs the records itself, slice by slice; laspy's LasData setters, given the file's own
    header, must produce the same point bytes (across several slices, bit fields included)."""
    import laspy

    import mtls.io.las as las_mod
    from mtls.cloud import TimeReference

    monkeypatch.setattr(las_mod, "_PACK_POINTS", 1000)
    rng = np.random.default_rng(5)
    n = 2500
    cols = {"time": 1.3e9 + np.sort(rng.uniform(0, 100, n)), "reflectance": rng.uniform(0, 100, n).astype(np.float32),
            "azimuth_deg": rng.uniform(0, 360, n), "frame": rng.integers(-1, 100, n).astype(np.int32),
            "flag": rng.random(n) < 0.5, "intensity": rng.integers(0, 60000, n).astype(np.uint16)}
    if bit_dims:
        cols.update(return_number=rng.integers(1, 3, n).astype(np.uint8),
                    scanner_channel=rng.integers(0, 3, n).astype(np.uint8))
    xyz = rng.uniform(0, 100, (n, 3)) + [336000, 4623000, 200]
    pc = PointCloud(xyz, cols, frame="utm", time_reference=TimeReference.GPS)
    ours = las_mod.write_las(pc, tmp_path / "ours.las")
    header = laspy.read(ours).header
    ref = laspy.LasData(header, points=laspy.ScaleAwarePointRecord.zeros(n, header=header))
    ref.x, ref.y, ref.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    ref.intensity = cols["intensity"]
    for name in ("reflectance", "azimuth_deg", "frame"):
        ref[name] = cols[name]
    ref["flag"] = cols["flag"].astype(np.uint8)
    ref.gps_time = cols["time"] - 1e9
    ref.return_number = cols["return_number"] if bit_dims else np.ones(n, np.uint8)
    ref.number_of_returns = np.ones(n, np.uint8)
    if bit_dims:
        ref.scanner_channel = cols["scanner_channel"]
    assert laspy.read(ours).points.array.tobytes() == ref.points.array.tobytes()

"""write_las_chunks = a planner and two record writers: for a file either writer can write (uncompressed, no
bit-field column), laspy's writer (which computes the header's statistics itself) and the compiled packer
give the same bytes."""

import laspy
import numpy as np
import pytest

import mtls.io.las as las_mod
from mtls.cloud import PointCloud, TimeReference


def _cloud(n: int, gps: bool) -> PointCloud:
    rng = np.random.default_rng(11)
    cols = {"time": (1.3e9 if gps else 0.0) + np.sort(rng.uniform(0, 100, n)),
            "reflectance": rng.uniform(0, 100, n).astype(np.float32), "flag": rng.random(n) < 0.5,
            "intensity": rng.integers(0, 60000, n).astype(np.uint16), "frame": rng.integers(-1, 9, n).astype(np.int32)}
    xyz = rng.uniform(0, 50, (n, 3)) + [336000, 4623000, 200]
    return PointCloud(xyz, cols, frame="utm", crs="EPSG:25831",
                      time_reference=TimeReference.GPS if gps else TimeReference.UNKNOWN)


@pytest.mark.parametrize("gps", [True, False])
def test_laspy_writer_and_compiled_writer_give_the_same_file(tmp_path, gps, monkeypatch):
    monkeypatch.setattr(las_mod, "_PACK_POINTS", 700)  # several slices per chunk
    cloud = _cloud(2000, gps)
    chunks = [cloud.select(np.arange(a, min(2000, a + 900))) for a in range(0, 2000, 900)]
    layout = las_mod.LasLayout.of(chunks[0]).merged(las_mod.LasLayout.of(chunks[1])).merged(
        las_mod.LasLayout.of(chunks[2]))
    compiled = las_mod.write_las_chunks(lambda: iter(chunks), layout, tmp_path / "compiled.las", provenance={"k": 1})

    plan = las_mod._plan_las(layout, False, 1e-4, {"k": 1})
    assert plan.compiled and not plan.bit_dims and plan.ones == ("return_number", "number_of_returns")
    by_laspy = tmp_path / "laspy.las"
    with by_laspy.open("wb") as fh, laspy.LasWriter(fh, plan.header, do_compress=False, closefd=False) as writer:
        for c in chunks:
            las_mod._write_records_laspy(writer, plan, c)
    las_mod._set_extra_bytes_ranges(by_laspy, {d: layout.ranges[c] for d, c in plan.extra.items()})

    assert compiled.read_bytes() == by_laspy.read_bytes()
    back = laspy.read(compiled)
    assert back.header.point_count == 2000
    np.testing.assert_allclose(back.header.maxs, cloud.xyz.max(axis=0), atol=1e-4)


def test_the_plan_maps_columns_to_dimensions():
    rng = np.random.default_rng(2)
    n = 10
    cloud = PointCloud(rng.uniform(0, 1, (n, 3)), {
        "intensity": np.arange(n, dtype=np.uint16),  # a standard dimension, lossless
        "classification": np.arange(n, dtype=np.int32) * 100,  # 900 does not fit a byte: an extra dimension
        "return_number": np.ones(n, np.uint8),  # a bit field: laspy's writer
    })
    plan = las_mod._plan_las(las_mod.LasLayout.of(cloud), False, 1e-4, None)
    assert plan.standard == {"intensity": "u2", "return_number": "u1"}
    # the extra dimension cannot take the standard dimension's name: the first extra is "mtls_0_<name>"
    assert plan.extra == {"mtls_0_classification": "classification"}
    assert plan.bit_dims == ("return_number",) and plan.ones == ("number_of_returns",)
    assert not plan.compiled and plan.header.point_format.id == 6


def test_laz_goes_to_lazrs_parallel_compressor_in_slices_of_whole_chunks_per_core(tmp_path, monkeypatch):
    """Issue 28, item 3: LAZ through laspy's ``LazBackend.LazrsParallel`` (lazrs' ParLasZipCompressor), fed two
    50,000-point LAZ chunks per core a call; the file is the single-threaded compressor's, byte for byte."""
    seen: list[tuple[object, int]] = []
    real_init, real_write = laspy.LasWriter.__init__, laspy.LasWriter.write_points

    def init(self, *args, **kwargs):
        seen.append(("backend", kwargs.get("laz_backend")))
        real_init(self, *args, **kwargs)

    def write_points(self, points):
        seen.append(("points", len(points)))
        real_write(self, points)

    monkeypatch.setattr(laspy.LasWriter, "__init__", init)
    monkeypatch.setattr(laspy.LasWriter, "write_points", write_points)
    monkeypatch.setattr(las_mod.os, "cpu_count", lambda: 4)  # 4 cores: 400,000 points a call
    cloud = _cloud(450_000, True)
    las_mod.write_las(cloud, tmp_path / "par.laz")
    assert seen == [("backend", laspy.LazBackend.LazrsParallel), ("points", 400_000), ("points", 50_000)]
    monkeypatch.undo()
    single = tmp_path / "single.laz"
    monkeypatch.setattr(las_mod, "_laz_backend", lambda plan: laspy.LazBackend.Lazrs)
    las_mod.write_las(cloud, single)
    assert (tmp_path / "par.laz").read_bytes() == single.read_bytes()
    back = laspy.read(tmp_path / "par.laz")
    np.testing.assert_array_equal(back.points.array["X"], np.round((cloud.xyz[:, 0] - back.header.offsets[0])
                                                                   / back.header.scales[0]).astype(np.int32))

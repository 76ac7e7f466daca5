"""Compile the numba kernels once (``make setup`` runs ``python -m mtls.pipeline.warm``).

numba compiles a kernel the first time it runs and caches the machine code beside the module
(``__pycache__/*.nbi``, ``*.nbc``); a fresh install would therefore spend a minute or more
compiling in its first commands. Warming runs every kernel, with the argument types the commands
give it: the kernels on a small synthetic scene, then the commands' own paths on the ``tiny``
twin with its camera (simulate, georef, LAS write and read, detect with every split and with a
calibrated model, train, size). It leaves a marker recording the kernels' sources and the numba
version: :func:`kernels_cached` tells the command line whether it must warm first (it says so,
with the expected time, before the command starts).

The modules holding kernels, :data:`KERNEL_MODULES`, are found in the code (:func:`kernel_modules`:
every module with a numba decorator), not kept by hand; ``tests/test_warm.py`` checks that list
against the dispatchers the modules define and that, after warming, a fresh process running
georef, detect, train, simulate and size compiles nothing.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["KERNEL_MODULES", "WARM_SECONDS", "can_mark", "kernel_modules", "kernels_cached", "mark_cached", "warm"]

log = logging.getLogger(__name__)

_PACKAGE = Path(__file__).resolve().parents[1]
#: a numba decorator at the start of a line: ``@njit``, ``@numba.njit(...)``, ``@jit``, ``@vectorize``...
_DECORATOR = re.compile(r"^\s*@(?:numba\.)?(?:njit|jit|vectorize|guvectorize|cfunc|stencil)\b", re.M)
#: what warming takes from an empty cache on two cores, about (``python -m mtls.pipeline.warm``; 150 s of CPU
#: measured with part of the cache there): told before a command warms
WARM_SECONDS = 180


def kernel_modules(package: Path = _PACKAGE) -> tuple[str, ...]:
    """The modules of ``package`` that define numba kernels (a numba decorator), as ``mtls/...`` paths, sorted."""
    root = package.parent
    return tuple(sorted(p.relative_to(root).as_posix() for p in package.rglob("*.py")
                        if _DECORATOR.search(p.read_text(encoding="utf-8"))))


#: modules holding cached numba kernels (derived from the code by :func:`kernel_modules`)
KERNEL_MODULES = kernel_modules()
_ROOT = Path(__file__).resolve().parents[2]
_MARKER = Path(__file__).resolve().parent / "__pycache__" / "mtls-kernels-warm.json"


def _fingerprint() -> dict[str, str]:
    import numba

    h = hashlib.sha256(Path(__file__).read_bytes())  # what warming covers
    for rel in KERNEL_MODULES:
        h.update((_ROOT / rel).read_bytes())
    return {"sources_sha256": h.hexdigest(), "numba": numba.__version__}


def kernels_cached() -> bool:
    """True when :func:`warm` ran for these kernel sources and this numba (their machine code is cached)."""
    try:
        return json.loads(_MARKER.read_text()) == _fingerprint()
    except (OSError, ValueError):
        return False


def can_mark() -> bool:
    """True when the marker can be written here (a read-only install cannot record a warm-up)."""
    folder = _MARKER.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return os.access(folder, os.W_OK)


def mark_cached() -> None:
    """Record that the kernels of these sources are compiled (after :func:`warm`)."""
    try:
        _MARKER.parent.mkdir(parents=True, exist_ok=True)
        tmp = _MARKER.with_name(f"{_MARKER.name}.{os.getpid()}.tmp")  # whole or absent to a command reading it
        tmp.write_text(json.dumps(_fingerprint()))
        os.replace(tmp, _MARKER)
    except OSError as exc:  # a read-only install: numba caches where it can, there is just no marker
        log.info("could not write %s (%s)", _MARKER, exc)


def warm(progress: Callable[[str], None] | None = None) -> float:
    """Run every kernel once, as the commands run them (compiling and caching it); returns the seconds it took.

    ``progress`` is called with the name of each step as it starts (``python -m mtls.pipeline.warm`` prints
    a line per step with the seconds it took).
    """
    import tempfile

    say = progress or (lambda step: None)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="mtls-warm-") as tmp:
        _warm_kernels(Path(tmp), say)
        _warm_commands(Path(tmp) / "twin", say)
    mark_cached()
    return time.perf_counter() - t0


def _warm_kernels(tmp: Path, say: Callable[[str], None]) -> None:
    """The kernels on a synthetic scene: both detector variants with every split, k-NN, VLP-16, PCD LZF."""
    import dataclasses

    import numpy as np

    from mtls.cloud import PointCloud
    from mtls.cluster.detect import detect
    from mtls.cluster.knn import kd_tree_mean, mean_knn_distance
    from mtls.cluster.split import SplitMethod
    from mtls.io import read, write
    from mtls.io.pcap import UdpPackets
    from mtls.io.velodyne import decode_vlp16
    from mtls.params import DetectionParams

    rng = np.random.default_rng(0)
    centres = rng.uniform(0, 1, (30, 3))
    pts = [c + 0.035 * rng.normal(size=(120, 3)) / np.sqrt(3) for c in centres]
    pts.append(rng.uniform(0, 1.2, (3000, 3)))
    xyz = np.concatenate(pts)
    refl = np.concatenate([np.full(30 * 120, 80.0), rng.uniform(0, 50, 3000)]).astype(np.float32)
    cloud = PointCloud(xyz, {"reflectance": refl})
    ester = dataclasses.replace(DetectionParams(), dbscan_core_rule="at_least", dbscan_growth="core",
                                reflectance_rule="greater_equal")
    splits = sorted({m.value for m in SplitMethod})
    say(f"detector kernels ({2 * len(splits)} variants)")
    for params in (DetectionParams(), ester):
        for split in splits:
            detect(cloud, params, split=split)
    say("k-NN, VLP-16 decoding, PCD compression, another tool's LAS")
    mean_knn_distance(xyz, k=20)
    kd_tree_mean(xyz[:100], xyz[:5], 3)  # the kd-tree path of far or dense points
    block = bytes([0xFF, 0xEE, 0x10, 0x27]) + bytes([0xF4, 0x01, 0x30]) * 32  # 1000 counts = 2 m, azimuth 100 deg
    packet = block * 12 + (1000).to_bytes(4, "little") + bytes([0x37, 0x22])
    decode_vlp16(UdpPackets(np.zeros(1), np.array([2368]), [packet], np.array([1206]), np.zeros(1, np.int64), 0),
                 keep_partial_first_frame=True)
    read(write(cloud, tmp / "w.pcd", data="binary_compressed"))
    read(write(cloud, tmp / "w.las"))  # a LAS without GPS time (the twin's below has it)
    read(write(cloud, tmp / "w.laz"))  # LAZ: its coordinates come decompressed, as arrays of their own
    read(write(cloud[np.arange(1)], tmp / "one.las"))  # one record: its fields are contiguous (another signature)
    detect(cloud.with_columns(reflectance=refl.astype(np.float64)))  # float64 reflectance (text and PLY readers)
    from mtls.take import MIN_PARALLEL_ROWS, take

    # the parallel gather: a decoded recording's columns (georef's copying path: its in-place path, which the twin
    # below takes, gathers none) and a cloud's coordinates (``PointCloud[index]``)
    rows = np.arange(MIN_PARALLEL_ROWS)
    for dtype in (np.uint8, np.uint16, np.float32, np.float64):  # one kernel an item width, whatever the dtype
        take(np.zeros(MIN_PARALLEL_ROWS, dtype), rows)
    take(np.zeros((MIN_PARALLEL_ROWS, 3)), rows)
    import laspy  # a LAS that mtls did not write (laspy's, as other tools write them) is read on the general path

    foreign = laspy.LasData(laspy.LasHeader(point_format=3, version="1.2"))
    foreign.header.scales, foreign.header.offsets = np.full(3, 0.001), np.zeros(3)
    foreign.x, foreign.y, foreign.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    foreign.write(tmp / "foreign.las")
    read(tmp / "foreign.las")


def _warm_commands(d: Path, say: Callable[[str], None]) -> None:
    """The commands' paths on the tiny twin with its camera: simulate, georef, detect (every split, a model,
    sphere fits, tiled), train, size (masks and scan lines)."""
    import dataclasses

    from mtls.calibrate.learn import load_model, save_model, train
    from mtls.cluster.split import SplitMethod
    from mtls.io import read
    from mtls.io.boxes import read_boxes_csv
    from mtls.pipeline.files import detect_file
    from mtls.pipeline.size import size_files
    from mtls.pipeline.twincheck import georeference_twin
    from mtls.sim.config import preset
    from mtls.sim.twin import simulate

    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, enabled=True))
    say("simulate (tiny twin with its camera)")
    simulate(cfg, 0, d)
    say("georef")
    georeference_twin(d)
    las = d / "georef_side_1.las"
    splits = sorted({m.value for m in SplitMethod})
    say(f"detect ({len(splits)} splits, sphere fits, tiled)")
    for split in splits:
        detect_file(las, d / f"det_{split}", split=split)
    detect_file(las, d / "det", sphere_fit=True)
    detect_file(las, d / "tiled", tile_m=1.0, chunk_points=50_000)
    say("train")
    cloud, truth = read(las), read_boxes_csv(d / "truth_boxes.csv")
    # the model only has to exist (its kernels compile whatever it scores): its data's warnings (the twin's
    # truth boxes sit at the true positions, a few cm off the georeferenced cloud) would mean nothing to a user
    learn_log = logging.getLogger("mtls.calibrate.learn")
    level = learn_log.level
    learn_log.setLevel(logging.ERROR)
    try:
        model = train([cloud, cloud], [truth, truth], point_threshold_grid=(0.5,), eps_grid=(0.03,),
                      min_points_grid=(10,), sor_alpha_grid=(1.0,))
    finally:
        learn_log.setLevel(level)
    say("detect with a model")
    detect_file(las, d / "model", model=load_model(save_model(model, d / "model.skops")))  # as --model reads it
    say("size")
    size_files([d / "det" / "georef_side_1.detections.csv"], [d / "camera_1"], [d / "side_1.nmea"],
               d / "sizes.csv", clouds=[d / "det" / "georef_side_1.labels.las"], segment="chromaticity")


class _StepLines:
    """A line per finished step with the seconds it took (what ``python -m mtls.pipeline.warm`` prints)."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream
        self.step: str | None = None
        self.since = time.perf_counter()

    def __call__(self, step: str | None) -> None:
        now = time.perf_counter()
        if self.step is not None:
            print(f"mtls warm: {self.step}: {now - self.since:.1f} s", file=self.stream, flush=True)
        self.step, self.since = step, now


def main(argv: list[str] | None = None) -> int:
    """``python -m mtls.pipeline.warm [-q]``: warm, printing a line per step (none with ``-q``) and the total."""
    import sys

    args = sys.argv[1:] if argv is None else argv
    quiet = "-q" in args or "--quiet" in args
    # the warm-up's training and scoring run OpenMP pools whose results it throws away: their idle threads yield
    # the core rather than spin (set before scikit-learn and Open3D load; the kernels compiled are the same)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    lines = None if quiet else _StepLines(sys.stdout)
    seconds = warm(progress=lines)
    if lines is not None:
        lines(None)
        print(f"mtls: numba kernels compiled and cached in {seconds:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Compile the numba kernels once (``make setup`` runs ``python -m mtls.pipeline.warm``).

numba compiles a kernel the first time it runs and caches the machine code beside the module
(``__pycache__/*.nbi``, ``*.nbc``); a fresh install therefore spends about a minute compiling on
its first detection. Warming runs every kernel on a small synthetic scene, then leaves a
marker recording the kernels' sources and the numba version: :func:`kernels_cached` tells the
command line whether to say "compiling kernels, once" before a command that needs them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from pathlib import Path

__all__ = ["KERNEL_MODULES", "kernels_cached", "mark_cached", "warm"]

log = logging.getLogger(__name__)

#: modules holding cached numba kernels
KERNEL_MODULES = ("mtls/cluster/dbscan.py", "mtls/cluster/detect.py", "mtls/cluster/features.py",
                  "mtls/cluster/grid.py", "mtls/cluster/hull.py", "mtls/cluster/kmeans.py", "mtls/cluster/knn.py",
                  "mtls/cluster/order.py", "mtls/cluster/split.py", "mtls/io/_lzf.py", "mtls/io/velodyne.py")
_ROOT = Path(__file__).resolve().parents[2]
_MARKER = Path(__file__).resolve().parent / "__pycache__" / "mtls-kernels-warm.json"


def _fingerprint() -> dict[str, str]:
    import numba

    h = hashlib.sha256()
    for rel in KERNEL_MODULES:
        h.update((_ROOT / rel).read_bytes())
    return {"sources_sha256": h.hexdigest(), "numba": numba.__version__}


def kernels_cached() -> bool:
    """True when :func:`warm` ran for these kernel sources and this numba (their machine code is cached)."""
    try:
        return json.loads(_MARKER.read_text()) == _fingerprint()
    except (OSError, ValueError):
        return False


def mark_cached() -> None:
    """Record that the kernels of these sources are compiled (after :func:`warm`, or a run that compiled them)."""
    try:
        _MARKER.parent.mkdir(parents=True, exist_ok=True)
        _MARKER.write_text(json.dumps(_fingerprint()))
    except OSError as exc:  # a read-only install: numba caches where it can, there is just no marker
        log.info("could not write %s (%s)", _MARKER, exc)


def warm() -> float:
    """Run every kernel once on a small scene (compiling and caching it); returns the seconds it took."""
    import dataclasses
    import tempfile

    import numpy as np

    from mtls.cloud import PointCloud
    from mtls.cluster.detect import detect
    from mtls.cluster.knn import mean_knn_distance
    from mtls.io import read, write
    from mtls.params import DetectionParams

    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    centres = rng.uniform(0, 1, (30, 3))
    pts = [c + 0.035 * rng.normal(size=(120, 3)) / np.sqrt(3) for c in centres]
    pts.append(rng.uniform(0, 1.2, (3000, 3)))
    xyz = np.concatenate(pts)
    refl = np.concatenate([np.full(30 * 120, 80.0), rng.uniform(0, 50, 3000)]).astype(np.float32)
    cloud = PointCloud(xyz, {"reflectance": refl})
    ester = dataclasses.replace(DetectionParams(), dbscan_core_rule="at_least", dbscan_growth="core",
                                reflectance_rule="greater_equal")
    for params in (DetectionParams(), ester):
        for split in ("m2", "m3"):
            detect(cloud, params, split=split)
    mean_knn_distance(xyz, k=20)
    from mtls.cluster.knn import kd_tree_mean  # the kd-tree path of far or dense points

    kd_tree_mean(xyz[:100], xyz[:5], 3)
    from mtls.io.pcap import UdpPackets
    from mtls.io.velodyne import decode_vlp16

    block = bytes([0xFF, 0xEE, 0x10, 0x27]) + bytes([0xF4, 0x01, 0x30]) * 32  # 1000 counts = 2 m, azimuth 100 deg
    packet = block * 12 + (1000).to_bytes(4, "little") + bytes([0x37, 0x22])
    decode_vlp16(UdpPackets(np.zeros(1), np.array([2368]), [packet], np.array([1206]), np.zeros(1, np.int64), 0),
                 keep_partial_first_frame=True)
    with tempfile.TemporaryDirectory() as tmp:
        read(write(cloud, Path(tmp) / "w.pcd", data="binary_compressed"))
    mark_cached()
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"mtls: numba kernels compiled and cached in {warm():.0f} s")

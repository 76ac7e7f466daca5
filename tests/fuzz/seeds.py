"""Small seed files of every format mtls reads, and the reader that opens each (for the fuzz tests)."""

from __future__ import annotations

import datetime as dt
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mtls.cloud import Boxes, PointCloud


def small_cloud(n: int = 60, seed: int = 0) -> PointCloud:
    rng = np.random.default_rng(seed)
    xyz = np.array([336297.0, 4623494.0, 312.0]) + rng.normal(scale=1.0, size=(n, 3))
    return PointCloud(xyz, {"reflectance": rng.uniform(0, 100, n).astype(np.float32),
                            "intensity": rng.integers(0, 255, n).astype(np.uint16),
                            "ring": rng.integers(0, 16, n).astype(np.uint8),
                            "time": np.sort(rng.uniform(1.2e9, 1.2e9 + 10, n))},
                      crs="EPSG:25831", frame="utm", time_reference="gps")


def _pcap_subset(src: Path, dst: Path, n_records: int = 12) -> Path:
    """The global header and the first records of a real capture (data and position packets)."""
    raw = src.read_bytes()
    off, out = 24, [raw[:24]]
    for _ in range(n_records):
        incl = struct.unpack_from("<I", raw, off + 8)[0]
        out.append(raw[off:off + 16 + incl])
        off += 16 + incl
    dst.write_bytes(b"".join(out))
    return dst


def _pcapng_from_pcap(src: Path, dst: Path) -> Path:
    """The same packets as pcapng: a section header, one interface, enhanced packet blocks."""
    raw = src.read_bytes()

    def block(kind: int, body: bytes) -> bytes:
        body += b"\0" * (-len(body) % 4)
        n = 12 + len(body)
        return struct.pack("<II", kind, n) + body + struct.pack("<I", n)

    out = [block(0x0A0D0D0A, struct.pack("<IHHq", 0x1A2B3C4D, 1, 0, -1)),
           block(1, struct.pack("<HHI", 1, 0, 65535))]
    off = 24
    while off + 16 <= len(raw):
        sec, usec, incl, orig = struct.unpack_from("<IIII", raw, off)
        ts = sec * 1_000_000 + usec
        header = struct.pack("<IIIII", 0, ts >> 32, ts & 0xFFFFFFFF, incl, orig)
        out.append(block(6, header + raw[off + 16:off + 16 + incl]))
        off += 16 + incl
    dst.write_bytes(b"".join(out))
    return dst


def _ouster_seed(folder: Path, model, metadata, write) -> tuple[Path, Path]:
    """Two rotations of an OS1-64 (512 columns) in a 32-column window: 4 packets of 16 columns."""
    meta = metadata(model, columns=512, fps=10, window=(256, 287), serial="992200000099", init_id=99)
    frames = []
    for f in range(2):
        valid = (np.arange(512) >= 256) & (np.arange(512) <= 287)
        r = np.where(valid[None, :], np.arange(64)[:, None] * 10 + 2000, 0).astype(np.uint32)
        ts = np.where(valid, 1_790_000_000 * 10**9 + f * 10**8 + np.arange(512) * 195_312, 0).astype(np.uint64)
        frames.append({"frame_id": f, "range_mm": r, "reflectivity": np.full((64, 512), 40, np.uint8),
                       "timestamp_ns": ts, "valid": valid,
                       "host_ns": 1_789_999_963 * 10**9 + f * 10**8 + np.arange(32) * 3_125_000})
    return write(folder / "seed_ouster.pcap", meta, frames)


def make_seeds(folder: Path, realdata: Path) -> dict[str, tuple[Path, Callable[[Path], object]]]:
    """name -> (seed file, reader); each reader raises MtlsError on bad input, or returns."""
    import mtls.io as mio
    from mtls.io.boxes import read_boxes_csv, write_boxes_csv
    from mtls.io.gnss import read_gnss_csv, read_grap_track, read_nmea
    from mtls.io.velodyne import read_velodyne
    from mtls.params import detection_params_from_toml
    from mtls.pipeline.rigfiles import load_rig
    from mtls.sim.config import load_twin_config

    folder.mkdir(parents=True, exist_ok=True)
    c = small_cloud()
    s: dict[str, tuple[Path, Callable[[Path], object]]] = {}
    read = mio.read
    s["las"] = (mio.write(c, folder / "seed.las"), read)
    s["laz"] = (mio.write(c, folder / "seed.laz"), read)
    for data in ("ascii", "binary", "binary_compressed"):
        s[f"pcd_{data}"] = (mio.write(c, folder / f"seed_{data}.pcd", data=data), read)
    s["ply_ascii"] = (mio.write(c, folder / "seed_ascii.ply", binary=False), read)
    s["ply_binary"] = (mio.write(c, folder / "seed_binary.ply"), read)
    for ext in ("csv", "xyz", "txt"):
        s[ext] = (mio.write(c, folder / f"seed.{ext}"), read)
    lfuji = folder / "lfuji.txt"  # the headerless LFuji-air layout: x y z reflectance extra
    lfuji.write_text("".join(f"{x:.4f} {y:.4f} {z:.4f} {r:.1f} 0\n" for (x, y, z), r in
                             zip(c.xyz[:20] - c.xyz.min(axis=0), c["reflectance"][:20])))
    s["txt_headerless"] = (lfuji, read)
    s["npz"] = (mio.write(c, folder / "seed.npz"), read)
    pcap = _pcap_subset(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap", folder / "seed.pcap")
    s["pcap"] = (pcap, lambda p: read_velodyne(p, keep_partial_first_frame=True))
    s["pcapng"] = (_pcapng_from_pcap(pcap, folder / "seed.pcapng"),
                   lambda p: read_velodyne(p, keep_partial_first_frame=True))
    try:
        from mtls.io.pcap import read_udp_packets
        from tests.io.test_rosbag import write_bag

        write_bag(folder / "seed.bag", read_udp_packets(pcap), per_scan=4)
        s["bag"] = (folder / "seed.bag", lambda p: read_velodyne(p, keep_partial_first_frame=True))
    except ImportError:  # rosbags missing: the rosbag tests say so
        pass
    from tests.io import velodyne_synth as vs
    from tests.io.test_velodyne_models import write_calibration_xml

    for key in ("vlp32c", "vls128", "hdl32e"):  # the other models' decoders, from hand-built packets
        pls, stamps = vs.build(key, 6, mode="dual" if key == "hdl32e" else "strongest", az0_deg=359.0, seed=1)
        vs.write_pcap(folder / f"seed_{key}.pcap", pls, stamps, 1_699_999_200.0)
        s[f"pcap_{key}"] = (folder / f"seed_{key}.pcap", lambda p: read_velodyne(p, keep_partial_first_frame=True))
    xml = folder / "seed_calibration.xml"
    write_calibration_xml(xml, [(0.5 * k, -10.0 + k, 0.001 * k, 0.002, 0.01) for k in range(32)], dist_lsb_cm=0.4)
    from mtls.io.velodyne_calibration import read_calibration_xml
    from mtls.io.velodyne_models import MODELS

    s["calibration_xml"] = (xml, lambda p: read_calibration_xml(p, MODELS["vlp32c"]))
    try:  # ROS 2 bags (mcap, sqlite3) and a ROS 1 bag of PointCloud2 + NavSatFix messages
        from mtls.io.bags import bag_gnss
        from tests.io.test_bags import TIME_CASES, _cloud_bag

        for storage in ("mcap", "sqlite3"):
            from tests.io.bag_writer import Ros2Bag

            with Ros2Bag(folder / f"bag2_{storage}", storage) as w:
                pts = np.zeros(6, np.dtype({"names": ["x", "y", "z", "intensity", "t"],
                                            "formats": ["<f4", "<f4", "<f4", "<f4", "<u4"]}))
                pts["x"], pts["t"] = np.arange(1, 7), np.arange(6) * 1000
                for k in range(2):
                    w.pointcloud2("/points", 1.5e9 + 0.1 * k, pts)
                    w.navsatfix("/fix", 1.5e9 + 0.1 * k, 41.7, 1.03, 300.0)
            inner = next(p for p in (folder / f"bag2_{storage}").iterdir() if p.suffix in (".mcap", ".db3"))
            s[f"bag2_{storage}"] = (inner, lambda p: (read_velodyne(p), bag_gnss(p)))
        ros1 = _cloud_bag(folder / "seed_pc2.bag", ("t", "<u4"), TIME_CASES[0][2], ros1=True)
        s["bag1_pointcloud2"] = (ros1, lambda p: (read_velodyne(p), bag_gnss(p)))
    except ImportError:  # rosbags missing: the bag tests say so
        pass
    try:  # an Ouster capture (ouster-sdk's encoder): the pcap mutated with its metadata, and the metadata
        from mtls.sim.ouster import OUSTER_MODELS, ouster_metadata, write_ouster_pcap

        o_pcap, o_json = _ouster_seed(folder, OUSTER_MODELS["os1-64"], ouster_metadata, write_ouster_pcap)
        s["ouster_pcap"] = (o_pcap, lambda p: read_velodyne(p, metadata=o_json))
        s["ouster_json"] = (o_json, lambda p: read_velodyne(o_pcap, metadata=p))
    except ImportError:  # ouster-sdk missing: the Ouster tests say so
        pass
    nmea = folder / "seed.nmea"
    def sentence(body: str) -> str:
        check = 0
        for ch in body:
            check ^= ord(ch)
        return f"${body}*{check:02X}\n"

    nmea.write_text("".join(sentence(b) for b in (
        "GPGGA,080320.00,4137.5234,N,00037.1234,E,4,12,0.8,250.0,M,50.0,M,1.0,0001",
        "GPRMC,080320.00,A,4137.5234,N,00037.1234,E,0.5,90.0,010818,,,D",
        "GPGGA,080320.20,4137.5235,N,00037.1236,E,4,12,0.8,250.0,M,50.0,M,1.0,0001",
        "GPGST,080320.20,0.5,0.02,0.01,45.0,0.015,0.012,0.03",
        "GPGGA,080320.40,4137.5236,N,00037.1238,E,4,12,0.8,250.0,M,50.0,M,1.0,0001")))
    s["nmea"] = (nmea, lambda p: read_nmea(p, date=dt.date(2018, 8, 1)))
    track_lines = (realdata / "grap_mtls" / "GNSS_Track_data_sample.txt").read_text().splitlines()[:30]
    track = folder / "seed_track.txt"
    track.write_text("\n".join(track_lines) + "\n")
    s["grap_track"] = (track, lambda p: read_grap_track(p, date=dt.date(2018, 8, 1)))
    gcsv = folder / "seed_gnss.csv"
    gcsv.write_text("time,x,y,z\n" + "".join(
        f"{1217232000 + 0.2 * i:.1f},{336297 + 0.1 * i:.3f},{4623494 + 0.05 * i:.3f},312.0\n" for i in range(20)))
    s["gnss_csv"] = (gcsv, lambda p: read_gnss_csv(p, crs="EPSG:25831"))
    boxes = Boxes(np.arange(5), c.xyz[:5] - 0.04, c.xyz[:5] + 0.04, crs="EPSG:25831")
    s["boxes_csv"] = (write_boxes_csv(boxes, folder / "seed_boxes.csv"), read_boxes_csv)
    det = folder / "seed_detect.toml"
    det.write_text("[detect]\nreflectance_min_pct = 60\ndbscan_eps_m = 0.03\nsor_k = 20\n")
    s["detect_toml"] = (det, detection_params_from_toml)
    rig = folder / "seed_rig.toml"
    rig.write_text(Path(__file__).resolve().parents[2].joinpath("examples", "rig_paper.toml").read_text())
    s["rig_toml"] = (rig, load_rig)
    twin = folder / "seed_twin.toml"
    twin.write_text('preset = "tiny"\n[scene]\napples_per_tree = 10\n[camera]\nenabled = true\n[gnss]\ntau_s = 5.0\n')
    s["twin_toml"] = (twin, load_twin_config)
    return s


#: every seed make_seeds writes (the ROS bag needs rosbags, in the test install)
FORMATS = ("las", "laz", "pcd_ascii", "pcd_binary", "pcd_binary_compressed", "ply_ascii", "ply_binary", "csv", "xyz",
           "txt", "txt_headerless", "npz", "pcap", "pcapng", "bag", "nmea", "grap_track", "gnss_csv", "boxes_csv",
           "detect_toml", "rig_toml", "twin_toml", "pcap_vlp32c", "pcap_vls128", "pcap_hdl32e", "calibration_xml",
           "bag2_mcap", "bag2_sqlite3", "bag1_pointcloud2", "ouster_pcap", "ouster_json")
#: the text formats, which also get number-level mutations
TEXT_FORMATS = frozenset({"pcd_ascii", "ply_ascii", "csv", "xyz", "txt", "txt_headerless", "nmea", "grap_track",
                          "gnss_csv", "boxes_csv", "detect_toml", "rig_toml", "twin_toml", "calibration_xml",
                          "ouster_json"})

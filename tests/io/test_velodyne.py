"""The VLP-16 decoder against VeloView's export of the same packets, and the edge cases."""

import gzip
import struct

import numpy as np
import pytest

import mtls.io as mio
from mtls.errors import DataFormatError
from mtls.io.pcap import read_udp_packets
from mtls.io.velodyne import RETURN_BOTH, RETURN_LAST, RETURN_STRONGEST, decode_vlp16, read_velodyne


def returns_in_payloads(payloads) -> int:
    """Returns (distance != 0) in VLP-16 data payloads, counted straight from the packet layout (FACTS.md):
    12 blocks of 100 bytes, flag 0xFFEE, azimuth, then 32 x (distance uint16 LE, reflectivity)."""
    n = 0
    for p in payloads:
        if len(p) != 1206:
            continue
        a = np.frombuffer(p[:1200], np.uint8).reshape(12, 100)
        ok = (a[:, 0] == 0xFF) & (a[:, 1] == 0xEE)
        d = a[:, 4:].reshape(12, 32, 3)
        n += int(((d[:, :, 0].astype(int) | (d[:, :, 1].astype(int) << 8))[ok] != 0).sum())
    return n


def pcap_payloads(path, port=2368):
    """UDP payloads to ``port`` read with dpkt (an independent pcap parser), up to where the file is cut."""
    dpkt = pytest.importorskip("dpkt")
    out = []
    with open(path, "rb") as fh:
        try:
            for _, buf in dpkt.pcap.Reader(fh):
                ip = dpkt.ethernet.Ethernet(buf).data
                if isinstance(ip, dpkt.ip.IP) and isinstance(ip.data, dpkt.udp.UDP) and ip.data.dport == port:
                    out.append(bytes(ip.data.data))
        except (dpkt.dpkt.NeedData, ValueError):
            pass
    return out


def first_incomplete_record(raw: bytes) -> int | None:
    """Byte offset of the first pcap record the file cuts (None when every record is whole)."""
    off = 24
    while off < len(raw):
        if off + 16 > len(raw) or off + 16 + struct.unpack_from("<I", raw, off + 8)[0] > len(raw):
            return off
        off += 16 + struct.unpack_from("<I", raw, off + 8)[0]
    return None


@pytest.fixture(scope="module")
def grap(realdata):
    return read_velodyne(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap")


@pytest.mark.parametrize("frame", [0, 1])
def test_reproduces_veloview_csv(realdata, grap, frame):
    with gzip.open(realdata / "grap_mtls" / "veloview_csv" / f"frame_{frame:04d}.csv.gz", "rt") as fh:
        csv = np.loadtxt(fh, delimiter=",", skiprows=1)
    sub = grap.cloud[grap.cloud["frame"] == frame]
    assert sub.n_points == len(csv)
    ours_keys = set(zip(sub["laser_id"].tolist(), sub["timestamp_us"].tolist()))
    theirs_keys = set(zip(csv[:, 7].astype(int).tolist(), csv[:, 11].astype(int).tolist()))
    assert ours_keys == theirs_keys
    c = csv[np.lexsort((csv[:, 7], csv[:, 11]))]
    s = sub[np.lexsort((sub["laser_id"], sub["timestamp_us"]))]
    np.testing.assert_array_equal(np.round(s["range_m"] * 1000).astype(int), np.round(c[:, 9] * 1000).astype(int))
    np.testing.assert_array_equal(s["reflectance"], c[:, 6])
    np.testing.assert_array_equal(s["laser_id"], c[:, 7])
    np.testing.assert_array_equal(s["timestamp_us"], c[:, 11])
    np.testing.assert_array_equal(np.round(s["azimuth_deg"] * 100).astype(int), c[:, 8].astype(int))
    assert np.abs(s.xyz - c[:, 3:6]).max() < 1e-3  # VeloView's ideal-angle XYZ
    assert np.abs(s.xyz - c[:, 3:6]).max() < 1e-9  # in fact exact


def test_frame_count_matches_veloview(grap):
    assert grap.n_frames == 21  # VeloView exported frames 0000..0020 of this pcap
    assert grap.return_mode == "strongest" and grap.model_byte == 0x22
    assert grap.counts["dropped_packets"] == 0 and len(grap.positions) == 291


def test_vertical_offsets_option(realdata):
    rec = read_velodyne(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap", vertical_offsets=True)
    base = read_velodyne(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap")
    dz = rec.cloud.xyz[:, 2] - base.cloud.xyz[:, 2]
    ch15 = base.cloud["laser_id"] == 15
    np.testing.assert_allclose(dz[ch15], -0.0112)


def test_geometry_agrees_with_velodyne_decoder(realdata, grap):
    vd = pytest.importorskip("velodyne_decoder")
    cfg = vd.Config(model=vd.Model.VLP16)
    items = list(vd.read_pcap(str(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap"), cfg))
    theirs = np.concatenate([it[1] for it in items]).astype(np.float64)
    assert len(items) == 20  # full rotations
    # its conventions differ (axes, cut angle, calibrated angles and distance offsets): compare what any
    # decoder must agree on, per ring (elevation order): the number of returns and their median range
    mine = grap.cloud[(grap.cloud["frame"] >= 0) & (grap.cloud["frame"] < 20)]
    r_t = np.linalg.norm(theirs[:, :3], axis=1)
    assert abs(theirs.shape[0] - mine.n_points) / mine.n_points < 0.02
    for ring in range(16):
        t_ring = r_t[theirs[:, 6] == ring]
        o_ring = mine["range_m"][mine["ring"] == ring]
        assert abs(t_ring.size - o_ring.size) / o_ring.size < 0.03, ring
        assert abs(np.median(t_ring) - np.median(o_ring)) < 0.02, ring


def test_scanparser_edge_cases(realdata):
    rec = read_velodyne(realdata / "scanparser" / "my.pcap", keep_partial_first_frame=True)
    assert rec.counts["frames_skipped_non_udp"] == 1  # an ARP frame
    assert rec.counts["position_packets_truncated"] == 1  # the 200-byte position packet the capture cut
    assert rec.counts["capture_cut_at_byte"] > 0
    assert rec.counts["dropped_packets"] > 0 and rec.gaps  # the capture lost packets
    assert rec.positions[0].nmea.startswith("$GPRMC,081721.00")
    assert rec.cloud.n_points == returns_in_payloads(pcap_payloads(realdata / "scanparser" / "my.pcap")) == 15744


def test_raw_payload_files(realdata):
    raw = (realdata / "einride" / "recording.bin").read_bytes()
    rec = read_velodyne(realdata / "einride" / "recording.bin", keep_partial_first_frame=True)
    assert rec.counts["data_packets"] == 1000 and np.isnan(rec.packet_host_time_s).all()
    assert rec.cloud.n_points == returns_in_payloads([raw[i:i + 1206] for i in range(0, len(raw), 1206)])
    one = read_velodyne(realdata / "einride" / "packet.bin", keep_partial_first_frame=True)
    assert one.counts["data_packets"] == 1
    assert one.cloud.n_points == returns_in_payloads([(realdata / "einride" / "packet.bin").read_bytes()]) == 262


def _with_model(raw: bytes, model: int) -> bytes:
    # rewrite byte 1205 of every 1206-byte payload (42-byte headers in this capture)
    out = bytearray(raw)
    off = 24
    while off < len(out):
        incl = struct.unpack_from("<I", out, off + 8)[0]
        if incl == 1248:
            out[off + 16 + 42 + 1205] = model
        off += 16 + incl
    return bytes(out)


def test_early_firmware_model_byte(realdata, tmp_path):
    raw = (realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap").read_bytes()
    p = tmp_path / "early.pcap"
    p.write_bytes(_with_model(raw, 0x21))
    rec = read_velodyne(p)
    assert rec.model_byte == 0x21 and rec.cloud.n_points == 403431
    q = tmp_path / "other.pcap"
    q.write_bytes(_with_model(raw, 0x28))
    with pytest.raises(DataFormatError, match=r"0x28 \(VLP-32C\) but the data packets come every 1327"):
        read_velodyne(q)  # a VLP-16's cadence under a VLP-32C's byte: decoded as neither
    assert read_velodyne(q, model="vlp16").cloud.n_points == 403431


def _packet(azimuths, dist_blocks, ts, mode=0x39):
    out = bytearray()
    for az, d in zip(azimuths, dist_blocks):
        out += b"\xff\xee" + struct.pack("<H", az)
        for k in range(32):
            out += struct.pack("<HB", d[k], 50 + k)
    out += struct.pack("<I", ts) + bytes([mode, 0x22])
    return bytes(out)


def test_dual_return_deduplication():
    from mtls.io.pcap import UdpPackets

    az = [a for a in range(1000, 1000 + 6 * 40, 40) for _ in range(2)]
    last = [[500] * 32 for _ in range(6)]
    strongest = [[500] * 16 + [700] * 16 for _ in range(6)]  # identical in sequence 0, different in sequence 1
    blocks = [b for pair in zip(last, strongest) for b in pair]
    pkt = _packet(az, blocks, 1000)
    packets = UdpPackets(np.array([0.0]), np.array([2368]), [pkt], np.array([1206]), np.array([0]), 1)
    rec = decode_vlp16(packets, keep_partial_first_frame=True)
    rt = rec.cloud["return_type"]
    assert (rt == RETURN_BOTH).sum() == 6 * 16
    assert (rt == RETURN_LAST).sum() == 6 * 16 and (rt == RETURN_STRONGEST).sum() == 6 * 16
    assert rec.counts["dual_duplicates_removed"] == 6 * 16 and rec.return_mode == "dual"


def test_bad_packets(tmp_path):
    from mtls.io.pcap import UdpPackets

    bad = bytearray(_packet([0] * 12, [[1] * 32] * 12, 5, 0x37))
    bad[100] = 0x00  # block 1 flag
    packets = UdpPackets(np.array([0.0]), np.array([2368]), [bytes(bad)], np.array([1206]), np.array([0]), 1)
    with pytest.raises(DataFormatError, match="block 1"):
        decode_vlp16(packets)
    empty = UdpPackets(np.zeros(0), np.zeros(0, np.int32), [], np.zeros(0, np.int32), np.zeros(0, np.int64), 0)
    with pytest.raises(DataFormatError, match="no 1206-byte data packets"):
        decode_vlp16(empty)


def test_truncated_pcap_never_crashes(realdata, tmp_path):
    raw = (realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap").read_bytes()
    for cut in (10, 30, 24 + 16 + 600, len(raw) // 3, len(raw) - 7):
        p = tmp_path / "cut.pcap"
        p.write_bytes(raw[:cut])
        try:
            rec = read_velodyne(p, keep_partial_first_frame=True)
        except DataFormatError as exc:
            assert str(p) in str(exc) and cut < 24 + 16 + 1248  # refused only when no whole data packet is left
            continue
        assert rec.cloud.n_points == returns_in_payloads(pcap_payloads(p))  # every whole packet, nothing more
        cut_at = first_incomplete_record(raw[:cut])
        assert rec.counts["capture_cut_at_byte"] == (-1 if cut_at is None else cut_at)


def test_convert_pcap_writes_every_column(realdata, tmp_path):
    from mtls.cli.main import main

    out = tmp_path / "sensor.las"
    assert main(["convert", str(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap"), str(out)]) == 0
    pc = mio.read(out)
    assert {"time", "laser_id", "azimuth_deg", "range_m", "reflectance", "return_type", "frame"} <= set(pc.column_names)
    assert pc.time_reference.value == "gps" and pc.n_points == 403431
    assert 1217145808 < pc["time"].min() < 1217145809


def test_pcapng(tmp_path, realdata):
    """Repackage the first packets of the pcap as pcapng and decode them the same way."""
    u = read_udp_packets(realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap")
    raw = (realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap").read_bytes()
    frames = []
    off = 24
    while off < len(raw) and len(frames) < 200:
        ts, us, incl, _ = struct.unpack_from("<IIII", raw, off)
        frames.append((ts * 10**6 + us, raw[off + 16:off + 16 + incl]))
        off += 16 + incl

    def block(kind, body):
        pad = (-len(body)) % 4
        n = 12 + len(body) + pad
        return struct.pack("<II", kind, n) + body + b"\0" * pad + struct.pack("<I", n)

    out = block(0x0A0D0D0A, struct.pack("<IHHq", 0x1A2B3C4D, 1, 0, -1))
    out += block(1, struct.pack("<HHI", 1, 0, 65535))
    for t, f in frames:
        out += block(6, struct.pack("<IIIII", 0, t >> 32, t & 0xFFFFFFFF, len(f), len(f)) + f)
    p = tmp_path / "a.pcapng"
    p.write_bytes(out)
    ng = read_udp_packets(p)
    assert len(ng.payloads) == 200 and ng.payloads[:200] == u.payloads[:200]
    np.testing.assert_allclose(ng.host_time_s, u.host_time_s[:200], atol=1e-6)

"""Velodyne models other than the VLP-16: identified from their packets, decoded with their laser tables.

No real capture of these models is in ../shared/realdata, so the packets are built by hand from the manuals'
layouts (tests/io/velodyne_synth.py) and decoded by velodyne_decoder (an independent decoder) as well; single
returns are checked against the manuals' timing tables by hand. The VLP-16 path is checked on the real GRAP
capture through the general decoder too (a calibration XML of the manual's angles).
"""

import math
import struct

import numpy as np
import pytest

from mtls.errors import ConfigError, DataFormatError
from mtls.io.velodyne import decode_velodyne, read_velodyne
from tests.io import velodyne_synth as vs

HOUR = 1_699_999_200.0  # a whole hour, Unix s
MODELS = ["vlp16", "puck-hi-res", "hdl32e", "vlp32c", "vls128"]


def _vd_model(vd, key):
    return {"vlp16": vd.Model.VLP16, "puck-hi-res": vd.Model.PuckHiRes, "hdl32e": vd.Model.HDL32E,
            "vlp32c": vd.Model.VLP32C, "vls128": vd.Model.VLS128}[key]


def velodyne_decoder_points(payloads, stamps, key, *, lasers=None):
    """velodyne_decoder's returns of the payloads: (N, 8) x, y, z, intensity, time, column, ring, return type and
    their times past the hour. Its default table with no vertical offsets, or ``lasers`` [(rot °, vert °, voff m)]."""
    vd = pytest.importorskip("velodyne_decoder")
    yaml = pytest.importorskip("yaml")
    model = _vd_model(vd, key)
    doc = yaml.safe_load(vd.Calibration.default_calibs[model].to_string())
    for k, laser in enumerate(doc["lasers"]):
        laser["vert_offset_correction"] = 0.0
        if lasers is not None:
            laser["rot_correction"] = math.radians(lasers[k][0])
            laser["vert_correction"] = math.radians(lasers[k][1])
            laser["vert_offset_correction"] = lasers[k][2]
    cfg = vd.Config(model=model, calibration=vd.Calibration.from_string(yaml.safe_dump(doc)))
    cfg.timestamp_first_packet = True
    cfg.min_range, cfg.max_range = 0.0, 1e6
    dec = vd.StreamDecoder(cfg)
    scans = [r for pl, st in zip(payloads, stamps) if (r := dec.decode(HOUR + st * 1e-6, pl, False)) is not None]
    last = dec.finish(False)
    if last is not None:
        scans.append(last)
    pts = np.concatenate([p.astype(np.float64) for _, p in scans])
    t = np.concatenate([stamp.device + p[:, 4].astype(np.float64) for stamp, p in scans]) - HOUR
    return pts, t


def assert_same_returns(cloud, pts, t_theirs, *, skip_packet0=False):
    """Every return of ours is one of velodyne_decoder's: time, ring, return type, intensity and position
    (theirs in ROS axes: x = our Y, y = -our X)."""
    if skip_packet0:
        cloud = cloud[cloud["packet"] > 0]
        keep = t_theirs > cloud["time_past_hour_s"].min() - 1e-6
        pts, t_theirs = pts[keep], t_theirs[keep]
    assert cloud.n_points == len(pts) > 1000
    mine = np.lexsort((cloud["return_type"], cloud["ring"], np.round(cloud["time_past_hour_s"] * 1e7)))
    theirs = np.lexsort((pts[:, 7], pts[:, 6], np.round(t_theirs * 1e7)))
    p = pts[theirs]
    np.testing.assert_allclose(cloud["time_past_hour_s"][mine], t_theirs[theirs], atol=1e-6)  # their float32
    np.testing.assert_array_equal(cloud["ring"][mine], p[:, 6])
    np.testing.assert_array_equal(cloud["return_type"][mine], p[:, 7])
    np.testing.assert_array_equal(cloud["reflectance"][mine], p[:, 3])
    xyz = np.column_stack([-p[:, 1], p[:, 0], p[:, 2]])
    assert np.abs(cloud.xyz[mine] - xyz).max() < 1e-4  # their float32 at 40 m


@pytest.mark.parametrize("mode", ["strongest", "last", "dual"])
@pytest.mark.parametrize("key", ["puck-hi-res", "hdl32e", "vlp32c", "vls128"])
def test_model_decodes_as_velodyne_decoder(key, mode):
    payloads, stamps = vs.build(key, 40, mode=mode, seed=len(key))
    rec = decode_velodyne(vs.udp_packets(payloads, stamps, HOUR), keep_partial_first_frame=True)
    names = {"puck-hi-res": "Puck Hi-Res", "hdl32e": "HDL-32E", "vlp32c": "VLP-32C", "vls128": "VLS-128"}
    assert rec.model == names[key] and rec.return_mode == mode and rec.counts["dropped_packets"] == 0
    pts, t = velodyne_decoder_points(payloads, stamps, key)
    # velodyne_decoder gives the VLS-128's first packet no rotation rate (it takes it from the packet before)
    assert_same_returns(rec.cloud, pts, t, skip_packet0=key == "vls128")


def write_calibration_xml(path, lasers, dist_lsb_cm=None):
    """A VeloView calibration XML (boost serialisation) of [(rot °, vert °, vert offset m, horiz offset m,
    dist correction m)]; lengths in cm, as VeloView writes them."""
    items = []
    for i, (rot, vert, voff, hoff, dist) in enumerate(lasers):
        items.append(f"<item><px><id_>{i}</id_><rotCorrection_>{rot!r}</rotCorrection_>"
                     f"<vertCorrection_>{vert!r}</vertCorrection_><distCorrection_>{dist * 100!r}</distCorrection_>"
                     f"<distCorrectionX_>0</distCorrectionX_><distCorrectionY_>0</distCorrectionY_>"
                     f"<vertOffsetCorrection_>{voff * 100!r}</vertOffsetCorrection_>"
                     f"<horizOffsetCorrection_>{hoff * 100!r}</horizOffsetCorrection_>"
                     "<focalDistance_>0</focalDistance_><focalSlope_>0</focalSlope_></px></item>")
    lsb = "" if dist_lsb_cm is None else f"<distLSB_>{dist_lsb_cm}</distLSB_>"
    path.write_text('<?xml version="1.0"?><!DOCTYPE boost_serialization><boost_serialization '
                    f'signature="serialization::archive" version="4"><DB>{lsb}<points_><count>{len(lasers)}</count>'
                    f'<item_version>1</item_version>{"".join(items)}</points_></DB></boost_serialization>')


def test_calibration_xml_replaces_the_manual_table(tmp_path):
    rng = np.random.default_rng(5)
    lasers = [(float(rng.uniform(-5, 5)), float(rng.uniform(-25, 15)), float(rng.uniform(-0.02, 0.02)), 0.0, 0.0)
              for _ in range(32)]
    xml = tmp_path / "vlp32c.xml"
    write_calibration_xml(xml, lasers)
    payloads, stamps = vs.build("vlp32c", 30, seed=9)
    rec = decode_velodyne(vs.udp_packets(payloads, stamps, HOUR), keep_partial_first_frame=True, calibration=xml)
    assert rec.calibration == str(xml)
    pts, t = velodyne_decoder_points(payloads, stamps, "vlp32c", lasers=[la[:3] for la in lasers])
    assert_same_returns(rec.cloud, pts, t)


def test_real_vlp16_through_the_general_decoder(realdata, tmp_path):
    """The real GRAP capture, decoded with a calibration XML of the manual's VLP-16 angles: velodyne_decoder's
    returns exactly (its azimuth rule; the default VLP-16 path follows VeloView's instead)."""
    from mtls.io.pcap import read_udp_packets
    from mtls.io.velodyne_models import MODELS as TABLE

    xml = tmp_path / "vlp16.xml"
    write_calibration_xml(xml, [(0.0, float(e), 0.0, 0.0, 0.0) for e in TABLE["vlp16"].elevation_deg])
    pcap = realdata / "grap_mtls" / "velodyne_data_20frames_sample.pcap"
    rec = read_velodyne(pcap, calibration=xml, keep_partial_first_frame=True)
    u = read_udp_packets(pcap)
    data = [(pl, st) for pl, port in zip(u.payloads, u.dst_port) if port == 2368 and len(pl) == 1206
            for st in [struct.unpack_from("<I", pl, 1200)[0]]]
    pts, t = velodyne_decoder_points([d[0] for d in data], np.array([d[1] for d in data]), "vlp16")
    assert rec.model == "VLP-16" and rec.calibration == str(xml)
    assert_same_returns(rec.cloud, pts, t)


def one_return_packet(key, block, slot, count, *, mode=0x37, az=None, product=None):
    """One packet holding a single return (distance ``count``, reflectivity 77) at ``block``/``slot``; block
    azimuths 1000 + 20 b (0.01°) unless given; the VLS-128's banks by the manual's flags."""
    out = bytearray()
    for b in range(12):
        flag = (0xEEFF, 0xDDFF, 0xCCFF, 0xBBFF)[b % 4] if key == "vls128" else 0xEEFF
        a = (1000 + 20 * b) if az is None else az[b]
        out += struct.pack("<HH", flag, a)
        for s in range(32):
            out += struct.pack("<HB", count if (b, s) == (block, slot) else 0, 77 if (b, s) == (block, slot) else 0)
    out += struct.pack("<IBB", 5000, mode, vs.PRODUCT[key] if product is None else product)
    return bytes(out)


def xyz_of(d_m, elev_deg, az_deg):
    w, a = math.radians(elev_deg), math.radians(az_deg)
    return [d_m * math.cos(w) * math.sin(a), d_m * math.cos(w) * math.cos(a), d_m * math.sin(w)]


# (model, block, slot, count, laser id, elevation °, azimuth offset °, firing time µs, firing azimuth 0.01°),
# each worked out by hand from the model's manual (timing table, laser table, distance unit)
HAND = [
    # VLP-32C: block 3 at 3 x 55.296; slot 9 is laser 9 (0.333°, +4.2°), fired with slot 8 at 4 x 2.304 µs:
    # 165.888 + 9.216 = 175.104 µs; rate 220 / (11 x 55.296) per µs x 9.216 µs = 3.33 -> 1060 + 3; 2500 x 4 mm
    ("vlp32c", 3, 9, 2500, 9, 0.333, 4.2, 175.104, 1063, 10.0),
    # HDL-32E: block 5 at 5 x 46.08 = 230.4, slot 30 at 30 x 1.152 = 34.56 -> 264.96 µs; laser 30 at -10.67°;
    # rate 220 / (11 x 46.08) x 34.56 = 15 -> 1100 + 15; 5000 x 2 mm
    ("hdl32e", 5, 30, 5000, 30, -10.67, 0.0, 264.96, 1115, 10.0),
    # Puck Hi-Res: block 2 at 221.184, slot 20 = laser 4 (-7.333°) of the second sequence: + 55.296 + 4 x 2.304
    # = 285.696 µs; rate 220 / (11 x 110.592) x 64.512 = 11.67 -> 1040 + 12
    ("puck-hi-res", 2, 20, 1000, 4, -7.333, 0.0, 285.696, 1052, 2.0),
    # VLS-128: block 6 = bank 0xCCFF (lasers 64..95) of sequence 1; slot 5 = laser 69 (-19.582°, +2.732°);
    # d = 32 x 2 + 5 = 69: (69 // 8 + 2 x (69 // 64)) x 2.89 = 28.9, + 57.8 - 7 -> 79.7 µs after the stamp.
    # Its rate comes from the packet before: one packet alone keeps the block azimuth (1120)
    ("vls128", 6, 5, 2500, 69, -19.582, 2.732, 79.7, 1120, 10.0),
]


@pytest.mark.parametrize("key, block, slot, count, laser, elev, rot, t_us, az100, d_m", HAND)
def test_hand_derived_return(key, block, slot, count, laser, elev, rot, t_us, az100, d_m):
    pkt = one_return_packet(key, block, slot, count)
    rec = decode_velodyne(vs.udp_packets([pkt], np.array([5000]), HOUR), keep_partial_first_frame=True,
                          sensor=key)
    c = rec.cloud
    assert c.n_points == 1
    assert int(c["laser_id"][0]) == laser
    assert c["time_past_hour_s"][0] == pytest.approx((5000 + t_us) * 1e-6, abs=1e-9)
    assert int(round(c["azimuth_deg"][0] * 100)) == az100
    assert c["range_m"][0] == pytest.approx(d_m)
    np.testing.assert_allclose(c.xyz[0], xyz_of(d_m, elev, az100 / 100 - rot), atol=1e-9)
    assert c["reflectance"][0] == 77


def test_calibration_offsets_by_hand(tmp_path):
    """distCorrection, vertOffsetCorrection and horizOffsetCorrection (cm in the XML) of one laser, by hand:
    X = d' cos ω sin α - h cos α, Y = d' cos ω cos α + h sin α, Z = d' sin ω + v."""
    lasers = [(0.0, 0.0, 0.0, 0.0, 0.0)] * 32
    lasers[9] = (2.0, 3.0, 0.015, 0.026, 0.12)
    xml = tmp_path / "c.xml"
    write_calibration_xml(xml, lasers)
    pkt = one_return_packet("vlp32c", 0, 9, 2500, az=[9000] * 12)  # the sensor standing: 90.00°
    rec = decode_velodyne(vs.udp_packets([pkt], np.array([5000]), HOUR), keep_partial_first_frame=True,
                          calibration=xml)
    d, w, a = 10.12, math.radians(3.0), math.radians(88.0)
    want = [d * math.cos(w) * math.sin(a) - 0.026 * math.cos(a), d * math.cos(w) * math.cos(a) + 0.026 * math.sin(a),
            d * math.sin(w) + 0.015]
    np.testing.assert_allclose(rec.cloud.xyz[0], want, atol=1e-9)


def _stream(key, n=6, **kw):
    payloads, stamps = vs.build(key, n, **kw)
    return vs.udp_packets(payloads, stamps, HOUR)


def test_product_byte_0x21_is_told_apart_by_cadence():
    assert decode_velodyne(_stream("hdl32e")).model == "HDL-32E"
    early_vlp16 = _stream("vlp16", product=0x21)
    assert decode_velodyne(early_vlp16, keep_partial_first_frame=True).model == "VLP-16"
    one = vs.udp_packets(*[x[:1] for x in vs.build("hdl32e", 1)], HOUR)
    with pytest.raises(DataFormatError, match="cannot tell them apart: give the sensor"):
        decode_velodyne(one)
    assert decode_velodyne(one, sensor="hdl32e", keep_partial_first_frame=True).model == "HDL-32E"


@pytest.mark.parametrize("byte, name", [(0x23, "VLP-32A/VLP-32B"), (0x31, "Velarray"), (0x99, "an unknown product")])
def test_unsupported_models_are_refused_by_name(byte, name):
    with pytest.raises(DataFormatError, match=f"product byte 0x{byte:02x}: {name}, which mtls does not decode"):
        decode_velodyne(_stream("vlp32c", product=byte))


def test_packets_that_do_not_say_need_a_sensor():
    packets = _stream("hdl32e", product=0)
    with pytest.raises(DataFormatError, match="do not say their model.*--sensor"):
        decode_velodyne(packets)
    assert decode_velodyne(packets, sensor="hdl32e").model == "HDL-32E"
    with pytest.raises(ConfigError, match="'sensor' parameter must be one of"):
        decode_velodyne(packets, sensor="os1-64")


def test_hdl64e_and_mixed_products_are_refused():
    payloads, stamps = vs.build("hdl32e", 4, product=0)
    flipped = [bytearray(p) for p in payloads]
    for p in flipped:
        for b in range(1, 12, 2):
            p[100 * b:100 * b + 2] = struct.pack("<H", 0xDDFF)
    with pytest.raises(DataFormatError, match="HDL-64E, which mtls does not decode"):
        decode_velodyne(vs.udp_packets([bytes(p) for p in flipped], stamps, HOUR))
    a, sa = vs.build("vlp32c", 3)
    b, sb = vs.build("vlp32c", 3, product=0x22, t0_us=2_000_000)
    with pytest.raises(DataFormatError, match="several products"):
        decode_velodyne(vs.udp_packets(a + b, np.concatenate([sa, sb]), HOUR))


def test_wrong_cadence_for_the_byte_is_refused():
    packets = _stream("vlp32c", product=0x21)  # 663.6 µs apart: neither an HDL-32E nor a VLP-16
    with pytest.raises(DataFormatError, match="contradict their model byte"):
        decode_velodyne(packets)


def test_convert_and_info_of_a_vlp32c_pcap(tmp_path, capsys):
    import mtls.io as mio
    from mtls.cli.main import main

    payloads, stamps = vs.build("vlp32c", 80, seed=3, az0_deg=300.0)  # across a rotation wrap
    pcap = tmp_path / "vlp32c.pcap"
    vs.write_pcap(pcap, payloads, stamps, HOUR)
    out = tmp_path / "vlp32c.las"
    assert main(["convert", str(pcap), str(out)]) == 0
    pc = mio.read(out)
    rec = read_velodyne(pcap)
    assert pc.n_points == rec.cloud.n_points and int(pc["ring"].max()) == 31
    bad = tmp_path / "vlp32ab.pcap"
    vs.write_pcap(bad, *vs.build("vlp32c", 5, product=0x23), HOUR)
    assert main(["info", str(bad)]) != 0
    assert "VLP-32A/VLP-32B" in capsys.readouterr().err
    hdl_old = tmp_path / "hdl_old.pcap"
    vs.write_pcap(hdl_old, *vs.build("hdl32e", 20, product=0), HOUR)
    assert main(["convert", str(hdl_old), str(tmp_path / "h.las"), "--sensor", "hdl32e"]) == 0
    assert main(["convert", str(out), str(tmp_path / "x.las"), "--sensor", "hdl32e"]) != 0  # a cloud, not a recording

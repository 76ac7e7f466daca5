"""Velodyne data packets built by hand from the user manuals' packet layouts, for models with no real capture here.

Each packet: 12 blocks of (flag u16 LE, azimuth u16 LE in 0.01°, 32 x (distance u16 LE, reflectivity u8)), the
µs past the hour (u32 LE), the return mode byte and the product byte. The block azimuth is the rotation at the
block's first firing: a sensor spinning at ``rpm`` from ``az0``. Block times and banks are the manuals' (written
out here, not taken from mtls):

- VLP-16 / Puck Hi-Res: block b fires at 110.592 b µs; packet every 1327.104 µs (dual: pairs, 663.552 µs);
- HDL-32E: 46.08 b µs; 552.96 µs (dual 276.48 µs);
- VLP-32C: 55.296 b µs; 663.552 µs (dual 331.776 µs);
- VLS-128: blocks 4k..4k+3 are banks 0xEEFF, 0xDDFF, 0xCCFF, 0xBBFF of sequence k at 57.8 k µs; a packet holds three
  sequences, every 173.4 µs (dual: one sequence in blocks 0-7, last then strongest per bank, every 57.8 µs).
"""

from __future__ import annotations

import struct

import numpy as np

PRODUCT = {"vlp16": 0x22, "puck-hi-res": 0x24, "hdl32e": 0x21, "vlp32c": 0x28, "vls128": 0xA1}
#: (µs per single-return block, blocks fired from one azimuth)
BLOCK_US = {"vlp16": 110.592, "puck-hi-res": 110.592, "hdl32e": 46.08, "vlp32c": 55.296}
MODES = {"strongest": 0x37, "last": 0x38, "dual": 0x39}
VLS_BANKS = (0xEEFF, 0xDDFF, 0xCCFF, 0xBBFF)
VLS_SEQUENCE_US = 57.8


def packet_period_us(model: str, mode: str) -> float:
    if model == "vls128":
        return VLS_SEQUENCE_US * (1 if mode == "dual" else 3)
    return BLOCK_US[model] * (6 if mode == "dual" else 12)


def build(model: str, n_packets: int, *, mode: str = "strongest", rpm: float = 600.0, az0_deg: float = 10.0,
          seed: int = 0, t0_us: int = 1_000_000, zero_share: float = 0.1, same_share: float = 0.5,
          product: int | None = None) -> tuple[list[bytes], np.ndarray]:
    """``n_packets`` data packets of ``model`` and their µs-past-the-hour stamps.

    Distances are uniform in 1..40 m (in the model's 2 mm or 4 mm counts), a ``zero_share`` of slots hold no
    return; in dual mode a ``same_share`` of the strongest returns repeat the last one.
    """
    rng = np.random.default_rng(seed)
    unit = 0.004 if model in ("vlp32c", "vls128") else 0.002
    rate = rpm * 360.0 / 60.0 * 1e-6 * 100  # 0.01° per µs
    period = packet_period_us(model, mode)
    out, stamps = [], []
    for p in range(n_packets):
        t_pkt = t0_us + p * period
        blocks = bytearray()
        for b in range(12):
            if model == "vls128":
                seq = b // 4 if mode != "dual" else 0
                flag = VLS_BANKS[b % 4] if mode != "dual" else VLS_BANKS[(b // 2) % 4]
                t_block = seq * VLS_SEQUENCE_US
            else:
                flag = 0xEEFF
                t_block = BLOCK_US[model] * (b // 2 if mode == "dual" else b)
            az = int(round(az0_deg * 100 + rate * (t_pkt - t0_us + t_block))) % 36000
            d = rng.integers(int(1 / unit), int(40 / unit), 32)
            d[rng.random(32) < zero_share] = 0
            r = rng.integers(0, 256, 32)
            if mode == "dual" and b % 2 == 1:
                prev = blocks[-100:]
                same = rng.random(32) < same_share
                before = np.array([prev[4 + 3 * k] | (prev[5 + 3 * k] << 8) for k in range(32)])
                d[(d == before) & (d > 0)] += 1  # a repeated distance is a repeated return (both decoders agree)
                for k in np.flatnonzero(same):
                    d[k] = prev[4 + 3 * k] | (prev[5 + 3 * k] << 8)
                    r[k] = prev[6 + 3 * k]
            if model == "vls128" and mode == "dual" and b >= 8:
                d[:] = 0
                flag = 0xEEFF
            blocks += struct.pack("<HH", flag, az)
            for k in range(32):
                blocks += struct.pack("<HB", int(d[k]), int(r[k]))
        stamp = int(round(t_pkt)) % 3_600_000_000
        blocks += struct.pack("<IBB", stamp, MODES[mode], PRODUCT[model] if product is None else product)
        out.append(bytes(blocks))
        stamps.append(stamp)
    return out, np.array(stamps, np.int64)


def udp_packets(payloads: list[bytes], stamps: np.ndarray, hour_unix: float):
    """:class:`mtls.io.pcap.UdpPackets` of the payloads, host times at their stamps within ``hour_unix``'s hour."""
    from mtls.io.pcap import UdpPackets

    n = len(payloads)
    return UdpPackets(hour_unix + stamps * 1e-6, np.full(n, 2368, np.int32), payloads, np.full(n, 1206, np.int32),
                      np.zeros(n, np.int64), n)


def write_pcap(path, payloads: list[bytes], stamps: np.ndarray, hour_unix: float, port: int = 2368) -> None:
    """A libpcap file of Ethernet/IPv4/UDP frames holding the payloads (checksums zero)."""
    out = bytearray(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1))
    for pl, st in zip(payloads, stamps):
        t = hour_unix + st * 1e-6
        udp = struct.pack(">HHHH", 2368, port, 8 + len(pl), 0) + pl
        ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, 17, 0, bytes([192, 168, 1, 201]),
                         bytes([255, 255, 255, 255])) + udp
        frame = b"\xff" * 6 + b"\x60\x76\x88\x00\x00\x00" + b"\x08\x00" + ip
        sec = int(t)
        out += struct.pack("<IIII", sec, int(round((t - sec) * 1e6)) % 1_000_000, len(frame), len(frame)) + frame
    with open(path, "wb") as fh:
        fh.write(out)

"""VLP-16 packets and pcap files, byte for byte the real format (FACTS.md), for the twin.

Data packets: 12 × (``FF EE``, azimuth u16 LE 0.01°, 32 × (distance u16 LE 2 mm,
reflectivity u8)), µs past the hour u32 LE, return mode 0x37, model 0x22. Position
packets: 512 bytes, µs past the hour at byte 198, PPS status at 202, a NUL-terminated
``$GPRMC`` from byte 206. Frames are Ethernet/IPv4/UDP from 192.168.1.201 to the
broadcast address, ports 2368 (data) and 8308 (position), as the sensor sends them.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from mtls.io.atomic import atomic_path

__all__ = ["encode_data_packets", "position_packet", "write_pcap", "nmea_checksum", "rmc_sentence", "gga_sentence"]


def encode_data_packets(block_azimuth_cdeg: np.ndarray, distance_2mm: np.ndarray, reflectivity: np.ndarray,
                        timestamp_us: np.ndarray, *, return_mode: int = 0x37, model: int = 0x22) -> np.ndarray:
    """Encode (P, 12) azimuths, (P, 12, 32) distances and reflectivities into (P, 1206) bytes."""
    p = block_azimuth_cdeg.shape[0]
    rec = np.dtype([("flag", "<u2"), ("az", "<u2"), ("ch", [("d", "<u2"), ("r", "u1")], (32,))])
    blocks = np.zeros((p, 12), rec)
    blocks["flag"] = 0xEEFF
    blocks["az"] = block_azimuth_cdeg
    blocks["ch"]["d"] = distance_2mm
    blocks["ch"]["r"] = reflectivity
    out = np.zeros((p, 1206), np.uint8)
    out[:, :1200] = blocks.view(np.uint8).reshape(p, 1200)
    out[:, 1200:1204] = np.asarray(timestamp_us, "<u4").view(np.uint8).reshape(p, 4)
    out[:, 1204] = return_mode
    out[:, 1205] = model
    return out


def nmea_checksum(body: str) -> str:
    c = 0
    for ch in body:
        c ^= ord(ch)
    return f"{c:02X}"


def _lat(v: float) -> tuple[str, str]:
    a = abs(v)
    d = int(a)
    return f"{d:02d}{(a - d) * 60:011.8f}", "N" if v >= 0 else "S"


def _lon(v: float) -> tuple[str, str]:
    a = abs(v)
    d = int(a)
    return f"{d:03d}{(a - d) * 60:011.8f}", "E" if v >= 0 else "W"


def _hms(sod: float) -> str:
    sod = round(sod, 3) % 86400
    h = int(sod // 3600)
    m = int(sod % 3600 // 60)
    return f"{h:02d}{m:02d}{sod - h * 3600 - m * 60:06.3f}"


def rmc_sentence(sod: float, date_ddmmyy: str, lat: float, lon: float, speed_mps: float, course_deg: float) -> str:
    la, ns = _lat(lat)
    lo, ew = _lon(lon)
    body = (f"GPRMC,{_hms(sod)},A,{la},{ns},{lo},{ew},{speed_mps / 0.514444:.3f},{course_deg % 360:.1f},"
            f"{date_ddmmyy},,,D")
    return f"${body}*{nmea_checksum(body)}"


def gga_sentence(sod: float, lat: float, lon: float, h: float, quality: int = 4, n_sat: int = 14) -> str:
    la, ns = _lat(lat)
    lo, ew = _lon(lon)
    body = f"GPGGA,{_hms(sod)},{la},{ns},{lo},{ew},{quality},{n_sat},0.7,{h:.4f},M,0.0000,M,1.0,0001"
    return f"${body}*{nmea_checksum(body)}"


def gst_sentence(sod: float, sigma_lat_m: float, sigma_lon_m: float, sigma_alt_m: float) -> str:
    """$GPGST: the receiver's position error statistics (RMS, ellipse, then σ lat, lon, alt in m)."""
    rms = float(np.sqrt((sigma_lat_m ** 2 + sigma_lon_m ** 2 + sigma_alt_m ** 2) / 3))
    body = (f"GPGST,{_hms(sod)},{rms:.4f},{max(sigma_lat_m, sigma_lon_m):.4f},{min(sigma_lat_m, sigma_lon_m):.4f},0.0,"
            f"{sigma_lat_m:.4f},{sigma_lon_m:.4f},{sigma_alt_m:.4f}")
    return f"${body}*{nmea_checksum(body)}"


def position_packet(timestamp_us: int, nmea: str, pps_status: int = 2) -> bytes:
    """A 512-byte VLP-16 position packet."""
    out = bytearray(512)
    struct.pack_into("<I", out, 198, int(timestamp_us) % 3_600_000_000)
    out[202] = pps_status
    text = (nmea + "\r\n").encode("ascii")[:300]
    out[206:206 + len(text)] = text
    return bytes(out)


_ETH = bytes.fromhex("ffffffffffff") + bytes.fromhex("60768800001f") + b"\x08\x00"


def _udp_frame(payload: bytes, port: int) -> bytes:
    udp_len = 8 + len(payload)
    ip = bytearray(struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + udp_len, 0, 0x4000, 255, 17, 0,
                               bytes([192, 168, 1, 201]), bytes([255, 255, 255, 255])))
    s = sum(struct.unpack(">10H", bytes(ip)))
    s = (s & 0xFFFF) + (s >> 16)
    s = (s & 0xFFFF) + (s >> 16)
    struct.pack_into(">H", ip, 10, ~s & 0xFFFF)
    udp = struct.pack(">HHHH", port, port, udp_len, 0)
    return _ETH + bytes(ip) + udp + payload


def write_pcap(path: str | os.PathLike[str], items: list[tuple[float, int, bytes]]) -> Path:
    """Write (host Unix time, UDP port, payload) items, in the given order, as a libpcap file (µs)."""
    out = Path(path)
    with atomic_path(out) as tmp:
        with tmp.open("wb") as fh:
            fh.write(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1))
            for t, port, payload in items:
                frame = _udp_frame(payload, port)
                sec = int(np.floor(t))
                usec = int(round((t - sec) * 1e6))
                if usec >= 1_000_000:
                    sec, usec = sec + 1, usec - 1_000_000
                fh.write(struct.pack("<IIII", sec, usec, len(frame), len(frame)))
                fh.write(frame)
    return out

"""The Velodyne models mtls decodes: laser tables, firing timing, and which model a capture holds.

Every Velodyne data packet has the same frame: 12 blocks of (flag u16, azimuth u16 LE in 0.01°,
32 × (distance u16 LE, reflectivity u8)), the µs past the top of the hour (u32 LE) at byte 1200,
the return mode at 1204 (0x37 strongest, 0x38 last, 0x39 dual) and the product id, the "factory
byte", at 1205. What the 32 slots of a block mean, when each was fired and how far one distance
count is differs by model (the user manuals' packet and timing chapters):

==============  =======  ======  =========================================================  ======
model           product  lasers  firing time of slot s of block b (µs after the packet time) count
==============  =======  ======  =========================================================  ======
VLP-16 / LITE   0x22     16      110.592 b + 55.296 (s // 16) + 2.304 (s % 16)              2 mm
Puck Hi-Res     0x24     16      as the VLP-16                                              2 mm
HDL-32E         0x21     32      46.080 b + 1.152 s                                         2 mm
VLP-32C         0x28     32      55.296 b + 2.304 (s // 2) (two lasers fire together)       4 mm
VLS-128         0xA1     128     57.8 (b // 4) + (d // 8 + 2 (d // 64)) c - 7, d = 32 (b % 4) + s,
                                 c = 2.89 (firmware 5.2.3 on; 8/3 before), banks by flag    4 mm
==============  =======  ======  =========================================================  ======

In dual-return mode the blocks go in pairs (last, then strongest) fired together: pair k is timed as
single-mode block k (the VLS-128: as blocks 0-3, one firing sequence, in blocks 0-7).

The model is taken from the product byte, and checked against the packet cadence, which the firmware
fixes (12 blocks of the model's firing cycle): a stream whose byte and cadence disagree is refused
rather than decoded as something it is not. The byte 0x21 is ambiguous: the HDL-32E's, but early
VLP-16 firmware writes it too (../shared/realdata/README.md); the cadence (552.96 µs against
1,327.1 µs) tells them apart. Packets that do not say (byte 0, the HDL-32E before firmware 2.2.20)
need ``sensor=``. A model mtls does not decode (VLP-32A/B 0x23, Velarray 0x31, the HDL-64E with its
upper and lower block flags) is refused by name.

The laser tables (elevation, azimuth offset, vertical offset of each laser id) are the manuals'
(VLP-16 Rev E, Puck Hi-Res and HDL-32E envelope drawings, VLP-32C, VLS-128 user manuals), as the
VeloView calibration files also carry them; a VeloView calibration XML (:mod:`mtls.io.velodyne_calibration`)
replaces them for one sensor.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import numpy as np

from mtls.errors import DataFormatError

__all__ = ["VelodyneModel", "MODELS", "PRODUCT_IDS", "SENSOR_NAMES", "model_by_name", "identify_model",
           "packet_period_us", "firing_offsets_us", "laser_of_slot", "channel_us"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VelodyneModel:
    """One Velodyne model: its laser table and its packet layout."""

    name: str  #: the manual's name, e.g. "VLP-32C"
    key: str  #: the ``--sensor`` value, e.g. "vlp32c"
    product_id: int  #: byte 1205 of its data packets
    elevation_deg: np.ndarray  #: per laser id, degrees
    azimuth_offset_deg: np.ndarray  #: per laser id, degrees (subtracted from the firing azimuth)
    vertical_offset_m: np.ndarray  #: per laser id, metres (added to Z with ``vertical_offsets``)
    distance_unit_m: float  #: metres per distance count
    cycle_us: float  #: one firing cycle (a block in single-return mode)
    layout: str  #: "16" (two sequences of 16 per block), "32" (32 lasers per block), "128" (4 banks)

    @property
    def n_lasers(self) -> int:
        return int(self.elevation_deg.size)


def _arr(values) -> np.ndarray:
    return np.asarray(values, np.float64)


_VLP16_ELEV = [-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15]
_VLP16_VOFF_MM = [11.2, -0.7, 9.7, -2.2, 8.1, -3.7, 6.6, -5.1, 5.1, -6.6, 3.7, -8.1, 2.2, -9.7, 0.7, -11.2]
_HIRES_ELEV = [-10, 0.667, -8.667, 2, -7.333, 3.333, -6, 4.667, -4.667, 6, -3.333, 7.333, -2, 8.667, -0.667, 10]
_HIRES_VOFF_MM = [7.4, -0.9, 6.5, -1.8, 5.5, -2.7, 4.6, -3.7, 3.7, -4.6, 2.7, -5.5, 1.8, -6.5, 0.9, -7.4]
_HDL32_ELEV = [-30.67, -9.33, -29.33, -8, -28, -6.67, -26.67, -5.33, -25.33, -4, -24, -2.67, -22.67, -1.33,
               -21.33, 0, -20, 1.33, -18.67, 2.67, -17.33, 4, -16, 5.33, -14.67, 6.67, -13.33, 8, -12, 9.33,
               -10.67, 10.67]
_HDL32_VOFF_MM = [17.17, 4.76, 16.27, 4.07, 15.4, 3.38, 14.54, 2.7, 13.71, 2.02, 12.89, 1.35, 12.09, 0.67, 11.31, 0,
                  10.54, -0.67, 9.78, -1.35, 9.04, -2.02, 8.3, -2.7, 7.58, -3.38, 6.86, -4.07, 6.15, -4.76, 5.45,
                  -5.45]
# VLP-32C manual, laser id: (azimuth offset °, elevation °)
_VLP32C = [(-1.4, -25), (4.2, -1), (-1.4, -1.667), (1.4, -15.639), (-1.4, -11.31), (1.4, 0), (-4.2, -0.667),
           (1.4, -8.843), (-1.4, -7.254), (4.2, 0.333), (-1.4, -0.333), (1.4, -6.148), (-4.2, -5.333), (1.4, 1.333),
           (-4.2, 0.667), (1.4, -4), (-1.4, -4.667), (4.2, 1.667), (-1.4, 1), (4.2, -3.667), (-4.2, -3.333),
           (1.4, 3.333), (-1.4, 2.333), (1.4, -2.667), (-1.4, -3), (1.4, 7), (-1.4, 4.667), (4.2, -2.333),
           (-4.2, -2), (1.4, 15), (-1.4, 10.333), (1.4, -1.333)]
# VLS-128 manual, laser id: (azimuth offset °, elevation °)
_VLS128 = [
    (-6.354, -11.742), (-4.548, -1.99), (-2.732, 3.4), (-0.911, -5.29), (0.911, -0.78), (2.732, 4.61),
    (4.548, -4.08), (6.354, 1.31), (-6.354, -6.5), (-4.548, -1.11), (-2.732, 4.28), (-0.911, -4.41), (0.911, 0.1),
    (2.732, 6.48), (4.548, -3.2), (6.354, 2.19), (-6.354, -3.86), (-4.548, 1.53), (-2.732, -9.244), (-0.911, -1.77),
    (0.911, 2.74), (2.732, -5.95), (4.548, -0.56), (6.354, 4.83), (-6.354, -2.98), (-4.548, 2.41), (-2.732, -6.28),
    (-0.911, -0.89), (0.911, 3.62), (2.732, -5.07), (4.548, 0.32), (6.354, 7.58), (-6.354, -0.34), (-4.548, 5.18),
    (-2.732, -3.64), (-0.911, 1.75), (0.911, -25), (2.732, -2.43), (4.548, 2.96), (6.354, -5.73), (-6.354, 0.54),
    (-4.548, 9.7), (-2.732, -2.76), (-0.911, 2.63), (0.911, -7.65), (2.732, -1.55), (4.548, 3.84), (6.354, -4.85),
    (-6.354, 3.18), (-4.548, -5.51), (-2.732, -0.12), (-0.911, 5.73), (0.911, -4.3), (2.732, 1.09),
    (4.548, -16.042), (6.354, -2.21), (-6.354, 4.06), (-4.548, -4.63), (-2.732, 0.76), (-0.911, 15),
    (0.911, -3.42), (2.732, 1.97), (4.548, -6.85), (6.354, -1.33), (-6.354, -5.62), (-4.548, -0.23), (-2.732, 5.43),
    (-0.911, -3.53), (0.911, 0.98), (2.732, -19.582), (4.548, -2.32), (6.354, 3.07), (-6.354, -4.74),
    (-4.548, 0.65), (-2.732, 11.75), (-0.911, -2.65), (0.911, 1.86), (2.732, -7.15), (4.548, -1.44), (6.354, 3.95),
    (-6.354, -2.1), (-4.548, 3.29), (-2.732, -5.4), (-0.911, -0.01), (0.911, 4.5), (2.732, -4.19), (4.548, 1.2),
    (6.354, -13.565), (-6.354, -1.22), (-4.548, 4.17), (-2.732, -4.52), (-0.911, 0.87), (0.911, 6.08),
    (2.732, -3.31), (4.548, 2.08), (6.354, -6.65), (-6.354, 1.42), (-4.548, -10.346), (-2.732, -1.88),
    (-0.911, 3.51), (0.911, -6.06), (2.732, -0.67), (4.548, 4.72), (6.354, -3.97), (-6.354, 2.3), (-4.548, -6.39),
    (-2.732, -1), (-0.911, 4.39), (0.911, -5.18), (2.732, 0.21), (4.548, 6.98), (6.354, -3.09), (-6.354, 4.98),
    (-4.548, -3.75), (-2.732, 1.64), (-0.911, -8.352), (0.911, -2.54), (2.732, 2.85), (4.548, -5.84),
    (6.354, -0.45), (-6.354, 8.43), (-4.548, -2.87), (-2.732, 2.52), (-0.911, -6.17), (0.911, -1.66),
    (2.732, 3.73), (4.548, -4.96), (6.354, 0.43)]

#: VLS-128 channel (group of 8 lasers) duration, µs: firmware 5.2.3.0 on; 8/3 µs before
VLS128_CHANNEL_US = 2.89
VLS128_CHANNEL_US_EARLY = 8.0 / 3.0

MODELS: dict[str, VelodyneModel] = {m.key: m for m in (
    VelodyneModel("VLP-16", "vlp16", 0x22, _arr(_VLP16_ELEV), np.zeros(16), _arr(_VLP16_VOFF_MM) / 1000,
                  0.002, 55.296 * 2, "16"),
    VelodyneModel("Puck Hi-Res", "puck-hi-res", 0x24, _arr(_HIRES_ELEV), np.zeros(16), _arr(_HIRES_VOFF_MM) / 1000,
                  0.002, 55.296 * 2, "16"),
    VelodyneModel("HDL-32E", "hdl32e", 0x21, _arr(_HDL32_ELEV), np.zeros(32), _arr(_HDL32_VOFF_MM) / 1000,
                  0.002, 46.08, "32"),
    VelodyneModel("VLP-32C", "vlp32c", 0x28, _arr([e for _, e in _VLP32C]), _arr([a for a, _ in _VLP32C]),
                  np.zeros(32), 0.004, 55.296, "32"),
    VelodyneModel("VLS-128", "vls128", 0xA1, _arr([e for _, e in _VLS128]), _arr([a for a, _ in _VLS128]),
                  np.zeros(128), 0.004, 20 * VLS128_CHANNEL_US, "128"),
)}
#: ``--sensor`` values: the model keys, and aliases
SENSOR_NAMES: dict[str, str] = {**{k: k for k in MODELS}, "puck-lite": "vlp16", "vlp-16": "vlp16",
                                "vlp-32c": "vlp32c", "hdl-32e": "hdl32e", "vls-128": "vls128",
                                "alpha-prime": "vls128", "vlp16-hi-res": "puck-hi-res"}
#: product byte -> what it names (models mtls decodes, and those it refuses by name)
PRODUCT_IDS: dict[int, str] = {0x21: "HDL-32E", 0x22: "VLP-16", 0x23: "VLP-32A/VLP-32B", 0x24: "Puck Hi-Res",
                               0x28: "VLP-32C", 0x31: "Velarray", 0xA1: "VLS-128"}
_BY_PRODUCT = {m.product_id: m for m in MODELS.values()}
#: VLS-128 block flags: the first laser id of the bank each names
VLS128_BANKS = {0xEEFF: 0, 0xDDFF: 32, 0xCCFF: 64, 0xBBFF: 96}


def model_by_name(name: str) -> VelodyneModel:
    """The model for a ``--sensor`` value (case-insensitive).

    Raises
    ------
    ConfigError
        For an unknown name, listing the choices.
    """
    from mtls.enums import choices_text
    from mtls.errors import ConfigError

    key = SENSOR_NAMES.get(str(name).lower())
    if key is None:
        raise ConfigError(f"The 'sensor' parameter must be one of {choices_text(['auto', *SENSOR_NAMES])}. "
                          f"Got {name!r} instead.", key="sensor")
    return MODELS[key]


def firing_offsets_us(model: VelodyneModel, dual: bool, channel_us: float = VLS128_CHANNEL_US) -> np.ndarray:
    """(12, 32) firing time of each slot after the packet time, µs (the table in the module docstring).

    In dual mode block b holds the return of pair b // 2 (the VLS-128: of block b // 2 of the one firing
    sequence; blocks 8-11 are empty and get NaN).
    """
    b = np.arange(12)[:, None].astype(np.float64)
    s = np.arange(32)[None, :].astype(np.float64)
    if model.layout == "128":
        def single(bk):
            dsr = 32 * (bk % 4) + s
            return (bk // 4) * 20 * channel_us + (dsr // 8 + (dsr // 64) * 2) * channel_us - 7.0
        if dual:
            out = single(b // 2)
            out[8:] = np.nan
            return out
        return single(b)
    k = b // 2 if dual else b
    if model.layout == "16":
        return k * 110.592 + (s // 16) * 55.296 + (s % 16) * 2.304
    if model.key == "hdl32e":
        return k * 46.08 + s * 1.152
    return k * 55.296 + (s // 2) * 2.304  # VLP-32C


def laser_of_slot(model: VelodyneModel) -> np.ndarray:
    """(32,) laser id of each slot of a block (the VLS-128 adds its bank's first id, see :data:`VLS128_BANKS`)."""
    s = np.arange(32)
    return s % 16 if model.layout == "16" else s


def packet_period_us(model: VelodyneModel, dual: bool, channel_us: float = VLS128_CHANNEL_US) -> float:
    """Time between two data packets, µs: 12 blocks (6 pairs in dual mode) of the model's firing cycle; the
    VLS-128's three firing sequences (one in dual mode)."""
    if model.layout == "128":
        return 20 * channel_us * (1 if dual else 3)
    return model.cycle_us * (6 if dual else 12)


def channel_us(model: VelodyneModel, ts: np.ndarray, dual: bool) -> float:
    """The VLS-128's channel duration from the packet cadence (a 173.4 µs packet: 2.89 µs; 160 µs: 8/3 µs);
    the default for the other models (unused by them)."""
    cadence = _cadence_us(ts)
    if model.layout != "128" or cadence is None:
        return VLS128_CHANNEL_US
    three_sequences = cadence * (3 if dual else 1)  # a dual-return packet holds one firing sequence
    return VLS128_CHANNEL_US_EARLY if three_sequences < 166.7 else VLS128_CHANNEL_US


def _cadence_us(ts: np.ndarray) -> float | None:
    """The median interval of successive packet times (µs, the hour wrap removed), None for < 2 packets."""
    if ts.size < 2:
        return None
    d = np.mod(np.diff(ts.astype(np.int64)), 3_600_000_000)
    d = d[d > 0]
    return float(np.median(d)) if d.size else None


def _fits(model: VelodyneModel, cadence: float, dual: bool) -> bool:
    periods = [packet_period_us(model, dual)]
    if model.layout == "128":
        periods.append(packet_period_us(model, dual, VLS128_CHANNEL_US_EARLY))
    return any(abs(cadence - p) <= 0.03 * p for p in periods)


def identify_model(product: np.ndarray, flags: np.ndarray, ts: np.ndarray, mode_byte: int, *,
                   sensor: str = "auto", source: str | os.PathLike[str] = "") -> VelodyneModel:
    """The model of a stream of data packets, from their product byte checked against their cadence.

    Parameters
    ----------
    product
        Byte 1205 of each data packet.
    flags
        (P, 12) block flags.
    ts
        µs past the hour of each packet (capture order).
    mode_byte
        Byte 1204 (return mode) of the first packet.
    sensor
        ``"auto"`` or a model name (:data:`SENSOR_NAMES`): decode as that model, whatever the
        packets say (a disagreement is logged as a warning).

    Raises
    ------
    DataFormatError
        For a model mtls does not decode (named), a product byte the cadence contradicts, packets
        that do not say their model (with ``sensor="auto"``), or a mixture of products.
    """
    dual = mode_byte == 0x39
    cadence = _cadence_us(ts)
    seen = np.unique(product).tolist()
    said = ", ".join(f"0x{b:02x}" + (f" ({PRODUCT_IDS[b]})" if b in PRODUCT_IDS else "") for b in seen)
    supported = ", ".join(f"{m.name} (0x{m.product_id:02x})" for m in MODELS.values())
    where = "" if cadence is None else f" every {cadence:.1f} µs"
    if sensor != "auto":
        model = model_by_name(sensor)
        if seen != [model.product_id] and not (model.key == "vlp16" and seen == [0x21]):
            log.warning("%s: decoding as %s as asked, but the packets say %s", source, model.name, said)
        if cadence is not None and not _fits(model, cadence, dual):
            log.warning("%s: decoding as %s as asked, but its data packets come every %.1f µs, not every %.1f µs",
                        source, model.name, cadence, packet_period_us(model, dual))
        return model
    upper_lower = set(np.unique(flags).tolist())
    if {0xEEFF, 0xDDFF} <= upper_lower and not upper_lower - {0xEEFF, 0xDDFF} and 0xA1 not in seen:
        raise DataFormatError("the blocks alternate the upper and lower flags 0xEEFF/0xDDFF: an HDL-64E, which "
                              f"mtls does not decode (it decodes {supported})", path=source)
    if len(seen) > 1:
        raise DataFormatError(f"the data packets name several products ({said}): one capture of one sensor "
                              "expected; pass sensor= to decode them as one model", path=source)
    byte = seen[0]
    if byte == 0x21:  # the HDL-32E's, and early VLP-16 firmware's
        hdl, vlp = MODELS["hdl32e"], MODELS["vlp16"]
        if cadence is None:
            raise DataFormatError("product byte 0x21 is the HDL-32E's and early VLP-16 firmware's, and one packet "
                                  "cannot tell them apart: give the sensor (--sensor hdl32e or vlp16)", path=source)
        if _fits(vlp, cadence, dual):
            log.info("%s: product byte 0x21 at the VLP-16's cadence (early VLP-16 firmware); decoding as VLP-16",
                     source)
            return vlp
        if _fits(hdl, cadence, dual):
            return hdl
    elif byte in _BY_PRODUCT:
        model = _BY_PRODUCT[byte]
        if cadence is None or _fits(model, cadence, dual):
            return model
    elif byte == 0:
        raise DataFormatError("the data packets do not say their model (product byte 0, e.g. an HDL-32E before "
                              f"firmware 2.2.20 or an HDL-64E): give the sensor with --sensor ({supported})",
                              path=source)
    else:
        name = PRODUCT_IDS.get(byte, "an unknown product")
        raise DataFormatError(f"product byte 0x{byte:02x}: {name}, which mtls does not decode (it decodes "
                              f"{supported})", path=source)
    expected = ", ".join(f"{m.name} every {packet_period_us(m, dual):.1f} µs" for m in MODELS.values()
                         if m.product_id == byte or (byte == 0x21 and m.key == "vlp16"))
    mode = " in dual-return mode" if dual else ""
    raise DataFormatError(f"product byte {said} but the data packets come{where} ({expected}{mode}): "
                          "the packets contradict their model byte, so they are not decoded as it; give --sensor "
                          "if you know the sensor", path=source)

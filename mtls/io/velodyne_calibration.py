"""Per-laser tables: a model's defaults, or one sensor's VeloView calibration XML (``--calibration``).

A VeloView (and Velodyne ``db.xml``) calibration is a boost-serialisation XML: ``<distLSB_>`` (cm per
distance count, optional) and, under ``<points_>``, one ``<px>`` per laser with ``<id_>``,
``<rotCorrection_>`` and ``<vertCorrection_>`` (degrees), ``<distCorrection_>``,
``<vertOffsetCorrection_>`` and ``<horizOffsetCorrection_>`` (cm). Those are what the 16-, 32- and
128-laser models use (the HDL-64E's two-point distance and intensity corrections are not read).

With a table the position of a return at distance d (m), firing azimuth α₀ and laser i is VeloView's:
α = α₀ - rot_i, d' = d + dist_i, X = d' cos ω_i sin α - h_i cos α, Y = d' cos ω_i cos α + h_i sin α,
Z = d' sin ω_i + v_i.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from mtls.errors import DataFormatError
from mtls.io._files import check_readable
from mtls.io.velodyne_models import VelodyneModel

__all__ = ["LaserTable", "default_table", "read_calibration_xml"]

#: a calibration file larger than this is not a laser table
MAX_CALIBRATION_BYTES = 8 << 20


@dataclass(frozen=True)
class LaserTable:
    """Per laser id: the angles and offsets the positions are computed with."""

    elevation_deg: np.ndarray
    azimuth_offset_deg: np.ndarray
    vertical_offset_m: np.ndarray
    horizontal_offset_m: np.ndarray
    distance_correction_m: np.ndarray
    distance_unit_m: float
    source: str  #: "manual" or the calibration file

    @property
    def n_lasers(self) -> int:
        return int(self.elevation_deg.size)

    def ring_of_laser(self) -> np.ndarray:
        """(n,) uint8: the rank of each laser's elevation, 0 the lowest beam."""
        ring = np.empty(self.n_lasers, np.uint8)
        ring[np.argsort(self.elevation_deg, kind="stable")] = np.arange(self.n_lasers)
        return ring


def default_table(model: VelodyneModel, *, vertical_offsets: bool = False) -> LaserTable:
    """The manual's table for ``model`` (vertical offsets only with ``vertical_offsets``)."""
    n = model.n_lasers
    return LaserTable(model.elevation_deg, model.azimuth_offset_deg,
                      model.vertical_offset_m if vertical_offsets else np.zeros(n), np.zeros(n), np.zeros(n),
                      model.distance_unit_m, "manual")


def read_calibration_xml(path: str | os.PathLike[str], model: VelodyneModel) -> LaserTable:
    """A VeloView calibration XML for a sensor of ``model``.

    Raises
    ------
    DataFormatError
        For a file that is not such an XML, a laser without its angles, or a table whose laser
        count is not the model's (naming both).
    """
    p = check_readable(path)
    if p.stat().st_size > MAX_CALIBRATION_BYTES:
        raise DataFormatError(f"{p.stat().st_size} bytes: too large for a calibration XML", path=p)
    text = p.read_bytes()
    if b"<!ENTITY" in text:
        raise DataFormatError("entity declarations are not allowed in a calibration XML", path=p)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise DataFormatError(f"not an XML file ({exc})", path=p, line=exc.position[0]) from None
    lsb = root.find(".//distLSB_")
    unit_m = model.distance_unit_m
    if lsb is not None and lsb.text:
        unit_m = _number(lsb.text, "distLSB_", p) / 100.0
    lasers = root.findall(".//points_/item/px") or root.findall(".//px")
    if not lasers:
        raise DataFormatError("no <px> laser entries (expected a VeloView calibration: <points_><item><px>...)",
                              path=p)
    n = model.n_lasers
    table = np.zeros((n, 5))
    found = set()
    for px in lasers:
        ident = px.find("id_")
        if ident is None or ident.text is None:
            raise DataFormatError("a <px> entry without <id_>", path=p)
        i = int(_number(ident.text, "id_", p))
        if not 0 <= i < n:
            raise DataFormatError(f"laser id {i} in a calibration for the {model.name} (ids 0..{n - 1})", path=p)
        for k, tag in enumerate(("vertCorrection_", "rotCorrection_", "vertOffsetCorrection_",
                                 "horizOffsetCorrection_", "distCorrection_")):
            el = px.find(tag)
            if el is None or el.text is None:
                if k < 2:
                    raise DataFormatError(f"laser {i} has no <{tag}>", path=p)
                continue
            table[i, k] = _number(el.text, tag, p)
        found.add(i)
    if len(found) != n:
        raise DataFormatError(f"{len(found)} lasers, the {model.name} has {n} (missing ids "
                              f"{sorted(set(range(n)) - found)[:8]})", path=p)
    return LaserTable(table[:, 0], table[:, 1], table[:, 2] / 100, table[:, 3] / 100, table[:, 4] / 100, unit_m,
                      str(p))


def _number(text: str, tag: str, path) -> float:
    try:
        v = float(text)
    except ValueError:
        raise DataFormatError(f"<{tag}> holds {text.strip()[:20]!r}, expected a number", path=path) from None
    if not np.isfinite(v):
        raise DataFormatError(f"<{tag}> holds {v}, expected a finite number", path=path)
    return v

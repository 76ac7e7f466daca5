"""What a cloud's ``reflectance`` column means: the statement each reader makes and the detector reads back.

The detector's threshold R_th (Gené-Mola et al. 2019, Table A1: 60 %) is a percentage of diffuse reflectance,
the scale of a calibrated Velodyne's reflectivity. A reader states, in the cloud's ``metadata["reflectance"]``,
which scale its column is on (:data:`SCALES`), the sensor and what the values mean; the statement travels with
the cloud (selections, LAS, PCD and PLY written by mtls) and :func:`threshold_warning` says, naming the sensor
and ``--reflectance-from``, when the threshold cannot mean the same on it.
"""

from __future__ import annotations

from typing import Any

__all__ = ["SCALES", "COMPARABLE", "reflectance_statement", "statement_of", "threshold_warning"]

#: the scales a reader states, and what each means
SCALES = {
    "percent": "% of diffuse reflectance (mapped or calibrated)",
    "calibrated_reflectivity": "calibrated reflectivity: 0-100 % of diffuse reflectance, 101-255 retro-reflectors "
                               "(Velodyne, Ouster)",
    "raw": "the sensor's or driver's own intensity scale, not % of diffuse reflectance",
    "none": "no reflectance measured",
}
#: the scales on which a threshold in % of diffuse reflectance means what the paper's does
COMPARABLE = ("percent", "calibrated_reflectivity")


def reflectance_statement(scale: str, *, sensor: str, meaning: str = "") -> dict[str, str]:
    """The statement a reader records in ``cloud.metadata["reflectance"]``.

    Raises
    ------
    ValueError
        For a scale not in :data:`SCALES`.
    """
    if scale not in SCALES:
        raise ValueError(f"reflectance scale must be one of {', '.join(SCALES)}; got {scale!r}")
    return {"scale": scale, "sensor": str(sensor), "meaning": meaning or SCALES[scale]}


def statement_of(cloud: Any) -> dict[str, str] | None:
    """The cloud's reflectance statement, None when no reader made one (a cloud from another tool)."""
    st = getattr(cloud, "metadata", {}).get("reflectance")
    return st if isinstance(st, dict) and st.get("scale") in SCALES else None


def threshold_warning(cloud: Any, threshold_pct: float) -> str | None:
    """Why a reflectance threshold of ``threshold_pct`` % would not mean the paper's on this cloud, or None when
    it does (or when the cloud states nothing: its values are then checked by their range alone)."""
    st = statement_of(cloud)
    if st is None or st["scale"] in COMPARABLE:
        return None
    return (f"the reflectance of {st['sensor']} is {st['meaning']}: the threshold R_th = {threshold_pct:g} % is a "
            f"percentage of diffuse reflectance (a calibrated Velodyne's reflectivity) and does not mean the same "
            f"on it; map the sensor's values to % with --reflectance-from COLUMN --reflectance-scale S (in the API: "
            f"mtls.pipeline.inputs.map_reflectance)")

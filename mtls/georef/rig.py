"""Rig geometry: where the LiDAR and the GNSS antenna sit on the platform.

Platform frame: x forward (driving direction), y left, z up, metres; its origin is
arbitrary (a point on the ground below the rig is a good choice). The LiDAR frame is
the sensor's own (VeloView's X, Y, Z). The *boresight* is the rotation from the
LiDAR frame to the platform frame: the ``mount`` preset, then ``boresight_rpy_deg``
(roll about x, pitch about y, yaw about z of the platform, applied in that order) for
calibration.

Mount presets:

- ``"vertical"`` (the GRAP rig and the paper, Fig. 1): rotation axis horizontal along
  the driving direction, scan plane vertical: LiDAR +X -> platform left, +Y -> up,
  +Z -> forward (so the GRAP MATLAB code's X is the across-row distance and Y the height);
- ``"horizontal"``: the usual car mount, LiDAR +Y forward, +X right, +Z up.

A rig file (TOML, read by :func:`mtls.pipeline.rigfiles.load_rig`)::

    [rig]
    name = "GRAP MTLS (2018 sample)"
    mount = "vertical"
    boresight_rpy_deg = [0.0, 0.0, 0.0]
    lidar_position_m = [0.0, 0.0, 1.5]
    antenna_position_m = [0.06, 0.0, 1.8]

    [crop]                       # in the LiDAR frame, before georeferencing
    range_max_m = 4.0
    platform_box_min_m = [-0.72, -1.75, -0.49]
    platform_box_max_m = [0.72, 0.6, 0.16]
    floor_axis = "y"
    floor_min_m = -1.4
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mtls.errors import ConfigError
from mtls.rotation import rotation_rpy

__all__ = ["Rig", "Crop", "rig_from_mapping", "MOUNTS"]

MOUNTS: dict[str, np.ndarray] = {
    # columns: the LiDAR's X, Y, Z axes expressed in the platform frame
    "vertical": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "horizontal": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "identity": np.eye(3),
}


@dataclass(frozen=True, kw_only=True)
class Crop:
    """Points removed in the LiDAR frame before georeferencing."""

    range_max_m: float | None = 4.0  #: the paper keeps points up to 4 m
    range_min_m: float = 0.0
    platform_box_min_m: tuple[float, float, float] | None = None
    platform_box_max_m: tuple[float, float, float] | None = None
    floor_axis: str | None = None  #: "x", "y" or "z" of the LiDAR frame
    floor_min_m: float | None = None  #: drop points whose floor_axis coordinate is below this

    def mask(self, xyz_lidar: np.ndarray, range_m: np.ndarray) -> dict[str, np.ndarray]:
        """Keep-masks of each rule (True = kept)."""
        out: dict[str, np.ndarray] = {}
        keep = range_m >= self.range_min_m
        if self.range_max_m is not None:
            keep &= range_m <= self.range_max_m
        out["range"] = keep
        if self.platform_box_min_m is not None and self.platform_box_max_m is not None:
            lo, hi = np.asarray(self.platform_box_min_m), np.asarray(self.platform_box_max_m)
            out["platform_box"] = ~np.asarray(((xyz_lidar >= lo) & (xyz_lidar <= hi)).all(axis=1))
        if self.floor_axis is not None and self.floor_min_m is not None:
            out["floor"] = xyz_lidar[:, "xyz".index(self.floor_axis)] >= self.floor_min_m
        return out


@dataclass(frozen=True, kw_only=True)
class Rig:
    """LiDAR and antenna placement on the platform."""

    name: str = "rig"
    mount: str = "vertical"
    boresight_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lidar_position_m: tuple[float, float, float] = (0.0, 0.0, 1.8)
    antenna_position_m: tuple[float, float, float] = (0.0, 0.0, 3.5)
    crop: Crop = field(default_factory=Crop)

    def __post_init__(self) -> None:
        if self.mount not in MOUNTS:
            raise ConfigError(f"mount must be one of {sorted(MOUNTS)}; got {self.mount!r}", key="mount")
        for name in ("boresight_rpy_deg", "lidar_position_m", "antenna_position_m"):
            v = getattr(self, name)
            if len(v) != 3 or not all(np.isfinite(v)):
                raise ConfigError(f"'{name}' must be 3 finite numbers; got {v!r}", key=name)

    @property
    def lidar_to_platform(self) -> np.ndarray:
        """Rotation from the LiDAR frame to the platform frame (3, 3)."""
        r = rotation_rpy(*np.radians(self.boresight_rpy_deg))
        return r @ MOUNTS[self.mount]

    @property
    def lever_arm_m(self) -> np.ndarray:
        """LiDAR origin relative to the antenna, platform frame (3,)."""
        return np.asarray(self.lidar_position_m, float) - np.asarray(self.antenna_position_m, float)

    def as_dict(self) -> dict[str, Any]:
        import dataclasses

        return dataclasses.asdict(self)


def rig_from_mapping(doc: Mapping[str, Any], *, path: str | os.PathLike[str] | None = None) -> Rig:
    """The :class:`Rig` of a rig document (a parsed TOML file: ``[rig]`` and optional ``[crop]`` tables).

    :func:`mtls.pipeline.rigfiles.load_rig` reads the file; ``path`` names it in the errors.

    Raises
    ------
    ConfigError
        For an unknown table or key, or a bad value (naming the file and the key).
    """
    from mtls.params import params_from_mapping

    unknown = sorted(set(doc) - {"rig", "crop"})
    if unknown:
        raise ConfigError(f"unknown table(s) {unknown}; a rig file has [rig] and [crop]", path=path)
    crop = params_from_mapping(Crop, _tuples(doc.get("crop", {})), path=path, table="crop")
    rig_table = _tuples(doc.get("rig", {}))
    fields = {f.name for f in Rig.__dataclass_fields__.values()} - {"crop"}
    bad = sorted(set(rig_table) - fields)
    if bad:
        raise ConfigError(f"[rig] unknown key(s) {bad}; known keys: {sorted(fields)}", key=bad[0], path=path)
    try:
        return Rig(crop=crop, **rig_table)
    except ConfigError as exc:
        raise ConfigError(exc.reason, key=exc.key, path=path) from None


def _tuples(table: dict) -> dict:
    return {k: tuple(float(x) for x in v) if isinstance(v, list) else v for k, v in table.items()}

"""The rig's and the camera's TOML files: read here, turned into :class:`~mtls.georef.rig.Rig` and the camera's
:class:`~mtls.sizing.camera.Intrinsics` and :class:`~mtls.sizing.camera.Mount` by the stages' own checks."""

from __future__ import annotations

import os

from mtls.georef.rig import Rig, rig_from_mapping
from mtls.params import load_toml
from mtls.sizing.camera import Intrinsics, Mount, camera_from_mapping

__all__ = ["load_rig", "load_camera_toml"]


def load_rig(path: str | os.PathLike[str]) -> Rig:
    """Read a rig TOML file (``[rig]`` and optional ``[crop]`` tables; unknown keys are errors).

    Raises
    ------
    ConfigError
        Naming the file and key (:func:`mtls.georef.rig.rig_from_mapping`).
    """
    return rig_from_mapping(load_toml(path), path=path)


def load_camera_toml(path: str | os.PathLike[str]) -> tuple[Intrinsics, Mount]:
    """``camera.toml``: ``[intrinsics]`` and ``[mount]`` (:mod:`mtls.sizing.camera`).

    Raises
    ------
    ConfigError
        Naming the file and key: a missing table or key, an unknown key, a value of the wrong kind.
    """
    return camera_from_mapping(load_toml(path), path=path)

"""Roll, pitch and yaw: the one attitude convention of mtls, angles in radians.

R = Rz(yaw) · Ry(pitch) · Rx(roll), each a right-handed rotation about a fixed axis of the outer frame
(roll about x first, then pitch about y, then yaw about z), so that R maps vectors of the rotated
frame (the platform, a LiDAR's boresight, a camera mount) into the outer frame (the world, the
platform)::

    Rx(r) = [[1, 0, 0], [0, cos r, -sin r], [0, sin r, cos r]]
    Ry(p) = [[cos p, 0, sin p], [0, 1, 0], [-sin p, 0, cos p]]
    Rz(y) = [[cos y, -sin y, 0], [sin y, cos y, 0], [0, 0, 1]]

The georeferencing (:mod:`mtls.georef`), the camera mounts (:mod:`mtls.sizing.camera`) and the twin's
trajectory (:mod:`mtls.sim`) all use these functions; files and parameter tables give angles in
degrees (``rpy_deg``, ``boresight_rpy_deg``), converted with :func:`numpy.radians` where they are used.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["rotation_rpy", "rpy_matrices"]


def rpy_matrices(rpy_rad: npt.ArrayLike) -> np.ndarray:
    """Rz(yaw) · Ry(pitch) · Rx(roll) for each row of ``rpy_rad``.

    Parameters
    ----------
    rpy_rad
        (N, 3) roll, pitch and yaw in radians.

    Returns
    -------
    numpy.ndarray
        (N, 3, 3) rotation matrices.
    """
    rpy = np.asarray(rpy_rad, np.float64).reshape(-1, 3)
    cr, sr = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    cp, sp = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    r = np.empty((rpy.shape[0], 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    r[:, 1, 0], r[:, 1, 1], r[:, 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    r[:, 2, 0], r[:, 2, 1], r[:, 2, 2] = -sp, cp * sr, cp * cr
    return r


def rotation_rpy(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Rz(yaw) · Ry(pitch) · Rx(roll), (3, 3), angles in radians (:func:`rpy_matrices` for one attitude)."""
    return rpy_matrices([[roll_rad, pitch_rad, yaw_rad]])[0]

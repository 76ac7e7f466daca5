"""A sphere's diameter from the area of its whole (amodal) silhouette and the position of its centre.

Under a pinhole camera the silhouette of a sphere of radius R whose centre lies at c = (x, y, z)
in the camera frame (|c| = L) is an ellipse; on the normalised image plane (pixels / f) its
semi-axes are R·√(L² − R²) / (z² − R²) (radially) and R / √(z² − R²), so its area is

    A = π R² √(L² − R²) / (z² − R²)^(3/2).

:func:`diameter_from_silhouette` inverts that for R (A grows with R; solved by bisection to 1e-9 of
R). On the optical axis (L = z) it reduces to R = z·√(A / (π + A)), i.e. d = 2√(A/π) = 2R / √(z² − R²):
the amodal-sizing seed's D = z·d/f with z the depth of the centre's tangent cone, which
:func:`diameter_pinhole` gives with z = L − D/2 (the distance to the fruit's near surface, as that seed
measures it with RGB-D). Off the axis the pinhole formula overestimates: the silhouette stretches
radially by L/z, 1/cos θ, and on a wide camera (85°) fruit near the edges read 20-50 % large.
"""

from __future__ import annotations

import numpy as np

__all__ = ["silhouette_area", "diameter_from_silhouette", "diameter_pinhole"]


def silhouette_area(radius_m: np.ndarray | float, centre_cam: np.ndarray) -> np.ndarray:
    """Area of the sphere's silhouette on the normalised image plane (multiply by fx·fy for pixels)."""
    c = np.asarray(centre_cam, np.float64)
    r = np.asarray(radius_m, np.float64)
    l2 = (c * c).sum(axis=-1)
    z2 = c[..., 2] ** 2
    return np.pi * r * r * np.sqrt(l2 - r * r) / (z2 - r * r) ** 1.5


def diameter_from_silhouette(area_px: np.ndarray | float, centre_cam: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """Diameter (m) of the sphere centred at ``centre_cam`` (camera frame, m) whose silhouette covers
    ``area_px`` pixels; NaN where the centre is behind the camera or the area is not positive."""
    c = np.atleast_2d(np.asarray(centre_cam, np.float64))
    a = np.atleast_1d(np.asarray(area_px, np.float64)) / (fx * fy)
    z = c[:, 2]
    lo = np.zeros_like(z)
    hi = np.where(z > 0, 0.999999 * z, 0.0)  # the silhouette is bounded while R < z
    ok = (z > 0) & (a > 0)
    for _ in range(60):  # bisection: the interval shrinks 2^-60
        mid = 0.5 * (lo + hi)
        big = silhouette_area(mid, c) > a
        hi = np.where(big, mid, hi)
        lo = np.where(big, lo, mid)
    out = np.where(ok, lo + hi, np.nan)  # 2R
    return out if np.ndim(area_px) or np.ndim(centre_cam) > 1 else out[0]


def diameter_pinhole(area_px: np.ndarray | float, distance_m: np.ndarray | float, focal_px: float) -> np.ndarray:
    """The seed's D = z·d/f with d = 2√(A/π) and z = L − D/2 (L the distance to the centre), solved for D:
    D = L·d / (f + d/2)."""
    d = 2.0 * np.sqrt(np.asarray(area_px, np.float64) / np.pi)
    return np.asarray(distance_m, np.float64) * d / (focal_px + d / 2.0)

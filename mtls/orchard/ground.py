"""The ground under a row: a robust fit of the lowest returns, metre by metre along the row.

For each bin of ``bin_m`` along the row axis, the ground height is a low percentile (``percentile``,
2 % by default) of the heights of the bin's returns: low enough to ignore the canopy and the
trunks, high enough to ignore the few returns below the ground (range noise, multipath). Bins
with fewer than ``min_points`` returns take the heights of their neighbours (linear interpolation
along the row), and a running median over three bins removes a bin whose lowest returns were
all canopy (a bin the scanner saw no ground in). Heights between bin centres are interpolated
linearly; beyond the first and last bins they are held constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mtls.errors import InputError

__all__ = ["GroundModel", "fit_ground"]


@dataclass(frozen=True)
class GroundModel:
    """Ground height (m, the cloud's vertical datum) at positions along the row."""

    centres_m: np.ndarray  #: bin centres along the row axis, m
    height_m: np.ndarray  #: ground height at each centre, m
    measured: np.ndarray  #: bool: the bin held enough returns (else interpolated)

    def at(self, s_m: npt.ArrayLike) -> np.ndarray:
        """Ground height at positions ``s_m`` along the row (m)."""
        return np.interp(np.asarray(s_m, np.float64), self.centres_m, self.height_m)


def _median3(v: np.ndarray) -> np.ndarray:
    if v.size < 3:
        return v.copy()
    padded = np.concatenate([v[:1], v, v[-1:]])
    return np.median(np.stack([padded[:-2], padded[1:-1], padded[2:]]), axis=0)


def fit_ground(s_m: npt.ArrayLike, z_m: npt.ArrayLike, *, bin_m: float = 1.0, percentile: float = 2.0,
               min_points: int = 50) -> GroundModel:
    """Fit the ground to returns at positions ``s_m`` along the row with heights ``z_m``.

    Raises
    ------
    InputError
        When no bin holds ``min_points`` returns (no ground seen: a cloud cropped above the
        ground, or too small).
    """
    s = np.asarray(s_m, np.float64)
    z = np.asarray(z_m, np.float64)
    if s.size == 0:
        raise InputError("no points to fit the ground to")
    lo = np.floor(s.min() / bin_m) * bin_m
    k = np.floor((s - lo) / bin_m).astype(np.int64)
    n_bins = int(k.max()) + 1
    order = np.argsort(k, kind="stable")
    starts = np.searchsorted(k[order], np.arange(n_bins + 1))
    height = np.full(n_bins, np.nan)
    for b in range(n_bins):
        zz = z[order[starts[b]:starts[b + 1]]]
        if zz.size >= min_points:
            height[b] = np.percentile(zz, percentile)
    measured = np.isfinite(height)
    if not measured.any():
        raise InputError(f"no ground found: no {bin_m:g} m bin along the row holds {min_points} returns")
    centres = lo + (np.arange(n_bins) + 0.5) * bin_m
    height = np.interp(centres, centres[measured], height[measured])
    return GroundModel(centres, _median3(height), measured)

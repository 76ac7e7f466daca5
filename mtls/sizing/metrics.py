"""Agreement of estimated diameters with measured ones, as the sizing seeds report it: MAE, MBE, MAPE, RMSE, R²."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["diameter_metrics"]


def diameter_metrics(estimated_m: npt.ArrayLike, true_m: npt.ArrayLike) -> dict[str, float]:
    """Over the pairs where both are finite: ``n``; ``mae_mm`` = mean |e|, ``mbe_mm`` = mean e (e = estimate -
    truth), ``mape_pct`` = 100 · mean |e| / truth, ``rmse_mm`` = √(mean e²), and ``r2`` = 1 - Σe² / Σ(truth -
    mean truth)², the share of the fruit-to-fruit variance of the true diameters the estimates reproduce (NaN
    when the true diameters do not vary)."""
    e_ = np.asarray(estimated_m, np.float64).ravel()
    t_ = np.asarray(true_m, np.float64).ravel()
    if e_.shape != t_.shape:
        raise ValueError(f"need as many estimates as true diameters; got {e_.shape} and {t_.shape}")
    ok = np.isfinite(e_) & np.isfinite(t_)
    e, t = e_[ok] - t_[ok], t_[ok]
    if not e.size:
        return {"n": 0, "mae_mm": np.nan, "mbe_mm": np.nan, "mape_pct": np.nan, "rmse_mm": np.nan, "r2": np.nan}
    ss_tot = float(((t - t.mean()) ** 2).sum())
    return {"n": int(e.size), "mae_mm": float(np.abs(e).mean() * 1e3), "mbe_mm": float(e.mean() * 1e3),
            "mape_pct": float(100 * np.mean(np.abs(e) / t)), "rmse_mm": float(np.sqrt(np.mean(e * e)) * 1e3),
            "r2": 1.0 - float((e * e).sum()) / ss_tot if ss_tot > 0 else float("nan")}

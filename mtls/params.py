"""Frozen parameter dataclasses with the paper's defaults; TOML in, JSON out.

Every stage takes one keyword-only, frozen dataclass. Values are checked at
construction with messages that name the field, the bound and the value; a TOML
table overrides the defaults and an unknown key is an error (:class:`ConfigError`).

References
----------
Gené-Mola, J., Gregorio, E., Guevara, J., Auat, F., Sanz-Cortiella, R., Escolà, A.,
Llorens, J., Morros, J.-R., Ruiz-Hidalgo, J., Vilaplana, V., Rosell-Polo, J. R. (2019).
Fruit detection in an apple orchard using a mobile terrestrial laser scanner.
Biosystems Engineering 187, 171-184. Table A1 holds the defaults below.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from mtls.errors import ConfigError, DataFormatError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["DetectionParams", "check_range", "load_toml", "params_from_mapping", "params_to_dict",
           "detection_params_from_toml", "detect_settings_from_toml"]

P = TypeVar("P")


def check_range(
    obj: Any,
    name: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
) -> None:
    """Raise :class:`ConfigError` unless ``obj.name`` lies in the stated interval.

    The message follows scikit-learn's: ``The 'dbscan_eps_m' parameter of
    DetectionParams must be a float in the range (0.0, inf). Got -1 instead.``
    """
    value = getattr(obj, name)
    kind = "an int" if integer else "a float"
    lo_b = "(" if low_open or low is None else "["
    hi_b = ")" if high_open or high is None else "]"
    interval = f"{lo_b}{low if low is not None else '-inf'}, {high if high is not None else 'inf'}{hi_b}"
    msg = f"The '{name}' parameter of {type(obj).__name__} must be {kind} in the range {interval}. Got {value!r} instead."
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(msg, key=name)
    if integer and not float(value).is_integer():
        raise ConfigError(msg, key=name)
    if not math.isfinite(value) and not (high is None and value == math.inf and not integer):
        raise ConfigError(msg, key=name)
    if low is not None and (value < low or (low_open and value == low)):
        raise ConfigError(msg, key=name)
    if high is not None and (value > high or (high_open and value == high)):
        raise ConfigError(msg, key=name)


@dataclass(frozen=True, kw_only=True)
class DetectionParams:
    """Parameters of the apple detector; the defaults are Table A1 of Gené-Mola et al. (2019).

    The TOML table ``[detect]`` uses exactly these field names (a user contract).
    """

    # -- segmentation (Section 2.3.1) --
    reflectance_min_pct: float = 60.0  # R_th, Table A1
    reflectance_rule: str = "greater"  # keep R > R_th, as the public code (`ptCloud_all_xyz(:,4) > thresh`); or "greater_equal"
    sor_k: int = 20  # k, Table A1: neighbours of the sparse outlier removal
    sor_alpha: float = 0.0  # α, Table A1: drop mean kNN distance > μ + α·σ
    dbscan_min_points: int = 15  # minPts, Table A1 (the point itself counts)
    dbscan_eps_m: float = 0.03  # ε, Table A1 (inclusive: distance <= ε)
    # core: "more_than" minPts points within ε, as the paper's text and the public dbscan.m (length(ind) >= k+1);
    # or "at_least" minPts (Ester, scikit-learn)
    dbscan_core_rule: str = "more_than"
    # "connected": a cluster grows from every reached point with a neighbour (the public dbscan.m, Daszykowski);
    # or "core": only core points grow it, border points join their nearest core point (Ester, scikit-learn)
    dbscan_growth: str = "connected"
    # -- method 2 decision tree (Section 2.3.2.2, Fig. 5) --
    v_k1_m3: float = 1.5e-4  # V_k1, Table A1
    p_k1: int = 85  # P_k1, Table A1
    r_k1_pct: float = 67.5  # R̄_k1, Table A1
    psi_k1: float = 0.8  # Ψ_k1, Table A1
    p_k2: int = 400  # P_k2, Table A1
    psi_k2: float = 0.6  # Ψ_k2, Table A1
    v_k2_m3: float = 1.2e-3  # V_k2, Table A1
    v_k3_m3: float = 1.6e-3  # V_k3, Table A1
    # -- false-positive removal (Section 2.3.3) --
    psi_fp: float = 0.46  # Ψ_FP, Table A1: drop Ψ < Ψ_FP
    r_fp_pct: float = 65.25  # R̄_FP, Table A1: drop R̄ < R̄_FP
    v_fp_m3: float = 1e-3  # V_FP, Table A1: drop V > V_FP
    # -- method 1 projections (Section 2.3.2.1) --
    m1_pixel_m: float = 0.004  # 4 mm per pixel
    m1_kernel_px: int = 20  # 20 x 20 Gaussian filter
    m1_sigma_px: float = 3.5  # σ = 3.5 px
    # -- implementation choices (not in the paper) --
    kmeans_seed: int = 0  # seed of the K-means split (k-means++ initialisation)
    kmeans_n_init: int = 1  # K-means runs (best inertia wins); 1 as the public code's kmeans(P, K) (CC_split.m)
    volume_method: str = "convex_hull"  # V: convex hull = MATLAB boundary(P, 0) of the public code
    psi_basis: str = "singular_values"  # Ψ from normalised singular values (public code) or "eigenvalues" (text)
    alpha_shrink: float = 0.5  # shrink factor of the alpha-shape option, as MATLAB's boundary (0..1)

    def __post_init__(self) -> None:
        check_range(self, "reflectance_min_pct", low=0.0, high=255.0)
        check_range(self, "sor_k", low=1, integer=True)
        check_range(self, "sor_alpha", low=None)
        check_range(self, "dbscan_min_points", low=1, integer=True)
        check_range(self, "dbscan_eps_m", low=0.0, low_open=True)
        for name in ("v_k1_m3", "v_k2_m3", "v_k3_m3", "v_fp_m3", "r_k1_pct", "r_fp_pct"):
            check_range(self, name, low=0.0)
        for name in ("p_k1", "p_k2"):
            check_range(self, name, low=0, integer=True)
        for name in ("psi_k1", "psi_k2", "psi_fp"):
            check_range(self, name, low=0.0, high=1.0)
        check_range(self, "m1_pixel_m", low=0.0, low_open=True)
        check_range(self, "m1_kernel_px", low=1, integer=True)
        check_range(self, "m1_sigma_px", low=0.0, low_open=True)
        check_range(self, "kmeans_seed", low=0, integer=True)
        check_range(self, "kmeans_n_init", low=1, integer=True)
        check_range(self, "alpha_shrink", low=0.0, high=1.0)
        if self.psi_basis not in ("singular_values", "eigenvalues"):
            raise ConfigError(
                f"The 'psi_basis' parameter of DetectionParams must be 'singular_values' or 'eigenvalues'. "
                f"Got {self.psi_basis!r} instead.", key="psi_basis",
            )
        for name, allowed in (("reflectance_rule", ("greater", "greater_equal")),
                              ("dbscan_core_rule", ("more_than", "at_least")), ("dbscan_growth", ("connected", "core"))):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"The '{name}' parameter of DetectionParams must be one of {list(allowed)}. "
                                  f"Got {getattr(self, name)!r} instead.", key=name)
        if self.volume_method not in ("convex_hull", "alpha_shape"):
            raise ConfigError(
                f"The 'volume_method' parameter of DetectionParams must be 'convex_hull' or 'alpha_shape'. "
                f"Got {self.volume_method!r} instead.", key="volume_method",
            )


def params_from_mapping(cls: type[P], values: dict[str, Any], *, path: str | os.PathLike[str] | None = None,
                        table: str = "") -> P:
    """Build ``cls`` from a mapping; unknown keys and wrong types raise :class:`ConfigError`."""
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - set(fields))
    where = f"[{table}] " if table else ""
    if unknown:
        raise ConfigError(f"{where}unknown key(s) {unknown}; known keys: {sorted(fields)}", key=unknown[0], path=path)
    clean: dict[str, Any] = {}
    for k, v in values.items():
        default = getattr(cls, k, None)
        if isinstance(default, int) and not isinstance(default, bool) and isinstance(v, float) and v.is_integer():
            v = int(v)
        if isinstance(default, float) and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        clean[k] = v
    try:
        return cls(**clean)
    except ConfigError as exc:
        raise ConfigError(exc.reason, key=exc.key, path=path) from None


def load_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse a TOML file, naming the file and the position on a syntax error."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError("no such configuration file", path=p) from None
    except IsADirectoryError:
        raise ConfigError("is a folder, expected a TOML file", path=p) from None
    from mtls.errors import decode_text

    try:
        return tomllib.loads(decode_text(data, p))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"invalid TOML: {exc}", path=p) from None
    except DataFormatError as exc:
        raise ConfigError(str(exc).split(": ", 1)[-1], path=p) from None
    except FileNotFoundError:
        raise ConfigError("no such configuration file", path=p) from None


def params_to_dict(params: Any) -> dict[str, Any]:
    """The resolved parameters as a JSON-ready dict (for provenance sidecars)."""
    return dataclasses.asdict(params)


def detection_params_from_toml(path: str | os.PathLike[str]) -> DetectionParams:
    """:class:`DetectionParams` from the ``[detect]`` table of a TOML file (defaults for absent keys).

    Raises
    ------
    ConfigError
        On a syntax error, a file without a ``[detect]`` table, an unknown key or a bad value.
    """
    doc = load_toml(path)
    if "detect" not in doc:
        raise ConfigError(f"no [detect] table (tables: {sorted(doc)})", path=path)
    table = doc["detect"]
    if not isinstance(table, dict):
        raise ConfigError("[detect] must be a table", path=path, key="detect")
    return params_from_mapping(DetectionParams, table, path=path, table="detect")


def detect_settings_from_toml(path: str | os.PathLike[str]) -> tuple[DetectionParams, str | None, bool | None]:
    """(parameters, split, fp_filter) of a configuration: its ``[detect]`` table (optional here) and the top-level
    ``split`` (``none``, ``m1``, ``m2``, ``m3``) and ``fp_filter`` (bool), None where absent (a sweep's best.toml).

    Raises
    ------
    ConfigError
        On a syntax error, an unknown ``[detect]`` key or a bad value, naming the file and key.
    """
    doc = load_toml(path)
    if not {"detect", "split", "fp_filter"} & set(doc):
        raise ConfigError(f"no [detect] table, split or fp_filter (tables and keys: {sorted(doc)})", path=path)
    table = doc.get("detect", {})
    if not isinstance(table, dict):
        raise ConfigError("[detect] must be a table", path=path, key="detect")
    split, fp = doc.get("split"), doc.get("fp_filter")
    if split is not None and split not in ("none", "m1", "m2", "m3"):
        raise ConfigError(f"split must be none, m1, m2 or m3; got {split!r}", path=path, key="split")
    if fp is not None and not isinstance(fp, bool):
        raise ConfigError(f"fp_filter must be true or false; got {fp!r}", path=path, key="fp_filter")
    return params_from_mapping(DetectionParams, table, path=path, table="detect"), split, fp

"""Frozen parameter dataclasses with the paper's defaults; TOML in, JSON out.

Every stage takes one keyword-only, frozen dataclass. Values are checked at
construction with messages that name the field, the bound and the value; a TOML
table overrides the defaults and an unknown key is an error (:class:`ConfigError`).
The messages are scikit-learn's (:func:`check_range`, :func:`check_choice`,
:func:`check_type`); a string option's allowed values are its enum in :mod:`mtls.enums`,
and the object keeps the plain string. :class:`EvaluateOptions` and :class:`GeorefOptions`
hold the options of ``mtls evaluate`` and ``mtls georef`` (a pipeline's tables).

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

from mtls.enums import (
    AlignMethod,
    Assignment,
    DbscanCoreRule,
    DbscanGrowth,
    GnssFormat,
    JoinViews,
    Odometry,
    ParsableEnum,
    PsiBasis,
    ReflectanceRule,
    SplitMethod,
    VolumeMethod,
)
from mtls.errors import ConfigError, DataFormatError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["DetectionParams", "EvaluateOptions", "GeorefOptions", "check_range", "check_choice", "check_bool",
           "check_type", "check_number", "check_split", "check_fp_filter", "load_toml", "params_from_mapping",
           "params_to_dict", "detection_params_from_toml", "detect_settings_from_toml", "split_detect_table"]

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
    optional: bool = False,
) -> None:
    """Raise :class:`ConfigError` unless ``obj.name`` lies in the stated interval (or is None, if ``optional``).

    The message follows scikit-learn's: ``The 'dbscan_eps_m' parameter of
    DetectionParams must be a float in the range (0.0, inf). Got -1 instead.``
    """
    check_number(getattr(obj, name), name, owner=type(obj).__name__, low=low, high=high, low_open=low_open,
                 high_open=high_open, integer=integer, optional=optional)


def check_number(
    value: Any,
    name: str,
    *,
    owner: str,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
    optional: bool = False,
) -> None:
    """:func:`check_range` of a value: the parameter ``name`` of ``owner`` (a class or function name)."""
    if optional and value is None:
        return
    kind = ("None or " if optional else "") + ("an int" if integer else "a float")
    lo_b = "(" if low_open or low is None else "["
    hi_b = ")" if high_open or high is None else "]"
    interval = f"{lo_b}{low if low is not None else '-inf'}, {high if high is not None else 'inf'}{hi_b}"
    msg = f"The '{name}' parameter of {owner} must be {kind} in the range {interval}. Got {value!r} instead."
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


def check_choice(obj: Any, name: str, choices: type[ParsableEnum]) -> None:
    """Raise :class:`ConfigError` unless ``obj.name`` is one of the enum's values; store the plain value.

    The value is kept as the member's string (``"m2"``, not ``SplitMethod.M2``), so that the
    object's JSON and hashes are those of the string. The message follows scikit-learn's:
    ``The 'split' parameter of DetectJob must be one of {'none', 'm1', 'm2', 'm3'}. Got 'm4' instead.``
    """
    member = choices.parse(getattr(obj, name), key=name, owner=type(obj).__name__)
    object.__setattr__(obj, name, member.value)  # frozen dataclasses too: normalised in __post_init__


def check_bool(obj: Any, name: str) -> None:
    """Raise :class:`ConfigError` unless ``obj.name`` is a bool (``"yes"`` or 1 are not)."""
    check_type(obj, name, bool)


def check_type(obj: Any, name: str, types: type | tuple[type, ...], *, optional: bool = False) -> None:
    """Raise :class:`ConfigError` unless ``obj.name`` is an instance of ``types`` (or None, if ``optional``)."""
    value = getattr(obj, name)
    if optional and value is None:
        return
    types = types if isinstance(types, tuple) else (types,)
    if isinstance(value, types) and not (isinstance(value, bool) and bool not in types):
        return
    names = ("None or " if optional else "") + " or ".join(f"an instance of '{t.__name__}'" for t in types)
    raise ConfigError(f"The '{name}' parameter of {type(obj).__name__} must be {names}. Got {value!r} instead.",
                      key=name)


def check_split(value: Any, *, owner: str) -> str:
    """``split`` as its plain value (``"m2"``); a value that is not a :class:`~mtls.enums.SplitMethod` raises
    :class:`ConfigError` naming ``owner``."""
    return SplitMethod.parse(value, key="split", owner=owner).value


def check_fp_filter(value: Any, *, owner: str) -> bool:
    """``fp_filter`` as a bool; anything else raises :class:`ConfigError` naming ``owner``."""
    if not isinstance(value, bool):
        raise ConfigError(f"The 'fp_filter' parameter of {owner} must be an instance of 'bool'. Got {value!r} instead.",
                          key="fp_filter")
    return value


@dataclass(frozen=True, kw_only=True)
class DetectionParams:
    """Parameters of the apple detector; the defaults are Table A1 of Gené-Mola et al. (2019).

    The TOML table ``[detect]`` uses exactly these field names (a user contract).
    """

    # -- segmentation (Section 2.3.1) --
    reflectance_min_pct: float = 60.0  # R_th, Table A1
    # keep R > R_th, as the public code (`ptCloud_all_xyz(:,4) > thresh`); or "greater_equal"
    reflectance_rule: str = "greater"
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
    # -- joining the views of one fruit (mtls.cluster.join; not in the paper: "none" keeps its exact steps) --
    # after the split, before the FP filter: "passes" joins clusters of different passes (point_source_id, or
    # mean times join_pass_gap_s apart) that one apple-sized sphere explains
    join: str = "none"
    join_rms_frac: float = 0.3  # most RMS radial residual of the union's sphere over each part / its radius
    join_gap_frac: float = 0.6  # most gap between the two parts' points / the fitted diameter
    join_diameter_min_m: float = 0.04  # the fitted sphere's diameter must be an apple's
    join_diameter_max_m: float = 0.13
    join_pass_gap_s: float = 30.0  # without pass ids: clusters whose mean times lie this far apart are two passes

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
        check_range(self, "join_rms_frac", low=0.0, low_open=True)
        check_range(self, "join_gap_frac", low=0.0)
        check_range(self, "join_diameter_min_m", low=0.0)
        check_range(self, "join_diameter_max_m", low=self.join_diameter_min_m, low_open=True)  # min checked above
        check_range(self, "join_pass_gap_s", low=0.0, low_open=True)
        for name, choices in (("reflectance_rule", ReflectanceRule), ("dbscan_core_rule", DbscanCoreRule),
                              ("dbscan_growth", DbscanGrowth), ("volume_method", VolumeMethod),
                              ("psi_basis", PsiBasis), ("join", JoinViews)):
            check_choice(self, name, choices)


@dataclass(frozen=True, kw_only=True)
class EvaluateOptions:
    """The options of ``mtls evaluate`` (a pipeline's ``[evaluate]`` table, ``mtls sweep``'s scoring)."""

    assignment: str = "paper"  #: :class:`~mtls.enums.Assignment`
    min_points_in_box: int = 10  #: points of a detection inside a box for it to hit the box
    min_truth_points: int = 0  #: truth boxes with fewer of the cloud's points are left out (0: none)

    def __post_init__(self) -> None:
        check_choice(self, "assignment", Assignment)
        check_range(self, "min_points_in_box", low=0, integer=True)
        check_range(self, "min_truth_points", low=0, integer=True)


@dataclass(frozen=True, kw_only=True)
class GeorefOptions:
    """The options of ``mtls georef`` (a pipeline's ``[georef]`` table), with its defaults.

    ``date`` may be given as an ISO string (``"2018-09-25"``, kept as a :class:`datetime.date`);
    ``time_offset_s`` is seconds or ``"auto"``; ``odometry`` is ``"none"`` or ``"icp"``.
    """

    crs: str | int | None = None
    gnss_format: str = "auto"  #: :class:`~mtls.enums.GnssFormat`
    gnss_crs: str | int | None = None
    date: Any = None  #: datetime.date, or an ISO string
    time_offset_s: float | str = 0.0
    max_gap_s: float = 1.0
    smooth_window: int = 1
    heading_deg: float | None = None
    imu: str | None = None
    odometry: str = "none"  #: :class:`~mtls.enums.Odometry`
    #: several recordings: register each onto the first (mtls.georef.align); False (the default): the paper's chain
    align_passes: bool = False
    #: what the alignment registers on (:class:`~mtls.enums.AlignMethod`): ``"icp"`` the surfaces both passes see,
    #: ``"spheres"`` the fruit both see
    align_method: str = "icp"

    def __post_init__(self) -> None:
        import datetime as dt

        check_type(self, "crs", (str, int), optional=True)
        check_choice(self, "gnss_format", GnssFormat)
        check_type(self, "gnss_crs", (str, int), optional=True)
        if isinstance(self.date, str):
            try:
                object.__setattr__(self, "date", dt.date.fromisoformat(self.date))
            except ValueError:
                raise ConfigError(f"The 'date' parameter of GeorefOptions must be None or an ISO date "
                                  f"('YYYY-MM-DD'). Got {self.date!r} instead.", key="date") from None
        check_type(self, "date", dt.date, optional=True)
        offset = self.time_offset_s
        if not (offset == "auto" or _finite_number(offset)):
            raise ConfigError(f"The 'time_offset_s' parameter of GeorefOptions must be 'auto' or a finite float. "
                              f"Got {offset!r} instead.", key="time_offset_s")
        check_range(self, "max_gap_s", low=0.0, low_open=True)
        check_range(self, "smooth_window", low=1, integer=True)
        check_range(self, "heading_deg", optional=True)
        check_type(self, "imu", (str, os.PathLike), optional=True)
        check_choice(self, "odometry", Odometry)
        check_type(self, "align_passes", bool)
        check_choice(self, "align_method", AlignMethod)

    def kwargs(self, keys: Any = None) -> dict[str, Any]:
        """Keyword arguments of :func:`mtls.pipeline.georef.georeference_inputs` (only ``keys``, if given):
        ``odometry="none"`` as None, ``align_passes`` as ``align``."""
        names = [f.name for f in dataclasses.fields(self)] if keys is None else list(keys)
        out = {k: getattr(self, k) for k in names}
        if out.get("odometry") == Odometry.NONE.value:
            out["odometry"] = None
        if "align_passes" in out:
            out["align"] = out.pop("align_passes")
        return out


def _finite_number(value: Any) -> bool:
    """True for an int or float (not a bool), or a string of one, that is finite."""
    if isinstance(value, bool):
        return False
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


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


def split_detect_table(table: dict[str, Any], *, owner: str = "[detect]") -> tuple[dict[str, Any], dict[str, Any]]:
    """A ``[detect]`` table cut into its :class:`DetectionParams` keys and its ``split`` / ``fp_filter``
    (checked: :class:`ConfigError` naming ``owner``)."""
    params = {k: v for k, v in table.items() if k not in ("split", "fp_filter")}
    opts: dict[str, Any] = {}
    if "split" in table:
        opts["split"] = check_split(table["split"], owner=owner)
    if "fp_filter" in table:
        opts["fp_filter"] = check_fp_filter(table["fp_filter"], owner=owner)
    return params, opts


def detect_settings_from_toml(path: str | os.PathLike[str]) -> tuple[DetectionParams, str | None, bool | None]:
    """(parameters, split, fp_filter) of a configuration: its ``[detect]`` table (optional here), whose
    ``split`` (``none``, ``m1``, ``m2``, ``m3``) and ``fp_filter`` (bool) may also be given at the top
    level (as a sweep's best.toml writes them); None where absent.

    Raises
    ------
    ConfigError
        On a syntax error, an unknown ``[detect]`` key, a bad value, or ``split`` / ``fp_filter`` given
        both at the top and in ``[detect]`` with different values, naming the file and key.
    """
    doc = load_toml(path)
    if not {"detect", "split", "fp_filter"} & set(doc):
        raise ConfigError(f"no [detect] table, split or fp_filter (tables and keys: {sorted(doc)})", path=path)
    table = doc.get("detect", {})
    if not isinstance(table, dict):
        raise ConfigError("[detect] must be a table", path=path, key="detect")
    try:
        values, inner = split_detect_table(table)
        _, top = split_detect_table({k: doc[k] for k in ("split", "fp_filter") if k in doc}, owner="the configuration")
    except ConfigError as exc:
        raise ConfigError(exc.reason, key=exc.key, path=path) from None
    for k in set(inner) & set(top):
        if inner[k] != top[k]:
            raise ConfigError(f"given twice, {top[k]!r} at the top and {inner[k]!r} in [detect]: give it once",
                              key=k, path=path)
    opts = {**top, **inner}
    return params_from_mapping(DetectionParams, values, path=path, table="detect"), opts.get("split"), \
        opts.get("fp_filter")

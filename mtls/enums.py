"""String enums: the frame of a cloud's coordinates, the meaning of its time column, and every string option.

Each string option of a parameter object, a job or a command (``reflectance_rule``, ``split``,
``assignment``, ``odometry`` ...) is one :class:`ParsableEnum` here: its members are the allowed
values, in one place, and :meth:`ParsableEnum.parse` turns a user string into a member or raises
:class:`~mtls.errors.ConfigError` in scikit-learn's style, naming the key, the allowed values and
the value received. The parameter objects keep the member's plain string value (``"m2"``), so their
JSON, their hashes and the files they write do not change.
"""

from __future__ import annotations

import enum
from typing import Any, TypeVar

from mtls.errors import ConfigError

__all__ = ["ParsableEnum", "Frame", "TimeReference", "ReflectanceRule", "DbscanCoreRule", "DbscanGrowth",
           "VolumeMethod", "PsiBasis", "AlignMethod", "JoinViews", "SplitMethod", "Assignment", "Odometry",
           "GnssFormat", "LabelsForm", "choices_text"]


def choices_text(values: Any) -> str:
    """``{'a', 'b'}``: the allowed values as scikit-learn's messages list them (in their order)."""
    return "{" + ", ".join(repr(v) for v in dict.fromkeys(values)) + "}"


_E = TypeVar("_E", bound="ParsableEnum")


class ParsableEnum(str, enum.Enum):
    """A string enum whose :meth:`parse` turns user strings into members, listing the choices on error."""

    @classmethod
    def choices(cls) -> tuple[str, ...]:
        """The allowed values (aliases once), in their order."""
        return tuple(dict.fromkeys(m.value for m in cls))

    @classmethod
    def parse(cls: type[_E], value: Any, *, key: str | None = None, owner: str | None = None) -> _E:
        """The member for ``value`` (a member, or its value in any case).

        Raises
        ------
        ConfigError
            (a ``ValueError``) ``The 'key' parameter of owner must be one of {...}. Got 'x' instead.``
        """
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            try:
                return cls(value.lower())
            except ValueError:
                pass
        name = key or _OPTION_KEYS.get(cls.__name__, cls.__name__)
        subject = f"The '{name}' parameter of {owner}" if owner else f"The '{name}' parameter"
        raise ConfigError(f"{subject} must be one of {choices_text(cls.choices())}. Got {value!r} instead.",
                          key=name if name in _OPTION_KEYS.values() or key else None) from None


class Frame(ParsableEnum):
    """Coordinate frame of a cloud's ``xyz``."""

    SENSOR = "sensor"  #: the LiDAR's own frame
    PLATFORM = "platform"  #: the vehicle / rig frame
    UTM = "utm"  #: projected map coordinates (see ``crs``)
    LOCAL = "local"  #: a local, user-defined frame
    UNKNOWN = "unknown"


class TimeReference(ParsableEnum):
    """Meaning of a cloud's ``time`` column (seconds)."""

    GPS = "gps"  #: seconds since the GPS epoch, 1980-01-06 00:00:00 (no leap seconds)
    GPS_WEEK = "gps_week"  #: seconds of the GPS week
    RELATIVE = "relative"  #: seconds from an arbitrary origin (e.g. top of the hour)
    UNKNOWN = "unknown"


# -- the detector's string options (mtls.params.DetectionParams) ---------------------------------------------
class ReflectanceRule(ParsableEnum):
    """``reflectance_rule``: which points the threshold R_th keeps."""

    GREATER = "greater"  #: R > R_th, as the public code
    GREATER_EQUAL = "greater_equal"  #: R >= R_th


class DbscanCoreRule(ParsableEnum):
    """``dbscan_core_rule``: when a point is a core point of DBSCAN."""

    MORE_THAN = "more_than"  #: more than minPts points within ε (the paper, the public dbscan.m)
    AT_LEAST = "at_least"  #: at least minPts (Ester et al., scikit-learn)


class DbscanGrowth(ParsableEnum):
    """``dbscan_growth``: which points grow a DBSCAN cluster."""

    CONNECTED = "connected"  #: every reached point with a neighbour (the public dbscan.m)
    CORE = "core"  #: core points only; border points join their nearest core point (Ester, scikit-learn)


class VolumeMethod(ParsableEnum):
    """``volume_method``: a cluster's volume V."""

    CONVEX_HULL = "convex_hull"  #: the convex hull (MATLAB ``boundary(P, 0)`` of the public code)
    ALPHA_SHAPE = "alpha_shape"  #: an alpha shape, shrunk by ``alpha_shrink`` as MATLAB's ``boundary``


class PsiBasis(ParsableEnum):
    """``psi_basis``: what the sphericity Ψ is computed from."""

    SINGULAR_VALUES = "singular_values"  #: normalised singular values (the public code)
    EIGENVALUES = "eigenvalues"  #: the covariance's eigenvalues (the paper's text)


class AlignMethod(ParsableEnum):
    """``method`` of pass alignment (:mod:`mtls.georef.align`): what each pass is registered on."""

    ICP = "icp"  #: the surfaces both passes see, point-to-plane ICP per window
    SPHERES = "spheres"  #: fruit seen from both passes, one sphere through both caps (:mod:`mtls.georef.spheres`)


class JoinViews(ParsableEnum):
    """``join``: joining the clusters that are one fruit seen from different views (:mod:`mtls.cluster.join`)."""

    NONE = "none"  #: no join: the paper's exact steps
    PASSES = "passes"  #: join clusters of different passes (``point_source_id``, or ``time``) one sphere explains


class SplitMethod(ParsableEnum):
    """``split``: the cluster-splitting method (Section 2.3.2)."""

    NONE = "none"  #: segmentation only (S)
    M1 = "m1"  #: Gaussian projections
    M2 = "m2"  #: decision tree
    M3 = "m3"  #: decision tree step 1 + projections
    GAUSSIAN_PROJECTIONS = "m1"  #: alias of M1
    DECISION_TREE = "m2"  #: alias of M2
    COMBINED = "m3"  #: alias of M3


# -- the other stages' string options -------------------------------------------------------------------------
class Assignment(ParsableEnum):
    """``assignment``: how detections are matched to truth boxes (mtls evaluate, mtls sweep)."""

    PAPER = "paper"
    ONE_TO_ONE = "one_to_one"
    PUBLIC_CODE = "public_code"


class Odometry(ParsableEnum):
    """``odometry``: the LiDAR odometry fused with the GNSS (mtls georef)."""

    NONE = "none"
    ICP = "icp"


class GnssFormat(ParsableEnum):
    """``gnss_format``: the format of a GNSS log (mtls georef)."""

    AUTO = "auto"
    NMEA = "nmea"
    GRAP = "grap"
    CSV = "csv"


class LabelsForm(ParsableEnum):
    """``labels``: what ``mtls detect``'s ``<stem>.labels.las`` holds (:mod:`mtls.io.labels`)."""

    CANDIDATES = "candidates"  #: the points past the reflectance threshold, with ``source_index`` (the default)
    ALL = "all"  #: every input point and column, a full copy of the cloud


#: the key each option enum is spelled by (the default ``key`` of :meth:`ParsableEnum.parse`)
_OPTION_KEYS = {"ReflectanceRule": "reflectance_rule", "DbscanCoreRule": "dbscan_core_rule",
                "DbscanGrowth": "dbscan_growth", "VolumeMethod": "volume_method", "PsiBasis": "psi_basis",
                "JoinViews": "join",
                "SplitMethod": "split", "Assignment": "assignment", "Odometry": "odometry",
                "GnssFormat": "gnss_format", "LabelsForm": "labels"}

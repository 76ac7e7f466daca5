"""The calibrated detector's model file: a skops archive that loads without running code.

A pickle runs whatever code its author put in it the moment it is loaded, so a model file received
from someone else must not be one. The file is a skops archive (a zip of JSON schemas and NumPy
arrays, https://skops.readthedocs.io/en/stable/persistence.html) holding a plain dict: the
format version, the scikit-learn models, the parameters as a dict and the training record as a
JSON string. It is loaded with an explicit list of trusted types (:data:`TRUSTED_TYPES`, beyond the
scikit-learn estimators, NumPy arrays and builtins that skops trusts by default); a file naming
any other type is refused before anything in it is constructed.

Model files of format 2 and older were pickles; :func:`read_model_file` refuses them and says how
to convert one the user made themselves (``mtls train --convert OLD.pkl -o NEW.skops``).
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

from mtls.errors import DataFormatError
from mtls.io.atomic import atomic_path

__all__ = ["MODEL_FORMAT", "TRUSTED_TYPES", "write_model_file", "read_model_file", "read_legacy_pickle"]

#: version of the model file's content; 3 is the first skops file
MODEL_FORMAT = 3
#: types a model file may hold beyond what skops trusts by default (scikit-learn's tree nodes)
TRUSTED_TYPES = (
    "sklearn.ensemble._hist_gradient_boosting.predictor.TreePredictor",
    "sklearn.tree._tree.Tree",
)
#: first bytes of pickles: PROTO (protocol 2 and newer), and MARK, EMPTY_LIST, EMPTY_DICT (protocols 0 and 1)
_PICKLE_STARTS = (b"\x80", b"(", b"]", b"}")


def write_model_file(doc: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Write ``doc`` (str keys; values: estimators, arrays, numbers, strings, None) as a skops file (atomic)."""
    import skops.io as sio

    out = Path(path)
    with atomic_path(out) as tmp:
        sio.dump({"mtls_model": MODEL_FORMAT, **doc}, tmp)
    return out


def read_model_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The dict written by :func:`write_model_file`; refuses pickles, other formats and untrusted types.

    Raises
    ------
    DataFormatError
        On a pickle (with the command that converts one), a file that is not a skops archive, a file
        naming a type outside :data:`TRUSTED_TYPES` and skops' defaults, or another format version.
    """
    import skops.io as sio

    p = Path(path)
    try:
        with p.open("rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise DataFormatError(f"cannot read the model file ({exc.strerror})", path=p) from None
    if head[:1] in _PICKLE_STARTS:
        raise DataFormatError(
            "this model file is a pickle (mtls 0.1 model format 2 or older): loading a pickle runs any code "
            "its author put in it, so mtls refuses it; re-train with `mtls train`, or convert a file you made "
            "yourself with `mtls train --convert OLD -o NEW.skops`", path=p)
    if not zipfile.is_zipfile(p):
        raise DataFormatError(f"not an mtls model file (a skops archive starts with PK, this starts with {head!r})",
                              path=p)
    try:
        untrusted = sio.get_untrusted_types(file=p)
    except Exception as exc:  # a damaged archive: skops raises zip, JSON and key errors alike
        raise DataFormatError(f"damaged model file ({type(exc).__name__}: {exc})", path=p) from None
    unknown = sorted(set(untrusted) - set(TRUSTED_TYPES))
    if unknown:
        raise DataFormatError(f"the model file names types mtls does not trust, so it was not loaded: {unknown}",
                              path=p)
    try:
        doc = sio.load(p, trusted=list(TRUSTED_TYPES))
    except Exception as exc:
        raise DataFormatError(f"damaged model file ({type(exc).__name__}: {exc})", path=p) from None
    if not isinstance(doc, dict) or doc.get("mtls_model") != MODEL_FORMAT:
        found = doc.get("mtls_model") if isinstance(doc, dict) else None
        raise DataFormatError(f"model format {found!r}, expected {MODEL_FORMAT}", path=p)
    return doc


def read_legacy_pickle(path: str | os.PathLike[str]) -> Any:
    """The model object of a format-2 pickle. Runs the file's code: only for a file the user made themselves."""
    import pickle

    p = Path(path)
    try:
        with p.open("rb") as fh:
            doc = pickle.load(fh)  # noqa: S301 - explicit, documented opt-in (mtls train --convert)
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError) as exc:
        raise DataFormatError(f"not an mtls model pickle ({type(exc).__name__}: {exc})", path=p) from None
    if not isinstance(doc, dict) or doc.get("mtls_model") != 2 or "model" not in doc:
        raise DataFormatError("not an mtls model pickle of format 2", path=p)
    return doc["model"]


def training_json(training: dict[str, Any]) -> str:
    """The training record as canonical JSON (NumPy scalars as numbers)."""
    return json.dumps(training, sort_keys=True, default=lambda o: o.item() if hasattr(o, "item") else str(o))

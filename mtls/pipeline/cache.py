"""The pipeline's stage cache: a stage whose inputs and parameters did not change is not redone.

A stage's *key* is the SHA-256 of a canonical JSON record of the stage's name, the SHA-256 of
each input file, its resolved parameters and the mtls version. After a stage has written its
outputs, ``<stage folder>/stage.json`` records the key and the outputs (written last,
atomically); the stage is current when that record holds the same key and every output it
lists exists. A stage killed midway leaves no record, so it runs again.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mtls.io.atomic import atomic_path
from mtls.provenance import file_sha256

__all__ = ["stage_cache_key", "is_current", "record_stage", "STAGE_RECORD"]

STAGE_RECORD = "stage.json"


def stage_cache_key(stage: str, inputs: Mapping[str, str | os.PathLike[str]], params: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of the stage name, its input files' SHA-256, its parameters and the mtls version."""
    from mtls import __version__

    doc = {"stage": stage, "inputs": {k: file_sha256(v) for k, v in sorted(inputs.items())},
           "params": params, "mtls": __version__}
    blob = json.dumps(doc, sort_keys=True, separators=(",", ":"), default=str).encode("utf-8")
    return hashlib.sha256(blob).hexdigest()


def is_current(folder: str | os.PathLike[str], key: str) -> bool:
    """True when ``folder``'s stage record holds ``key`` and every output it lists exists."""
    path = Path(folder) / STAGE_RECORD
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    outputs = doc.get("outputs")
    return doc.get("key") == key and isinstance(outputs, dict) and all(Path(p).is_file() for p in outputs.values())


def record_stage(folder: str | os.PathLike[str], key: str, outputs: Mapping[str, str | os.PathLike[str]],
                 **extra: Any) -> Path:
    """Write the stage record (after the outputs are complete)."""
    doc = dict(extra, key=key, outputs={k: str(v) for k, v in outputs.items()})
    with atomic_path(Path(folder) / STAGE_RECORD) as tmp:
        tmp.write_text(json.dumps(doc, indent=2, sort_keys=True, default=str) + "\n", encoding="utf-8")
    return Path(folder) / STAGE_RECORD

"""``mtls detect`` as a batch job: the detector on one input file, skipped when its outputs are current."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mtls.enums import LabelsForm, SplitMethod
from mtls.errors import ConfigError
from mtls.params import DetectionParams, check_bool, check_choice, check_number, check_range, check_type, params_to_dict
from mtls.pipeline.batch import Job
from mtls.pipeline.inputs import DETECT_OUTPUTS, output_stem

__all__ = ["DetectJob", "OUTPUT_KINDS", "DETECT_DEFAULTS", "detect_settings"]

#: the outputs of one input, by kind: <stem><suffix>; run.json is the set's record, renamed into place last
#: (:func:`mtls.io.atomic.output_set`): where it exists the other three beside it are whole
OUTPUT_KINDS = DETECT_OUTPUTS

#: the detector's settings besides Table A1 where neither the caller nor a configuration file gives them
DETECT_DEFAULTS: dict[str, Any] = {"split": "m2", "fp_filter": True}


def detect_settings(config: str | os.PathLike[str] | None = None, *, split: str | None = None,
                    fp_filter: bool | None = None) -> tuple[DetectionParams, str, bool]:
    """(parameters, split, fp_filter) of ``mtls detect`` and ``mtls sweep``: the arguments given, else the
    configuration's (its ``[detect]`` table, top-level ``split`` and ``fp_filter``), else :data:`DETECT_DEFAULTS`
    and Table A1.

    Raises
    ------
    ConfigError
        For a bad configuration file (see :func:`mtls.params.detect_settings_from_toml`).
    """
    from mtls.params import detect_settings_from_toml

    params, cfg_split, cfg_fp = detect_settings_from_toml(config) if config else (DetectionParams(), None, None)
    split = split or cfg_split or DETECT_DEFAULTS["split"]
    fp = fp_filter if fp_filter is not None else (DETECT_DEFAULTS["fp_filter"] if cfg_fp is None else cfg_fp)
    return params, split, fp


@dataclass
class DetectJob(Job):
    """Detect fruit in one cloud file and write its four outputs into ``out_dir`` (see mtls.pipeline.files)."""

    out_dir: str
    params: DetectionParams = field(default_factory=DetectionParams)
    split: str = "m2"
    fp_filter: bool = True
    model_path: str | None = None
    sphere_fit: bool = False
    reflectance: dict[str, Any] = field(default_factory=dict)  #: --reflectance-from/-scale/-max
    tile_m: float | None = None  #: --tile-m: run tiled (the same outputs)
    memory_gb: float | None = None  #: --memory-gb: tile by itself above this estimate (default 60 % of RAM)
    chunk_points: int | None = None  #: --chunk-points: LAS/LAZ chunk size of a tiled run
    labels: str = "candidates"  #: --labels: what <stem>.labels.las holds (mtls.io.labels)
    name: str = "detect"
    #: the loaded model, its SHA-256 and the file identity they were read at: this job's own (not pickled, so a
    #: worker reads the file as it is when its task runs; a new job reads a changed file again)
    _model: tuple[Any, ...] | None = field(default=None, init=False, repr=False, compare=False)
    #: candidates already collected, by input path (:meth:`give_candidates`): this process's own, not pickled
    _streamed: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in ("_model", "_streamed")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state, _model=None, _streamed={})

    def give_candidates(self, path: str | os.PathLike[str], candidates: Any) -> None:
        """The next run of this job on ``path`` (in this process) takes these candidates instead of reading the
        file (:class:`~mtls.pipeline.candidates.Candidates`, collected as the file was written: ``mtls run``)."""
        self._streamed[str(Path(path))] = candidates

    def candidate_floor(self) -> float:
        """The reflectance floor of the points this job's detector can keep, % (its model's R_th with one)."""
        model, _ = self._loaded()
        return float(model.params.reflectance_min_pct if model is not None else self.params.reflectance_min_pct)

    def __post_init__(self) -> None:
        """Every value checked here, so that a bad one is a :class:`~mtls.errors.ConfigError` before any input
        runs (never a worker's failure); ``split`` is kept as its plain value (``"m2"``)."""
        check_type(self, "out_dir", (str, os.PathLike))
        check_type(self, "params", DetectionParams)
        check_choice(self, "split", SplitMethod)
        check_choice(self, "labels", LabelsForm)
        check_bool(self, "fp_filter")
        check_type(self, "model_path", (str, os.PathLike), optional=True)
        check_bool(self, "sphere_fit")
        check_range(self, "tile_m", low=0.0, low_open=True, optional=True)
        check_range(self, "memory_gb", low=0.0, low_open=True, optional=True)
        check_range(self, "chunk_points", low=1, integer=True, optional=True)
        if self.chunk_points is not None:
            self.chunk_points = int(self.chunk_points)
        check_type(self, "reflectance", dict)
        unknown = sorted(set(self.reflectance) - {"from", "scale", "max"})
        if unknown:
            raise ConfigError(f"The 'reflectance' parameter of DetectJob takes the keys {{'from', 'scale', 'max'}}. "
                              f"Got {unknown} instead.", key="reflectance")
        r = self.reflectance
        if r.get("from") is not None and not isinstance(r["from"], str):
            raise ConfigError(f"The 'reflectance_from' parameter of DetectJob must be None or an instance of 'str'. "
                              f"Got {r['from']!r} instead.", key="reflectance_from")
        check_number(r.get("scale"), "reflectance_scale", owner="DetectJob", low=0.0, low_open=True, optional=True)
        check_number(r.get("max"), "reflectance_max", owner="DetectJob", low=100.0, optional=True)

    def _loaded(self) -> tuple[Any, str | None]:
        """(the model, its file's SHA-256), read once per job and file version; (None, None) without a model."""
        if self.model_path is None:
            return None, None
        import os

        st = os.stat(self.model_path)
        key = (st.st_size, st.st_mtime_ns, st.st_ino)
        if self._model is None or self._model[0] != key:
            from mtls.calibrate.learn import load_model
            from mtls.provenance import file_sha256

            self._model = (key, load_model(self.model_path), file_sha256(self.model_path))
        return self._model[1], self._model[2]

    def _identity(self) -> dict[str, Any]:
        """What an output's run.json must record for the output to be current."""
        from mtls import __version__

        model, model_sha = self._loaded()
        ident = {"params": params_to_dict(model.params if model is not None else self.params),
                 "split": "model" if model is not None else self.split, "fp_filter": self.fp_filter,
                 "sphere_fit": self.sphere_fit, "reflectance_options": self.reflectance, "mtls": __version__,
                 "labels_form": self.labels}
        if model_sha is not None:
            ident["model_sha256"] = model_sha
        return ident

    def outputs(self, path: Path) -> dict[str, Path]:
        """The four outputs of ``path``, by kind (:data:`OUTPUT_KINDS`)."""
        stem = output_stem(path)
        return {k: Path(self.out_dir) / f"{stem}{suffix}" for k, suffix in OUTPUT_KINDS.items()}

    def output_files(self, path: Path) -> list[Path]:
        return list(self.outputs(path).values())

    def is_done(self, path: Path) -> bool:
        """The whole set is there (run.json, the marker, and the three beside it) and run.json records the same
        input (SHA-256), parameters, model and mtls version."""
        from mtls.io.atomic import is_whole_set
        from mtls.provenance import file_sha256

        outs = self.outputs(path)
        if not is_whole_set(self.out_dir, outs["run"].name, [p.name for p in outs.values()]):
            return False
        try:
            run = json.loads(outs["run"].read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return False
        ident = self._identity()
        recorded = {"params": run.get("params"), "split": run.get("split"), "fp_filter": run.get("fp_filter"),
                    "sphere_fit": run.get("sphere_fit"), "reflectance_options": run.get("reflectance_options"),
                    "mtls": run.get("software", {}).get("mtls"),
                    "labels_form": run.get("labels_form", LabelsForm.ALL.value)}  # before the forms: a full copy
        if "model_sha256" in ident:
            recorded["model_sha256"] = run.get("model_sha256")
        same_input = run.get("inputs", {}).get("cloud", {}).get("sha256") == file_sha256(path)
        return same_input and recorded == ident

    def __call__(self, path: Path) -> dict[str, Any]:
        from mtls.pipeline.files import detect_file

        model, model_sha = self._loaded()
        extra: dict[str, Any] = {"reflectance_options": self.reflectance}
        if model_sha is not None:
            extra["model_sha256"] = model_sha
        out = detect_file(path, self.out_dir, self.params, split=self.split, fp_filter=self.fp_filter,
                          model=model, sphere_fit=self.sphere_fit, extra_provenance=extra, tile_m=self.tile_m,
                          memory_gb=self.memory_gb, reflectance=self.reflectance, chunk_points=self.chunk_points,
                          labels=self.labels, candidates=self._streamed.pop(str(Path(path)), None))
        run = json.loads(out["run"].read_text(encoding="utf-8"))
        return {"detections": run["counts"]["detections"]}

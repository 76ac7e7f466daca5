"""One pipeline from raw files to results: georef -> detect -> evaluate -> per-step table -> report.

``mtls run PIPELINE.toml`` and :class:`Pipeline` chain the stages for one or many recordings
(several recordings become one cloud, their LAS ``point_source_id`` telling them apart), with the
option names of the commands they replace (``mtls georef``, ``mtls detect``, ``mtls evaluate``),
dashes as underscores::

    out = "out"                                   # relative to this file
    [input]
    lidar = ["side_1.pcap", "side_2.pcap"]        # or cloud = ["row.las"]: start at detect
    gnss = ["side_1.nmea", "side_2.nmea"]
    rig = "rig.toml"
    truth = "boxes.csv"                           # optional: evaluate and the per-step table
    [georef]                                      # mtls georef's options
    time_offset_s = "auto"
    odometry = "icp"                              # LiDAR odometry fused with the GNSS (default "none")
    align_passes = true                           # several recordings: each registered onto the first (default false)
    align_method = "icp"                          # what it registers on: "icp" surfaces, "spheres" fruit
    [detect]                                      # mtls detect's options and any Table A1 key
    split = "m2"
    fp_filter = true
    reflectance_min_pct = 60
    join = "passes"                               # the views of one fruit joined (default here: RUN_DETECT_DEFAULTS);
                                                  # "none": the paper's exact steps (mtls detect's default)
    [evaluate]                                    # mtls evaluate's options
    assignment = "paper"
    min_truth_points = 5
    [steps]
    enabled = true

Each stage is cached (:mod:`mtls.pipeline.cache`): run again, a stage whose inputs and parameters
did not change is not redone, and says so. From raw recordings the run is one process that does not read
the row back (:mod:`mtls.pipeline.stream`): the georef stage writes the row on a background thread while
the detector takes the points past its reflectance threshold from the stream, as the file holds them; the
outputs, and the provenance in them, are those of ``mtls georef`` + ``mtls detect`` (with ``labels = "all"`` the
row is written first, then read back for that full copy). Outputs: ``<out>/georef/row.las`` (+ ``row.qc.json``),
``<out>/detect/`` (the outputs of ``mtls detect``), ``<out>/evaluate/scores.json``,
``<out>/steps/steps.json``, ``<out>/report.md`` and ``<out>/report.html``.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mtls.errors import ConfigError, InputError, UsageError
from mtls.io.atomic import atomic_path
from mtls.params import (
    DetectionParams,
    EvaluateOptions,
    GeorefOptions,
    check_bool,
    load_toml,
    params_from_mapping,
    params_to_dict,
)
from mtls.pipeline.cache import is_current, record_stage, stage_cache_key
from mtls.pipeline.evaluate import EVALUATE_DEFAULTS

if TYPE_CHECKING:
    from mtls.cloud import Boxes
    from mtls.pipeline.detect import DetectJob
    from mtls.pipeline.stream import BackgroundWrite, StreamedRow

__all__ = ["Pipeline", "PipelineResult", "load_pipeline", "GEOREF_OPTIONS", "DETECT_OPTIONS", "EVALUATE_OPTIONS",
           "RUN_DETECT_DEFAULTS"]

log = logging.getLogger(__name__)

#: [georef] keys: mtls georef's options
GEOREF_OPTIONS = ("crs", "gnss_format", "gnss_crs", "date", "time_offset_s", "max_gap_s", "smooth_window",
                  "heading_deg", "imu", "odometry", "align_passes", "align_method")
#: [detect] keys besides the Table A1 parameters: mtls detect's options
DETECT_OPTIONS = ("split", "fp_filter", "model", "sphere_fit", "tile_m", "memory_gb", "chunk_points", "labels")
#: [evaluate] keys: mtls evaluate's options
EVALUATE_OPTIONS = tuple(EVALUATE_DEFAULTS)
#: the detector parameters a pipeline takes where its [detect] table gives none: the join of the views of one fruit
#: (several passes of a row, :mod:`mtls.cluster.join`) on; ``join = "none"`` gives the paper's exact steps
RUN_DETECT_DEFAULTS: dict[str, Any] = {"join": "passes"}


@dataclass
class PipelineResult:
    """What a run did: each stage's status (``"ran"`` or ``"cached"``), its outputs, the scores when evaluated."""

    stages: dict[str, str] = field(default_factory=dict)
    outputs: dict[str, dict[str, Path]] = field(default_factory=dict)
    scores: dict[str, Any] | None = None
    detections: int | None = None
    report: Path | None = None  #: report.md
    report_html: Path | None = None  #: report.html (self-contained, mtls.report.build)


@dataclass
class Pipeline:
    """The chain of stages; see the module docstring for the TOML form (:meth:`from_toml`).

    Parameters
    ----------
    out
        Output folder.
    lidar, gnss, rig
        Raw recordings (one GNSS log per recording, or one for all) and the rig TOML; or
    cloud
        Georeferenced clouds instead (the georef stage is skipped; several are detected as a batch).
    truth
        Ground-truth boxes (CSV or an LFuji folder) of the cloud: enables evaluate and the per-step table.
    georef, detect, evaluate
        The stages' options (see :data:`GEOREF_OPTIONS`, :data:`DETECT_OPTIONS` plus the
        :class:`~mtls.params.DetectionParams` keys, :data:`EVALUATE_OPTIONS`).
    steps
        Also compute the per-step table (Table 2) when truth is given.
    """

    out: str | os.PathLike[str]
    lidar: Sequence[str | os.PathLike[str]] = ()
    gnss: Sequence[str | os.PathLike[str]] = ()
    rig: str | os.PathLike[str] | None = None
    cloud: Sequence[str | os.PathLike[str]] = ()
    truth: str | os.PathLike[str] | None = None
    georef: dict[str, Any] = field(default_factory=dict)
    detect: dict[str, Any] = field(default_factory=dict)
    evaluate: dict[str, Any] = field(default_factory=dict)
    steps: bool = False

    def __post_init__(self) -> None:
        self.lidar = [Path(p) for p in self.lidar]
        self.gnss = [Path(p) for p in self.gnss]
        self.cloud = [Path(p) for p in self.cloud]
        if bool(self.lidar) == bool(self.cloud):
            raise UsageError("a pipeline takes raw recordings (lidar, gnss, rig) or georeferenced clouds (cloud), "
                             "one of the two")
        if self.lidar and (self.rig is None or not self.gnss):
            raise UsageError("raw recordings need gnss logs and a rig")
        if self.lidar and len(self.gnss) not in (1, len(self.lidar)):
            raise UsageError(f"{len(self.lidar)} lidar recording(s) and {len(self.gnss)} gnss log(s): give one "
                             "log per recording, or one for all")
        for table, known in (("georef", GEOREF_OPTIONS), ("evaluate", EVALUATE_OPTIONS)):
            bad = sorted(set(getattr(self, table)) - set(known))
            if bad:
                raise ConfigError(f"[{table}] unknown key(s) {bad}; known keys: {sorted(known)}", key=bad[0])
        check_bool(self, "steps")
        # every option checked here, by the objects that take it: a bad value is a ConfigError now, not at run time
        given = {k: v for k, v in self.evaluate.items() if k in EvaluateOptions.__dataclass_fields__}
        ev = params_from_mapping(EvaluateOptions, given, table="evaluate")
        self.evaluate = {**self.evaluate, **{k: getattr(ev, k) for k in given}}
        self._georef_options = params_from_mapping(GeorefOptions, self.georef, table="georef")
        self._params = params_from_mapping(DetectionParams, {**RUN_DETECT_DEFAULTS, **{
            k: v for k, v in self.detect.items() if k not in DETECT_OPTIONS}}, table="detect")
        model = self.detect.get("model")
        if model is not None and not isinstance(model, (str, os.PathLike)):
            raise ConfigError(f"The 'model' parameter of Pipeline must be None or a path (an instance of 'str'). "
                              f"Got {model!r} instead.", key="model")
        self._detect_job()

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str], *, out: str | os.PathLike[str] | None = None) -> Pipeline:
        """A pipeline from its TOML file; relative paths are taken from the file's folder."""
        return load_pipeline(path, out=out)

    @property
    def params(self) -> DetectionParams:
        """The resolved detector parameters."""
        return self._params

    def run(self, *, force: bool = False, progress: Callable[[str], None] | None = None,
            status: Callable[[str], None] | None = None) -> PipelineResult:
        """Run every stage whose outputs are not current (all of them with ``force``).

        ``progress`` is told each stage's start and whether it was cached; ``status`` the steps within
        a stage (decoding, the detector's stages, ...)."""
        out = Path(self.out)
        out.mkdir(parents=True, exist_ok=True)
        res = PipelineResult()
        say = progress or (lambda msg: None)
        streams: list[StreamedRow] = []  # a row streamed by the georef stage
        writers: list[BackgroundWrite] = []  # its writer, held here from before it starts
        try:
            if self.lidar:
                clouds = self._georef(out, res, force, say, status, streams, writers)
            else:
                clouds = [Path(c) for c in self.cloud]
            labels = self._detect(out, clouds, res, force, say, streams[0] if streams else None)
        except BaseException:
            for w in writers:  # failed or interrupted: the writer stops between slices and removes its staging
                w.stop()
            raise
        if self.truth is not None and len(labels) == 1:
            self._evaluate(out, labels[0], res, force, say)
            if self.steps:
                self._steps(out, clouds[0], res, force, say)
        elif self.truth is not None:
            log.warning("truth given with %d clouds: evaluate and steps need one cloud; skipped", len(labels))
        res.report = self._report(out, clouds, res)
        res.stages["report"] = "ran"
        return res

    # -- stages --------------------------------------------------------------------------------------------
    def _stage(self, name: str, folder: Path, inputs: dict[str, Path], params: dict[str, Any], force: bool,
               res: PipelineResult, say: Callable[[str], None], work: Callable[[], dict[str, Path]]) -> dict[str, Path]:
        key = stage_cache_key(name, inputs, params)
        outputs = None if force else self._cached(name, folder, key, res, say)
        if outputs is None:
            say(f"{name} ...")
            folder.mkdir(parents=True, exist_ok=True)
            outputs = self._recorded(name, folder, key, inputs, params, res, work())
        return outputs

    @staticmethod
    def _cached(name: str, folder: Path, key: str, res: PipelineResult,
                say: Callable[[str], None]) -> dict[str, Path] | None:
        """The stage's outputs when its record holds ``key`` and they exist (the stage is not redone), else None."""
        if not is_current(folder, key):
            return None
        doc = json.loads((folder / "stage.json").read_text(encoding="utf-8"))
        outputs = {k: Path(v) for k, v in doc["outputs"].items()}
        log.info("%s: inputs and parameters unchanged, not redone (%s)", name, folder)
        say(f"{name}: unchanged, not redone")
        res.stages[name] = "cached"
        res.outputs[name] = outputs
        return outputs

    @staticmethod
    def _recorded(name: str, folder: Path, key: str, inputs: dict[str, Path], params: dict[str, Any],
                  res: PipelineResult, outputs: dict[str, Path]) -> dict[str, Path]:
        """The stage record of outputs that are complete (:func:`~mtls.pipeline.cache.record_stage`)."""
        record_stage(folder, key, outputs, stage=name, params=params, inputs={k: str(v) for k, v in inputs.items()})
        res.stages[name] = "ran"
        res.outputs[name] = outputs
        return outputs

    def _georef(self, out: Path, res: PipelineResult, force: bool, say: Callable[[str], None],
                status: Callable[[str], None] | None, streams: list[StreamedRow],
                writers: list[BackgroundWrite]) -> list[Path]:
        """The georef stage: cached, or streamed when the detect stage takes the candidates: georeferenced and
        written chunk by chunk (:mod:`mtls.pipeline.georef_stream`: the row never whole in memory) or, where a
        recording must be read whole (odometry, pass alignment, a reader other than the VLP-16 pcap's),
        georeferenced whole and written in the background while the detector takes its candidates
        (:mod:`mtls.pipeline.stream`); else written as by ``mtls georef`` (``labels = "all"``: that copy is
        written from the file). Returns the cloud; a row being written goes into ``streams`` (its stage recorded
        once whole)."""
        from mtls.pipeline.georef import georeference_defaults, georeference_one, recordings_in_memory, write_clouds
        from mtls.pipeline.stream import stream_row

        opts = self._georef_options.kwargs(self.georef)  # the keys given, checked ("none" odometry as None)
        gnss = list(self.gnss) * (len(self.lidar) if len(self.gnss) == 1 else 1)
        rig = self.rig
        if rig is None:
            raise UsageError("raw recordings need gnss logs and a rig")
        inputs = {f"lidar_{k}": Path(p) for k, p in enumerate(self.lidar, 1)}
        inputs.update({f"gnss_{k}": Path(p) for k, p in enumerate(gnss, 1)})
        inputs["rig"] = Path(rig)
        folder = out / "georef"
        params = {k: str(v) for k, v in opts.items()}
        key = stage_cache_key("georef", inputs, params)
        cached = None if force else self._cached("georef", folder, key, res, say)
        if cached is not None:
            return [cached["cloud"]]
        say("georef ...")
        folder.mkdir(parents=True, exist_ok=True)
        dst = folder / "row.las"
        call = {k: v for k, v in opts.items() if k != "align_method"}
        if opts.get("align_method") not in (None, "icp"):
            from mtls.georef.align import AlignParams

            call["align_params"] = AlignParams(method=opts["align_method"])
        job = self._detect_job()
        # one recording: nothing to align onto
        one = {k: v for k, v in call.items() if k not in ("align", "align_params")} if len(self.lidar) == 1 else call
        streamed = None
        if job.labels == "candidates":  # the row georeferenced and written chunk by chunk, never whole in memory
            from mtls.pipeline.georef_stream import stream_recordings

            streamed = stream_recordings(list(self.lidar), gnss, rig, dst, options=one,
                                         floor_pct=job.candidate_floor(), progress=status, writers=writers)
        if streamed is None:  # georeferenced whole (odometry, alignment, another reader: logged; or --labels all)
            if len(self.lidar) == 1:
                if opts.get("align"):
                    log.info("pass alignment: one recording, nothing to align onto")
                cloud, qc, record = georeference_one(self.lidar[0], gnss[0], rig, **georeference_defaults(one),
                                                     progress=status)
                clouds = [cloud]
            else:
                clouds, qc, record = recordings_in_memory(list(zip(self.lidar, gnss)), rig, progress=status,
                                                          **call)
            if job.labels != "candidates":  # a full labels copy is written from the file: the row written first
                if status is not None:
                    status(f"writing {dst.name}")
                cloud_path, qc_path, _ = write_clouds(clouds, qc, record, dst)
                self._recorded("georef", folder, key, inputs, params, res, {"cloud": cloud_path, "qc": qc_path})
                return [dst]
            streamed = stream_row(clouds, qc, record, dst, floor_pct=job.candidate_floor(), progress=status,
                                  writers=writers)
        streams.append(streamed)

        def recorded() -> None:
            if "georef" not in res.stages:  # once, when the row and its report are whole
                cloud_path, qc_path = streamed.written()
                self._recorded("georef", folder, key, inputs, params, res, {"cloud": cloud_path, "qc": qc_path})

        streamed.candidates.ready = recorded
        return [dst]

    def _detect_job(self) -> DetectJob:
        """The detect stage's job, which checks every [detect] option (:class:`~mtls.pipeline.detect.DetectJob`)."""
        from mtls.pipeline.detect import DETECT_DEFAULTS, DetectJob

        d = {**DETECT_DEFAULTS, **self.detect}
        return DetectJob(out_dir=str(Path(self.out) / "detect"), params=self._params, split=d["split"],
                         fp_filter=d["fp_filter"], model_path=d.get("model"),
                         sphere_fit=d.get("sphere_fit", False), tile_m=d.get("tile_m"),
                         memory_gb=d.get("memory_gb"), chunk_points=d.get("chunk_points"),
                         labels=d.get("labels", "candidates"),
                         reflectance={"from": None, "scale": None, "max": None})  # mtls detect's: the same provenance

    def _detect(self, out: Path, clouds: list[Path], res: PipelineResult, force: bool,
                say: Callable[[str], None], streamed: StreamedRow | None = None) -> list[Path]:
        from mtls.pipeline.batch import run_batch

        job = self._detect_job()
        cached = streamed is None and not force and all(job.is_done(c) for c in clouds)
        if cached:  # the batch runner is not asked: it would hash every input again
            log.info("detect: inputs and parameters unchanged, not redone (%s)", out / "detect")
            say("detect: unchanged, not redone")
        else:
            say("detect ...")
            if streamed is not None:  # the georef stage ran: its candidates, not its file read back
                job.give_candidates(streamed.path, streamed.candidates)
            report = run_batch(clouds, job, out_dir=out / "detect", force=force or streamed is not None, workers=1)
            if streamed is not None and streamed.candidates.ready is not None:
                streamed.candidates.ready()  # the row whole and its stage recorded, or the writer's failure named
            if report.failed:
                first = report.failed[0]
                raise InputError(f"detect failed on {first.input}: {first.error} (traceback: "
                                 f"{out / 'detect' / 'failed'})")
        res.stages["detect"] = "cached" if cached else "ran"
        outs = {}
        for c in clouds:
            outs.update({f"{c.stem}.{k}": v for k, v in job.outputs(c).items()})
        res.outputs["detect"] = outs
        res.detections = sum(json.loads(job.outputs(c)["run"].read_text())["counts"]["detections"] for c in clouds)
        return [job.outputs(c)["labels"] for c in clouds]

    def _truth_path(self) -> Path:
        """The truth's path (the evaluate and steps stages run only with one)."""
        if self.truth is None:
            raise UsageError("the evaluate and steps stages need truth")
        return Path(self.truth)

    def _truth(self) -> Boxes:
        from mtls.io.boxes import read_truth

        return read_truth(self._truth_path())

    def _evaluate(self, out: Path, labels: Path, res: PipelineResult, force: bool,
                  say: Callable[[str], None]) -> None:
        from mtls.pipeline.evaluate import EVALUATE_DEFAULTS, evaluate_labels, write_scores

        opts = {**EVALUATE_DEFAULTS, **self.evaluate}
        folder = out / "evaluate"
        truth_path = self._truth_path()
        inputs = {"labels": labels} if truth_path.is_dir() else {"labels": labels, "truth": truth_path}

        def work() -> dict[str, Path]:
            scores = evaluate_labels(labels, self._truth(), assignment=str(opts["assignment"]),
                                     min_points_in_box=int(opts["min_points_in_box"]),
                                     min_truth_points=int(opts["min_truth_points"]))
            return {"scores": write_scores(folder / "scores.json", scores, options=opts)}

        outputs = self._stage("evaluate", folder, inputs, opts, force, res, say, work)
        res.scores = json.loads(outputs["scores"].read_text(encoding="utf-8"))

    def _steps(self, out: Path, cloud_path: Path, res: PipelineResult, force: bool,
               say: Callable[[str], None]) -> None:
        from mtls.pipeline.evaluate import EVALUATE_DEFAULTS
        from mtls.pipeline.steps import steps_file, write_steps

        folder = out / "steps"
        truth_path = self._truth_path()
        inputs = {"cloud": cloud_path} if truth_path.is_dir() else {"cloud": cloud_path, "truth": truth_path}
        min_truth = int(self.evaluate.get("min_truth_points", EVALUATE_DEFAULTS["min_truth_points"]))

        def work() -> dict[str, Path]:
            rows = steps_file(cloud_path, self._truth(), self._params, min_truth_points=min_truth)
            # the table's bytes must not depend on the machine's speed
            return {"steps": write_steps(folder / "steps.json", rows, timings=False)}

        self._stage("steps", folder, inputs, {"params": params_to_dict(self._params), "min_truth_points": min_truth},
                    force, res, say, work)

    def _report(self, out: Path, clouds: list[Path], res: PipelineResult) -> Path:
        from mtls.report.build import write_report
        from mtls.report.markdown import pipeline_report

        read: dict[Path, Any] = {}  # each cloud read once for both reports
        text = pipeline_report(self, clouds, res, read=read)
        dst = out / "report.md"
        with atomic_path(dst) as tmp:
            tmp.write_text(text, encoding="utf-8")
        res.report_html = write_report(out, out / "report.html", title=f"mtls pipeline: {out.resolve().name}",
                                       clouds=read)
        return dst


def load_pipeline(path: str | os.PathLike[str], *, out: str | os.PathLike[str] | None = None) -> Pipeline:
    """Read a pipeline TOML (see the module docstring); relative paths are taken from its folder."""
    p = Path(path)
    doc = load_toml(p)
    base = p.parent
    known = {"out", "input", "georef", "detect", "evaluate", "steps"}
    bad = sorted(set(doc) - known)
    if bad:
        raise ConfigError(f"unknown key(s) or table(s) {bad}; known: {sorted(known)}", key=bad[0], path=p)
    inp = doc.get("input", {})
    if not isinstance(inp, dict):
        raise ConfigError("[input] must be a table", key="input", path=p)
    bad = sorted(set(inp) - {"lidar", "gnss", "rig", "cloud", "truth"})
    if bad:
        raise ConfigError(f"[input] unknown key(s) {bad}", key=bad[0], path=p)

    def paths(key: str) -> list[Path]:
        v = inp.get(key, [])
        items = [v] if isinstance(v, str) else v
        if not isinstance(items, list) or not all(isinstance(i, str) for i in items):
            raise ConfigError(f"[input] {key} must be a path or a list of paths", key=key, path=p)
        return [base / i for i in items]

    def one(key: str) -> Path | None:
        v = inp.get(key)
        if v is not None and not isinstance(v, str):
            raise ConfigError(f"[input] {key} must be a path", key=key, path=p)
        return None if v is None else base / v

    out_dir = Path(out) if out is not None else base / str(doc.get("out", "out"))
    steps = doc.get("steps", {})
    try:
        return Pipeline(out=out_dir, lidar=paths("lidar"), gnss=paths("gnss"), rig=one("rig"), cloud=paths("cloud"),
                        truth=one("truth"), georef=dict(doc.get("georef", {})), detect=dict(doc.get("detect", {})),
                        evaluate=dict(doc.get("evaluate", {})),
                        steps=bool(steps.get("enabled", False)) if isinstance(steps, dict) else bool(steps))
    except ConfigError as exc:
        raise ConfigError(exc.reason, key=exc.key, path=p) from None
    except UsageError as exc:
        raise ConfigError(str(exc), path=p) from None


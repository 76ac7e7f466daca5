"""``mtls train``'s files: labelled clouds and their ground truth in, a calibrated detector's model file out."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mtls.calibrate.learn import DetectorModel
    from mtls.params import DetectionParams

__all__ = ["train_files"]


def train_files(clouds: Sequence[str | os.PathLike[str]], truths: Sequence[str | os.PathLike[str]],
                out: str | os.PathLike[str], *, base: DetectionParams | None = None, seed: int = 0,
                reflectance: Mapping[str, Any] | None = None,
                progress: Callable[[str], None] | None = None) -> DetectorModel:
    """Train a detector on labelled clouds (one per tree) and write its model file.

    Parameters
    ----------
    clouds
        One labelled cloud per tree (two or more), reflectance in %.
    truths
        The ground truth of each cloud, same order: a boxes CSV or an LFuji-air folder.
    out
        The model file to write (a skops archive, e.g. ``model.skops``).
    base
        Parameters the training does not tune (default Table A1).
    seed
        Seed of every model.
    reflectance
        ``from``, ``scale`` and ``max`` (see :func:`~mtls.pipeline.inputs.map_reflectance`).
    progress
        Called with each stage: the clouds read (``i / n``), then :func:`~mtls.calibrate.learn.train`'s stages.

    Returns
    -------
    DetectorModel
        The model written.

    Raises
    ------
    UsageError
        When the counts of clouds and truths differ.
    """
    from mtls.calibrate.learn import CANDIDATE_MIN_PCT, save_model, train
    from mtls.errors import UsageError
    from mtls.io.boxes import read_truth
    from mtls.io.labels import labelled_cloud
    from mtls.pipeline.inputs import map_reflectance

    if len(truths) != len(clouds):
        raise UsageError(f"{len(clouds)} cloud(s) but {len(truths)} truth file(s): give one per cloud")
    say = progress or (lambda stage: None)
    opts = dict(reflectance or {})
    pcs, boxes = [], []
    for i, (c, t) in enumerate(zip(clouds, truths, strict=True)):
        say(f"reading clouds: {i} / {len(clouds)} ({Path(c).name})")
        # a labels file's candidates hold every point the training sees when their floor is at most its own
        pcs.append(map_reflectance(labelled_cloud(c, min_reflectance_pct=CANDIDATE_MIN_PCT), column=opts.get("from"),
                                   scale=opts.get("scale"), max_pct=opts.get("max"), path=c))
        boxes.append(read_truth(t))
    model = train(pcs, boxes, base=base, seed=seed, names=[Path(c).name for c in clouds], progress=progress)
    say(f"writing {Path(out).name}")
    save_model(model, out)
    return model

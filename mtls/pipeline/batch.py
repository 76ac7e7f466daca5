"""The batch runner: one job over many inputs, in this process, in local worker processes or on Dask.

``run_batch(inputs, job, out_dir=...)`` runs ``job(path)`` for every input and returns a
:class:`BatchReport`: per input its status (``ok``, ``skipped`` or ``failed``), the seconds
it took, the detections it found and the error. A failure never stops the batch; its
traceback goes to ``<out_dir>/failed/<stem>.log`` and the report to ``<out_dir>/batch.json``.

Where the work runs:

- ``workers=None, scheduler=None``: one input runs in this process; several run in a pool of
  local processes sized to the machine (at most one per input);
- ``workers=N``: a pool of N local processes (``N = 1``: in this process);
- ``scheduler="tcp://HOST:PORT"``: on an existing ``dask.distributed`` cluster. Only paths and
  the job's parameters cross the wire: the workers read and write the files themselves, so they
  must see the same file system.

A worker process gives its numba kernels ``cores / workers`` threads, so the pool does not
oversubscribe the machine; results do not depend on the thread count (tested byte for byte).
A job skips an input whose outputs are complete and current (:meth:`Job.is_done`); ``force``
redoes it. A job writes each input's outputs as one set (:func:`mtls.io.atomic.output_set`): they
appear together, their record last, so an input interrupted at any point (SIGINT, SIGTERM) has its
earlier set or none, and the next run redoes it. Before any work, :func:`run_batch` refuses two
inputs that would write the same output and an input that is one of the run's outputs
(:func:`mtls.pipeline.inputs.check_batch_inputs`).

**The run's context crosses with the work.** A task runs under the :class:`RunContext` of the
call that submitted it, captured when :func:`run_batch` or :func:`map_tasks` is called: whether
text inputs are read strictly (``mtls --strict``, :func:`mtls.io.strict.strict_text`) and the level
of the ``mtls`` logger (``-v``/``-q``). A task in a spawned worker or on Dask therefore reads,
fails and logs as it would in this process; nothing is left in module globals for a worker to miss.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import time
import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from mtls.errors import MtlsError, describe_error
from mtls.io.atomic import atomic_path
from mtls.io.strict import strict_text, strict_text_enabled
from mtls.pipeline.inputs import check_batch_inputs, output_stem

__all__ = ["Job", "ItemReport", "BatchReport", "RunContext", "run_batch", "map_tasks"]

log = logging.getLogger(__name__)


_LOG_FORMAT = "%(levelname)s %(name)s: %(message)s"  #: the command line's format (mtls.cli.options)


@dataclass(frozen=True)
class RunContext:
    """What a task must see of the run that submitted it; picklable, it travels with each task.

    Attributes
    ----------
    strict
        A text input that ends in the middle of a line is an error (``mtls --strict``).
    log_level
        Level of the ``mtls`` logger (``-v``/``-q``); None leaves the worker's logging alone.
    pid
        The submitting process: a task in another process gets the command line's log handler on
        stderr when its ``mtls`` logger has none (a spawned worker has none).
    """

    strict: bool = False
    log_level: int | None = None
    pid: int = 0

    @classmethod
    def current(cls) -> RunContext:
        """The context of the caller: its :func:`~mtls.io.strict.strict_text` setting and ``mtls`` log level."""
        return cls(strict=strict_text_enabled(), log_level=logging.getLogger("mtls").getEffectiveLevel(),
                   pid=os.getpid())

    @contextlib.contextmanager
    def applied(self) -> Iterator[None]:
        """Run the block under this context (then restore what was there)."""
        logger = logging.getLogger("mtls")
        old = (logger.level, list(logger.handlers), logger.propagate)
        foreign = self.pid != os.getpid()
        try:
            if self.log_level is not None and foreign:
                logger.setLevel(self.log_level)
                if not logger.handlers:
                    handler = logging.StreamHandler(sys.stderr)
                    handler.setFormatter(logging.Formatter(_LOG_FORMAT))
                    logger.handlers[:] = [handler]
                    logger.propagate = False
            with strict_text(self.strict):
                yield
        finally:
            logger.setLevel(old[0])
            logger.handlers[:] = old[1]
            logger.propagate = old[2]


def _in_context(context: RunContext, fn: Callable[[Any], Any], item: Any) -> Any:
    """``fn(item)`` under ``context`` (where a task of :func:`map_tasks` runs)."""
    with context.applied():
        return fn(item)


class Job(ABC):
    """What a batch does to one input. Subclasses are plain picklable objects (they cross to workers)."""

    name = "job"

    @abstractmethod
    def __call__(self, path: Path) -> dict[str, Any]:
        """Process one input and write its outputs; return a summary (``detections`` when it counts them)."""

    def is_done(self, path: Path) -> bool:
        """True when the outputs of ``path`` exist and were made from the same input and parameters."""
        return False

    def output_files(self, path: Path) -> list[Path]:
        """The files the job writes for ``path`` (what :func:`run_batch` checks no two inputs share)."""
        return []


@dataclass
class ItemReport:
    """One input of a batch."""

    input: str
    status: str  #: "ok", "skipped" or "failed"
    seconds: float = 0.0
    detections: int | None = None
    error: str | None = None
    internal: bool = False  #: the failure was a bug in mtls, not a bad input


@dataclass
class BatchReport:
    """Every input's outcome, in the order of the inputs."""

    job: str
    items: list[ItemReport] = field(default_factory=list)
    where: str = "in-process"

    @property
    def failed(self) -> list[ItemReport]:
        return [i for i in self.items if i.status == "failed"]

    def exit_code(self) -> int:
        """0 all done (or skipped); 2 the only input failed; 1 some of several failed; 70 a failure was a bug."""
        if not self.failed:
            return 0
        if any(i.internal for i in self.failed):
            return 70
        return 2 if len(self.items) == 1 else 1

    def table(self) -> str:
        """The summary table as text."""
        width = max([len("input")] + [len(i.input) for i in self.items])
        lines = [f"{'input':<{width}}  status   seconds  detections  error"]
        for i in self.items:
            det = "" if i.detections is None else str(i.detections)
            lines.append(f"{i.input:<{width}}  {i.status:<7}  {i.seconds:7.2f}  {det:>10}  {i.error or ''}")
        n_ok = sum(i.status == "ok" for i in self.items)
        n_skip = sum(i.status == "skipped" for i in self.items)
        lines.append(f"{len(self.items)} input(s): {n_ok} done, {n_skip} skipped (already done), "
                     f"{len(self.failed)} failed ({self.where})")
        return "\n".join(lines)

    def write_json(self, path: str | os.PathLike[str]) -> Path:
        """``batch.json``: the job, where it ran and every item (written atomically)."""
        out = Path(path)
        doc = {"job": self.job, "where": self.where, "items": [asdict(i) for i in self.items]}
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        return out


def _guarded(job: Job, path: str) -> dict[str, Any]:
    """Run the job on one input; never raises (a failure comes back with its traceback)."""
    t0 = time.perf_counter()
    err: Exception
    try:
        result = job(Path(path)) or {}
        return {"status": "ok", "seconds": time.perf_counter() - t0, "detections": result.get("detections")}
    except (MtlsError, OSError) as exc:
        internal, err, tb = False, exc, traceback.format_exc()
    except Exception as exc:  # noqa: BLE001 - reported as a bug of mtls, the batch goes on
        internal, err, tb = True, exc, traceback.format_exc()
    text = f"internal error (please report): {type(err).__name__}: {err}" if internal else describe_error(err)
    return {"status": "failed", "seconds": time.perf_counter() - t0, "error": text, "internal": internal,
            "traceback": tb}


def _init_worker(threads: int) -> None:
    """A pool worker: its share of the cores for numba's kernels."""
    import numba

    # (numba.config sets its attributes from the environment at import: mypy cannot see them)
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))  # type: ignore[attr-defined]


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def map_tasks(fn: Callable[[Any], Any], items: Sequence[Any], *, workers: int | None = None,
              scheduler: str | None = None, progress: Callable[..., Any] | None = None,
              name: str = "task", context: RunContext | None = None) -> tuple[str, Iterator[tuple[int, Any]]]:
    """Run ``fn(item)`` for every item where the module docstring says; yields ``(index, result)`` as each ends.

    ``fn`` and the items must be picklable (``functools.partial`` of a module-level function is);
    ``fn`` should not raise (wrap it, as :func:`run_batch` does). Every call runs under ``context``
    (default: :meth:`RunContext.current`, the caller's, captured now). Returns where the work runs
    (for the report) and the iterator of results, in the order they finish.
    """
    fn = partial(_in_context, context or RunContext.current(), fn)
    wrap = progress or (lambda it, total=None: it)
    n_local = workers if workers is not None else min(len(items), _cores())
    if scheduler:
        return f"dask scheduler {scheduler}", _on_dask(fn, items, scheduler, wrap, name)
    if n_local <= 1 or len(items) <= 1:
        return "in-process", ((k, fn(items[k])) for k in wrap(range(len(items)), total=len(items)))
    return f"{n_local} local worker processes", _on_pool(fn, items, n_local, wrap)


def _on_dask(fn, items, scheduler, wrap, name) -> Iterator[tuple[int, Any]]:
    from distributed import Client, as_completed

    with Client(scheduler) as client:
        futures = {client.submit(fn, item, pure=False, key=f"mtls-{name}-{k}-{time.time_ns()}"): k
                   for k, item in enumerate(items)}
        for fut in wrap(as_completed(futures), total=len(futures)):
            yield futures[fut], fut.result()


def _on_pool(fn, items, n_local, wrap) -> Iterator[tuple[int, Any]]:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures import as_completed as done

    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(n_local, mp_context=ctx, initializer=_init_worker,
                             initargs=(max(1, _cores() // n_local),)) as pool:
        futures = {pool.submit(fn, item): k for k, item in enumerate(items)}
        for fut in wrap(done(futures), total=len(futures)):
            yield futures[fut], fut.result()


def run_batch(inputs: Sequence[str | os.PathLike[str]], job: Job, *, out_dir: str | os.PathLike[str],
              workers: int | None = None, scheduler: str | None = None, force: bool = False,
              progress: Callable[[Any], Any] | None = None, context: RunContext | None = None) -> BatchReport:
    """Run ``job`` on every input (see the module docstring); returns the report, already in ``batch.json``.

    Parameters
    ----------
    inputs
        The input files, in the order the report keeps.
    job
        A picklable :class:`Job`.
    out_dir
        Where ``batch.json`` and ``failed/<stem>.log`` go (the job's own outputs too, usually).
    workers, scheduler
        Local processes, or the address of a ``dask.distributed`` scheduler.
    force
        Redo inputs whose outputs are complete and current.

    Raises
    ------
    UsageError
        Before any work: two inputs that would write the same output, or an input that is an output of
        the run (:func:`~mtls.pipeline.inputs.check_batch_inputs`).
    progress
        Wraps an iterable of finished items (a progress bar); called with ``total=``.
    context
        What every input runs under, wherever it runs (default: :meth:`RunContext.current`).
    """
    context = context or RunContext.current()
    out = Path(out_dir)
    paths = [str(p) for p in inputs]
    check_batch_inputs(paths, out, lambda p: [*job.output_files(p), out / "failed" / f"{output_stem(p)}.log"],
                       command=job.name)
    out.mkdir(parents=True, exist_ok=True)
    report = BatchReport(job.name, [ItemReport(p, "pending") for p in paths])
    todo = []
    with context.applied():
        for k, p in enumerate(paths):
            if not force and job.is_done(Path(p)):
                report.items[k] = ItemReport(p, "skipped")
                log.info("%s: outputs complete and current, skipped (--force redoes it)", p)
            else:
                todo.append(k)

    def finished(k: int, res: dict[str, Any]) -> None:
        item = ItemReport(paths[k], res["status"], res["seconds"], res.get("detections"), res.get("error"),
                          bool(res.get("internal")))
        report.items[k] = item
        if item.status == "failed":
            log_path = out / "failed" / f"{output_stem(paths[k])}.log"
            with atomic_path(log_path) as tmp:
                tmp.write_text(f"{paths[k]}\n{item.error}\n\n{res.get('traceback', '')}", encoding="utf-8")

    where, results = map_tasks(partial(_guarded, job), [paths[k] for k in todo], workers=workers,
                               scheduler=scheduler, progress=progress, name=job.name,
                               context=context)
    report.where = where
    for j, res in results:
        finished(todo[j], res)
    report.write_json(out / "batch.json")
    return report

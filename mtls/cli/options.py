"""Options and behaviour shared by every command: logging levels, error reporting, progress."""

from __future__ import annotations

import argparse
import builtins
import logging
import re
import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

from mtls.errors import MtlsError, describe_error

__all__ = ["add_verbosity", "configure_logging", "progress", "fail", "plain", "add_reflectance_options",
           "add_batch_options", "add_input_options", "report_batch",
           "apply_reflectance_options", "read_cloud", "run_inputs", "INPUT_ERRORS", "SHARED_OPTIONS", "SharedOption",
           "add_shared", "add_deprecated", "add_sensor_options", "recording_options", "note_deprecated", "out_path",
           "seconds_or_word"]

T = TypeVar("T")
log = logging.getLogger("mtls.cli")


def add_verbosity(parser: argparse.ArgumentParser, *, subcommand: bool = False) -> None:
    """``-v`` (repeatable) and ``-q`` options, accepted before or after the command name."""
    default = argparse.SUPPRESS if subcommand else 0  # a subcommand must not reset the top-level count
    parser.add_argument("-v", "--verbose", action="count", default=default, help="more log output (-vv for debug)")
    parser.add_argument("-q", "--quiet", action="count", default=default, help="only errors")


def configure_logging(verbose: int, quiet: int) -> None:
    """Map -v/-q to the level of the ``mtls`` logger (warnings by default)."""
    level = logging.WARNING - 10 * verbose + 10 * quiet
    level = min(max(level, logging.DEBUG), logging.CRITICAL + 10)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("mtls")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


def progress(items: Iterable[T], *, total: int | None = None, desc: str = "", quiet: bool = False) -> Iterator[T]:
    """Iterate with a progress bar on an interactive terminal, silently otherwise."""
    if quiet or not sys.stderr.isatty():
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, total=total, desc=desc, unit="file", file=sys.stderr)


def fail(message: str) -> None:
    """Print one clear error line on stderr."""
    print(f"mtls: error: {message}", file=sys.stderr)


#: exceptions that mean "this input (or the file system) is at fault", not a bug: reported in one line
INPUT_ERRORS = (MtlsError, OSError)


def plain(doc: str | None) -> str:
    """A module docstring as plain text for ``--help``: reST roles and literals reduced to their text."""
    text = doc or ""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", lambda m: m.group(1).rsplit(".", 1)[-1], text)
    return text.replace("``", "")


def add_reflectance_options(p: argparse.ArgumentParser) -> None:
    """``--reflectance-from``, ``--reflectance-scale`` and ``--reflectance-max`` (commands that read reflectance)."""
    add_shared(p, "--reflectance-from", default=None,
               help="column to take the reflectance from, e.g. intensity (default: the 'reflectance' column)")
    add_shared(p, "--reflectance-scale", default=None,
               help="percent per unit of that column: 100/255 = 0.392 for 8-bit intensity, 1 for VLP-16 "
                    "reflectivity (default 1)")
    add_shared(p, "--reflectance-max", default=None,
               help="accept values up to PCT %% (the VLP-16 reports retro-reflectors as 101-255): they are "
                    "clipped to 100 %% with a warning (default: more than 1 %% of values above 100 is an error)")


def apply_reflectance_options(cloud: Any, args: argparse.Namespace, path: Any = None) -> Any:
    """The cloud with its ``reflectance`` column mapped as the options say (unchanged without them)."""
    from mtls.pipeline.inputs import map_reflectance

    return map_reflectance(cloud, column=getattr(args, "reflectance_from", None),
                           scale=getattr(args, "reflectance_scale", None),
                           max_pct=getattr(args, "reflectance_max", None), path=path)


def reflectance_options(args: argparse.Namespace) -> dict[str, Any]:
    """The reflectance options as a dict (for a batch job and its provenance)."""
    return {"from": getattr(args, "reflectance_from", None), "scale": getattr(args, "reflectance_scale", None),
            "max": getattr(args, "reflectance_max", None)}


def read_cloud(path: Any, args: argparse.Namespace, **kwargs: Any) -> Any:
    """Read a cloud and apply the reflectance options."""
    from mtls.io import read

    return apply_reflectance_options(read(path, **kwargs), args, path)


def run_inputs(inputs: list[Any], work: Callable[[Any], Any], *, desc: str, quiet: bool) -> int:
    """Run ``work`` on each input; report each failure in one line and go on with the others.

    Returns the exit code of the convention: 0 all done, 2 the only input failed, 1 some of several failed.
    A failure is an input or file-system error (:data:`INPUT_ERRORS`); anything else is a bug and propagates.
    """
    failures = []
    for item in progress(inputs, total=len(inputs), desc=desc, quiet=quiet):
        try:
            work(item)
        except BrokenPipeError:  # the reader of stdout went away: stop the batch (main exits quietly)
            raise
        except INPUT_ERRORS as exc:
            failures.append(str(item))
            fail(describe_error(exc))
    if not failures:
        return 0
    if len(inputs) == 1:
        return 2
    fail(f"{len(failures)} of {len(inputs)} input(s) failed: {', '.join(failures)}")
    return 1




def add_input_options(p: argparse.ArgumentParser) -> None:
    """``--recursive``: folders given as inputs are searched with their subfolders."""
    add_shared(p, "--recursive")


def add_batch_options(p: argparse.ArgumentParser) -> None:
    """``--workers``, ``--scheduler`` and ``--force``: how a batch runs, and whether finished inputs are redone."""
    add_shared(p, "--workers", default=None,
               help="run the inputs in N local processes (default: one input in this process, several in a "
                    "pool sized to the machine; 1: all in this process)")
    add_shared(p, "--scheduler", default=None,
               help="run the inputs on an existing dask.distributed cluster, e.g. tcp://10.0.0.5:8786 (its "
                    "workers must see the same files)")
    add_shared(p, "--force", help="redo inputs whose outputs are already complete and current (default: skip them)")


def report_batch(report: Any, out_dir: Any, *, quiet: bool) -> int:
    """Print the summary table (and each failure on stderr); return the batch's exit code."""
    for item in report.failed:
        fail(f"{item.error} (traceback in {out_dir}/failed/)")
    if not quiet or report.failed:
        print(report.table(), flush=True)
    if report.failed and len(report.items) > 1:
        fail(f"{len(report.failed)} of {len(report.items)} input(s) failed: "
             + ", ".join(i.input for i in report.failed))
    return report.exit_code()


# --- the shared options: one name, one meaning, one type and metavar in every command ------------------------------

def out_path(text: str) -> str:
    """An output path as given, its repeated and trailing slashes dropped (``-o dir/`` prints ``dir/best.toml``)."""
    squeezed = re.sub(r"/{2,}", "/", text)
    return squeezed.rstrip("/") or squeezed[:1]


def seconds_or_word(text: str) -> float | str:
    """A clock offset: seconds (a float), or a word the command accepts (``auto``, ``estimate``) kept as text."""
    try:
        return float(text)
    except ValueError:
        return text.strip()


@dataclass(frozen=True)
class SharedOption:
    """One option shared by several commands: its spellings, meaning, type and metavar (the same in each)."""

    flags: tuple[str, ...]  #: the option strings (the first long one names it)
    meaning: str  #: what it means in every command (the default help; a command may add its own details)
    type: Callable[[str], Any] | None = None
    metavar: str | tuple[str, ...] | None = None  #: None: a flag, or the choices as argparse shows them
    metavars: tuple[str, ...] = ()  #: for -o only: a file or a folder
    #: "store_true" for a flag; argparse.BooleanOptionalAction for a flag with its --no- form
    action: str | builtins.type[argparse.Action] | None = None
    deprecated: tuple[str, ...] = ()  #: old spellings, accepted for one release with a warning naming the new one

    @property
    def name(self) -> str:
        return next(f for f in self.flags if f.startswith("--"))


def _table(*options: SharedOption) -> dict[str, SharedOption]:
    return {o.name: o for o in options}


#: every option that more than one command takes (tests/cli/test_option_table.py walks the parsers against it)
SHARED_OPTIONS: dict[str, SharedOption] = _table(
    SharedOption(("-o", "--out"), "where the command writes its output: a file or a folder (created)", out_path,
                 metavars=("FILE", "OUTDIR")),
    SharedOption(("--config",), "a TOML file of settings", metavar="TOML"),
    SharedOption(("--truth",), "ground-truth boxes: a boxes CSV or an LFuji-air ground-truth folder", metavar="BOXES"),
    SharedOption(("--recursive", "-r"), "search the folders given as inputs (and ** in patterns) through their "
                 "subfolders", action="store_true"),
    SharedOption(("--format",), "read the inputs as this format (las, pcd, ply, text, npz, pcap) instead of by "
                 "extension", metavar="FORMAT"),
    SharedOption(("--markdown",), "also write the result as Markdown to FILE", out_path, metavar="FILE"),
    SharedOption(("--time-offset",), "the sensor's clock minus the GNSS clock, in seconds (the one convention of "
                 "every time offset in mtls), or a word that finds it", seconds_or_word, metavar="S",
                 deprecated=("--time-offset-s",)),
    SharedOption(("--align-passes",), "register each pass of one row onto the first before merging them (off by "
                 "default: the paper's exact chain)", action=argparse.BooleanOptionalAction),
    SharedOption(("--gnss-sigma-m",), "the GNSS's 1-sigma accuracy, horizontal per axis and vertical, m, bounding "
                 "the pass alignment", float, metavar=("H", "V")),
    SharedOption(("--align-method",), "what the pass alignment registers on: icp, the surfaces both passes see "
                 "(default); spheres, the fruit both see, one sphere through the two caps of each", str,
                 metavar="METHOD"),
    SharedOption(("--seed",), "seed of the random choices (the same seed, the same output)", int, metavar="SEED"),
    SharedOption(("--workers",), "run in N local processes (1: all in this process)", int, metavar="N"),
    SharedOption(("--scheduler",), "run on an existing dask.distributed cluster, e.g. tcp://10.0.0.5:8786 (its "
                 "workers must see the same files)", metavar="ADDRESS"),
    SharedOption(("--force",), "redo the work whose outputs are already complete and current", action="store_true"),
    SharedOption(("--split",), "cluster splitting: none, M1 Gaussian projections, M2 decision tree, M3 both"),
    SharedOption(("--no-fp-filter",), "skip the false-positive filter", action="store_true"),
    SharedOption(("--assignment",), "the scoring rule of detections to boxes (as mtls evaluate)"),
    SharedOption(("--min-points-in-box",), "points of a detection that must lie in a box for it to hit the box", int,
                 metavar="N"),
    SharedOption(("--min-truth-points",), "leave out the truth boxes holding fewer than N of the cloud's points", int,
                 metavar="N"),
    SharedOption(("--reflectance-from",), "column to take the reflectance from", metavar="COLUMN"),
    SharedOption(("--reflectance-scale",), "percent per unit of the reflectance column", float, metavar="S"),
    SharedOption(("--reflectance-max",), "largest reflectance accepted, clipped to 100 %", float, metavar="PCT"),
    SharedOption(("--gnss",), "GNSS logs (NMEA, GRAP track text or CSV)", metavar="TRACK"),
    SharedOption(("--gnss-crs",), "CRS of the GNSS tracks", metavar="CRS"),
    SharedOption(("--frames",), "camera folders (one per side)", metavar="DIR"),
    SharedOption(("--camera",), "camera files (default: camera.toml in each frames folder)", metavar="TOML"),
    SharedOption(("--masks",), "mask folders (label images) or COCO JSON files, one per frames folder",
                 metavar="DIR|JSON"),
    SharedOption(("--detections",), "mtls detect output folders (or their *.detections.csv)", metavar="DIR"),
    SharedOption(("--trees",), "known trunk positions: a CSV with columns x_m, y_m (UTM)", metavar="CSV"),
    SharedOption(("--labels",), "the labelled clouds of mtls detect (*.labels.las): the files (LAS), or what "
                 "detect writes in them (FORM: candidates or all)", metavars=("LAS", "FORM")),
    SharedOption(("--cloud",), "the georeferenced row the trees are found in", metavar="CLOUD"),
    SharedOption(("--model",), "a calibrated detector from mtls train (a .skops file)", metavar="MODEL"),
    SharedOption(("--sensor",), "the LiDAR of a Velodyne recording: auto (from its packets) or vlp16, puck-lite, "
                 "puck-hi-res, hdl32e, vlp32c, vls128 (for packets that do not say, or to decode as another model)",
                 metavar="SENSOR"),
    SharedOption(("--calibration",), "a VeloView calibration XML of the Velodyne sensor: its laser table replaces "
                 "the manual's", metavar="XML"),
    SharedOption(("--metadata",), "the metadata JSON of an Ouster pcap (default: X.json beside X.pcap)",
                 metavar="JSON"),
)


def add_sensor_options(p: argparse.ArgumentParser) -> None:
    """``--sensor`` and ``--calibration``: how a Velodyne recording is decoded
    (:func:`mtls.io.velodyne.decode_velodyne`); ``--metadata``: an Ouster's metadata JSON (:mod:`mtls.io.ouster`)."""
    add_shared(p, "--sensor", default="auto")
    add_shared(p, "--calibration", default=None)
    add_shared(p, "--metadata", default=None)


def recording_options(args: argparse.Namespace) -> dict[str, Any]:
    """The reader options ``--sensor``, ``--calibration`` and ``--metadata`` give (empty when none is given)."""
    out: dict[str, Any] = {}
    if getattr(args, "metadata", None):
        out["metadata"] = args.metadata
    if getattr(args, "sensor", "auto") != "auto":
        out["sensor"] = args.sensor
    if getattr(args, "calibration", None):
        out["calibration"] = args.calibration
    return out


class _Deprecated(argparse.Action):
    """A hidden old spelling: does what the new option does and records the rename for a warning."""

    def __init__(self, option_strings: list[str], dest: str, *, target: argparse.Action, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=target.nargs, const=target.const,
                         type=target.type,  # type: ignore[arg-type]  # typeshed's Action.type admits a str, __init__ not
                         choices=target.choices, default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        self.target = target

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        note_deprecated(namespace, f"{option_string} is deprecated and goes in the next release: use "
                                   f"{max(self.target.option_strings, key=len)}")
        self.target(parser, namespace, values, option_string)


def note_deprecated(namespace: argparse.Namespace, message: str) -> None:
    """Record a deprecation on the parsed arguments (main logs it once logging is set up)."""
    namespace._deprecated = [*getattr(namespace, "_deprecated", []), message]


class _Words(argparse._StoreAction):
    """Store a :func:`seconds_or_word` value, refusing a word the command does not take."""

    def __init__(self, *args: Any, words: tuple[str, ...] = (), **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.words = words

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        if isinstance(values, str) and values not in self.words:
            allowed = " or ".join(["seconds", *(repr(w) for w in self.words)])
            parser.error(f"argument {option_string}: expected {allowed}; got {values!r}")
        super().__call__(parser, namespace, values, option_string)


def add_shared(p: argparse.ArgumentParser | argparse._ArgumentGroup, name: str, *, help: str | None = None,
               metavar: str | tuple[str, ...] | None = None, words: tuple[str, ...] | None = None,
               **kwargs: Any) -> argparse.Action:
    """Add the shared option ``name`` as :data:`SHARED_OPTIONS` defines it (and its deprecated spellings).

    ``help`` gives the command's own wording (default: the table's meaning); ``metavar`` picks one of the
    table's ``metavars`` (``-o``: FILE or OUTDIR); ``words`` (``--time-offset``) are the words accepted besides
    seconds (None: any, the command checks them); ``kwargs`` are argparse's (nargs, default, required,
    choices, const).
    """
    spec = SHARED_OPTIONS[name]
    allowed = spec.metavars or (spec.metavar,)
    if metavar is not None and metavar not in allowed:
        raise ValueError(f"{name}: metavar {metavar!r} is not the table's {allowed}")
    action_cls = kwargs.pop("action", spec.action)
    custom_store = isinstance(action_cls, type) and issubclass(action_cls, argparse._StoreAction)  # a store that checks
    if kwargs.pop("type", spec.type) is not spec.type or (action_cls != spec.action and not custom_store):
        raise ValueError(f"{name}: the table gives its type and action")
    if spec.action:
        kwargs["action"] = spec.action
    else:
        kwargs["type"] = spec.type
        kwargs["metavar"] = metavar or spec.metavar
        if words is not None:
            kwargs.update(action=_Words, words=words)
        elif custom_store:
            kwargs["action"] = action_cls
    action = p.add_argument(*spec.flags, help=help or spec.meaning, **kwargs)
    action.shared = name  # type: ignore[attr-defined]  # the option table test checks it
    for old in spec.deprecated:
        add_deprecated(p, old, action)
    return action


def add_deprecated(p: argparse.ArgumentParser | argparse._ArgumentGroup, old: str,
                   target: argparse.Action) -> argparse.Action:
    """Accept ``old`` (hidden from ``--help``) as the spelling of ``target`` for one more release, with a warning."""
    return p.add_argument(old, dest=target.dest, action=_Deprecated, target=target)

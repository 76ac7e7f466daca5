"""``mtls steps CLOUD --truth BOXES``: the per-step table (S, S+M1..M3, with and without FPr), with times."""

from __future__ import annotations

import argparse

from mtls.cli.options import add_reflectance_options, add_shared, note_deprecated, reflectance_options
from mtls.pipeline.evaluate import EVALUATE_DEFAULTS

HELP = "per-step detection table (Table 2 of the paper)"


class _Markdown(argparse._StoreAction):
    """``--markdown FILE``; a bare ``--markdown`` (mtls 0.x: print the table as Markdown) is ``-``, deprecated."""

    def __call__(self, parser, namespace, values, option_string=None):
        if values is None:
            note_deprecated(namespace, "--markdown without FILE is deprecated and goes in the next release: give "
                                       "--markdown FILE, or --markdown - to print the table as Markdown")
            values = "-"
        super().__call__(parser, namespace, values, option_string)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("steps", help=HELP, description=__doc__)
    p.add_argument("clouds", nargs="+", metavar="CLOUD",
                   help="clouds with reflectance (%%): files, folders or glob patterns")
    add_shared(p, "--truth", required=True, nargs="+", metavar="BOXES",
                  help="boxes CSV or LFuji-air ground-truth folder: one for all inputs, one per input, or a folder "
                       "of <stem>.csv files matched to the inputs by stem")
    add_shared(p, "--recursive", action="store_true", help="search input folders through their subfolders")
    add_shared(p, "--config", default=None, metavar="TOML", help="TOML with a [detect] table (default Table A1)")
    add_shared(p, "--out", default=None, metavar="FILE", help="also write the rows to this JSON file")
    add_shared(p, "--markdown", default=None, nargs="?", const=None, action=_Markdown,
               help="also write the table as Markdown to FILE ('-': print it instead of the plain table)")
    add_shared(p, "--min-truth-points", type=int, default=EVALUATE_DEFAULTS["min_truth_points"], metavar="N",
                  help="leave out the truth boxes holding fewer than N of the cloud's points (as a pipeline's "
                       "[evaluate] min_truth_points; default %(default)s: every box counts)")
    add_reflectance_options(p)
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.cli.options import run_inputs
    from mtls.cli.status import StageStatus
    from mtls.errors import UsageError
    from mtls.evaluate.steps import format_step_table
    from mtls.params import DetectionParams, detection_params_from_toml
    from mtls.pipeline.inputs import CLOUD_EXTENSIONS, expand_inputs, match_truth
    from mtls.pipeline.steps import steps_file, write_steps

    markdown_file = args.markdown if args.markdown not in (None, "-") else None
    if markdown_file and markdown_file.lower().endswith(CLOUD_EXTENSIONS):  # `--markdown CLOUD...` took a cloud
        raise UsageError(f"--markdown FILE writes Markdown; {markdown_file!r} looks like a cloud: put --markdown "
                         f"FILE after the clouds")
    params = detection_params_from_toml(args.config) if args.config else DetectionParams()
    inputs = expand_inputs(args.clouds, recursive=args.recursive)
    truths = dict(zip(map(str, inputs), match_truth(inputs, args.truth)))
    results = {}

    def one(path) -> None:
        with StageStatus("steps", quiet=args.quiet > 0 or len(inputs) > 1) as status:
            rows = steps_file(path, truths[str(path)], params, min_truth_points=args.min_truth_points,
                              reflectance=reflectance_options(args), progress=status)
        if len(inputs) > 1:
            print(path)
        print(format_step_table(rows, markdown=args.markdown == "-"), flush=True)
        results[str(path)] = rows

    code = run_inputs(inputs, one, desc="steps", quiet=args.quiet > 0)
    if args.out and results:
        write_steps(args.out, next(iter(results.values())) if len(inputs) == 1 else results)
    if markdown_file and results:
        from mtls.io.atomic import atomic_path

        tables = [format_step_table(rows, markdown=True) for rows in results.values()]
        if len(inputs) > 1:
            tables = [f"## {path}\n\n{table}" for path, table in zip(results, tables, strict=True)]
        with atomic_path(markdown_file) as tmp:
            tmp.write_text("\n\n".join(tables) + "\n", encoding="utf-8")
    return code

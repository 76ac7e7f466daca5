"""``mtls labels expand LABELS -o FULL.las``: a labels file of ``mtls detect`` as the full copy of its cloud.

``mtls detect`` writes ``<stem>.labels.las`` with the points past the reflectance threshold only, each with its
``source_index`` into the input cloud (whose path and SHA-256 the file records). ``expand`` writes every point
of that cloud with its ``detection_id`` (-1 for none): the same bytes as ``mtls detect --labels all``. The
source cloud is found by its recorded path (or ``--source``) and must be unchanged (its SHA-256).
"""

from __future__ import annotations

import argparse

from mtls.cli.options import add_shared

HELP = "expand mtls detect's labels into the full labelled copy of the cloud"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("labels", help=HELP, description=__doc__)
    p.add_argument("action", choices=("expand",), help="expand: write the full copy")
    p.add_argument("labels", metavar="LABELS", help="a <stem>.labels.las of mtls detect (its candidates form)")
    add_shared(p, "--out", required=True, metavar="FILE", help="the full copy to write (.las, or .laz compressed)")
    p.add_argument("--source", default=None, metavar="CLOUD",
                   help="the source cloud, instead of the path LABELS records (it must have the recorded SHA-256)")
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.io.labels import expand_labels

    expand_labels(args.labels, args.out, source=args.source)
    return 0

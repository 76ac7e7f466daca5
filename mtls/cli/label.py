"""``mtls label CLOUD --detections DIR -o LABELS_DIR``: review the detections and label fruit in the browser.

Starts a local web application on 127.0.0.1 (``--port N``, default a free port) and prints its address, with
a random token that every request must carry; it opens the address in your browser unless ``--no-browser``.
The page shows one detection at a time (a 0.5 m crop of the cloud coloured by reflectance, the detection's
points highlighted, rotatable), its box and features; keys: a accept, r reject, s split (2, 3, 4: into that
many fruit), m merge with the neighbour, arrows and PageUp/PageDown nudge the selected box, + and - resize
it, u undo, click a point to add a fruit there, f look for misses. With ``--model`` (a model of mtls
train) the most uncertain detections come first, with the model's probability; without, along the row.

Every action is appended at once to LABELS_DIR/journal.jsonl (fsynced): stop the server at any time (Ctrl-C)
and run the same command again to go on where you stopped. Whenever you pause (a second after the last action),
save, or stop the server, LABELS_DIR gets boxes.csv (what mtls evaluate --truth, steps, sweep and train read),
ground_truth/<stem>/ (an LFuji-air ground-truth folder), reviewed.csv (every detection with its status) and
label.json. ``--export`` writes them from the journal
without starting the server.
"""

from __future__ import annotations

import argparse

from mtls.cli.options import add_shared

HELP = "review detections and label fruit in the browser (a local web page)"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("label", help=HELP, description=__doc__)
    p.add_argument("cloud", metavar="CLOUD", help="the cloud to label (the one mtls detect read)")
    add_shared(p, "--detections", required=True, metavar="DIR",
               help="mtls detect's output folder for CLOUD (its <stem>.labels.las), or that file")
    add_shared(p, "--out", required=True, metavar="OUTDIR",
               help="the labels folder (created): journal.jsonl, boxes.csv, ground_truth/, reviewed.csv, label.json")
    add_shared(p, "--model", default=None, metavar="MODEL",
               help="a calibrated detector from mtls train: its probability per detection, the most uncertain first")
    p.add_argument("--port", type=int, default=0, metavar="N", help="the port on 127.0.0.1 (default: a free one)")
    p.add_argument("--no-browser", action="store_true", help="only serve: do not open a browser")
    p.add_argument("--export", action="store_true",
                   help="write boxes.csv, ground_truth/, reviewed.csv and label.json from the journal and stop "
                        "(no server)")
    return p


def run(args: argparse.Namespace) -> int:
    from mtls.errors import UsageError
    from mtls.label.session import Session

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must be 0-65535; got {args.port}")
    session = Session(args.cloud, args.detections, args.out, model=args.model)
    try:
        st = session.state
        if args.export:
            session.save()
            print(f"{args.out}: {len(st.fruit)} fruit, {st.reviewed} of {len(st.order)} detections reviewed "
                  f"(revision {st.revision})")
            return 0
        from mtls.label.server import bind, new_token, serve

        sock = bind(args.port)
        token = new_token()
        url = f"http://127.0.0.1:{sock.getsockname()[1]}/?token={token}"
        print(f"mtls label: {st.reviewed} of {len(st.order)} detections reviewed, {len(st.fruit)} fruit; open "
              f"{url}", flush=True)
        print("mtls label: Ctrl-C stops the server (every action is already saved)", flush=True)
        if not args.no_browser:
            _open_browser(url)
        serve(session, sock, token)
        return 0
    finally:
        session.close()


def _open_browser(url: str) -> None:
    """Open ``url`` in the user's browser when there is one (nothing happens otherwise)."""
    import logging
    import threading
    import webbrowser

    def go() -> None:
        try:
            webbrowser.get().open(url)
        except webbrowser.Error:
            logging.getLogger("mtls.cli").info("no browser found: open the address above yourself")

    threading.Thread(target=go, daemon=True).start()

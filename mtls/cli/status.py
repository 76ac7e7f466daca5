"""The stage a long command is in: a live line on a terminal, log lines otherwise.

On a terminal, :class:`StageStatus` keeps one tqdm line on stderr, ``mtls detect: row.las: dbscan
[00:12]``, redrawn twice a second by a background thread, so a step that takes minutes (decoding
a long recording, the outlier removal on a row) still shows that it runs and for how long. Not on
a terminal (a log file, CI, a pipe), each new stage is one INFO log line instead (shown with
``-v``), and nothing is redrawn. ``-q`` silences both.
"""

from __future__ import annotations

import io
import logging
import os
import sys
import threading
import time
from typing import Any, TextIO

__all__ = ["StageStatus"]

log = logging.getLogger("mtls.progress")


class StageStatus:
    """Report stages by calling the instance with the stage's name; use it as a context manager."""

    def __init__(self, command: str, *, quiet: bool = False, stream: TextIO | None = None,
                 refresh_s: float = 0.5) -> None:
        self.command = command
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.live = not quiet and self.stream.isatty()
        self.refresh_s = refresh_s
        self._bar: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._since = time.perf_counter()

    def __enter__(self) -> StageStatus:
        if self.live:
            import shutil

            from tqdm import tqdm

            try:  # a terminal that reports no size (a bare pty) would make tqdm draw nothing
                size = os.get_terminal_size(self.stream.fileno())
            except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
                size = os.terminal_size((0, 0))
            fallback = shutil.get_terminal_size((100, 24))
            self._bar = tqdm(total=None, desc=f"mtls {self.command}", bar_format="{desc} [{elapsed}]",
                             file=self.stream, leave=False, ncols=size.columns or fallback.columns or 100,
                             nrows=size.lines or fallback.lines or 24)
            self._thread = threading.Thread(target=self._tick, name="mtls-status", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self._bar is not None:
            self._bar.close()

    def _tick(self) -> None:
        while not self._stop.wait(self.refresh_s):
            with self._lock:
                self._bar.refresh()

    def __call__(self, stage: str) -> None:
        """Enter a new stage."""
        if self.quiet:
            return
        now = time.perf_counter()
        if self._bar is not None:
            with self._lock:
                self._bar.set_description_str(f"mtls {self.command}: {stage}", refresh=True)
        else:
            log.info("%s: %s (%.1f s since the last stage)", self.command, stage, now - self._since)
        self._since = now

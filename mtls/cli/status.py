"""The stage a long command is in: a live line on a terminal, log lines otherwise.

On a terminal, :class:`StageStatus` keeps one tqdm line on stderr, ``mtls detect: row.las: dbscan
[00:12]``, redrawn twice a second by a background thread, so a step that takes minutes (decoding
a long recording, the outlier removal on a row) still shows that it runs and for how long. Not on
a terminal (a log file, CI, a pipe), each new stage is one INFO log line instead (shown with
``-v``), and nothing is redrawn. ``-q`` silences both.

A stage whose name holds a count, ``side 1: 120,000 / 480,000 rays``, gets an estimate of the time left
(``ETA 0:42``) from the rate since the first count of that stage; the library reports plain strings
(``Callable[[str], None]``), so every ``progress=`` callback of the package can be drawn here.
"""

from __future__ import annotations

import io
import logging
import os
import re
import sys
import threading
import time
from typing import Any, TextIO

__all__ = ["StageStatus"]

log = logging.getLogger("mtls.progress")

#: a count in a stage's name, ``12 / 40`` or ``1,200 / 48,000``
_COUNT = re.compile(r"(\d[\d,]*) / (\d[\d,]*)")


def _eta(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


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
        self._logged: str | None = None
        self._counted: tuple[str, float, int] | None = None  # (the stage without its count, when, done then)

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
            text = f"mtls {self.command}: {stage}{self._left(stage, now)}"
            with self._lock:
                self._bar.set_description_str(text, refresh=True)
        else:
            key = _COUNT.sub("#", stage)
            if key == self._logged:  # a counted stage is logged as it starts, not at every count
                return
            self._logged = key
            log.info("%s: %s (%.1f s since the last stage)", self.command, stage, now - self._since)
        self._since = now

    def _left(self, stage: str, now: float) -> str:
        """`` ETA m:ss`` for a counted stage seen before (its rate so far), else nothing."""
        m = _COUNT.search(stage)
        if m is None:
            self._counted = None
            return ""
        done, total = (int(g.replace(",", "")) for g in m.groups())
        key = _COUNT.sub("#", stage)
        if self._counted is None or self._counted[0] != key or done < self._counted[2]:
            self._counted = (key, now, done)
            return ""
        _, t0, done0 = self._counted
        if done <= done0 or now <= t0 or done >= total:
            return ""
        return f" ETA {_eta((total - done) * (now - t0) / (done - done0))}"

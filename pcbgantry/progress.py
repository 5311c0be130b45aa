"""A small progress bar on stderr for long work (reading a large board, planning, streaming).

Shown only when stderr is a terminal (or ``force=True``); ``--quiet`` turns it off. Work tells it
how far it got (``set``, ``advance``: the readers report the bytes they have consumed every
megabyte or so); it redraws the line in place (``\r``) at most ten times a second, so it costs
nothing on hot paths.
"""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, enabled: bool = True, stream=None, force: bool = False, interval: float = 0.1):
        """``interval``: the least time between two redraws (s)."""
        self.stream = stream or sys.stderr
        self.interval = interval
        self.enabled = enabled and (force or getattr(self.stream, "isatty", lambda: False)())
        self._label = ""
        self._total = 0.0
        self._done = 0.0
        self._last = 0.0
        self._unit = ""
        self._t0 = time.monotonic()

    def stage(self, label: str, total: float = 0.0, unit: str = "") -> "Progress":
        """Start a stage; ``total`` > 0 shows a bar, 0 just the label. ``unit`` "bytes" shows
        the amount done and the total in MB beside the bar."""
        self.finish()
        self._label, self._total, self._done, self._unit = label, float(total), 0.0, unit
        self._t0 = time.monotonic()
        self._draw(force=True)
        return self

    def advance(self, n: float = 1.0) -> None:
        self._done += n
        self._draw()

    def set(self, done: float) -> None:
        self._done = done
        self._draw()

    def finish(self, complete: bool = True) -> None:
        """End the stage's line: at 100 percent, or (``complete=False``, work that stopped short)
        where it got to."""
        if self.enabled and self._label:
            if complete:
                self._done = self._total
            self._draw(force=True, end=True)
        self._label = ""

    def _draw(self, force: bool = False, end: bool = False) -> None:
        if not self.enabled or not self._label:
            return
        now = time.monotonic()
        if not force and now - self._last < self.interval:
            return
        self._last = now
        el = now - self._t0
        if self._total > 0:
            frac = min(1.0, self._done / self._total)
            bar = "#" * int(frac * 30)
            text = f"\r{self._label:<22} [{bar:<30}] {frac * 100:5.1f}% {el:6.1f}s"
            if self._unit == "bytes":
                text += f" {min(self._done, self._total) / 1e6:8.1f}/{self._total / 1e6:.1f} MB"
        else:
            text = f"\r{self._label:<22} {el:6.1f}s"
        self.stream.write(text + ("\n" if end else ""))
        self.stream.flush()


def null_progress() -> Progress:
    return Progress(enabled=False)

"""Progress of long commands on stderr: a live bar on a terminal, rate-limited lines otherwise.

On a terminal the bar is redrawn in place at most every 0.2 s. When stderr is a file or a pipe
(CI, ``2> log``, ``nohup``) a full line is written at most every ``line_every_s`` (10 s by
default), so a log shows that a long job is alive without filling up; a job that ends before
the first line prints nothing.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """``with Progress("sim") as p: p(0.5)`` reports 50 % of the work done.

    Args:
        label: what is running, e.g. ``sim`` or ``diagnose: fitting``.
        enabled: False silences it.
        stream: where it writes (default stderr).
        tty: live bar (True) or rate-limited lines (False); default: whether ``stream`` is a
            terminal.
        line_every_s: the least time between two lines when not on a terminal [s].
        clock: monotonic time in seconds (injected by tests).

    """

    def __init__(self, label: str, enabled: bool = True, *, stream: TextIO | None = None,
                 tty: bool | None = None, line_every_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.label = label
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)()) if tty is None else tty
        self.interval_s = 0.2 if self.tty else line_every_s
        self.clock = clock
        self.t0 = clock()
        self._last = self.t0
        self._fraction = 0.0
        self.lines = 0
        """Lines (or redraws) written so far."""

    def _text(self, fraction: float, note: str) -> str:
        el = self.clock() - self.t0
        eta = el / fraction * (1 - fraction) if fraction > 0 else 0.0
        bar = "#" * int(20 * fraction)
        return (f"{self.label} [{bar:<20}] {100 * fraction:3.0f}% | {el:5.1f} s | "
                f"eta {eta:4.0f} s {note}").rstrip()

    def __call__(self, fraction: float, note: str = "") -> None:
        """Report ``fraction`` (0..1) of the work done, with an optional note."""
        if not self.enabled:
            return
        self._fraction = fraction
        now = self.clock()
        if fraction < 1.0 and now - self._last < self.interval_s:
            return
        if fraction >= 1.0 and not self.tty and self.lines == 0:
            return  # finished before the first line was due: nothing to say
        self._last = now
        self.lines += 1
        if self.tty:
            self.stream.write(f"\r{self._text(fraction, note)}   ")
        else:
            self.stream.write(self._text(fraction, note) + "\n")
        self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        if not self.enabled or self.lines == 0:
            return
        if self.tty:
            self.stream.write("\n")
        elif self._fraction < 1.0 and exc[0] is None:
            self.stream.write(f"{self.label} done in {self.clock() - self.t0:.1f} s\n")
        self.stream.flush()

"""A minimal progress line on stderr for long commands (silent when stderr is not a tty)."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """``with Progress("sim") as p: p(0.5)`` prints ``sim  50% | eta 3 s``."""

    def __init__(self, label: str, enabled: bool | None = None) -> None:
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.t0 = time.monotonic()
        self._last = -1.0

    def __call__(self, fraction: float, note: str = "") -> None:
        """Report ``fraction`` (0..1) done."""
        if not self.enabled:
            return
        now = time.monotonic()
        if fraction < 1.0 and now - self._last < 0.2:
            return
        self._last = now
        el = now - self.t0
        eta = el / fraction * (1 - fraction) if fraction > 0 else 0.0
        bar = "#" * int(20 * fraction)
        sys.stderr.write(f"\r{self.label} [{bar:<20}] {100 * fraction:3.0f}% | "
                         f"{el:5.1f} s | eta {eta:4.0f} s {note}   ")
        sys.stderr.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()

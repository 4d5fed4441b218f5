"""Time sources of the loop: nanoseconds of a monotonic clock, injected everywhere.

The runtime, the drivers that have no clock of their own (CAN servos) and the bring-up tools all
take their time from one :class:`Clock`. :class:`MonotonicClock` is the machine's
(``time.perf_counter_ns``), :class:`FakeClock` advances only when told to, so tests and the
offline studies never sleep.
"""

from __future__ import annotations

import time
from typing import Protocol

from hopper_rt.core.errors import OptionError

__all__ = ["Clock", "MonotonicClock", "FakeClock"]


class Clock(Protocol):
    """Time source of the loop (nanoseconds, monotonic).

    Attributes:
        virtual: time moves only when the loop waits (a fake clock): as fast as possible, the
            loop still steps it one period a tick, so whatever reads it sees the run's time.

    """

    virtual: bool

    def now_ns(self) -> int:
        """Return the current time [ns]."""
        ...

    def sleep_until(self, deadline_ns: int) -> None:
        """Return at (or just after) ``deadline_ns``."""
        ...


class MonotonicClock:
    """``time.perf_counter_ns``; waits by spinning, or by sleeping and then spinning.

    Args:
        wait: ``"spin"`` busy-waits to every deadline: the loop's CPU never goes idle. On a
            virtual machine that halves the compute tail and removes most missed deadlines (a
            vCPU that halts between ticks wakes up late and runs the next tick cold; ``hopper
            bench`` measures both). It costs one core at 100 %, which the loop owns (pinned).
            ``"sleep"`` sleeps to ``spin_ns`` before the deadline, then spins (saves the core).
        spin_ns: with ``wait="sleep"``, spin this long before the deadline (OS sleep jitter).

    """

    virtual = False

    def __init__(self, wait: str = "spin", spin_ns: int = 200_000) -> None:
        if wait not in ("spin", "sleep"):
            raise OptionError(f"wait must be 'spin' or 'sleep', not {wait!r}")
        self.wait = wait
        self.spin_ns = spin_ns

    def now_ns(self) -> int:
        """Return the current time [ns]."""
        return time.perf_counter_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        """Return at ``deadline_ns`` (spinning; with ``wait="sleep"``, sleeping first)."""
        now = time.perf_counter_ns
        if self.wait == "sleep":
            remaining = deadline_ns - now() - self.spin_ns
            if remaining > 0:
                time.sleep(remaining * 1e-9)
        while now() < deadline_ns:
            pass


class FakeClock:
    """A clock for tests: time advances only by sleeping or by :meth:`advance`."""

    virtual = True

    def __init__(self, start_ns: int = 0) -> None:
        self.t = start_ns

    def now_ns(self) -> int:
        """Return the current fake time [ns]."""
        return self.t

    def sleep_until(self, deadline_ns: int) -> None:
        """Jump to the deadline (if in the future)."""
        self.t = max(self.t, deadline_ns)

    def advance(self, dt_ns: int) -> None:
        """Let time pass (simulated work)."""
        self.t += dt_ns

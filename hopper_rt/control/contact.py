"""Stance or flight from the foot's contact switches, robust to bounce and to a foot that lifts.

The rig's three switches bounce for a few milliseconds at every touchdown and take-off, a
compliant foot can lose contact for a few milliseconds while the leg still pushes (another
engine's soft contact lets the foot drift out under the leg's centripetal acceleration), and a
stiff landing can throw the foot off the ground for a few tens of milliseconds. None of these is
a take-off. :class:`ContactDebounce` turns the raw "any switch closed" signal into a stance flag:

- **stance -> flight** once the switches have been open for ``open_s`` without a break; the
  take-off is then dated back to the last closed sample (:attr:`ContactDebounce.takeoff_s`), so
  a ballistic prediction starts from the state where the foot really left;
- **flight -> stance** at the first closed sample, unless it comes within ``blank_s`` of the
  take-off (a bounce of the switches or of the foot, not a landing).

``mode = "raw"`` passes the switches through (the thesis's controller: the switch is the phase).
The estimators own one (they decide ``HeightEstimate.flight``); the controller's phase follows
their decision. :class:`ContactDebounce` is the reference of the compiled tick's
``ContactCore`` (``hopper_rt/core/_tick_estimator.hpp``, compared in
``tests/test_tick_estimator.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hopper_rt.core.config import field

__all__ = ["ContactGains", "ContactDebounce"]


@dataclass(frozen=True)
class ContactGains:
    """Contact-switch debounce (the ``[controller.contact]`` table).

    Attributes:
        mode: ``debounced`` (robust to bounce and to brief lift of the foot) or ``raw`` (the
            switches are the phase, as in the thesis).
        open_s: the switches must be open this long, without a break, for a take-off [s].
        blank_s: closures this soon after a take-off are bounces, not a landing [s].

    """

    mode: str = field("debounced", choices=("debounced", "raw"))
    open_s: float = field(0.03, unit="s", min=0.0, max=0.2)
    blank_s: float = field(0.05, unit="s", min=0.0, max=0.5)


class ContactDebounce:
    """The debounced stance flag (see the module docstring).

    Args:
        gains: the debounce settings.

    """

    def __init__(self, gains: ContactGains | None = None) -> None:
        self.gains = gains or ContactGains()
        self.raw = self.gains.mode == "raw"
        self.stance = True
        """The debounced state: the foot is on the ground."""
        self.touching = True
        """The raw switches at the last sample."""
        self.last_closed_s = 0.0
        """Time of the last sample with a closed switch [s]."""
        self.takeoff_s = -math.inf
        """Time of the last take-off, dated back to the last closed sample [s]."""

    def reset(self, contact: bool, t_s: float = 0.0) -> None:
        """Start in stance (``contact``) or in flight, at ``t_s``."""
        self.stance = self.touching = contact
        self.last_closed_s = t_s
        self.takeoff_s = -math.inf

    def update(self, t_s: float, closed: bool) -> bool:
        """One sample of the switches at ``t_s`` [s]; returns the stance flag."""
        self.touching = closed
        if self.raw:
            if self.stance and not closed:
                self.takeoff_s = t_s
            self.stance = closed
        elif self.stance:
            if not closed and t_s - self.last_closed_s >= self.gains.open_s:
                self.stance = False
                self.takeoff_s = self.last_closed_s
        elif closed and t_s - self.takeoff_s >= self.gains.blank_s:
            self.stance = True
        if closed:
            self.last_closed_s = t_s
        return self.stance

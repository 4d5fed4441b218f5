"""Hip-height estimation: the rig has no linear encoder.

In stance the hip height follows from the joint angles (the foot is on the ground); in flight it
must be predicted. :class:`BallisticEstimator` is the thesis's baseline (free fall from the
lift-off state, thesis 4.1.2). The Kalman estimator of the runtime implements the same
:class:`HeightEstimator` interface.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

from hopper_rt.control.contact import ContactDebounce, ContactGains

__all__ = ["HeightEstimate", "HeightEstimator", "BallisticEstimator", "LegKinematics"]


@dataclass
class LegKinematics:
    """Per-tick leg kinematics from the measured joints (filled in place).

    Attributes:
        height_m: hip height above the foot, l_upp cos q_hip + l_low cos(q_hip + q_knee).
        vy_m_s: hip vertical velocity if the foot is fixed (thesis eq. 3.3).
        foot_x_m: foot x relative to the hip.
        foot_vx_m_s: foot x velocity relative to the hip.
        com_offset_m, com_rate_m_s: centre of mass height above the hip axis and its rate
            (Pinocchio), for estimators that propagate the centre of mass in flight.

    """

    height_m: float = 0.0
    vy_m_s: float = 0.0
    foot_x_m: float = 0.0
    foot_vx_m_s: float = 0.0
    com_offset_m: float = 0.0
    """Height of the whole robot's centre of mass above the hip axis (negative: below)."""
    com_rate_m_s: float = 0.0
    """Its rate of change from the joint velocities."""


@dataclass
class HeightEstimate:
    """The estimator's output (filled in place each tick).

    Attributes:
        y_m: hip height above the ground.
        dy_m_s: hip vertical velocity.
        var_y: variance of ``y_m`` [m^2] (0 for the ballistic estimator in stance).
        last_apex_m: apex height of the last completed flight (NaN before the first).
        flight: the estimator believes the robot is in flight.
        var_dy: variance of ``dy_m_s`` [m^2/s^2] (0 for the ballistic estimator).
        rail_friction_n_s_m: the estimator's rail viscous friction [N s/m] (NaN if it does not
            estimate one).

    """

    y_m: float = 0.0
    dy_m_s: float = 0.0
    var_y: float = 0.0
    last_apex_m: float = math.nan
    flight: bool = False
    var_dy: float = 0.0
    rail_friction_n_s_m: float = math.nan


class HeightEstimator(ABC):
    """Interface of the height estimators."""

    def __init__(self) -> None:
        self.estimate = HeightEstimate()

    @abstractmethod
    def reset(self, y_m: float, contact: bool) -> None:
        """Start from a known height."""

    @abstractmethod
    def update(self, t_s: float, contact: bool, kin: LegKinematics) -> HeightEstimate:
        """One tick: the measured contact and leg kinematics in, the estimate out."""


class BallisticEstimator(HeightEstimator):
    """Thesis baseline: kinematics in stance, y0 + v0 t - g t^2 / 2 in flight.

    Stance and flight are the :class:`~hopper_rt.control.contact.ContactDebounce` decision on
    the switches. While a debounced stance's switches are open (a bounce, a foot that lifted
    briefly) the height is predicted ballistically from the last closed sample, and a flight
    starts from that sample: where the foot really left.

    Args:
        gravity_m_s2: gravitational acceleration.
        ground_height_m: height of the surface the foot stands on (a trampoline's top).
        contact: the switch debounce (default :class:`~hopper_rt.control.contact.ContactGains`).

    """

    def __init__(self, gravity_m_s2: float = 9.81, ground_height_m: float = 0.0,
                 contact: ContactGains | None = None) -> None:
        super().__init__()
        self.g = gravity_m_s2
        self.ground = ground_height_m
        self.contact = ContactDebounce(contact)
        self._t0 = 0.0
        self._y0 = 0.0
        self._v0 = 0.0
        self._peak = -math.inf
        self._flight = False

    def reset(self, y_m: float, contact: bool) -> None:
        """Start from height ``y_m`` (at rest)."""
        e = self.estimate
        e.y_m, e.dy_m_s, e.var_y, e.last_apex_m, e.flight = y_m, 0.0, 0.0, math.nan, not contact
        self._flight = not contact
        self.contact.reset(contact)
        self._y0, self._v0, self._t0 = y_m, 0.0, 0.0
        self._peak = y_m

    def update(self, t_s: float, contact: bool, kin: LegKinematics) -> HeightEstimate:
        """See :meth:`HeightEstimator.update` (``contact``: the raw switches)."""
        e = self.estimate
        stance = self.contact.update(t_s, contact)
        if stance:
            if self._flight:  # touchdown: close the flight
                t_apex = self._v0 / self.g
                if 0.0 < t_apex < t_s - self._t0:  # the flight passed its apex
                    e.last_apex_m = self._y0 + self._v0 ** 2 / (2.0 * self.g)
                else:
                    e.last_apex_m = self._peak
            self._flight = False
        elif not self._flight:  # lift-off (from the last closed sample)
            self._flight = True
            self._peak = -math.inf
        if stance and contact:
            e.y_m = self.ground + kin.height_m
            e.dy_m_s = kin.vy_m_s
            self._y0, self._v0, self._t0 = e.y_m, e.dy_m_s, t_s
        else:
            dt = t_s - self._t0
            e.y_m = self._y0 + self._v0 * dt - 0.5 * self.g * dt * dt
            e.dy_m_s = self._v0 - self.g * dt
            if self._flight and e.y_m > self._peak:
                self._peak = e.y_m
        e.flight = self._flight
        return e

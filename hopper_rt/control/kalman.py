"""Kalman height estimator (filterpy): the rail has no encoder.

State ``x = (y_c, ydot_c, beta)``: height of the centre of mass [m], its vertical velocity
[m/s] and the rail's viscous friction per unit mass ``beta = b_rail / m`` [1/s] (a slowly
varying bias worth estimating: it is what makes the ballistic baseline overestimate every apex).
The centre of mass, not the hip, is what flies ballistically: after take-off the legs swing to
the flight angle and pull the hip around (the hip = centre of mass - its offset c(q), known from
the joint angles through Pinocchio).

- **Flight** (debounced contact open): extended-Kalman prediction through
  ``yddot_c = -g - beta (ydot_c - cdot)`` (friction acts on the rail speed); no measurement.
- **Stance**: the kinematic hip height and vertical velocity (thesis eqs. 3.2, 3.3) are measured
  (``H = [I2 0]``); the ground force is unknown, so the velocity's process noise is large.
- At every touchdown the innovation between the predicted and the kinematic state carries the
  information on ``beta`` (through the prediction's cross-covariance), so the filter learns the
  rail friction over the first few jumps.
- Contact switches are debounced by :class:`~hopper_rt.control.contact.ContactDebounce`
  (the controller config's ``[controller.contact]``).

The last apex is the maximum of the predicted height in the flight that just ended.

This class is the reference of the compiled tick's ``KalmanCore``
(``hopper_rt/core/_tick_estimator.hpp``): a change here must be made there too;
``tests/test_tick_estimator.py`` compares both on every path.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from hopper_rt.control.contact import ContactDebounce, ContactGains
from hopper_rt.control.estimator import HeightEstimate, HeightEstimator, LegKinematics
from hopper_rt.core.model import HopperModel

__all__ = ["KalmanHeightEstimator"]


class _RailEKF(ExtendedKalmanFilter):
    """EKF whose prediction integrates the flight dynamics exactly over one period."""

    def __init__(self, g: float) -> None:
        super().__init__(dim_x=3, dim_z=2)
        self.g = g
        self.dt = 1e-3
        self.flight = False
        self.ballistic = False
        self.cdot = 0.0

    def predict_x(self, u: object = 0) -> None:
        y, v, beta = self.x[0, 0], self.x[1, 0], self.x[2, 0]
        dt = self.dt
        if self.ballistic:
            a = -self.g - beta * (v - self.cdot)
            self.x[0, 0] = y + v * dt + 0.5 * a * dt * dt
            self.x[1, 0] = v + a * dt
        else:
            self.x[0, 0] = y + v * dt


class KalmanHeightEstimator(HeightEstimator):
    """Extended Kalman filter on (height, velocity, rail friction per mass).

    Args:
        model: the robot model (gravity, mass for the initial friction guess).
        sigma_y_m: standard deviation of the kinematic height measurement.
        sigma_v_m_s: standard deviation of the kinematic velocity measurement.
        beta0_1_s: initial guess of b_rail / m (default: the robot file's rail friction).
        contact: the switch debounce (default
            :class:`~hopper_rt.control.contact.ContactGains`).
        period_s: the control period (the first prediction's step; later ones use the
            samples' time stamps).

    """

    def __init__(self, model: HopperModel, *, sigma_y_m: float = 2e-4, sigma_v_m_s: float = 0.01,
                 beta0_1_s: float | None = None, contact: ContactGains | None = None,
                 period_s: float = 1e-3) -> None:
        super().__init__()
        self.period_s = period_s
        self.g = model.gravity
        self.mass_kg = model.total_mass_kg
        if beta0_1_s is None:
            beta0_1_s = model.robot.effects.viscous_damping()[0] / model.total_mass_kg
        self.beta0 = beta0_1_s
        self.sigma_beta0 = 2.0 / model.total_mass_kg  # +-2 N s/m before the first landing
        self.kf = _RailEKF(self.g)
        self.kf.dt = period_s
        self.R = np.diag([sigma_y_m ** 2, sigma_v_m_s ** 2])
        self.contact = ContactDebounce(contact)
        self._z = np.zeros((2, 1))
        self._H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        self._H1 = self._H[:1]
        self._c0 = 0.0
        self.reset(0.8, True)

    def reset(self, y_m: float, contact: bool, com_offset_m: float = 0.0) -> None:
        """Start at rest with the hip at ``y_m`` (centre of mass ``com_offset_m`` above it)."""
        self._c0 = com_offset_m
        kf = self.kf
        kf.x = np.array([[y_m + self._c0], [0.0], [self.beta0]])
        kf.P = np.diag([1e-4, 1e-2, self.sigma_beta0 ** 2])
        kf.R = self.R
        self.contact.reset(contact)
        self._t: float | None = None
        self._peak = y_m
        kf.flight = not contact
        e = self.estimate
        e.y_m, e.dy_m_s, e.var_y, e.last_apex_m, e.flight = y_m, 0.0, 1e-4, math.nan, not contact
        e.var_dy, e.rail_friction_n_s_m = 1e-2, self.beta0 * self.mass_kg

    def update(self, t_s: float, contact: bool, kin: LegKinematics) -> HeightEstimate:
        """One tick (see the module docstring).

        Kinematics that are not finite (a NaN joint angle: the supervisor trips on it in the
        same tick) are no measurement: the filter holds its state and the estimate.
        """
        if not math.isfinite(kin.height_m + kin.vy_m_s + kin.com_offset_m + kin.com_rate_m_s):
            return self.estimate
        kf = self.kf
        dt = self.period_s if self._t is None else max(t_s - self._t, 1e-6)
        self._t = t_s
        was_flight = kf.flight
        c = self.contact.update(t_s, contact)
        kf.flight = not c
        # The switch opening is the end of the ground force: predict ballistically from that
        # tick (a debounced stance whose switch is open would otherwise add stance velocity
        # noise, and the flight would start with its speed unknown, so the touchdown's
        # innovation could not teach the filter the friction). A bounce of the switch costs
        # one ballistic tick, corrected by the next stance measurement.
        kf.ballistic = kf.flight or not contact
        kf.dt = dt
        # Jacobian of the prediction and process noise
        beta, v = kf.x[2, 0], kf.x[1, 0]
        kf.cdot = kin.com_rate_m_s
        vr = v - kin.com_rate_m_s
        if kf.ballistic:
            kf.F = np.array([[1.0, dt, -0.5 * vr * dt * dt],
                             [0.0, 1.0 - beta * dt, -vr * dt],
                             [0.0, 0.0, 1.0]])
            kf.Q = np.diag([1e-10, 1e-6 * dt, 1e-8 * dt])
        else:
            kf.F = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
            kf.Q = np.diag([1e-8, 400.0 * dt, 1e-9 * dt])
        kf.predict()
        e = self.estimate
        if not kf.flight:
            if was_flight:
                e.last_apex_m = self._peak
        if not kf.flight and was_flight:
            # Touchdown: the height is continuous through the impact, the velocity is not.
            # Learn from the height alone, then forget the velocity (the impulse changed it).
            kf.update(np.array([[kin.height_m + kin.com_offset_m]]), lambda x: self._H1,
                      lambda x: self._H1 @ x, R=self.R[:1, :1])
            kf.P[1, :] = 0.0
            kf.P[:, 1] = 0.0
            kf.P[1, 1] = 10.0
        elif not kf.flight and contact:  # the kinematics measure the height on the ground
            self._z[0, 0] = kin.height_m + kin.com_offset_m
            self._z[1, 0] = kin.vy_m_s + kin.com_rate_m_s
            kf.update(self._z, lambda x: self._H, lambda x: self._H @ x)
            kf.x[2, 0] = max(kf.x[2, 0], 0.0)  # friction cannot push
        y_hip = float(kf.x[0, 0]) - kin.com_offset_m
        if kf.flight:
            if not was_flight:
                self._peak = -math.inf
            if y_hip > self._peak:
                self._peak = y_hip
        e.y_m = y_hip
        e.dy_m_s = float(kf.x[1, 0]) - kin.com_rate_m_s
        e.var_y = float(kf.P[0, 0])
        e.var_dy = float(kf.P[1, 1])
        e.rail_friction_n_s_m = float(kf.x[2, 0]) * self.mass_kg
        e.flight = kf.flight
        return e

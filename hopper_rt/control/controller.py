"""Three-phase hopping controller (thesis chapter 4), one tick at a time.

Phases: ``IDLE`` (zero torque), ``STANDING`` (leg impedance to the start pose, no jumping),
``FLIGHT`` (joint PD to the flight angle), ``TOUCHDOWN`` (leg impedance towards the start angle
plus Cartesian foot impedance), ``LIFTOFF`` (energy shaping plus foot impedance), and ``SAFE``
(zero torque, forced by the safety supervisor; only :meth:`Controller.reset` leaves it).

Switching (thesis 4.1.3): the foot contact switch separates flight from stance; in stance the
hip vertical velocity from forward kinematics decides touchdown -> lift-off (the downward speed
has fallen below ``touchdown.velocity_threshold_m_s``).

Sign conventions. ``tau = S J^T f`` maps a force ``f`` that the foot exerts *on the ground* to
joint torques, with J the Pinocchio foot Jacobian (world x, y). The energy-shaping force
``F_step`` is the upward ground reaction the leg should produce, so ``f = (0, -F_step)``. The foot
offset ``e`` is the desired foot x relative to the hip, positive forward (towards the knee).

All state lives in :class:`ControllerState`; :meth:`Controller.update` is a function of the
measurement, the height estimate and that state, writing the torque into a preallocated array.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

from hopper_rt.control.config import ControllerConfig
from hopper_rt.control.estimator import HeightEstimate, LegKinematics
from hopper_rt.core.model import HopperModel
from hopper_rt.core.types import float_view

__all__ = ["Phase", "ControllerConfig", "ControllerState", "Controller"]


START_ANGLE_MARGIN_RAD = 0.1
"""Touchdown ends once the hip angle is this close to the start angle (or the hip rises)."""

def _inv2(A: np.ndarray) -> np.ndarray:
    """Inverse of a 2x2 matrix in closed form."""
    a, b, c, d = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
    det = a * d - b * c
    return np.array([[d, -b], [-c, a]]) / det


def _dot3(a: Sequence[float], b: Sequence[float]) -> float:
    """Dot product of two 3-vectors of plain floats (C doubles when compiled)."""
    a0, a1, a2, b0, b1, b2 = a[0], a[1], a[2], b[0], b[1], b[2]
    return a0 * b0 + a1 * b1 + a2 * b2


def _within_budget(f: float, tau0: float, tau1: float, acc0: float, acc1: float,
                   i_act: float, limit: float) -> bool:
    """Whether a joint stays within the clutch at the ground force ``f`` [N].

    Its torque is ``tau0 + f tau1`` [N m] and its acceleration ``acc0 + f acc1`` [rad/s^2]:
    within means ``|tau| + I_act |qdd| <= limit`` [N m].
    """
    return abs(tau0 + f * tau1) + i_act * abs(acc0 + f * acc1) <= limit


MIN_STANCE_FORCE_FRACTION = 0.3
"""Touchdown keeps at least this fraction of the weight on the foot (contact mode)."""

MIN_TOUCHDOWN_S = 0.01
"""Touchdown lasts at least this long (the impact transient is not the lowest point)."""

MIN_FLIGHT_S = 0.08
"""Shorter flights are bounces: they do not count as a jump (no apex, no adaptation)."""

FLIGHT_GROUNDED_S = 0.1
"""A flight whose foot never left the ground (lift-off ended without enough energy) becomes a
touchdown after this long: the flight PD alone cannot carry the body."""

TORQUE_BUDGET = 0.95
"""Fraction of the clutch's slip torque the contact-mode controller commands at most."""

LIFTOFF_OPEN_S = 0.01
"""In lift-off (debounced contact), switches open this long end the push: the foot has left.
Shorter openings (a foot that lifts for a few milliseconds under a soft contact's drift, a
bouncing switch) are bridged: the push goes on. Pushing longer into the air spins the knee up
past the ground stage's 20 rad/s limit."""

MIN_STROKE_M = 0.03
"""Energy shaping divides by the remaining stroke; below this it is held (no singularity)."""


class Phase(IntEnum):
    """Controller phases (logged as integers)."""

    IDLE = 0
    STANDING = 1
    FLIGHT = 2
    TOUCHDOWN = 3
    LIFTOFF = 4
    SAFE = 5


@dataclass
class ControllerState:
    """Everything the controller remembers between ticks."""

    phase: Phase = Phase.IDLE
    phase_start_s: float = 0.0
    stance_start_s: float = -1e9
    takeoff_angle_rad: float = math.nan
    airborne: bool = False
    stand_angle_rad: float = 1.0
    """STANDING set-point (hip angle; knee = -2 hip)."""
    stand_k: float = 0.0
    """STANDING stiffness [N m/rad] (set with :meth:`Controller.stand`)."""
    stand_d: float = 0.0
    pushed: bool = False
    min_vy_m_s: float = 0.0
    k_rel: float = 1.0
    e_mult: float = 1.0
    target_m: float = 1.0
    last_apex_m: float = math.nan
    apex_count: int = 0
    f_step_n: float = 0.0
    budget_clips: int = 0
    """Commands cut to the torque budget (:data:`TORQUE_BUDGET` of the slip torque)."""
    open_since_s: float = math.nan
    """Time the switches opened (NaN while closed) [s]."""
    tau_nm: np.ndarray = field(default_factory=lambda: np.zeros(2))


class Controller:
    """The phase controller.

    Args:
        model: the Pinocchio model (kinematics, Jacobian, total mass).
        config: controller parameters.

    """

    def __init__(self, model: HopperModel, config: ControllerConfig) -> None:
        self.model = model
        self.config = config
        self.m_tot = model.total_mass_kg
        self.g = model.gravity
        self.lu = model.upper_length_m
        self.ll = model.lower_length_m
        c = config
        self.k_leg, self.d_leg = self.leg_gains(c.touchdown.omega_rad_s, c.touchdown.zeta)
        self.k_foot = c.foot.omega_rad_s ** 2 * self.m_tot
        self.d_foot = 2.0 * self.m_tot * c.foot.omega_rad_s * c.foot.zeta
        th = c.liftoff.liftoff_angle_rad
        self.y_liftoff_m = self.lu * math.cos(th) + self.ll * math.cos(-th)
        th = c.touchdown.start_angle_rad
        self.y_start_m = self.lu * math.cos(th) + self.ll * math.cos(-th)
        """Leg height at the start angle (fully compressed) [m]."""
        self.state = ControllerState(e_mult=c.liftoff.e_mult, target_m=c.target_height_m)
        self.kin = LegKinematics()
        self._q3 = np.zeros(3)
        self._v3 = np.zeros(3)
        # element access to the arrays above and to the torque (typed memoryviews when compiled)
        self._q3v = float_view(self._q3)
        self._v3v = float_view(self._v3)
        self._tau_v = float_view(self.state.tau_nm)
        self.tau_limit_nm = model.robot.actuator.clutch_slip_torque_nm
        self.i_act = model.robot.actuator.inertia_kg_m2
        self.viscous = model.robot.effects.viscous_damping()
        """Viscous friction of rail, hip and knee [N s/m, N m s/rad] (in the stance dynamics)."""
        self._Jx = self._Jy = [0.0, 0.0, 0.0]
        self._debounced = config.contact.mode == "debounced"

    # --- gains ---------------------------------------------------------------------------------
    def leg_gains(self, omega: float, zeta: float) -> tuple[float, float]:
        """Leg impedance K = omega^2 m_tot, D = 2 m_tot omega zeta.

        With the trampoline's series-spring correction of omega when enabled (thesis 4.2).
        """
        k_des = omega ** 2 * self.m_tot
        tr = self.config.trampoline
        if tr.enabled:
            # 1/K_des = 1/K_leg + 1/K_tramp  ->  K_leg = 1 / (1/K_des - 1/K_tramp)
            if k_des >= tr.stiffness_n_m:
                k_leg = 50.0 * k_des  # cannot be softer than the ground: stiffest sane leg
            else:
                k_leg = 1.0 / (1.0 / k_des - 1.0 / tr.stiffness_n_m)
            omega = math.sqrt(k_leg / self.m_tot)
            return k_leg, 2.0 * self.m_tot * omega * zeta
        return k_des, 2.0 * self.m_tot * omega * zeta

    # --- per tick -----------------------------------------------------------------------------
    def kinematics(self, q: np.ndarray, dq: np.ndarray) -> LegKinematics:
        """Leg height, hip vertical velocity and foot x from the joints (Pinocchio Jacobian)."""
        h, kn = q.tolist()
        dh, dk = dq.tolist()
        q3, v3 = self._q3v, self._v3v
        # hip at the origin: the centre of mass comes out relative to the hip
        q3[0], q3[1], q3[2] = 0.0, h, kn
        v3[0], v3[1], v3[2] = 0.0, dh, dk
        foot_x, foot_y, Jx, Jy, com_y, vcom_y = self.model.leg_terms(self._q3, self._v3)
        self._Jx, self._Jy = Jx, Jy
        k = self.kin
        k.height_m = -foot_y
        k.vy_m_s = -(Jy[1] * dh + Jy[2] * dk)
        k.foot_x_m = foot_x
        k.foot_vx_m_s = Jx[1] * dh + Jx[2] * dk
        k.com_offset_m = com_y
        k.com_rate_m_s = vcom_y
        return k

    def reset(self, phase: Phase, t_s: float = 0.0) -> None:
        """Enter ``phase`` (the only way out of SAFE)."""
        self._enter(phase, t_s)
        self.state.airborne = phase == Phase.FLIGHT
        self.state.tau_nm[:] = 0.0

    def stand(self, height_m: float, k: float | None = None, d: float | None = None) -> None:
        """STANDING set-point from a desired hip height (thesis 5.3.1, foot under the hip).

        theta_hip = arccos(y / (l_upp + l_low)), theta_knee = -2 theta_hip.
        """
        s = self.state
        ratio = min(max(height_m / (self.lu + self.ll), -1.0), 1.0)
        s.stand_angle_rad = math.acos(ratio)
        s.stand_k = self.k_leg if k is None else k
        s.stand_d = self.d_leg if d is None else d

    def force_safe(self, t_s: float) -> None:
        """The safety supervisor's override: zero torque until :meth:`reset`."""
        self._enter(Phase.SAFE, t_s)

    def _enter(self, phase: Phase, t_s: float) -> None:
        s = self.state
        if phase == Phase.FLIGHT:
            s.airborne = False
        if phase == Phase.LIFTOFF:
            s.pushed = False
        s.phase = phase
        s.phase_start_s = t_s
        s.min_vy_m_s = 0.0

    def update(self, t_s: float, q: np.ndarray, dq: np.ndarray, contact: bool,
               est: HeightEstimate, kin: LegKinematics | None = None) -> np.ndarray:
        """One control tick.

        Args:
            t_s: time [s].
            q: hip and knee angles [rad].
            dq: hip and knee velocities [rad/s].
            contact: the foot contact switches (with ``contact.mode = "debounced"``, the
                default, the phase follows the estimate's debounced ``flight`` instead).
            est: the height estimate of this tick.
            kin: this tick's :meth:`kinematics` of ``q, dq`` if the caller already computed it
                (the runtime does, for the estimator); computed here otherwise.

        Returns:
            The hip and knee torque commands [N m] (the state's preallocated array).

        """
        s = self.state
        if kin is None or kin is not self.kin:
            kin = self.kinematics(q, dq)
        q0, q1 = q.tolist()  # plain floats (C doubles when compiled): numpy scalars are slow
        dq0, dq1 = dq.tolist()
        left = False  # lift-off: the switches stayed open long enough for a take-off
        if self._debounced:
            if contact:
                s.open_since_s = math.nan
            elif not math.isfinite(s.open_since_s):
                s.open_since_s = t_s
            left = (s.phase == Phase.LIFTOFF and not contact
                    and t_s - s.open_since_s >= LIFTOFF_OPEN_S - 1e-9)
            contact = not est.flight  # the estimator's debounced decision on the switches
        ph = s.phase
        # --- transitions ---
        if ph == Phase.FLIGHT and not contact:
            s.airborne = True
        if ph == Phase.FLIGHT and contact and (
                s.airborne or t_s - s.phase_start_s >= FLIGHT_GROUNDED_S):
            self._on_touchdown(t_s, est)
            ph = Phase.TOUCHDOWN
        elif (ph in (Phase.TOUCHDOWN, Phase.LIFTOFF) and (not contact or left)
              and t_s - s.stance_start_s >= self.config.touchdown.min_stance_s):
            s.takeoff_angle_rad = q0
            self._enter(Phase.FLIGHT, t_s)
            ph = Phase.FLIGHT
        elif ph == Phase.TOUCHDOWN:
            # Thesis: lift-off once the downward hip speed is below the threshold. Improved:
            # also require the leg to be compressed (near the start angle) or the hip to move
            # up already, so a soft landing does not start the push at full leg length.
            td = self.config.touchdown
            compressed = q0 > td.start_angle_rad - START_ANGLE_MARGIN_RAD or kin.vy_m_s >= 0.0
            settled = t_s - s.phase_start_s >= MIN_TOUCHDOWN_S
            if settled and kin.vy_m_s > -td.velocity_threshold_m_s and compressed:
                self._enter(Phase.LIFTOFF, t_s)
                ph = Phase.LIFTOFF
        # --- torque laws ---
        tau = self._tau_v  # s.tau_nm, element by element
        c = self.config
        if ph in (Phase.IDLE, Phase.SAFE):
            tau[0] = 0.0
            tau[1] = 0.0
        elif ph == Phase.FLIGHT:
            th = c.flight.angle_rad
            blend = c.flight.blend_s
            since = t_s - s.phase_start_s
            if blend > 0.0 and since < blend and math.isfinite(s.takeoff_angle_rad):
                w = since / blend
                th = (1.0 - w) * s.takeoff_angle_rad + w * th
            tau[0] = c.flight.kp_nm_rad * (th - q0) - c.flight.kd_nm_s_rad * dq0
            tau[1] = c.flight.kp_nm_rad * (-2.0 * th - q1) - c.flight.kd_nm_s_rad * dq1
        elif ph == Phase.STANDING:
            # Leg impedance to a standing set-point (thesis 5.3: trajectory following).
            th = s.stand_angle_rad
            k, d = s.stand_k, s.stand_d
            tau[0] = k * (th - q0) - d * dq0
            tau[1] = k * (-2.0 * th - q1) - d * dq1
            self._add_foot(tau, kin)
        elif ph == Phase.TOUCHDOWN:
            th = c.touchdown.start_angle_rad
            tau[0] = self.k_leg * (th - q0) - self.d_leg * dq0
            tau[1] = self.k_leg * (-2.0 * th - q1) - self.d_leg * dq1
            self._add_foot(tau, kin)
            if c.stance_force_mode == "contact":
                self._null_horizontal_force(tau, dq0, dq1, kin)
        elif ph == Phase.LIFTOFF:
            f = self.energy_shaping_force(kin, est)
            s.f_step_n = f
            if f <= 0.0 and s.pushed and c.stance_force_mode == "contact":
                # Improvement: the energy is there; retract into flight instead of hovering on
                # the ground with zero force (and stubbing the foot when the PD extends it).
                s.takeoff_angle_rad = q0
                self._enter(Phase.FLIGHT, t_s)
                return self.update(t_s, q, dq, contact, est, kin)
            s.pushed = s.pushed or f > 0.0
            if c.stance_force_mode == "contact":
                self._contact_consistent(tau, dq0, dq1, kin, f)
            else:
                Jy = self._Jy
                tau[0] = -Jy[1] * f
                tau[1] = -Jy[2] * f
                self._add_foot(tau, kin)
        if c.stance_force_mode == "contact" and ph == Phase.FLIGHT:
            # Improvement: the flight PD stays within the clutch budget the lift-off law keeps
            # (0.95 of the slip torque), counted: its retract at take-off asks for twice the
            # slip torque, and a command at the limit, measured with the drives' noise, reads
            # above it and trips the supervisor. (Touchdown keeps the full torque: a heavy
            # landing needs it.)
            limit = TORQUE_BUDGET * self.tau_limit_nm
            for j in range(2):
                if abs(tau[j]) > limit:
                    tau[j] = math.copysign(limit, tau[j])
                    s.budget_clips += 1
        return s.tau_nm

    def _stance_maps(self, dh: float, dk: float, kin: LegKinematics, lam_x_free: bool
                     ) -> tuple[list[float], list[float], list[float]]:
        """Affine maps of the pinned-foot dynamics at the measured state.

        With M a + h = S^T tau + J^T lam and J a = -Jdot v (all from Pinocchio):

        - ``lam_x_free`` False: lam = (0, F) is imposed; returns (x0, x1, -) with
          x = (a (3), tau (2), lam_x) = x0 + F x1.
        - ``lam_x_free`` True: tau is the input; returns (x0, G_hip, G_knee) with
          x = (a (3), lam (2)) = x0 + G_hip tau_hip + G_knee tau_knee (the columns of G).

        Closed-form elimination with M^-1 on plain floats (lists): for 3x3 / 2x2 algebra that is
        several times faster than numpy's per-call overhead (``controller.pxd`` types the
        locals: C doubles when compiled).
        """
        q3, v3 = self._q3v, self._v3v
        q3[0] = kin.height_m  # the hip at the leg height over the pinned foot (q3[1:] is q)
        vy = kin.vy_m_s
        v3[0], v3[1], v3[2] = vy, dh, dk
        M, hh, Jx, Jy, g0, g1 = self.model.pinned_foot_terms(self._q3, self._v3)
        b0, b1, b2 = self.viscous
        hh = [hh[0] + b0 * vy, hh[1] + b1 * dh, hh[2] + b2 * dk]
        M0, M1, M2 = M  # rows of the symmetric M^-1 (so also its columns)
        Mih = [_dot3(M0, hh), _dot3(M1, hh), _dot3(M2, hh)]
        # J Mi (2x3) and Mi J^T (3x2, its transpose: Mi is symmetric)
        JMx = [_dot3(Jx, M0), _dot3(Jx, M1), _dot3(Jx, M2)]
        JMy = [_dot3(Jy, M0), _dot3(Jy, M1), _dot3(Jy, M2)]
        rx = -g0 + _dot3(Jx, Mih)
        ry = -g1 + _dot3(Jy, Mih)
        if not lam_x_free:
            # B tau = (rx, ry) - (J Mi J_y^T) F,  B = J Mi S^T
            b00, b01, b10, b11 = JMx[1], JMx[2], JMy[1], JMy[2]
            det = b00 * b11 - b01 * b10
            cx = _dot3(JMx, Jy)
            cy = _dot3(JMy, Jy)
            t0h = (b11 * rx - b01 * ry) / det
            t0k = (-b10 * rx + b00 * ry) / det
            t1h = -(b11 * cx - b01 * cy) / det
            t1k = -(-b10 * cx + b00 * cy) / det
            x0 = [M[i][1] * t0h + M[i][2] * t0k - Mih[i] for i in range(3)]
            x1 = [M[i][1] * t1h + M[i][2] * t1k + JMy[i] for i in range(3)]
            return [*x0, t0h, t0k, 0.0], [*x1, t1h, t1k, 0.0], []
        # lam = A^-1 ((rx, ry) - J Mi S^T tau),  A = J Mi J^T
        a00 = _dot3(JMx, Jx)
        a01 = _dot3(JMx, Jy)
        a11 = _dot3(JMy, Jy)
        det = a00 * a11 - a01 * a01
        i00, i01, i11 = a11 / det, -a01 / det, a00 / det
        lx0 = i00 * rx + i01 * ry
        ly0 = i01 * rx + i11 * ry
        # G_lam = -A^-1 (J Mi S^T)
        gxh = -(i00 * JMx[1] + i01 * JMy[1])
        gxk = -(i00 * JMx[2] + i01 * JMy[2])
        gyh = -(i01 * JMx[1] + i11 * JMy[1])
        gyk = -(i01 * JMx[2] + i11 * JMy[2])
        # (Mi J^T)[i] = (JMx[i], JMy[i])
        x0 = [JMx[i] * lx0 + JMy[i] * ly0 - Mih[i] for i in range(3)]
        g_hip = [M[i][1] + JMx[i] * gxh + JMy[i] * gyh for i in range(3)]
        g_knee = [M[i][2] + JMx[i] * gxk + JMy[i] * gyk for i in range(3)]
        return [*x0, lx0, ly0], [*g_hip, gxh, gyh], [*g_knee, gxk, gyk]

    def _null_horizontal_force(self, tau: Any, dh: float, dk: float, kin: LegKinematics
                               ) -> None:
        """Correct the torques so the predicted horizontal ground force is zero.

        The knee keeps its impedance torque within the clutch budget (|tau - I_act qdd| below
        the slip threshold, with qdd from the same affine model); the hip torque then nulls the
        horizontal force.
        """
        x0, gh, gk = self._stance_maps(dh, dk, kin, True)  # lam_x free
        limit = TORQUE_BUDGET * self.tau_limit_nm
        i_act = self.i_act
        lam_y = x0[4] + gh[4] * tau[0] + gk[4] * tau[1]
        f_min = self.touchdown_min_force_n(kin)
        if lam_y < f_min:
            # The impedance would fold the leg faster than the body falls and lift the foot:
            # keep the foot loaded instead (the torques whose ground reaction is (0, f_min)).
            self._contact_consistent(tau, dh, dk, kin, f_min)
            return
        for _ in range(3):
            # hip torque that nulls lam_x for the current knee torque
            if abs(gh[3]) > 1e-9:
                tau[0] = -(x0[3] + gk[3] * tau[1]) / gh[3]
            # knee budget: |tau_k - I a_k(tau)| <= limit  (a_k affine in tau)
            ak = x0[2] + gh[2] * tau[0] + gk[2] * tau[1]
            out = tau[1] - i_act * ak
            if abs(out) <= limit:
                break
            # scale the knee torque back towards the budget and repeat
            tau[1] -= (abs(out) - limit) * math.copysign(1.0, out) / max(1.0 - i_act * gk[2],
                                                                          1e-3)

    def touchdown_min_force_n(self, kin: LegKinematics) -> float:
        """Return the least ground force in touchdown [N].

        A fraction of the weight, and with ``touchdown.brake`` the force that stops the
        downward hip speed ``v`` within the compression left to the start angle ``d``:
        ``m (g + v^2 / (2 d))``.

        The rigid ground's plastic impact stops most of the body; a compliant foot (or
        another engine's soft contact) does not, and without the braking force the body falls
        onto the folding leg at ``0.7 g`` (the knee hits the ground). Not with the trampoline
        controller: there the leg is the trampoline's series spring (thesis 4.2).
        """
        mg = self.m_tot * self.g
        f = MIN_STANCE_FORCE_FRACTION * mg
        c = self.config
        if c.touchdown.brake and kin.vy_m_s < 0.0 and not c.trampoline.enabled:
            d = max(kin.height_m - self.y_start_m, MIN_STROKE_M)
            f = max(f, mg + self.m_tot * kin.vy_m_s ** 2 / (2.0 * d))
        return f

    def _contact_consistent(self, tau: Any, dh: float, dk: float, kin: LegKinematics,
                            f_up: float) -> None:
        """Torques whose ground reaction on the pinned foot is (0, F), F <= f_up.

        The torques and accelerations are affine in F; F is reduced until both joints stay
        within the clutch limit including the rotor-acceleration share (T_slip - I_act |qdd|,
        thesis 5), so the clutch never clips the ratio between hip and knee (which would tilt
        the ground force and slip the foot).
        """
        x0, x1, _ = self._stance_maps(dh, dk, kin, False)  # lam = (0, F)
        limit = TORQUE_BUDGET * self.tau_limit_nm
        i_act = self.i_act

        t0h, t1h, t0k, t1k = x0[3], x1[3], x0[4], x1[4]
        a0h, a1h, a0k, a1k = x0[1], x1[1], x0[2], x1[2]
        f = f_up
        if not (_within_budget(f, t0h, t1h, a0h, a1h, i_act, limit)
                and _within_budget(f, t0k, t1k, a0k, a1k, i_act, limit)):
            lo, hi = 0.0, f
            for _ in range(14):  # 0.006 % of f_up
                mid = 0.5 * (lo + hi)
                if (_within_budget(mid, t0h, t1h, a0h, a1h, i_act, limit)
                        and _within_budget(mid, t0k, t1k, a0k, a1k, i_act, limit)):
                    lo = mid
                else:
                    hi = mid
            f = lo
        self.state.f_step_n = f
        tau[0] = x0[3] + f * x1[3]
        tau[1] = x0[4] + f * x1[4]

    def _add_foot(self, tau: Any, kin: LegKinematics) -> None:
        fx = (self.k_foot * (self.config.foot.offset_m - kin.foot_x_m)
              - self.d_foot * kin.foot_vx_m_s)
        Jx = self._Jx
        tau[0] += Jx[1] * fx
        tau[1] += Jx[2] * fx

    def current_height_m(self, kin: LegKinematics, est: HeightEstimate) -> float:
        """Hip height used by energy shaping (with the trampoline compression solution)."""
        tr = self.config.trampoline
        if not tr.enabled:
            return est.y_m
        s = self.state
        peak = s.last_apex_m if math.isfinite(s.last_apex_m) else s.target_m
        mg = self.m_tot * self.g
        k = tr.stiffness_n_m
        disc = 1.0 - 2.0 * k * (tr.height_m + kin.height_m - peak) / mg
        x = mg / k * (1.0 + math.sqrt(max(disc, 0.0)))
        return tr.height_m + kin.height_m - x

    def energy_shaping_force(self, kin: LegKinematics, est: HeightEstimate) -> float:
        """Thesis 4.1.2 steps 1-3: the leg force F_step [N] (upward ground reaction)."""
        s = self.state
        c = self.config.liftoff
        mg = self.m_tot * self.g
        y = self.current_height_m(kin, est)
        e_cur = s.e_mult * (mg * y + 0.5 * self.m_tot * est.dy_m_s ** 2)
        e_des = mg * s.target_m
        e_prev = mg * s.last_apex_m if math.isfinite(s.last_apex_m) else e_des
        s.k_rel = min(max(e_des / e_prev, c.k_rel_min), c.k_rel_max)
        dy = self.y_liftoff_m - kin.height_m
        if dy <= 0.0:
            return 0.0  # the leg reached its lift-off length: let it fly
        f = s.k_rel * (e_des - e_cur) / max(dy, MIN_STROKE_M)
        return min(max(f, 0.0), c.max_force_n)

    def _on_touchdown(self, t_s: float, est: HeightEstimate) -> None:
        s = self.state
        if (s.airborne and math.isfinite(est.last_apex_m)
                and t_s - s.phase_start_s >= MIN_FLIGHT_S):
            c = self.config.liftoff
            if c.adapt_e_mult and math.isfinite(s.last_apex_m):
                # Improvement: integral correction of E_mult on the apex error.
                err = (s.target_m - est.last_apex_m) / s.target_m
                s.e_mult = min(max(s.e_mult * (1.0 - c.adapt_gain * err), 0.2), 3.0)
            s.last_apex_m = est.last_apex_m
            s.apex_count += 1
        s.stance_start_s = t_s
        self._enter(Phase.TOUCHDOWN, t_s)

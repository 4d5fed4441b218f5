"""Hybrid-contact simulator of the hopper on its rail: the default "rig".

The plant is the Pinocchio model of :mod:`hopper_rt.model` plus the robot file's effects. Contact
is handled as a hybrid system, with events located inside the integration step:

- **flight**: free dynamics (ABA), RK4;
- **impact**: a plastic impulse through Pinocchio's impulse dynamics on the foot point;
- **stick**: stance with the foot pinned (x and y), Pinocchio's constrained forward dynamics;
  the contact force is checked every step against the friction cone and against pulling;
- **slide**: the foot slides on the ground with Coulomb friction (normal constraint only);
- **trampoline**: a massless linear spring under the foot (thesis 4.2), the foot pinned in x;
- **compliant**: a rubber foot on the floor (``ground = "compliant"``): the foot is free and the
  floor pushes with a spring-damper or Hunt-Crossley force of the penetration; tangentially a
  shear spring-damper anchored where the foot landed, capped at mu times the normal force (the
  anchor slides with the foot beyond the cap: regularised Coulomb friction). Integrated in
  sub-steps short enough for the foot's stiffness and damping (:meth:`Simulator.
  compliant_step_s`); no event location (the force is continuous in the state, or has the
  spring-damper's damping jump at touchdown);
- **clamped**: the base is fixed to the rail (hanging tests), the leg swings free.

Knee-ground contact and foot vibration (the thesis's two slip criteria, 5.2.2), foot slip out of
the friction cone and clutch slip are reported as events.

Impacts: the clutch of a series clutched actuator slips under an impulsive torque, so with
actuator limits on, the rotor inertia (armature) does not take part in the impact impulse; the
rotors re-synchronise through the drive afterwards. With ``none`` (or a direct/QDD drive) the
rotors are rigidly geared and share the impulse.

Actuator limits (thesis 5): ``all`` (clutch torque with the actuator-inertia reduction
``T_max = T_slip - I_act qdd``, signed: the clutch carries the output torque) and the output
speed limit), ``torque`` (the torque limit only,
what the thesis's PyBullet runs enforced), ``none``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from hopper_rt.core.effects import EffectSet, RailViscous, Samples
from hopper_rt.core.errors import OptionError, SimulationError
from hopper_rt.core.model import HIP, KNEE, RAIL, HopperModel
from hopper_rt.core.names import ACTUATOR_LIMITS, DEFAULT_ACTUATOR_LIMITS
from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.sensors import ContactSwitches, SensorNoise
from hopper_rt.core.types import Measurement

__all__ = ["SensorNoise", "SimOptions", "SimEvent", "Simulator", "MODES"]

FLIGHT, STICK, SLIDE, TRAMP, CLAMPED = "flight", "stick", "slide", "trampoline", "clamped"
COMPLIANT = "compliant"
MODES = (FLIGHT, STICK, SLIDE, TRAMP, CLAMPED, COMPLIANT)


@dataclass(frozen=True)
class SimOptions:
    """Simulator settings.

    Attributes:
        control_period_s: one :meth:`Simulator.step` advances this much [s].
        substeps: integration steps per control period.
        actuator_limits: ``all``, ``torque`` or ``none`` (see the module docstring); the
            default is :data:`hopper_rt.core.names.DEFAULT_ACTUATOR_LIMITS`.
        ground: ``rigid``/``trampoline``/``compliant``; None takes the robot file's.
        seed: seed of the sensor noise.
        noise: sensor noise.
        extra_payload_kg: mass added to the hip base on top of the robot file's effects.
        rail_friction_n_s_m: overrides the ``rail_viscous`` effect when not None.
        clamped: the base is clamped to the rail (hanging tests).
        vibration_window_s: a touchdown this soon after a take-off is a bounce; three bounces
            within twice this window are foot vibration.

    """

    control_period_s: float = 1e-3
    substeps: int = 1
    actuator_limits: str = DEFAULT_ACTUATOR_LIMITS
    ground: str | None = None
    seed: int = 0
    noise: SensorNoise = field(default_factory=SensorNoise)
    extra_payload_kg: float = 0.0
    rail_friction_n_s_m: float | None = None
    clamped: bool = False
    vibration_window_s: float = 0.05

    def __post_init__(self) -> None:
        if self.actuator_limits not in ACTUATOR_LIMITS:
            raise OptionError(f"actuator_limits must be all|torque|none, got "
                             f"'{self.actuator_limits}'")
        if self.substeps < 1:
            raise OptionError(f"substeps must be >= 1, got {self.substeps}")


@dataclass(frozen=True)
class SimEvent:
    """Something that happened inside the simulation."""

    t_s: float
    kind: str
    """touchdown, takeoff, foot_slip, liftoff_slide (a re-touch at take-off that slides off
    within the step), stick, bounce, knee_contact, foot_vibration, clutch_slip, speed_limit,
    mode_chatter."""
    detail: str = ""


EVENT_TIME_TOL_S = 1e-9  # guard crossings are located to this time
MAX_SWITCHES_PER_STEP = 8  # guard crossings located within one integration step
ZERO_TIME_SWITCHES = 3  # switches at one instant that make a cycle (no consistent mode)
SLIDE_START_SPEED_M_S = 1e-6  # below this tangential speed a slide keeps its entry direction
GUARD_HYSTERESIS_M = 1e-6  # touchdown is the foot 1 um below the surface
STOP_STIFFNESS = 5000.0  # N m/rad, mechanical end stops at the joint limits
STOP_DAMPING = 50.0  # N m s/rad

FOOT_MASS_NORMAL_KG = 2.0  # smallest effective mass of the Ghent foot along the normal (folded)
FOOT_MASS_SHEAR_KG = 1.0  # ... and along the floor (straight leg); they set the compliant step
FOOT_SLIP_DISTANCE_M = 5e-3  # the contact point sliding this far in one stance is a foot slip

BOUNCE_CLEARANCE_M = 1e-3  # a re-contact counts as a bounce if the foot rose this high
VIBRATION_BOUNCES = 3  # bounces within two vibration windows that make 'foot vibration'

SLIP_KINDS = ("knee_contact", "foot_vibration", "foot_slip")
"""Events that count as the thesis's 'slip' (a failed jump)."""


def _solve_spd(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve a 1x1 or 2x2 symmetric system in closed form (numpy's solve costs ~5 us)."""
    if A.shape[0] == 1:
        return b / A[0, 0]
    a, c, d = A[0, 0], A[0, 1], A[1, 1]
    det = a * d - c * c
    return np.array([d * b[0] - c * b[1], a * b[1] - c * b[0]]) / det


def _illinois(g: Callable[[float], float], lo: float, hi: float, glo: float, ghi: float,
              g_tol: float, iterations: int = 30) -> tuple[float, float]:
    """Zero of ``g`` in ``[lo, hi]`` (``glo >= 0 > ghi``) by the Illinois (regula falsi) method.

    ``(s, g(s))`` once ``|g(s)| < g_tol`` or the bracket is narrower than ``EVENT_TIME_TOL_S``;
    the last point evaluated is the one returned.
    """
    s, gs, side = hi, ghi, 0
    for _ in range(iterations):
        s = hi - ghi * (hi - lo) / (ghi - glo)
        gs = g(s)
        if abs(gs) < g_tol or hi - lo < EVENT_TIME_TOL_S:
            break
        if gs < 0.0:
            hi, ghi = s, gs
            if side == -1:
                glo *= 0.5
            side = -1
        else:
            lo, glo = s, gs
            if side == 1:
                ghi *= 0.5
            side = 1
    return s, gs


class FootEvents:
    """The events of the foot's contact, from touchdowns, take-offs and the foot's clearance.

    Shared by our simulator and the MuJoCo rig, so both count bounces and slips alike.

    A touchdown within ``vibration_window_s`` of a take-off after the foot rose at least
    :data:`BOUNCE_CLEARANCE_M` is a bounce; :data:`VIBRATION_BOUNCES` bounces within two windows
    are foot vibration (the thesis's slip criterion). A knee below the ground is knee contact
    (once per 0.2 s).

    Args:
        events: the list the events are appended to.
        vibration_window_s: the bounce window [s].

    """

    def __init__(self, events: list[SimEvent], vibration_window_s: float) -> None:
        self.events = events
        self.window_s = vibration_window_s
        self.last_takeoff_s = -math.inf
        self.clearance_m = math.inf
        """Highest foot height since the last take-off [m] (inf before the first)."""
        self._bounces: deque[float] = deque()
        self._last_knee_s = -math.inf

    def takeoff(self, t_s: float, detail: str = "", event: bool = True) -> None:
        """Record that the foot left the ground at ``t_s`` (``event`` False: not logged)."""
        self.last_takeoff_s = t_s
        self.clearance_m = 0.0
        if event:
            self.events.append(SimEvent(t_s, "takeoff", detail))

    def airborne(self, foot_y_m: float) -> None:
        """Record the foot in the air at height ``foot_y_m`` [m]."""
        if foot_y_m > self.clearance_m:
            self.clearance_m = foot_y_m

    def touchdown(self, t_s: float) -> bool:
        """Record a touchdown at ``t_s``; returns whether the foot only grazed the ground."""
        grazing = self.clearance_m < BOUNCE_CLEARANCE_M
        if t_s - self.last_takeoff_s < self.window_s and not grazing:
            self._bounces.append(t_s)
            while self._bounces and t_s - self._bounces[0] > 2 * self.window_s:
                self._bounces.popleft()
            self.events.append(SimEvent(t_s, "bounce",
                                        f"re-contact {1e3 * (t_s - self.last_takeoff_s):.1f} "
                                        "ms after take-off"))
            if len(self._bounces) >= VIBRATION_BOUNCES:
                self.events.append(SimEvent(t_s, "foot_vibration",
                                            f"{len(self._bounces)} bounces within "
                                            f"{2e3 * self.window_s:.0f} ms"))
                self._bounces.clear()
        self.events.append(SimEvent(t_s, "touchdown"))
        return grazing

    def knee(self, t_s: float, knee_y_m: float) -> None:
        """Record the knee at height ``knee_y_m`` [m]: knee contact below the ground."""
        if knee_y_m < 0.0 and t_s - self._last_knee_s >= 0.2:
            self._last_knee_s = t_s
            self.events.append(SimEvent(t_s, "knee_contact", f"knee height {knee_y_m:.3f} m"))


class Simulator:
    """The simulated rig. Step it one control period at a time with :meth:`step`.

    Args:
        robot: the robot description; its effects are applied exactly.
        options: simulator settings.

    """

    def __init__(self, robot: RobotConfig, options: SimOptions | None = None) -> None:
        self.options = options or SimOptions()
        opts = self.options
        effects = robot.effects
        if opts.rail_friction_n_s_m is not None:  # the plant's only: a model error
            effects = effects.replaced(RailViscous({"b": float(opts.rail_friction_n_s_m)}))
        self.robot = robot
        self.model = HopperModel(robot, extra_payload_kg=opts.extra_payload_kg)
        self.effects: EffectSet = effects
        self._sensing = effects.of_kind("sensing")
        # actuation in library order: torque scale, then delay (its own buffer), then the clutch
        self._actuation = [e for e in effects.of_kind("actuation") if e.delay_s() == 0.0]
        self.delay_s = effects.delay_s()
        # viscous friction is integrated in closed form (fast path); other forces as effects
        self._viscous_f = effects.viscous_damping()
        self._other_forces = [e for e in effects.of_kind("force")
                              if e.viscous_damping() == (0.0, 0.0, 0.0)]
        self.ground = opts.ground or robot.contact.ground
        c = robot.contact
        self.mu = c.friction_coefficient
        self.k_tramp = c.trampoline_stiffness_n_m
        self.c_tramp = c.trampoline_damping_n_s_m
        self.h_tramp = c.trampoline_height_m if self.ground == "trampoline" else 0.0
        self.foot = c
        """The ``[contact]`` settings (the compliant foot's parameters)."""
        act = robot.actuator
        self.tau_slip = act.clutch_slip_torque_nm
        self.i_act = act.inertia_kg_m2
        self.speed_max = act.speed_limit_rpm * 2 * math.pi / 60
        self.integrations = 0
        """RK4 steps taken so far (event location adds to the one a control step needs)."""
        self._weight = self.model.total_mass_kg * robot.gravity_m_s2
        self.clutch_decouples_on_impact = (act.kind == "series_clutched"
                                           and opts.actuator_limits != "none")
        substeps = opts.substeps
        if self.ground == "compliant":
            substeps = max(substeps, math.ceil(opts.control_period_s / self.compliant_step_s()
                                               - 1e-9))
        self.substeps = substeps
        self.h = opts.control_period_s / substeps
        lim = robot.joint_limits
        self._lo = (0.0, lim.hip_rad[0], lim.knee_rad[0])
        self._hi = (0.0, lim.hip_rad[1], lim.knee_rad[1])
        self._rng = np.random.default_rng(opts.seed)
        sw = c.switches
        self.switches = (ContactSwitches(sw, np.random.default_rng([opts.seed, 1]))
                         if sw.bounce_s > 0.0 or any(x > 0.0 for x in sw.thresholds_n) else None)
        """The foot's contact switches (None: the measured contact is the contact itself)."""
        self._cmd_history: deque[tuple[float, np.ndarray]] = deque()
        self.measurement = Measurement()
        self.external_torque = np.zeros(2)
        """A disturbance on the hip and knee [N m] (an operator pulling the leg)."""
        self.reset(self.model.neutral(0.5))

    def compliant_step_s(self) -> float:
        """Return the longest stable RK4 step on the compliant floor [s].

        Half a radian of the foot's contact oscillation and 1.5 damping time constants, on the
        foot's smallest effective masses (normal and shear), with the damping of a Hunt-Crossley
        foot taken at the penetration of twenty times the weight.
        """
        c = self.foot
        n = c.foot_exponent if c.foot_model == "hunt_crossley" else 1.0
        x = (20.0 * self._weight / c.foot_stiffness_n_m) ** (1.0 / n)
        k_n = c.foot_stiffness_n_m * n * x ** (n - 1.0)  # tangent stiffness there
        c_n = (c.foot_damping_n_s_m if c.foot_model == "spring_damper"
               else c.foot_stiffness_n_m * x ** n * c.foot_hc_damping_s_m)
        mn, mt = FOOT_MASS_NORMAL_KG, FOOT_MASS_SHEAR_KG
        steps = [0.5 * math.sqrt(mn / k_n), 0.5 * math.sqrt(mt / c.shear_stiffness_n_m)]
        if c_n > 0.0:
            steps.append(1.5 * mn / c_n)
        if c.shear_damping_n_s_m > 0.0:
            steps.append(1.5 * mt / c.shear_damping_n_s_m)
        return min(steps)

    # --- state ----------------------------------------------------------------------------------
    def reset(self, q: np.ndarray, v: np.ndarray | None = None, t_s: float = 0.0) -> None:
        """Place the robot at (q, v). A foot on or below the ground starts in stance."""
        self.q = np.array(q, dtype=float)
        self.v = np.zeros(3) if v is None else np.array(v, dtype=float)
        self.a = np.zeros(3)
        self.t = float(t_s)
        self.seq = 0
        self.events: list[SimEvent] = []
        self.grf = np.zeros(2)
        self.tau_applied = np.zeros(2)
        self.tau_reported = np.zeros(2)
        self._slide_sign = 0.0
        self.foot_events = FootEvents(self.events, self.options.vibration_window_s)
        self._clutch_slipping = False
        self._clutch_slipping_now = False
        self._cmd_history.clear()
        self.contact_point = np.zeros(2)
        self._anchor_x = math.nan
        self._slid_m = 0.0
        self._loaded = False
        foot = self.model.foot_position_world(self.q)
        if self.options.clamped:
            self.mode = CLAMPED
        elif self.ground == "compliant":
            self.mode = COMPLIANT
            if foot[1] <= 1e-9:  # standing: the foot sunk to carry the weight
                c = self.foot
                sink = (self._weight / c.foot_stiffness_n_m) ** (
                    1.0 / (c.foot_exponent if c.foot_model == "hunt_crossley" else 1.0))
                self.q[RAIL] += -foot[1] - sink
                self._anchor_x = float(foot[0])
                self._loaded = True
        elif foot[1] <= self.h_tramp + 1e-9 and self.ground == "rigid":
            self.q[RAIL] += -foot[1]
            self.mode = STICK
            self.contact_point = self.model.foot_position_world(self.q)
            self.v -= self._project_velocity(self.q, self.v, self._stick_jacobian(self.q))
        elif foot[1] <= self.h_tramp and self.ground == "trampoline":
            self.mode = TRAMP
            self.contact_point = foot.copy()
        else:
            self.mode = FLIGHT
        if self.switches is not None:
            self.switches.reset(self._weight if self.in_contact else 0.0)
        self._fill_measurement(np.zeros(2))

    @property
    def in_contact(self) -> bool:
        """The foot touches the ground (or the trampoline)."""
        return self.mode in (STICK, SLIDE, TRAMP) or (self.mode == COMPLIANT and self._loaded)

    def energy(self) -> float:
        """Mechanical energy of the true state [J] (trampoline spring included)."""
        e = self.model.energy(self.q, self.v)
        if self.mode == TRAMP:
            x = self.h_tramp - self.model.foot_position_world(self.q)[1]
            e += 0.5 * self.k_tramp * max(x, 0.0) ** 2
        return e

    # --- stepping -------------------------------------------------------------------------------
    def step(self, tau_cmd_nm: np.ndarray) -> Measurement:
        """Apply hip/knee torque commands for one control period; return the new measurement.

        Args:
            tau_cmd_nm: commanded hip and knee torques [N m] (2,).

        """
        tau_cmd = np.asarray(tau_cmd_nm, dtype=float)
        if not np.all(np.isfinite(tau_cmd)):
            raise SimulationError(f"t={self.t:.4f}s: non-finite torque command {tau_cmd}")
        self._cmd_history.append((self.t, tau_cmd.copy()))
        for _ in range(self.substeps):
            tau = self._actuate(tau_cmd)
            self._advance(self.h, tau)
        self.seq += 1
        self._fill_measurement(tau_cmd)
        return self.measurement

    def _delayed_command(self, tau_cmd: np.ndarray) -> np.ndarray:
        if self.delay_s <= 0.0:
            return tau_cmd
        t_want = self.t - self.delay_s
        hist = self._cmd_history
        while len(hist) > 1 and hist[1][0] <= t_want + 1e-12:
            hist.popleft()
        if hist[0][0] > t_want + 1e-12:
            return np.zeros(2)
        return hist[0][1]

    def _actuate(self, tau_cmd: np.ndarray) -> np.ndarray:
        """The torque path: delay -> torque scale -> clutch saturation -> actuator limits."""
        tau = self._delayed_command(tau_cmd)
        for e in self._actuation:
            tau = e.apply(tau)
        limits = self.options.actuator_limits
        out = [float(tau[0]), float(tau[1])]
        slipping = False
        for j in (0, 1):
            x = out[j]
            if limits != "none" and self.mode != COMPLIANT:
                # The clutch carries the output torque tau - I_act qdd (thesis 5:
                # T_max = T_slip - I_act qdd, qdd the motor acceleration, signed).
                rotor = self.i_act * float(self.a[1 + j])
                lo, hi = -self.tau_slip + rotor, self.tau_slip + rotor
                if x > hi or x < lo:
                    slipping = True
                    x = min(max(x, lo), hi)
            if limits == "all":
                # Speed governor: torque in the direction of motion fades out over the last
                # 5 % below the output speed limit, so the speed never exceeds it.
                w = float(self.v[1 + j])
                if x * w > 0.0:
                    band = 0.05 * self.speed_max
                    x *= min(max((self.speed_max - abs(w)) / band, 0.0), 1.0)
            out[j] = x
        if slipping and not self._clutch_slipping:
            self.events.append(SimEvent(self.t, "clutch_slip", f"command {tau_cmd.round(1)}"))
        self._clutch_slipping = slipping
        self.tau_applied = np.array(out)
        return self.tau_applied

    def _gen_force(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        # plain floats: numpy's per-element overhead is larger than this arithmetic
        _, qh, qk = q.tolist()
        vr, vh, vk = v.tolist()
        br, bh, bk = self._viscous_f
        ext = self.external_torque
        fh = -bh * vh + float(tau[0]) + float(ext[0])
        fk = -bk * vk + float(tau[1]) + float(ext[1])
        # Mechanical end stops at the robot file's joint limits (stiff spring-damper).
        lo, hi = self._lo, self._hi
        if qh < lo[HIP]:
            fh += STOP_STIFFNESS * (lo[HIP] - qh) - STOP_DAMPING * min(vh, 0.0)
        elif qh > hi[HIP]:
            fh -= STOP_STIFFNESS * (qh - hi[HIP]) + STOP_DAMPING * max(vh, 0.0)
        if qk < lo[KNEE]:
            fk += STOP_STIFFNESS * (lo[KNEE] - qk) - STOP_DAMPING * min(vk, 0.0)
        elif qk > hi[KNEE]:
            fk -= STOP_STIFFNESS * (qk - hi[KNEE]) + STOP_DAMPING * max(vk, 0.0)
        f = np.array((-br * vr, fh, fk))
        if self._other_forces:
            s = Samples(q[None], v[None], np.zeros((1, 3)), tau[None])
            for e in self._other_forces:
                f += e.force(s)[0]
        return f

    def _stick_jacobian(self, q: np.ndarray) -> np.ndarray:
        return self.model.jacobian_foot_world(q)

    @staticmethod
    def _project_velocity(q: np.ndarray, v: np.ndarray, J: np.ndarray) -> np.ndarray:
        """The part of v that violates J v = 0."""
        return J.T @ _solve_spd(J @ J.T, J @ v)

    def _accel(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, mode: str
               ) -> tuple[np.ndarray, np.ndarray]:
        """Accelerations and contact force (world x, y) in ``mode``."""
        m = self.model
        f = self._gen_force(q, v, tau)
        if mode == FLIGHT:
            return m.forward_dynamics(q, v, f).copy(), np.zeros(2)
        if mode == STICK:
            J = m.jacobian_foot_world(q)
            gamma = m.foot_drift_world(q, v)
            a = pin.forwardDynamics(m.model, m.data, q, v, f, J, gamma)
            return a.copy(), m.data.lambda_c.copy()
        if mode == CLAMPED:
            J = np.array([[1.0, 0.0, 0.0]])
            a = pin.forwardDynamics(m.model, m.data, q, v, f, J, np.zeros(1))
            return a.copy(), np.zeros(2)
        if mode == COMPLIANT:
            Jf = m.jacobian_foot_world(q)
            p = m.foot_position_world(q)
            fx, fy = self._foot_force(p, Jf @ v)
            if fy > 0.0:
                f = f + Jf[0] * fx + Jf[1] * fy
            a = m.forward_dynamics(q, v, f).copy()
            if self.options.actuator_limits != "none":
                a = self._clutch(q, v, f, tau, a)
            return a, np.array([fx, fy])
        if mode == TRAMP:
            Jf = m.jacobian_foot_world(q)
            y = m.foot_position_world(q)[1]
            fy = self.k_tramp * (self.h_tramp - y) - self.c_tramp * float(Jf[1] @ v)
            f = f + Jf[1] * fy
            gamma = m.foot_drift_world(q, v)[:1]
            a = pin.forwardDynamics(m.model, m.data, q, v, f, Jf[:1], gamma)
            return a.copy(), np.array([m.data.lambda_c[0], fy])
        # SLIDE: normal constraint, Coulomb friction opposing the sliding velocity.
        Jf = m.jacobian_foot_world(q)
        vt = float(Jf[0] @ v)
        # At the start of a slide vt is ~0: the direction chosen on entry holds until it moves.
        s = math.copysign(1.0, vt) if abs(vt) > SLIDE_START_SPEED_M_S else self._slide_sign
        Mi = m.mass_matrix_inverse(q)  # Pinocchio's ABA-based M^-1 (3x3 numpy solves cost more)
        b = m.bias(q, v)
        gamma_n = m.foot_drift_world(q, v)[1]
        jn, jt = Jf[1], Jf[0]
        minv_f = Mi @ (f - b)
        minv_d = Mi @ (jn - self.mu * s * jt)
        minv_n = Mi @ jn
        denom = float(jn @ minv_d)
        if denom < 1e-3 * float(jn @ minv_n):
            # Painleve configuration: Coulomb sliding has no consistent solution; slide
            # frictionless for this evaluation rather than divide by ~0.
            minv_d = minv_n
            denom = float(jn @ minv_d)
            s = 0.0
        lam_n = -(jn @ minv_f + gamma_n) / denom
        a = minv_f + minv_d * lam_n
        return a, np.array([-self.mu * s * lam_n, lam_n])

    def _clutch(self, q: np.ndarray, v: np.ndarray, f: np.ndarray, tau: np.ndarray,
                a: np.ndarray) -> np.ndarray:
        """Return the accelerations with the clutch solved at this instant.

        The compliant floor's impacts are too fast for the one-step-late budget
        ``T_slip - I_act qdd`` of :meth:`_actuate`: where the output torque ``tau - I_act qdd``
        of the geared solution ``a`` exceeds the slip torque, the clutch slips: that joint gets
        the slip torque and loses its rotor inertia (the rotor runs on).
        """
        i_act, t_slip = self.i_act, self.tau_slip
        slip = [j for j in (0, 1) if abs(float(tau[j]) - i_act * float(a[1 + j])) > t_slip]
        if not slip:
            return a
        M = self.model.mass_matrix(q)
        rhs = f - self.model.bias(q, v)
        for j in slip:
            out = math.copysign(t_slip, float(tau[j]) - i_act * float(a[1 + j]))
            M[1 + j, 1 + j] -= i_act
            rhs[1 + j] += out - float(tau[j])
        self._clutch_slipping_now = True
        return np.linalg.solve(M, rhs)

    def _foot_force(self, p: np.ndarray, vel: np.ndarray) -> tuple[float, float]:
        """Return the compliant floor's force on the foot (tangential x, normal y) [N].

        Args:
            p: the foot's position (world) [m].
            vel: its velocity [m/s].

        """
        x = -float(p[1])
        if x <= 0.0:
            return 0.0, 0.0
        c = self.foot
        xdot = -float(vel[1])
        if c.foot_model == "spring_damper":
            fn = c.foot_stiffness_n_m * x + c.foot_damping_n_s_m * xdot
        else:
            fn = c.foot_stiffness_n_m * x ** c.foot_exponent * (1.0 + c.foot_hc_damping_s_m * xdot)
        if fn <= 0.0:
            return 0.0, 0.0
        anchor = self._anchor_x if math.isfinite(self._anchor_x) else float(p[0])
        ft = -c.shear_stiffness_n_m * (float(p[0]) - anchor) - c.shear_damping_n_s_m * float(vel[0])
        cap = self.mu * fn
        return min(max(ft, -cap), cap), fn

    def _commit_compliant(self, q: np.ndarray, v: np.ndarray) -> None:
        """Update the contact after a compliant step: touchdown/take-off, anchor, foot slip."""
        m = self.model
        p = m.foot_position_world(q)
        Jf = m.jacobian_foot_world(q)
        fx, fy = self._foot_force(p, Jf @ v)
        loaded = fy > 0.0
        if self._clutch_slipping_now and not self._clutch_slipping:
            self.events.append(SimEvent(self.t, "clutch_slip", "at the compliant foot's impact"
                                        if loaded else "in flight"))
        self._clutch_slipping = self._clutch_slipping_now
        self._clutch_slipping_now = False
        if loaded and not self._loaded:
            self.foot_events.touchdown(self.t)
            self._anchor_x = float(p[0])
            self._slid_m = 0.0
        elif self._loaded and not loaded:
            self.foot_events.takeoff(self.t)
            self._anchor_x = math.nan
        if loaded:
            # beyond the friction cap the anchor slides with the foot (Coulomb sliding)
            c = self.foot
            stretch = float(p[0]) - self._anchor_x
            limit = self.mu * fy / c.shear_stiffness_n_m
            if abs(stretch) > limit:
                new = float(p[0]) - math.copysign(limit, stretch)
                before = self._slid_m
                self._slid_m += abs(new - self._anchor_x)
                self._anchor_x = new
                if before < FOOT_SLIP_DISTANCE_M <= self._slid_m:
                    self.events.append(SimEvent(
                        self.t, "foot_slip", f"the foot slid {1e3 * self._slid_m:.1f} mm "
                        f"(|Fx| at mu Fy = {self.mu * fy:.0f} N)"))
        else:
            self.foot_events.airborne(float(p[1]))
        self._loaded = loaded
        self.grf = np.array([fx, fy])

    def _rk4(self, q: np.ndarray, v: np.ndarray, h: float, tau: np.ndarray, mode: str
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        # The stage arithmetic on plain floats (3 components: numpy's per-call overhead is the
        # larger cost); Pinocchio gets arrays.
        self.integrations += 1
        accel, arr = self._accel, np.array
        a1, lam = accel(q, v, tau, mode)
        q0, v0, k1 = q.tolist(), v.tolist(), a1.tolist()
        hh = 0.5 * h
        q2 = [q0[i] + hh * v0[i] for i in range(3)]
        v2 = [v0[i] + hh * k1[i] for i in range(3)]
        k2 = accel(arr(q2), arr(v2), tau, mode)[0].tolist()
        q3 = [q0[i] + hh * v2[i] for i in range(3)]
        v3 = [v0[i] + hh * k2[i] for i in range(3)]
        k3 = accel(arr(q3), arr(v3), tau, mode)[0].tolist()
        q4 = [q0[i] + h * v3[i] for i in range(3)]
        v4 = [v0[i] + h * k3[i] for i in range(3)]
        k4 = accel(arr(q4), arr(v4), tau, mode)[0].tolist()
        h6 = h / 6.0
        qn = arr([q0[i] + h6 * (v0[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]) for i in range(3)])
        vn = arr([v0[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(3)])
        return qn, vn, a1, lam

    def _event_value(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, mode: str) -> float:
        """The guard of ``mode``: the mode ends where this crosses from >= 0 to < 0."""
        m = self.model
        if mode == FLIGHT:
            # A micrometre of hysteresis: the foot that just left at zero force must not be
            # "re-contacted" by the guard's own rounding.
            return float(m.foot_position_world(q)[1] - self.h_tramp + GUARD_HYSTERESIS_M)
        if mode == STICK:
            _, lam = self._accel(q, v, tau, STICK)
            return float(lam[1])
        if mode == TRAMP:
            Jf = m.jacobian_foot_world(q)
            y = m.foot_position_world(q)[1]
            return float(self.k_tramp * (self.h_tramp - y) - self.c_tramp * (Jf[1] @ v))
        if mode == SLIDE:
            # Two guards: the normal force stays >= 0 (else take-off) and the sliding velocity
            # keeps its sign (else the foot sticks). Scaled to comparable magnitudes.
            vt = float(m.jacobian_foot_world(q)[0] @ v)
            _, lam = self._accel(q, v, tau, SLIDE)
            return min(vt * self._slide_sign * 1e3, float(lam[1]))
        return 1.0

    def _advance(self, h: float, tau: np.ndarray) -> None:
        """Integrate ``h`` seconds, locating mode switches inside the step."""
        remaining = h
        switches_now = 0  # mode switches at the current instant (no time passed between them)
        t_switch = math.nan
        for _ in range(MAX_SWITCHES_PER_STEP):
            if remaining <= 1e-12:
                break
            if self.t == t_switch:
                switches_now += 1
                if switches_now >= ZERO_TIME_SWITCHES:
                    break  # no consistent contact mode here: finish the step as it is
            else:
                switches_now = 0
            mode = self.mode
            qn, vn, a, lam = self._rk4(self.q, self.v, remaining, tau, mode)
            g0 = float(lam[1]) if mode == STICK else self._event_value(self.q, self.v, tau, mode)
            if g0 < -1e-9 and mode in (STICK, SLIDE, TRAMP):
                # The torque changed at this control step and the ground already pulls:
                # take off (or stick) now, before integrating.
                t_switch = self.t
                self._switch(tau)
                continue
            g1 = self._event_value(qn, vn, tau, mode)
            if not (g0 >= -1e-9 and g1 < 0.0) or mode == CLAMPED:
                self._commit(qn, vn, a, lam, remaining, mode)
                remaining = 0.0
                break
            s, qs, vs = self._locate(tau, mode, remaining, g0, g1, qn, vn, a)
            self._commit(qs, vs, a, lam, s, mode)
            remaining -= s
            t_switch = self.t
            self._switch(tau)
        if remaining > 1e-12:
            # Out of mode switches (or cycling through modes at one instant: the pinned foot
            # needs a pull, the free foot falls back, the slide reverses): finish the step in
            # the current mode rather than let the plant's clock fall behind the controller's.
            self.events.append(SimEvent(self.t, "mode_chatter",
                                        f"{switches_now + 1} mode switches at one instant"
                                        if switches_now >= ZERO_TIME_SWITCHES else
                                        f"{MAX_SWITCHES_PER_STEP} mode switches in one step"))
            mode = self.mode
            qn, vn, a, lam = self._rk4(self.q, self.v, remaining, tau, mode)
            self._commit(qn, vn, a, lam, remaining, mode)

    def _locate(self, tau: np.ndarray, mode: str, h: float, g0: float, g1: float,
                qn: np.ndarray, vn: np.ndarray, a0: np.ndarray
                ) -> tuple[float, np.ndarray, np.ndarray]:
        """Where the guard of ``mode`` crosses zero inside the step ``h``.

        Returns the step size to it and the RK4 state there.

        Done when the guard of the RK4 state is within 1 ns of its zero (at the guard's mean
        rate over the step) or the bracket is that narrow: a force guard never reaches 1e-10 N.
        The Illinois (regula falsi) search runs first on the step's cubic Hermite interpolant
        (positions from the velocities, velocities from the accelerations at both ends), which
        costs no integration, then on RK4 states from the bracket that leaves: 2-4 RK4 steps
        where a search on RK4 states alone took 5-14.
        """
        g_tol = max(EVENT_TIME_TOL_S * abs(g1 - g0) / h, 1e-12)
        q0, v0 = self.q, self.v
        an = self._accel(qn, vn, tau, mode)[0] if mode != FLIGHT else None

        def interpolated(s: float) -> float:
            th = s / h
            t2, t3 = th * th, th * th * th
            h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + th, 3 * t2 - 2 * t3, t3 - t2
            q = h00 * q0 + h10 * h * v0 + h01 * qn + h11 * h * vn
            v = (h00 * v0 + h10 * h * a0 + h01 * vn + h11 * h * an if an is not None
                 else (1 - th) * v0 + th * vn)  # the flight guard reads positions only
            return self._event_value(q, v, tau, mode)

        state: list[np.ndarray] = []  # the RK4 state of the last point integrated

        def integrated(s: float) -> float:
            qs, vs, _, _ = self._rk4(q0, v0, s, tau, mode)
            state[:] = [qs, vs]
            return self._event_value(qs, vs, tau, mode)

        s = _illinois(interpolated, 0.0, h, g0, g1, g_tol)[0]
        # polish on RK4 states: the estimate, then a point just across the zero from it
        lo, hi, glo, ghi = 0.0, h, g0, g1
        rate = (g1 - g0) / h
        for _ in range(2):
            gs = integrated(s)
            if abs(gs) < g_tol:
                return s, state[0], state[1]
            if gs < 0.0:
                hi, ghi = s, gs
            else:
                lo, glo = s, gs
            if hi - lo < EVENT_TIME_TOL_S:
                return s, state[0], state[1]
            s = s - 2.0 * gs / rate if rate != 0.0 else 0.5 * (lo + hi)
            if not lo < s < hi:
                s = 0.5 * (lo + hi)
        s = _illinois(integrated, lo, hi, glo, ghi, g_tol)[0]
        return s, state[0], state[1]

    def _commit(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, lam: np.ndarray, h: float,
                mode: str) -> None:
        if mode == STICK:
            # Project back onto the constraint manifold (RK4 drifts at O(h^5), ~1e-10 m a
            # step: one Newton step leaves ~1e-18 m).
            err = self.model.foot_position_world(q) - self.contact_point
            J = self.model.jacobian_foot_world(q)
            q = q - J.T @ _solve_spd(J @ J.T, err)
            J = self.model.jacobian_foot_world(q)
            v = v - self._project_velocity(q, v, J)
        elif mode == CLAMPED:
            v[RAIL] = 0.0
        if not math.isfinite(float(q.sum() + v.sum())):
            raise SimulationError(f"t={self.t:.4f}s: non-finite state q={q} v={v} ({mode})")
        self.q, self.v, self.a = q, v, a
        self.t += h
        if mode in (STICK, SLIDE, TRAMP):
            self.grf = lam
            self._check_stance(tau_lam=lam)
        elif mode == COMPLIANT:
            self._commit_compliant(q, v)
        else:
            self.grf = np.zeros(2)
            if mode == FLIGHT:
                self.foot_events.airborne(float(self.model.foot_position_world(q)[1]))
        self.foot_events.knee(self.t, float(self.model.knee_position_world(q)[1]))

    def _check_stance(self, tau_lam: np.ndarray) -> None:
        # Below a few percent of the weight the foot is leaving: no friction-cone verdict.
        if (self.mode == STICK and tau_lam[1] > 0.02 * self._weight
                and abs(tau_lam[0]) > self.mu * tau_lam[1]):
            self._start_slide(f"|Fx| {abs(tau_lam[0]):.0f} N > mu Fy {self.mu * tau_lam[1]:.0f} N")

    def _start_slide(self, why: str) -> None:
        J = self.model.jacobian_foot_world(self.q)
        vt = float(J[0] @ self.v)
        # Direction of incipient sliding: the sign of the tangential force excess.
        _, lam = self._accel(self.q, self.v, self.tau_applied, STICK)
        self._slide_sign = math.copysign(1.0, vt if abs(vt) > 1e-6 else -lam[0])
        self.mode = SLIDE
        self.events.append(SimEvent(self.t, "foot_slip", why))

    def _switch(self, tau: np.ndarray) -> None:
        """Leave the current mode at a located guard crossing."""
        m = self.model
        if self.mode == FLIGHT:
            self._touchdown()
        elif self.mode in (STICK, TRAMP):
            self.mode = FLIGHT
            self.foot_events.takeoff(self.t)
        elif self.mode == SLIDE:
            _, lam = self._accel(self.q, self.v, tau, SLIDE)
            if lam[1] <= 0.0:
                self.mode = FLIGHT
                self.foot_events.takeoff(self.t, "while sliding")
                return
            # The sliding velocity reached zero: the foot sticks.
            J = m.jacobian_foot_world(self.q)
            self.v -= self._project_velocity(self.q, self.v, J)
            self.contact_point = m.foot_position_world(self.q)
            self.mode = STICK
            self.events.append(SimEvent(self.t, "stick"))

    def _touchdown(self) -> None:
        m = self.model
        grazing = self.foot_events.touchdown(self.t)
        self.contact_point = m.foot_position_world(self.q)
        J = m.jacobian_foot_world(self.q)
        if self.ground == "trampoline":
            model, data = m.model, m.data
            if self.clutch_decouples_on_impact:
                model, data = m.model_no_rotor, m.data_no_rotor
            v_after = pin.impulseDynamics(model, data, self.q, self.v, J[:1], 0.0, 0.0)
            self.v = v_after.copy()
            self.mode = TRAMP
            return
        model, data = m.model, m.data
        if self.clutch_decouples_on_impact:
            model, data = m.model_no_rotor, m.data_no_rotor
        v_after = pin.impulseDynamics(model, data, self.q, self.v, J, 0.0, 0.0)
        impulse = data.impulse_c.copy()
        tiny = 1e-3 * self._weight * self.h  # a re-touch at zero relative speed
        if abs(impulse[0]) <= self.mu * impulse[1] or np.abs(impulse).max() < tiny:
            self.v = v_after.copy()
            self.mode = STICK
        else:
            v_after = pin.impulseDynamics(model, data, self.q, self.v, J[1:], 0.0, 0.0)
            self.v = v_after.copy()
            vt = float(J[0] @ self.v)
            self._slide_sign = math.copysign(1.0, vt)
            self.mode = SLIDE
            if grazing:  # the foot brushed the ground within the take-off: it slides off
                self.events.append(SimEvent(self.t, "liftoff_slide",
                                            "grazing re-touch outside the cone"))
            else:
                self.events.append(SimEvent(self.t, "foot_slip",
                                            "impact impulse outside the cone"))
        # A leg that pulls up right after the impact takes off again at once, unless the pinned
        # foot only needs the pull to stay in place: then the ground pushes while the foot
        # slides. (Taking off there would put the free foot into the ground again within
        # microseconds: a touchdown every microsecond, up to the step's limit of mode switches.)
        _, lam = self._accel(self.q, self.v, self.tau_applied, self.mode)
        if self.mode == STICK and lam[1] < 0.0:
            self._slide_sign = math.copysign(1.0, -lam[0])
            _, lam_slide = self._accel(self.q, self.v, self.tau_applied, SLIDE)
            if lam_slide[1] >= 0.0:
                self.mode = SLIDE
                self.events.append(SimEvent(self.t, "liftoff_slide",
                                            "the pinned foot would pull: it slides off"))
            else:
                self.mode = FLIGHT
                self.foot_events.takeoff(self.t, event=False)

    # --- sensing --------------------------------------------------------------------------------
    def _fill_measurement(self, tau_cmd: np.ndarray) -> None:
        meas = self.measurement
        noise = self.options.noise
        q = self.q.copy()
        for e in self._sensing:
            q = e.measured(q, tau_cmd)
        qj, dq, tau = noise.apply(q[1:], self.v[1:], tau_cmd, self._rng)
        self.tau_reported = tau
        meas.t_s = self.t
        meas.seq = self.seq
        meas.q[:] = qj
        meas.dq[:] = dq
        meas.tau_nm[:] = tau
        if self.switches is not None:
            meas.contact = self.switches.update(self.t, float(self.grf[1]))
        else:
            meas.contact = self.in_contact
        meas.q_rail_m = math.nan

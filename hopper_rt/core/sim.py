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

Plants (``SimOptions.plant``): ``ours`` keeps the rotor inertia of the ``armature`` effect in the
dynamics; its clutch carries ``tau - I_rotor qdd`` and slips beyond ``T_slip`` (the rotor then
leaves the joint). ``thesis`` is the thesis's assumption (5.1.2): the actuator inertia is not in
the dynamics and only lowers the torque limit, ``T_slip - I_act qdd``; the limit is solved at
each integration stage with the acceleration it produces (where it binds, the joint gets
``T_slip`` and the rotor's inertia: the same equations as a rotor in the dynamics), because
evaluated with the previous step's acceleration it is an explicit feedback of gain
``I_act / I_leg`` that diverges on a leg lighter than its rotors (Ghent: 0.43 against 0.04 kg m^2).
The same per-stage solution is our clutch on the compliant floor (its impacts are too fast for
the previous step's acceleration); on the rigid ground our clutch uses the previous step's
acceleration, stable there because the rotor is in the dynamics (the feedback's gain is
``I_rotor / (I_rotor + I_leg)`` < 1).

Integration (``SimOptions.error_control``): classical RK4 with an embedded third-order error
estimate (the RK4 stages and one more at the step's end: ``h/6 (k4 - f(y_1))``), sub-steps
chosen inside the control period so that the local error stays within :data:`ATOL_Q`,
:data:`ATOL_V` and :data:`RTOL`; on the nominal files a whole 1 ms step always passes (local
errors below 5e-9 m and 1.5e-7 m/s), so their results are those of fixed-step RK4. Where the
explicit steps would have to be shorter than :data:`STIFF_STEPS` per control period (stiff
damping, springs or end stops on light links), the step is taken by the L-stable Rosenbrock
method ROS2 with its embedded first-order estimate and a finite-difference Jacobian, which stays
stable at any step. Events are located inside whichever sub-step they fall in. A state that
still turns non-finite raises :class:`~hopper_rt.core.errors.SimulationError`; a step accepted
above the tolerance at the shortest step :data:`MIN_STEP_S` is reported as a
``step_tolerance`` event. Nothing diverges silently.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from hopper_rt.core.effects import (
    Armature,
    EffectSet,
    JointCoulomb,
    JointSpring,
    RailCoulomb,
    RailViscous,
    Samples,
)
from hopper_rt.core.errors import OptionError, SimulationError
from hopper_rt.core.model import HIP, KNEE, RAIL, HopperModel
from hopper_rt.core.names import ACTUATOR_LIMITS, DEFAULT_ACTUATOR_LIMITS, DEFAULT_PLANT, PLANTS
from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.sensors import ContactSwitches, SensorNoise
from hopper_rt.core.types import Measurement

__all__ = ["SensorNoise", "SimOptions", "SimEvent", "Simulator", "MODES", "plant_robot"]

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
        plant: ``ours`` or ``thesis``: the actuator physics (module docstring); the default is
            :data:`hopper_rt.core.names.DEFAULT_PLANT`.
        error_control: sub-steps chosen by the local error, stiff ones by ROS2 (the default);
            False: fixed-step RK4 of ``control_period_s / substeps`` (the simulator as it was,
            for comparisons; it can diverge on stiff files).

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
    plant: str = DEFAULT_PLANT
    error_control: bool = True

    def __post_init__(self) -> None:
        if self.actuator_limits not in ACTUATOR_LIMITS:
            raise OptionError(f"actuator_limits must be all|torque|none, got "
                             f"'{self.actuator_limits}'")
        if self.plant not in PLANTS:
            raise OptionError(f"plant must be {'|'.join(PLANTS)}, got '{self.plant}'")
        if self.substeps < 1:
            raise OptionError(f"substeps must be >= 1, got {self.substeps}")


def plant_robot(robot: RobotConfig, options: SimOptions) -> RobotConfig:
    """Return the robot as the simulated plant's dynamics model it.

    On the thesis's plant without the ``armature`` effect (thesis 5.1.2: the actuator inertia
    only lowers the torque limit); a controller built on this robot's model assumes the same
    dynamics as the plant, as the thesis's controller did on PyBullet's.

    Args:
        robot: the robot file's description.
        options: the simulator settings (their ``plant``).

    """
    if options.plant == "thesis":
        return dataclasses.replace(robot, effects=robot.effects.without(Armature))
    return robot


@dataclass(frozen=True)
class SimEvent:
    """Something that happened inside the simulation."""

    t_s: float
    kind: str
    """touchdown, takeoff, foot_slip, liftoff_slide (a re-touch at take-off that slides off
    within the step), stick, bounce, knee_contact, foot_vibration, clutch_slip, speed_limit,
    mode_chatter, step_tolerance (a sub-step accepted above the error tolerance at the shortest
    step)."""
    detail: str = ""


EVENT_TIME_TOL_S = 1e-9  # guard crossings are located to this time
MAX_SWITCHES_PER_STEP = 8  # guard crossings located within one integration step
CORE_TOUCHDOWNS = ("stick", "slide", "pull_slide", "pull_flight")
"""How a touchdown's impact ends (:meth:`Simulator._touchdown`): pinned, sliding (outside the
cone), pinned then sliding off, pinned then off the ground."""
CORE_SWITCHES = ("takeoff", *(f"touchdown:{o}" for o in CORE_TOUCHDOWNS), "takeoff_sliding",
                 "stick", "cone_slip", "mode_chatter")
"""The compiled core's switches by their number in its records (its module's ``SWITCHES``, which
must be these: :func:`_compiled_core` checks), replayed by :meth:`Simulator._core_transitions`."""
ZERO_TIME_SWITCHES = 3  # switches in a row that make a cycle (no consistent mode; or Zeno)
SLIDE_START_SPEED_M_S = 1e-6  # below this tangential speed a slide keeps its entry direction
GUARD_HYSTERESIS_M = 1e-6  # touchdown is the foot 1 um below the surface
ATOL_Q = 1e-8  # m, rad: local error allowed per integration step on positions
ATOL_V = 1e-6  # m/s, rad/s: ... and on velocities
RTOL = 1e-6  # relative to the state's magnitude
MIN_STEP_S = 1e-8  # the shortest sub-step; one accepted above the tolerance here is reported
STIFF_STEPS = 50  # explicit sub-steps per control period beyond which a step is stiff (ROS2)
STIFF_RHO_H = 2.0  # ... if its stages' Lipschitz estimate times the step also exceeds this
STIFF_TOLERANCE = 100.0  # ROS2 steps (taken for stability) meet 100 times looser tolerances
STIFF_HOLD_PERIODS = 20  # control periods a stiff step keeps ROS2 before RK4 is tried again
ROS2_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)  # L-stable ROS2 (Verwer et al. 1999)
STOP_STIFFNESS = 5000.0  # N m/rad, mechanical end stops at the joint limits
STOP_DAMPING = 50.0  # N m s/rad

FOOT_MASS_NORMAL_KG = 2.0  # smallest effective mass of the Ghent foot along the normal (folded)
FOOT_MASS_SHEAR_KG = 1.0  # ... and along the floor (straight leg); they set the compliant step
FOOT_SLIP_DISTANCE_M = 5e-3  # the contact point sliding this far in one stance is a foot slip

BOUNCE_CLEARANCE_M = 1e-3  # a re-contact counts as a bounce if the foot rose this high
VIBRATION_BOUNCES = 3  # bounces within two vibration windows that make 'foot vibration'

SLIP_KINDS = ("knee_contact", "foot_vibration", "foot_slip")
"""Events that count as the thesis's 'slip' (a failed jump)."""
BLOCK_STATE = ("q", "q", "q", "v", "v", "v", "a", "a", "a", "t", "mode", "contact_point",
               "contact_point", "_slide_sign", "_h_next", "_anchor_x", "_slid_m", "_loaded",
               "_clutch_slipping", "_clutch_slipping_now", "grf", "grf", "tau_applied",
               "tau_applied", "_tau_drive", "_tau_drive", "tau_reported", "tau_reported",
               "external_torque", "external_torque", "_stiff_periods", "seq",
               "measurement.t_s", "measurement.seq", "measurement.q", "measurement.q",
               "measurement.dq", "measurement.dq", "measurement.tau_nm", "measurement.tau_nm",
               "measurement.contact")
"""The Simulator's attributes a block of the compiled core holds, in the order of
``Simulator._block_state`` (and of ``BlockState`` in ``_simcore.cpp``); ``mode`` as its index in
:data:`MODES`."""


def _chatter_detail(switches: int, in_a_row: bool) -> str:
    """The detail of a ``mode_chatter`` event: ``switches`` located, in a row or not.

    In a row: every sub-step since the first of them ended at a switch (a cycle through the
    modes at one instant, or re-touches at shrinking intervals).
    """
    return (f"{switches} mode switches in a row" if in_a_row else
            f"{switches} mode switches in one step")


def _cone_detail(fx_abs: float, mu_fy: float) -> str:
    """The ``foot_slip`` event's detail: the pinned foot's force out of the friction cone."""
    return f"|Fx| {fx_abs:.0f} N > mu Fy {mu_fy:.0f} N"


def _solve_spd(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve a 1x1 or 2x2 symmetric system in closed form (numpy's solve costs ~5 us)."""
    if A.shape[0] == 1:
        return b / A[0, 0]
    a, c, d = A[0, 0], A[0, 1], A[1, 1]
    det = a * d - c * c
    return np.array([d * b[0] - c * b[1], a * b[1] - c * b[0]]) / det


class _Step(NamedTuple):
    """One integration step from the current state."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    """Accelerations at the step's start."""
    lam: np.ndarray
    """Contact force at the step's start."""
    err: float
    """Local error estimate over its tolerance (<= 1: accepted; 0 without error control)."""
    a_end: np.ndarray | None
    """Accelerations at the step's end (None: not evaluated)."""
    lam_end: np.ndarray | None
    """Contact force at the step's end."""
    stiffness: float = 0.0
    """``h`` times the local Lipschitz estimate from two stages (RK4 with error: above
    :data:`STIFF_RHO_H` the step is outside RK4's stability region: stiff)."""


def _error_norm(dq: list[float], dv: list[float], q0: list[float], v0: list[float],
                qn: list[float], vn: list[float], scale: float = 1.0) -> float:
    """Return the largest local error over its tolerance.

    The tolerances are :data:`ATOL_Q`, :data:`ATOL_V` and :data:`RTOL`, times ``scale``.
    """
    worst = 0.0
    aq, av, rt = ATOL_Q * scale, ATOL_V * scale, RTOL * scale
    for i in range(3):
        e = abs(dq[i]) / (aq + rt * max(abs(q0[i]), abs(qn[i])))
        if e > worst:
            worst = e
        e = abs(dv[i]) / (av + rt * max(abs(v0[i]), abs(vn[i])))
        if e > worst:
            worst = e
    return worst if math.isfinite(worst) else math.inf


def _minverse(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """M(q)^-1 of ``model`` by Pinocchio's ABA-based algorithm (it fills the upper triangle)."""
    Mi = pin.computeMinverse(model, data, q).copy()
    Mi[1, 0], Mi[2, 0], Mi[2, 1] = Mi[0, 1], Mi[0, 2], Mi[1, 2]
    return Mi


def _illinois(g: Callable[[float], float], lo: float, hi: float, glo: float, ghi: float,
              g_tol: float, iterations: int = 30) -> tuple[float, float]:
    """Find the zero of ``g`` in ``[lo, hi]`` (``glo >= 0 > ghi``) by the Illinois method.

    Regula falsi with Illinois halving: returns ``(s, g(s))`` once ``|g(s)| < g_tol`` or the
    bracket is narrower than ``EVENT_TIME_TOL_S``; the last point evaluated is the one returned.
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


SIMCORE_LAWS = {JointCoulomb.name: "j", RailCoulomb.name: "r", JointSpring.name: "s"}
"""The force laws (besides viscous friction) the compiled core has (``Effect.compiled_form``),
with the letter it knows each by."""


def _compiled_core(sim: Simulator) -> tuple[Any | None, str]:
    """Return the compiled core for ``sim`` (``hopper_rt.core._simcore``), or None and why."""
    from hopper_rt.core import compiled

    if compiled.pure_requested():
        return None, f"{compiled.PURE_ENV} is set"
    if compiled.flag_set(compiled.SIM_PYTHON_ENV):
        return None, f"{compiled.SIM_PYTHON_ENV} is set"
    if not sim.options.error_control:
        return None, "fixed-step RK4 asked for"
    try:
        from hopper_rt.core import _simcore  # type: ignore[attr-defined]
    except ImportError:
        return None, "the C++ step is not built"
    stale = compiled.stale_reason("hopper_rt.core._simcore",
                                  Path(__file__).with_name("_simcore.cpp"),
                                  Path(__file__).with_name("_pinmodel.hpp"),
                                  Path(__file__).with_name("_plant_abi.hpp"))
    if stale:
        return None, stale
    if tuple(getattr(_simcore, "SWITCHES", ())) != CORE_SWITCHES:
        return None, "the C++ step records other switches than this Python path replays"
    # each force effect's law as the core computes it (Effect.compiled_form), in library order
    # (viscous friction of zero, which _other_forces keeps as a force effect, adds nothing)
    forms = []
    for e in sim._other_forces:
        form = e.compiled_form()
        if form is None:
            return None, f"effect {e.name} has no compiled form"
        if form[0] != "viscous":
            forms.append(form)
    laws = dict(forms)
    if len(laws) != len(forms) or not set(laws) <= set(SIMCORE_LAWS):
        return None, "a force law the core does not know"
    m = sim.model.model
    kinds = [j.shortname() for j in m.joints[1:]]
    foot, knee = m.frames[sim.model.foot_frame], m.frames[sim.model.knee_frame]
    if kinds != ["JointModelPY", "JointModelRZ", "JointModelRZ"] or not (
            foot.parentJoint == knee.parentJoint == 3):
        return None, "a model tree the core does not know"
    desc = sim.model.tree_description()
    jc, rc, js = (laws.get(law) for law in SIMCORE_LAWS)
    c = sim.foot
    br, bh, bk = sim._viscous_f
    params: dict[str, Any] = {
        "br": br, "bh": bh, "bk": bk, "lo_hip": sim._lo[HIP], "lo_knee": sim._lo[KNEE],
        "hi_hip": sim._hi[HIP], "hi_knee": sim._hi[KNEE], "stop_stiffness": STOP_STIFFNESS,
        "stop_damping": STOP_DAMPING,
        "jc_on": jc is not None, "jc_hip": jc[0] if jc else 0.0, "jc_knee": jc[1] if jc else 0.0,
        "jc_velocity_scale": jc[2] if jc else 1.0, "jc_stiction": bool(jc and jc[3]),
        "jc_stiction_ratio": jc[4] if jc else 1.0, "jc_stribeck_velocity": jc[5] if jc else 1.0,
        "rc_on": rc is not None, "rc_f": rc[0] if rc else 0.0,
        "rc_velocity_scale": rc[1] if rc else 1.0,
        "js_on": js is not None, "js_hip": js[0] if js else 0.0, "js_knee": js[1] if js else 0.0,
        "js_rest_hip": js[2] if js else 0.0, "js_rest_knee": js[3] if js else 0.0,
        "effect_order": "".join(SIMCORE_LAWS[law] for law, _ in forms),
        "mu": sim.mu, "k_tramp": sim.k_tramp, "c_tramp": sim.c_tramp, "h_tramp": sim.h_tramp,
        "foot_hunt_crossley": c.foot_model == "hunt_crossley", "foot_k": c.foot_stiffness_n_m,
        "foot_n": c.foot_exponent, "foot_c": c.foot_damping_n_s_m,
        "foot_lambda": c.foot_hc_damping_s_m, "shear_k": c.shear_stiffness_n_m,
        "shear_c": c.shear_damping_n_s_m, "tau_slip": sim.tau_slip,
        "clutch_inertia_hip": sim._clutch_inertia[0],
        "clutch_inertia_knee": sim._clutch_inertia[1], "thesis": sim.thesis_plant,
        "limits_on": sim._limits_on, "weight": sim._weight, "atol_q": ATOL_Q, "atol_v": ATOL_V,
        "rtol": RTOL, "min_step": MIN_STEP_S, "stiff_steps": float(STIFF_STEPS),
        "stiff_rho_h": STIFF_RHO_H, "guard_hysteresis": GUARD_HYSTERESIS_M,
        "slide_start_speed": SLIDE_START_SPEED_M_S, "foot_slip_distance": FOOT_SLIP_DISTANCE_M,
        "rigid": sim.ground == "rigid", "decouples_on_impact": sim.clutch_decouples_on_impact,
        "limits_all": sim.options.actuator_limits == "all", "speed_max": sim.speed_max,
        "step": sim.h}
    params = {k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
              for k, v in params.items()}
    return _simcore.SimCore(desc, params), ""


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
        self.thesis_plant = opts.plant == "thesis"
        """The thesis's plant: no rotor in the dynamics, the limit ``T_slip - I_act qdd``."""
        self.model = HopperModel(plant_robot(robot, opts), extra_payload_kg=opts.extra_payload_kg)
        self.effects: EffectSet = effects
        self._sensing = effects.of_kind("sensing")
        self._perfect_sensors = not self._sensing and opts.noise == SensorNoise()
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
        arm = self.model.model.armature
        self._rotor = (float(arm[HIP]), float(arm[KNEE]))
        """The rotor inertias in the dynamics (hip, knee) [kg m^2]."""
        self._clutch_inertia = ((-self.i_act, -self.i_act) if self.thesis_plant
                                else self._rotor)
        """d in the clutch law: the drive's torque less d qdd stays within +-T_slip [kg m^2]."""
        self._limits_on = opts.actuator_limits != "none"
        self._dyn = (self.model.model, self.model.data)
        self.integrations = 0
        """Integration steps taken so far (RK4 or ROS2, rejected ones and event location
        included)."""
        self.rejected_steps = 0
        """Sub-steps the error control rejected and retook shorter."""
        self.stiff_steps = 0
        """Sub-steps taken by ROS2 (stiff)."""
        self._weight = self.model.total_mass_kg * robot.gravity_m_s2
        self.clutch_decouples_on_impact = (act.kind == "series_clutched"
                                           and opts.actuator_limits != "none")
        substeps = opts.substeps
        if self.ground == "compliant":
            substeps = max(substeps, math.ceil(opts.control_period_s / self.compliant_step_s()
                                               - 1e-9))
        self.substeps = substeps
        self.h = opts.control_period_s / substeps
        self._h_next = self.h  # the error control's next sub-step [s]
        self._stiff_periods = 0  # control periods left on ROS2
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
        self._core, why = _compiled_core(self)
        self.core = "compiled (C++)" if self._core is not None else f"Python ({why})"
        """Which path integrates: ``compiled (C++)`` or ``Python (why)``."""
        self.core_steps = 0
        """Control (sub-)steps the compiled core took; the others were the Python path's."""
        self.core_event_steps = 0
        """Of those, the steps in which the core switched modes (:meth:`_core_transitions`)."""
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
        self._tau_drive = np.zeros(2)  # the torque into the dynamics' clutch law (this period)
        self._h_next = self.h
        self._stiff_periods = 0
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
        hip, knee = tau_cmd.tolist()
        if not (math.isfinite(hip) and math.isfinite(knee)):
            raise SimulationError(f"t={self.t:.4f}s: non-finite torque command {tau_cmd}")
        if self.delay_s > 0.0:  # the delay effect's buffer
            self._cmd_history.append((self.t, tau_cmd.copy()))
        for _ in range(self.substeps):
            tau = self._actuate(tau_cmd)
            if not (self._core is not None and self._stiff_periods == 0
                    and self._compiled_advance(self.h, tau)):
                self._advance(self.h, tau)
            if self._stiff_periods > 0:
                self._stiff_periods -= 1
        if self.thesis_plant and self._limits_on and self.ground != "compliant":
            if self._clutch_slipping_now and not self._clutch_slipping:
                self.events.append(SimEvent(self.t, "clutch_slip",
                                            "torque limit T_slip - I_act qdd (thesis plant), "
                                            f"command {tau_cmd.round(1)}"))
            self._clutch_slipping = self._clutch_slipping_now
            self._clutch_slipping_now = False
        self.seq += 1
        self._fill_measurement(tau_cmd)
        return self.measurement

    # --- blocks of control periods ---------------------------------------------------------------
    def block_ready(self) -> str:
        """Say why the compiled core cannot step this plant in blocks ("" if it can).

        A run on the simulated rig as fast as possible goes in blocks of ticks, each block one
        C++ call (:meth:`hopper_rt.runtime.loop.Runtime.run`): the core holds the plant's state
        and does what :meth:`step` does, for what it covers: one integration step a control
        period, no actuation effect (delay, torque scale), our clutch, perfect sensors, no
        contact switches. A period its step cannot take (a trampoline or compliant contact, a
        knee contact, a stiff step...) runs on the Python path: :meth:`_block_python_step`.
        """
        if self._core is None:
            return f"the simulator's step is {self.core}"
        if type(self).step is not _STEP or "step" in vars(self):
            return "Simulator.step is replaced"
        if self.substeps != 1:
            return "more than one integration step a control period"
        if self.delay_s > 0.0 or self._actuation:
            return "an actuation effect"
        if self.thesis_plant:
            return "the thesis's plant"
        if not self._perfect_sensors:
            return "sensor noise or a sensing effect"
        if self.switches is not None:
            return "contact switches"
        return ""

    def plant_period(self) -> Any:
        """Return the compiled core's period for blocks (a capsule; see :meth:`block_ready`)."""
        assert self._core is not None
        return self._core.plant_period(self)

    def _block_state(self) -> tuple[float, ...]:
        """The state a block takes in (its fields: :data:`BLOCK_STATE`)."""
        m = self.measurement
        return (*self.q.tolist(), *self.v.tolist(), *self.a.tolist(), self.t,
                float(MODES.index(self.mode)), *self.contact_point.tolist(), self._slide_sign,
                self._h_next, self._anchor_x, self._slid_m, float(self._loaded),
                float(self._clutch_slipping), float(self._clutch_slipping_now),
                *self.grf.tolist(), *self.tau_applied.tolist(), *self._tau_drive.tolist(),
                *self.tau_reported.tolist(), *self.external_torque.tolist(),
                float(self._stiff_periods), float(self.seq), m.t_s, float(m.seq), *m.q.tolist(),
                *m.dq.tolist(), *m.tau_nm.tolist(), float(m.contact))

    def _block_store(self, state: tuple[float, ...],
                     events: list[tuple[float, float, float, float, float, float]],
                     counts: tuple[int, int, int, int]) -> None:
        """Take a block's state back, and record its events as :meth:`step` would have.

        ``events``, in order: ``(0, t, kind, foot_max, x, y)`` a switch of the core
        (:meth:`_core_transitions`), ``(1, 0, 0, foot_max, 0, 0)`` the foot's highest point in
        flight during a step, ``(2, t, hip, knee, 0, 0)`` the clutch starting to slip under the
        command (hip, knee). ``counts``: integration steps, rejected ones, control steps of the
        core, and those of them that switched.
        """
        s = state
        self.q, self.v, self.a = np.array(s[0:3]), np.array(s[3:6]), np.array(s[6:9])
        self.t = s[9]
        self.mode = MODES[int(s[10])]
        self.contact_point = np.array(s[11:13])
        self._slide_sign, self._h_next, self._anchor_x, self._slid_m = s[13:17]
        self._loaded, self._clutch_slipping, self._clutch_slipping_now = (
            s[17] != 0.0, s[18] != 0.0, s[19] != 0.0)
        self.grf, self.tau_applied = np.array(s[20:22]), np.array(s[22:24])
        self._tau_drive, self.tau_reported = np.array(s[24:26]), np.array(s[26:28])
        # (s[28:30], the external torque, is read by the block, never changed)
        self._stiff_periods, self.seq = int(s[30]), int(s[31])
        m = self.measurement
        m.t_s, m.seq, m.contact = s[32], int(s[33]), s[40] != 0.0
        m.q[:], m.dq[:], m.tau_nm[:] = s[34:36], s[36:38], s[38:40]
        self.integrations += counts[0]
        self.rejected_steps += counts[1]
        self.core_steps += counts[2]
        self.core_event_steps += counts[3]
        fe = self.foot_events
        for kind, t_s, a, b, x, y in events:
            if kind == 0.0:
                self._core_transitions([(t_s, int(a), b, x, y)])
            elif kind == 1.0:
                fe.airborne(b)
            else:  # as _actuate records it
                self.events.append(SimEvent(t_s, "clutch_slip",
                                            f"command {np.array((a, b)).round(1)}"))

    def _block_python_step(self, tau_hip: float, tau_knee: float) -> str | None:
        """A block's period on the Python path: :meth:`step`; what it raised, as a message."""
        try:
            self.step(np.array((tau_hip, tau_knee)))
        except Exception as err:  # noqa: BLE001 - the runtime trips on it, as on a failed write
            return f"{err}"
        return None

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

    def _clutch_bounds(self, j: int, a_j: float) -> tuple[float, float]:
        """Return the drive torques the clutch law lets through at joint ``j`` at ``a_j``.

        The drive's torque less ``d qdd`` stays within ``+-T_slip`` (thesis 5:
        ``T_max = T_slip - I_act qdd``, qdd the motor acceleration, signed): ``d`` is the rotor
        inertia in the dynamics on our plant (the clutch carries ``tau - I_rotor qdd``) and
        ``-I_act`` on the thesis's.

        Returns:
            ``(lowest, highest)`` drive torque [N m].

        """
        rotor = self._clutch_inertia[j] * a_j
        return -self.tau_slip + rotor, self.tau_slip + rotor

    def _torque_received(self, a: np.ndarray) -> np.ndarray:
        """Return the torque the joints receive at the acceleration ``a`` (the clutch law)."""
        out = []
        for j in (0, 1):
            lo, hi = self._clutch_bounds(j, float(a[1 + j]))
            out.append(min(max(float(self._tau_drive[j]), lo), hi))
        return np.array(out)

    def _actuate(self, tau_cmd: np.ndarray) -> np.ndarray:
        """Return the drive torque: delay, torque scale, clutch saturation, actuator limits."""
        tau = self._delayed_command(tau_cmd)
        for e in self._actuation:
            tau = e.apply(tau)
        limits = self.options.actuator_limits
        out = [float(tau[0]), float(tau[1])]
        slipping = False
        # Our clutch on the rigid ground and trampoline: the law with the last step's
        # acceleration; elsewhere (thesis plant, compliant floor) it is solved at each stage.
        one_step_late = (self._limits_on and not self.thesis_plant and self.mode != COMPLIANT)
        a, v = self.a.tolist(), self.v.tolist()
        for j in (0, 1):
            x = out[j]
            if one_step_late:
                lo, hi = self._clutch_bounds(j, a[1 + j])
                if x > hi or x < lo:
                    slipping = True
                    x = min(max(x, lo), hi)
            if limits == "all":
                # Speed governor: torque in the direction of motion fades out over the last
                # 5 % below the output speed limit, so the speed never exceeds it.
                w = v[1 + j]
                if x * w > 0.0:
                    band = 0.05 * self.speed_max
                    x *= min(max((self.speed_max - abs(w)) / band, 0.0), 1.0)
            out[j] = x
        if not self.thesis_plant:  # (on the compliant floor _commit_compliant reports it)
            if slipping and not self._clutch_slipping:
                self.events.append(SimEvent(self.t, "clutch_slip",
                                            f"command {tau_cmd.round(1)}"))
            self._clutch_slipping = slipping
        self._tau_drive = np.array((out[0], out[1]))  # (a tuple: numpy takes it faster)
        self.tau_applied = self._tau_drive.copy()
        return self._tau_drive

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
        """Return the part of v that violates J v = 0."""
        return J.T @ _solve_spd(J @ J.T, J @ v)

    def _accel(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, mode: str
               ) -> tuple[np.ndarray, np.ndarray]:
        """Accelerations and contact force (world x, y) in ``mode`` for the drive torque ``tau``.

        On the thesis's plant and on our compliant floor the clutch law is solved here, at
        this instant (:meth:`_clutch`).
        """
        f = self._gen_force(q, v, tau)
        a, lam = self._dynamics(q, v, f, mode, self._dyn)
        if self._limits_on and (self.thesis_plant or mode == COMPLIANT):
            a, lam = self._clutch(q, v, f, tau, mode, a, lam)
        return a, lam

    def _dynamics(self, q: np.ndarray, v: np.ndarray, f: np.ndarray, mode: str,
                  dyn: tuple[pin.Model, pin.Data]) -> tuple[np.ndarray, np.ndarray]:
        """Accelerations and contact force in ``mode`` under the generalized force ``f``.

        Args:
            q: positions.
            v: velocities.
            f: generalized force (actuation, friction, end stops; not gravity or contact).
            mode: the contact mode.
            dyn: the Pinocchio model and data to use (their rotor inertias).

        """
        m = self.model
        model, data = dyn
        if mode == FLIGHT:
            return pin.aba(model, data, q, v, f).copy(), np.zeros(2)
        if mode == STICK:
            J = m.jacobian_foot_world(q)
            gamma = m.foot_drift_world(q, v)
            a = pin.forwardDynamics(model, data, q, v, f, J, gamma)
            return a.copy(), data.lambda_c.copy()
        if mode == CLAMPED:
            J = np.array([[1.0, 0.0, 0.0]])
            a = pin.forwardDynamics(model, data, q, v, f, J, np.zeros(1))
            return a.copy(), np.zeros(2)
        if mode == COMPLIANT:
            Jf = m.jacobian_foot_world(q)
            p = m.foot_position_world(q)
            fx, fy = self._foot_force(p, Jf @ v)
            if fy > 0.0:
                f = f + Jf[0] * fx + Jf[1] * fy
            return pin.aba(model, data, q, v, f).copy(), np.array([fx, fy])
        if mode == TRAMP:
            Jf = m.jacobian_foot_world(q)
            y = m.foot_position_world(q)[1]
            fy = self.k_tramp * (self.h_tramp - y) - self.c_tramp * float(Jf[1] @ v)
            f = f + Jf[1] * fy
            gamma = m.foot_drift_world(q, v)[:1]
            a = pin.forwardDynamics(model, data, q, v, f, Jf[:1], gamma)
            return a.copy(), np.array([data.lambda_c[0], fy])
        # SLIDE: normal constraint, Coulomb friction opposing the sliding velocity.
        Jf = m.jacobian_foot_world(q)
        vt = float(Jf[0] @ v)
        # At the start of a slide vt is ~0: the direction chosen on entry holds until it moves.
        s = math.copysign(1.0, vt) if abs(vt) > SLIDE_START_SPEED_M_S else self._slide_sign
        Mi = _minverse(model, data, q)  # Pinocchio's ABA-based M^-1 (numpy solves cost more)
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

    def _clutch(self, q: np.ndarray, v: np.ndarray, f: np.ndarray, tau: np.ndarray, mode: str,
                a: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the accelerations and contact force with the clutch law solved at this instant.

        Where the drive torque ``tau_j`` lies outside :meth:`_clutch_bounds` at the acceleration
        it produces, the law binds: the joint receives ``+-T_slip`` and its inertia changes by
        ``-d`` (our clutch slips: its rotor leaves the joint; the thesis's limit
        ``T_slip - I_act qdd``: the rotor's inertia joins it). Which joints bind, and on which
        side, is the set whose solution is consistent (a free joint's torque inside its bounds,
        a bound one's beyond: ``s (tau_j - d a_j) >= T_slip``); on the thesis's plant that set
        is unique (a box-constrained problem with the P-matrix ``1 + I_act M^-1``). The set the
        free solution points to is tried first, then the others.
        """
        guess = self._binding(tau, a, {})
        if guess is None:
            return a, lam
        self._clutch_slipping_now = True
        first = self._dynamics_bound(q, v, f, tau, mode, guess)
        if self._binding(tau, first[0], guess) is None:
            return first
        for bound in self._CLUTCH_SETS:
            if bound != guess:
                a_b, lam_b = self._dynamics_bound(q, v, f, tau, mode, bound)
                if self._binding(tau, a_b, bound) is None:
                    return a_b, lam_b
        return first  # no consistent set: the free solution's (our clutch, quasi-static)

    _CLUTCH_SETS: tuple[dict[int, float], ...] = tuple(
        {j: s for j, s in ((0, s0), (1, s1)) if s != 0.0}
        for s0 in (1.0, -1.0, 0.0) for s1 in (1.0, -1.0, 0.0) if (s0, s1) != (0.0, 0.0))
    """Every set of bound joints (joint: side), for :meth:`_clutch`."""

    def _binding(self, tau: np.ndarray, a: np.ndarray, bound: dict[int, float]
                 ) -> dict[int, float] | None:
        """Check the clutch law on the solution ``a`` with the joints ``bound``.

        Returns:
            None if it holds, else the set of bound joints its violations point to.

        """
        t_slip = self.tau_slip
        ok = True
        want: dict[int, float] = {}
        for j in (0, 1):
            x = float(tau[j])
            lo, hi = self._clutch_bounds(j, float(a[1 + j]))
            if j in bound:
                s = bound[j]
                beyond = (x >= hi - 1e-9 * t_slip) if s > 0.0 else (x <= lo + 1e-9 * t_slip)
                if beyond:
                    want[j] = s
                else:
                    ok = False
            elif x > hi or x < lo:
                ok = False
                want[j] = t_slip if x > hi else -t_slip
        if ok:
            return None
        return {j: math.copysign(1.0, s) for j, s in want.items()}

    def _dynamics_bound(self, q: np.ndarray, v: np.ndarray, f: np.ndarray, tau: np.ndarray,
                        mode: str, bound: dict[int, float]) -> tuple[np.ndarray, np.ndarray]:
        """Solve the dynamics with the joints ``bound`` (joint: side) at ``+-T_slip``."""
        f_bound = f.copy()
        rotor = list(self._rotor)
        for j, side in bound.items():
            f_bound[1 + j] += side * self.tau_slip - float(tau[j])
            rotor[j] -= self._clutch_inertia[j]
        return self._dynamics(q, v, f_bound, mode, self.model.with_rotors(*rotor))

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

    # --- integration ------------------------------------------------------------------------
    def _rk4(self, q: np.ndarray, v: np.ndarray, h: float, tau: np.ndarray, mode: str,
             first: tuple[np.ndarray, np.ndarray] | None = None, error: bool = False) -> _Step:
        """One classical RK4 step of ``h`` [s] from (q, v).

        Args:
            q: positions at the step's start.
            v: velocities there.
            h: step [s].
            tau: the drive torque (held over the step).
            mode: the contact mode.
            first: ``_accel`` at (q, v) if already evaluated (the first stage).
            error: also evaluate the end and estimate the local error: the embedded third-order
                solution of the same stages and the end's derivative (weights 1/6, 1/3, 1/3, 0,
                1/6) differs from RK4 by ``h/6 (k4 - f(y1))``.

        """
        # The stage arithmetic on plain floats (3 components: numpy's per-call overhead is the
        # larger cost); Pinocchio gets arrays.
        self.integrations += 1
        accel, arr = self._accel, np.array
        a1, lam = first if first is not None else accel(q, v, tau, mode)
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
        qn_l = [q0[i] + h6 * (v0[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]) for i in range(3)]
        vn_l = [v0[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(3)]
        qn, vn = arr(qn_l), arr(vn_l)
        if not error:
            return _Step(qn, vn, a1, lam, 0.0, None, None)
        a5, lam5 = accel(qn, vn, tau, mode)
        k5 = a5.tolist()
        err = _error_norm([h6 * (v4[i] - vn_l[i]) for i in range(3)],
                          [h6 * (k4[i] - k5[i]) for i in range(3)], q0, v0, qn_l, vn_l)
        # Stiffness: |f(Y3) - f(Y2)| / |Y3 - Y2| over the stages 2 and 3 (Hairer & Wanner IV.2)
        num = sum((v3[i] - v2[i]) ** 2 + (k3[i] - k2[i]) ** 2 for i in range(3))
        den = sum((q3[i] - q2[i]) ** 2 + (v3[i] - v2[i]) ** 2 for i in range(3))
        rho_h = h * math.sqrt(num / den) if den > 0.0 else 0.0
        return _Step(qn, vn, a1, lam, err, a5, lam5, rho_h)

    def _jacobian(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, mode: str,
                  a0: np.ndarray) -> np.ndarray:
        """d(v, a)/d(q, v) (6x6) at (q, v) by forward differences of ``_accel``."""
        jac = np.zeros((6, 6))
        jac[0:3, 3:6] = np.eye(3)
        y = np.concatenate((q, v))
        for i in range(6):
            eps = 1.5e-8 * max(1.0, abs(float(y[i])))
            yp = y.copy()
            yp[i] += eps
            jac[3:6, i] = (self._accel(yp[:3], yp[3:], tau, mode)[0] - a0) / eps
        return jac

    def _ros2(self, q: np.ndarray, v: np.ndarray, h: float, tau: np.ndarray, mode: str,
              first: tuple[np.ndarray, np.ndarray], jac: np.ndarray) -> _Step:
        """One step of the L-stable Rosenbrock method ROS2, with its local error estimate.

        ``W = I - gamma h J``, ``W k1 = f(y0)``, ``W k2 = f(y0 + h k1) - 2 k1``,
        ``y1 = y0 + 3/2 h k1 + 1/2 h k2``; the embedded first-order solution ``y0 + h k1``
        differs by ``h/2 (k1 + k2)``.

        Args:
            q: positions at the step's start.
            v: velocities there.
            h: step [s].
            tau: the drive torque (held over the step).
            mode: the contact mode.
            first: ``_accel`` at (q, v).
            jac: :meth:`_jacobian` at (q, v).

        """
        self.integrations += 1
        self.stiff_steps += 1
        a0, lam = first
        y0 = np.concatenate((q, v))
        w = np.eye(6) - (ROS2_GAMMA * h) * jac
        k1 = np.linalg.solve(w, np.concatenate((v, a0)))
        y2 = y0 + h * k1
        f2 = np.concatenate((y2[3:], self._accel(y2[:3], y2[3:], tau, mode)[0]))
        k2 = np.linalg.solve(w, f2 - 2.0 * k1)
        y1 = y0 + h * (1.5 * k1 + 0.5 * k2)
        qn, vn = y1[:3].copy(), y1[3:].copy()
        a_end, lam_end = self._accel(qn, vn, tau, mode)
        e = (0.5 * h) * (k1 + k2)
        err = _error_norm(e[:3].tolist(), e[3:].tolist(), q.tolist(), v.tolist(), qn.tolist(),
                          vn.tolist(), STIFF_TOLERANCE)
        return _Step(qn, vn, a0, lam, err, a_end, lam_end)

    def _substep(self, remaining: float, tau: np.ndarray, mode: str,
                 first: tuple[np.ndarray, np.ndarray]) -> tuple[_Step, float, Callable[..., _Step]]:
        """Take the next sub-step of at most ``remaining`` [s] that meets the error tolerance.

        Returns:
            The step, its length [s] and the stepper that took it (``stepper(s)`` integrates
            ``s`` seconds from the same start with the same method: event location).

        """
        q, v = self.q, self.v
        if not self.options.error_control:
            st = self._rk4(q, v, remaining, tau, mode, first)
            return st, remaining, lambda s: self._rk4(q, v, s, tau, mode, first)
        h = min(remaining, self._h_next)
        if remaining - h < 0.05 * h:  # no sliver left at the period's end
            h = remaining
        jac: np.ndarray | None = None
        rejected = False
        while True:
            stiff = self._stiff_periods > 0
            if stiff:
                if jac is None:
                    jac = self._jacobian(q, v, tau, mode, first[0])
                st = self._ros2(q, v, h, tau, mode, first, jac)
                order = 2.0
            else:
                st = self._rk4(q, v, h, tau, mode, first, error=True)
                order = 4.0
            err = st.err
            if err <= 1.0 or h <= MIN_STEP_S:
                break
            self.rejected_steps += 1
            rejected = True
            h = max(MIN_STEP_S, h * max(0.1, 0.9 * err ** (-1.0 / order)))
            if not stiff and h < self.h / STIFF_STEPS and st.stiffness > STIFF_RHO_H:
                self._stiff_periods = STIFF_HOLD_PERIODS
        if err > 1.0:
            self.events.append(SimEvent(self.t, "step_tolerance",
                                        f"local error {err:.3g} x the tolerance at the shortest "
                                        f"step {MIN_STEP_S:g} s ({mode})"))
        grow = 5.0 if err < 1e-4 else min(5.0, 0.9 * err ** (-1.0 / order))
        proposal = min(self.h, max(h * grow, MIN_STEP_S))
        # a step cut short by the period's end or an event says nothing against a longer one
        self._h_next = proposal if rejected else max(self._h_next, proposal)
        if stiff and jac is not None:
            jac_used = jac
            if h * float(np.abs(np.linalg.eigvals(jac)).max()) < STIFF_RHO_H:
                # RK4 would be stable at this step: the accuracy, not stiffness, limits it
                self._stiff_periods = 0
            return st, h, lambda s: self._ros2(q, v, s, tau, mode, first, jac_used)
        return st, h, lambda s: self._rk4(q, v, s, tau, mode, first)

    def _event_value(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, mode: str,
                     lam: np.ndarray | None = None) -> float:
        """Return the guard of ``mode``: the mode ends where it crosses from >= 0 to < 0.

        ``lam``: the contact force at (q, v) if already evaluated.
        """
        m = self.model
        if mode == FLIGHT:
            # A micrometre of hysteresis: the foot that just left at zero force must not be
            # "re-contacted" by the guard's own rounding.
            return float(m.foot_position_world(q)[1] - self.h_tramp + GUARD_HYSTERESIS_M)
        if mode == STICK:
            if lam is None:
                _, lam = self._accel(q, v, tau, STICK)
            return float(lam[1])
        if mode == TRAMP:
            Jf = m.jacobian_foot_world(q)
            y = m.foot_position_world(q)[1]
            return float(self.k_tramp * (self.h_tramp - y) - self.c_tramp * (Jf[1] @ v))
        if mode == SLIDE:
            # Two guards: the normal force stays >= 0 (else take-off) and the sliding velocity
            # keeps its sign (else the foot sticks). Scaled to comparable magnitudes. The slide
            # ends where the velocity has reversed by SLIDE_START_SPEED_M_S, the speed below
            # which the friction keeps the slide's direction (_dynamics): a slide starts at a
            # rounding error of zero speed, and a guard that started at its zero would locate
            # the slide's end at its start (a stick and a take-off at one instant).
            vt = float(m.jacobian_foot_world(q)[0] @ v)
            if lam is None:
                _, lam = self._accel(q, v, tau, SLIDE)
            return min((vt * self._slide_sign + SLIDE_START_SPEED_M_S) * 1e3, float(lam[1]))
        return 1.0

    def _compiled_advance(self, h: float, tau: np.ndarray) -> bool:
        """Let the compiled core integrate ``h`` seconds; False if the Python path must.

        The core takes a step only if it can take all of it: no guard crossed but the flight's
        touchdown on the rigid ground, the pinned foot's take-off and slip and a slide's end
        (which it locates and switches as :meth:`_advance` does, mode chatter included), no
        trampoline or compliant-foot contact or clutch event, no stiff or out-of-tolerance
        sub-step. Then it returns the state, the records :meth:`_advance` would have made and
        its switches (:meth:`_core_transitions`). Otherwise nothing has changed.
        """
        core = self._core
        if core is None:
            return False
        cp, ext = self.contact_point, self.external_torque
        out = np.empty(11)  # the new q, v, a and contact force (views of it: a new one each step)
        res = core.advance(out, self.q, self.v, self.a, self.t, MODES.index(self.mode),
                           *cp.tolist(), self._slide_sign, *tau.tolist(),
                           float(ext[0]), float(ext[1]), h, self.h, self._h_next,
                           self._anchor_x, self._slid_m, self._loaded, self._clutch_slipping)
        if res is None:
            return False
        (self.t, self._h_next, n_int, n_rej, foot_max, slipped, anchor, slid, slipping, mode,
         cp_x, cp_y, slide_sign, switched) = res
        self.q, self.v, self.a, self.grf = out[0:3], out[3:6], out[6:9], out[9:11]
        self.integrations += n_int
        self.rejected_steps += n_rej
        if switched is not None:
            self._core_transitions(switched)
            self.mode = MODES[mode]
            self.contact_point = np.array((cp_x, cp_y))
            self._slide_sign = slide_sign
            self.core_event_steps += 1
        if foot_max > -math.inf:
            self.foot_events.airborne(foot_max)
        if self.thesis_plant and self._limits_on:
            self.tau_applied = self._torque_received(self.a)
        if self.mode == COMPLIANT:
            self._anchor_x, self._slid_m, self._clutch_slipping = anchor, slid, slipping
        else:
            self._clutch_slipping_now = self._clutch_slipping_now or slipped
        self.core_steps += 1
        return True

    def _core_transitions(self, switched: list[tuple[float, int, float, float, float]]) -> None:
        """Record the compiled core's switches of a step, in order.

        As :meth:`_touchdown`, :meth:`_switch` and :meth:`_start_slide` record theirs. Each is
        ``(t, kind, the foot's highest point in flight before it, x, y)``, ``kind`` the number
        of a :data:`CORE_SWITCHES`: a take-off, a touchdown (how its impact ended), a slide
        leaving the ground or sticking, a slip out of the cone (x ``|Fx|``, y ``mu Fy``), mode
        chatter (x the switches, y 1 if in a row; the rest of the step in one mode, as
        :meth:`_advance`).
        """
        fe = self.foot_events
        for t_s, kind, foot_max, x, y in switched:
            if foot_max > -math.inf:
                fe.airborne(foot_max)
            name = CORE_SWITCHES[kind]
            if name == "takeoff":
                fe.takeoff(t_s)
            elif name.startswith("touchdown:"):
                self._touchdown_events(t_s, name.partition(":")[2], fe.touchdown(t_s))
            elif name == "takeoff_sliding":  # a slide ends off the ground, or pinned (_switch)
                fe.takeoff(t_s, "while sliding")
            elif name == "stick":
                self.events.append(SimEvent(t_s, "stick"))
            elif name == "cone_slip":  # the pinned foot's force left the cone (_start_slide)
                self.events.append(SimEvent(t_s, "foot_slip", _cone_detail(x, y)))
            else:  # mode_chatter: out of mode switches (_advance)
                self.events.append(SimEvent(t_s, "mode_chatter", _chatter_detail(int(x), y > 0)))

    def _advance(self, h: float, tau: np.ndarray) -> None:
        """Integrate ``h`` seconds, in error-controlled sub-steps, locating mode switches."""
        remaining = h
        switches = 0  # mode switches located in this step
        switches_now = 0  # mode switches in a row (each sub-step since the last one switched)
        t_switch = math.nan
        while remaining > 1e-12:
            if self.t == t_switch:
                switches_now += 1
            else:
                switches_now = 0
            if switches >= MAX_SWITCHES_PER_STEP or switches_now >= ZERO_TIME_SWITCHES:
                # Out of mode switches (or cycling through modes at one instant: the pinned foot
                # needs a pull, the free foot falls back, the slide reverses): finish the step in
                # the current mode rather than let the plant's clock fall behind the
                # controller's.
                in_a_row = switches_now >= ZERO_TIME_SWITCHES
                self.events.append(SimEvent(self.t, "mode_chatter", _chatter_detail(
                    switches_now + 1 if in_a_row else MAX_SWITCHES_PER_STEP, in_a_row)))
                while remaining > 1e-12:
                    mode = self.mode
                    st, hs, _ = self._substep(remaining, tau, mode,
                                              self._accel(self.q, self.v, tau, mode))
                    self._commit(st.q, st.v, st.a, st.lam, hs, mode)
                    remaining -= hs
                break
            mode = self.mode
            first = self._accel(self.q, self.v, tau, mode)
            if mode in (STICK, SLIDE, TRAMP):
                g0 = self._event_value(self.q, self.v, tau, mode, first[1])
                if g0 < -1e-9:
                    # The torque changed at this control step and the ground already pulls:
                    # take off (or stick) now, before integrating.
                    t_switch = self.t
                    switches += 1
                    self._switch(tau)
                    continue
            else:
                g0 = self._event_value(self.q, self.v, tau, mode)
            st, hs, stepper = self._substep(remaining, tau, mode, first)
            if mode == CLAMPED:
                self._commit(st.q, st.v, st.a, st.lam, hs, mode)
                remaining -= hs
                continue
            g1 = self._event_value(st.q, st.v, tau, mode, st.lam_end)
            if not (g0 >= -1e-9 and g1 < 0.0):
                self._commit(st.q, st.v, st.a, st.lam, hs, mode)
                remaining -= hs
                continue
            s, qs, vs = self._locate(tau, mode, hs, g0, g1, st, stepper)
            self._commit(qs, vs, st.a, st.lam, s, mode)
            remaining -= s
            t_switch = self.t
            switches += 1
            self._switch(tau)

    def _locate(self, tau: np.ndarray, mode: str, h: float, g0: float, g1: float, st: _Step,
                stepper: Callable[[float], _Step]) -> tuple[float, np.ndarray, np.ndarray]:
        """Find where the guard of ``mode`` crosses zero inside the sub-step ``h``.

        Returns the step size to it and the integrated state there.

        Done when the guard of the integrated state is within 1 ns of its zero (at the guard's
        mean rate over the step) or the bracket is that narrow: a force guard never reaches
        1e-10 N. The Illinois (regula falsi) search runs first on the step's cubic Hermite
        interpolant (positions from the velocities, velocities from the accelerations at both
        ends), which costs no integration, then on states integrated by ``stepper`` (the
        sub-step's own method) from the bracket that leaves: 2-4 steps where a search on
        integrated states alone took 5-14.
        """
        g_tol = max(EVENT_TIME_TOL_S * abs(g1 - g0) / h, 1e-12)
        q0, v0, a0 = self.q, self.v, st.a
        qn, vn = st.q, st.v
        an = None
        if mode != FLIGHT:
            an = st.a_end if st.a_end is not None else self._accel(qn, vn, tau, mode)[0]

        def interpolated(s: float) -> float:
            th = s / h
            t2, t3 = th * th, th * th * th
            h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + th, 3 * t2 - 2 * t3, t3 - t2
            q = h00 * q0 + h10 * h * v0 + h01 * qn + h11 * h * vn
            v = (h00 * v0 + h10 * h * a0 + h01 * vn + h11 * h * an if an is not None
                 else (1 - th) * v0 + th * vn)  # the flight guard reads positions only
            return self._event_value(q, v, tau, mode)

        state: list[np.ndarray] = []  # the integrated state of the last point evaluated

        def integrated(s: float) -> float:
            step = stepper(s)
            state[:] = [step.q, step.v]
            return self._event_value(step.q, step.v, tau, mode)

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
        if self.thesis_plant and self._limits_on:
            self.tau_applied = self._torque_received(a)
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
            self._start_slide(_cone_detail(abs(tau_lam[0]), self.mu * tau_lam[1]))

    def _start_slide(self, why: str) -> None:
        J = self.model.jacobian_foot_world(self.q)
        vt = float(J[0] @ self.v)
        # Direction of incipient sliding: the sign of the tangential force excess.
        _, lam = self._accel(self.q, self.v, self._tau_drive, STICK)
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
            self._touchdown_events(self.t, "slide", grazing)
        # A leg that pulls up right after the impact takes off again at once, unless the pinned
        # foot only needs the pull to stay in place: then the ground pushes while the foot
        # slides. (Taking off there would put the free foot into the ground again within
        # microseconds: a touchdown every microsecond, up to the step's limit of mode switches.)
        _, lam = self._accel(self.q, self.v, self._tau_drive, self.mode)
        if self.mode == STICK and lam[1] < 0.0:
            self._slide_sign = math.copysign(1.0, -lam[0])
            _, lam_slide = self._accel(self.q, self.v, self._tau_drive, SLIDE)
            if lam_slide[1] >= 0.0:
                self.mode = SLIDE
                self._touchdown_events(self.t, "pull_slide", grazing)
            else:
                self.mode = FLIGHT
                self._touchdown_events(self.t, "pull_flight", grazing)

    def _touchdown_events(self, t_s: float, outcome: str, grazing: bool) -> None:
        """The events of a touchdown at ``t_s`` whose impact ended in ``outcome``.

        One of :data:`CORE_TOUCHDOWNS`; ``grazing``: the foot only brushed the ground
        (:meth:`FootEvents.touchdown`).
        """
        if outcome == "slide":
            if grazing:  # the foot brushed the ground within the take-off: it slides off
                self.events.append(SimEvent(t_s, "liftoff_slide",
                                            "grazing re-touch outside the cone"))
            else:
                self.events.append(SimEvent(t_s, "foot_slip", "impact impulse outside the cone"))
        elif outcome == "pull_slide":
            self.events.append(SimEvent(t_s, "liftoff_slide",
                                        "the pinned foot would pull: it slides off"))
        elif outcome == "pull_flight":
            self.foot_events.takeoff(t_s, event=False)

    # --- sensing --------------------------------------------------------------------------------
    def _fill_measurement(self, tau_cmd: np.ndarray) -> None:
        meas = self.measurement
        if self._perfect_sensors:  # the true state (what noise.apply gives without noise)
            meas.q[:] = self.q[1:]
            meas.dq[:] = self.v[1:]
            meas.tau_nm[:] = tau_cmd
            self.tau_reported = meas.tau_nm.copy()
        else:
            q = self.q.copy()
            for e in self._sensing:
                q = e.measured(q, tau_cmd)
            qj, dq, tau = self.options.noise.apply(q[1:], self.v[1:], tau_cmd, self._rng)
            self.tau_reported = tau
            meas.q[:] = qj
            meas.dq[:] = dq
            meas.tau_nm[:] = tau
        meas.t_s = self.t
        meas.seq = self.seq
        if self.switches is not None:
            meas.contact = self.switches.update(self.t, float(self.grf[1]))
        else:
            meas.contact = self.in_contact
        meas.q_rail_m = math.nan


_STEP = Simulator.step
"""The step as defined here: one replaced on the class or an object (a benchmark's timer, a
test's patch) keeps a run tick by tick (:meth:`Simulator.block_ready`)."""

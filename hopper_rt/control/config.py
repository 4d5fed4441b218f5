"""Controller parameters: the ``[controller]`` table of a robot file.

Every gain and angle of the three-phase controller (thesis chapter 4) lives here, with the tuned
values of the built-in robots as defaults in their files. Values outside their sane range are load
errors. Angles are hip angles [rad]; the knee follows as q_knee = -2 q_hip (foot under the hip).
"""

from __future__ import annotations

from dataclasses import dataclass

from hopper_rt.control.contact import ContactGains
from hopper_rt.core.config import field

__all__ = [
    "FlightGains",
    "TouchdownGains",
    "FootGains",
    "LiftoffGains",
    "TrampolineGains",
    "ContactGains",
    "ControllerConfig",
]


@dataclass(frozen=True)
class FlightGains:
    """Flight: joint PD towards the flight angle."""

    kp_nm_rad: float = field(800.0, unit="N m/rad", gt=0.0, max=1e5)
    kd_nm_s_rad: float = field(40.0, unit="N m s/rad", min=0.0, max=1e4)
    angle_rad: float = field(0.35, unit="rad", min=0.0, max=1.5)
    blend_s: float = field(0.12, unit="s", min=0.0, max=1.0)
    """After take-off the PD set-point moves from the take-off angle to the flight angle over
    this time, so an extending leg does not stub the foot on the ground it just left."""


@dataclass(frozen=True)
class TouchdownGains:
    """Touchdown (buffering): leg impedance K = omega^2 m_tot, D = 2 m_tot omega zeta."""

    omega_rad_s: float = field(9.0, unit="rad/s", gt=0.0, max=200.0)
    zeta: float = field(0.6, unit="-", min=0.0, max=10.0)
    start_angle_rad: float = field(1.0, unit="rad", min=0.0, max=1.5)
    """The desired hip angle at lift-off start (theta_lift-off,des)."""
    velocity_threshold_m_s: float = field(0.5, unit="m/s", min=0.0, max=5.0)
    """Touchdown -> lift-off once the downward hip speed falls below this."""
    brake: bool = True
    """Improvement (contact mode): the touchdown keeps at least the ground force that stops
    the downward hip speed within the compression left (a soft foot does not stop the body the
    way the rigid ground's plastic impact does)."""
    min_stance_s: float = field(0.03, unit="s", min=0.0, max=0.5)
    """Contact debounce: once in stance, an open contact switch ends it only after this long
    (the foot bounces on impact; flipping back to the flight PD makes it chatter)."""


@dataclass(frozen=True)
class FootGains:
    """Cartesian foot impedance along x (touchdown and lift-off)."""

    omega_rad_s: float = field(8.0, unit="rad/s", min=0.0, max=200.0)
    zeta: float = field(0.7, unit="-", min=0.0, max=10.0)
    offset_m: float = field(0.0, unit="m", min=-0.3, max=0.3)


@dataclass(frozen=True)
class LiftoffGains:
    """Lift-off: energy shaping (thesis 4.1.2, steps 1-6)."""

    e_mult: float = field(1.0, unit="-", gt=0.0, max=5.0)
    liftoff_angle_rad: float = field(0.25, unit="rad", min=0.0, max=1.5)
    """Hip angle whose leg height defines y_lift-off,desired."""
    k_rel_min: float = field(0.5, unit="-", gt=0.0, max=10.0)
    k_rel_max: float = field(2.0, unit="-", gt=0.0, max=10.0)
    max_force_n: float = field(5000.0, unit="N", gt=0.0)
    adapt_e_mult: bool = False
    """Improvement over the thesis: adapt E_mult from the apex error of each jump."""
    adapt_gain: float = field(0.5, unit="-", min=0.0, max=2.0)

    def __post_init__(self) -> None:
        if self.k_rel_min > self.k_rel_max:
            raise ValueError(f"liftoff.k_rel_min {self.k_rel_min} > k_rel_max {self.k_rel_max}")


@dataclass(frozen=True)
class TrampolineGains:
    """Trampoline extension (thesis 4.2): series-spring omega correction, compression solution."""

    enabled: bool = False
    stiffness_n_m: float = field(5000.0, unit="N/m", gt=0.0)
    height_m: float = field(0.2, unit="m", gt=0.0)


@dataclass(frozen=True)
class ControllerConfig:
    """All controller parameters."""

    target_height_m: float = field(1.2, unit="m", gt=0.0, max=5.0)
    estimator: str = field("ballistic", choices=("ballistic", "kalman"))
    stance_force_mode: str = field("contact", choices=("thesis", "contact"))
    """``thesis``: the massless-leg mappings of chapter 4 (tau = -S J^T [0, F] + foot term in
    lift-off, the joint impedance in touchdown). ``contact`` (improvement): the same laws, then
    the pinned-foot dynamics (Pinocchio M, h, J, Jdot v) are solved so the leg's own inertia
    does not tilt the ground force: in lift-off the torques whose ground reaction is exactly
    (0, F_step) within the clutch budget, in touchdown a hip-torque correction that nulls the
    predicted horizontal ground force. Removes the foot slips of the thesis laws."""
    flight: FlightGains = field(default_factory=FlightGains)
    touchdown: TouchdownGains = field(default_factory=TouchdownGains)
    foot: FootGains = field(default_factory=FootGains)
    liftoff: LiftoffGains = field(default_factory=LiftoffGains)
    trampoline: TrampolineGains = field(default_factory=TrampolineGains)
    contact: ContactGains = field(default_factory=ContactGains)
    """Stance/flight from the contact switches (debounced by the estimator; ``raw``: the
    switches are the phase)."""

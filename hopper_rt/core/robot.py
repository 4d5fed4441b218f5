"""Robot descriptions: the TOML robot files and their validated, frozen form.

A robot file describes one rig: link geometry and inertia, actuators, contact, joint limits, the
physical effects its model has, and (in ``[controller]``) the controller's tuned parameters. The
built-in files and their loader live in :mod:`hopper_rt.robots`; users copy one, edit it and
pass it with ``--model FILE``. Loading is strict: unknown keys, missing keys and out-of-range
values raise :class:`~hopper_rt.core.errors.ModelFileError` naming the file and the dotted key.

Conventions (fixed; logs and tests depend on them):
    q = (q_rail, q_hip, q_knee). ``q_rail`` is the hip-axis height above the ground [m];
    ``q_hip`` is the upper-leg angle from the downward vertical [rad]; ``q_knee`` is the lower-leg
    angle relative to the upper leg [rad]. Planar x forward, y up. The foot relative to the hip is
    (l_upp sin q_hip + l_low sin(q_hip+q_knee), -(l_upp cos q_hip + l_low cos(q_hip+q_knee))).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from hopper_rt.core.config import field
from hopper_rt.core.effects import EffectSet
from hopper_rt.core.sensors import SwitchSettings

__all__ = [
    "Geometry",
    "Body",
    "Link",
    "Actuator",
    "Contact",
    "JointLimits",
    "Calibration",
    "RobotConfig",
    "JOINTS",
]

JOINTS = ("rail", "hip", "knee")
"""Names of the generalized coordinates, in order."""


@dataclass(frozen=True)
class Geometry:
    """Segment lengths [m]."""

    upper_length_m: float = field(unit="m", min=0.02, max=2.0)
    lower_length_m: float = field(unit="m", min=0.02, max=2.0)


@dataclass(frozen=True)
class Body:
    """The hip base: everything that slides on the rail with the hip axis."""

    mass_kg: float = field(unit="kg", gt=0.0, max=500.0)


@dataclass(frozen=True)
class Link:
    """One leg segment.

    ``com_from_joint_m`` is measured along the segment from its proximal joint, positive towards
    the distal end (a negative value puts the centre of mass above the hip axis, as on the Ghent
    upper leg). ``inertia_com_kg_m2`` is the planar (z) moment of inertia about the centre of mass,
    as in a URDF.
    """

    mass_kg: float = field(unit="kg", gt=0.0, max=100.0)
    inertia_com_kg_m2: float = field(unit="kg m^2", min=0.0, max=50.0)
    com_from_joint_m: float = field(unit="m", min=-2.0, max=2.0)


@dataclass(frozen=True)
class Actuator:
    """Hip and knee actuators (identical), all figures at the actuator output."""

    clutch_slip_torque_nm: float = field(unit="N m", gt=0.0, max=5000.0)
    speed_limit_rpm: float = field(unit="rpm", gt=0.0, max=20000.0)
    inertia_kg_m2: float = field(unit="kg m^2", min=0.0, max=50.0)
    gear_ratio: float = field(unit="-", gt=0.0, max=1000.0)
    kind: str = field("series_clutched", choices=("series_clutched", "qdd"))


@dataclass(frozen=True)
class Contact:
    """Foot-ground contact (the ``[contact]`` table).

    ``ground`` selects the model: ``rigid`` (impulsive touchdown, pinned foot, Coulomb slide),
    ``trampoline`` (a spring under the foot) or ``compliant`` (a rubber foot on the floor: the
    normal force ``foot_model`` of the penetration x and its rate, a tangential spring-damper
    capped at ``friction_coefficient`` times the normal force, i.e. Coulomb friction regularised
    by the foot's shear stiffness). ``switches`` are the foot's contact switches (threshold
    force and bounce; all zero: the switch is the contact itself).

    ``foot_model``: ``spring_damper``, F = k x + c xdot (clamped at 0: the floor does not
    pull), or ``hunt_crossley``, F = k x^n (1 + lambda xdot) (continuous at touchdown; its
    coefficient of restitution is about 1 - 2 lambda v_impact / 3).
    """

    friction_coefficient: float = field(unit="-", gt=0.0, max=5.0)
    ground: str = field("rigid", choices=("rigid", "trampoline", "compliant"))
    trampoline_stiffness_n_m: float = field(5000.0, unit="N/m", gt=0.0)
    trampoline_damping_n_s_m: float = field(0.0, unit="N s/m", min=0.0)
    trampoline_height_m: float = field(0.2, unit="m", gt=0.0)
    foot_model: str = field("hunt_crossley", choices=("hunt_crossley", "spring_damper"))
    foot_stiffness_n_m: float = field(2.0e5, unit="N/m", gt=0.0, max=1e8)
    """k (with ``hunt_crossley`` and an exponent n other than 1 its unit is N/m^n)."""
    foot_exponent: float = field(1.0, unit="-", min=1.0, max=3.0)
    """n of ``hunt_crossley`` (1.5: Hertz contact of a sphere)."""
    foot_damping_n_s_m: float = field(2000.0, unit="N s/m", min=0.0, max=1e6)
    """c of ``spring_damper``."""
    foot_hc_damping_s_m: float = field(0.3, unit="s/m", min=0.0, max=10.0)
    """lambda of ``hunt_crossley``."""
    shear_stiffness_n_m: float = field(1.0e5, unit="N/m", gt=0.0, max=1e8)
    """Tangential stiffness of the foot while it sticks (the friction's regularisation)."""
    shear_damping_n_s_m: float = field(1000.0, unit="N s/m", min=0.0, max=1e6)
    switches: SwitchSettings = field(default_factory=SwitchSettings)
    foot_radius_m: float = field(0.0, unit="m", min=0.0, max=0.2, doc=(
        "radius the rounded foot rolls on in stance (0: a point foot); the calibration's stance "
        "equations use it and hopper diagnose fits it, the simulator keeps a point foot"))


@dataclass(frozen=True)
class JointLimits:
    """Hard joint position limits [rad] (the safety layer's outermost envelope)."""

    hip_rad: tuple[float, float] = field(unit="rad")
    knee_rad: tuple[float, float] = field(unit="rad")
    rail_m: tuple[float, float] = field((0.0, 3.0), unit="m")

    def __post_init__(self) -> None:
        for name in ("hip_rad", "knee_rad", "rail_m"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name}: lower limit {lo} is not below upper limit {hi}")


@dataclass(frozen=True)
class Calibration:
    """Bench calibration (``hopper calib zero``/``signs`` write it; drivers apply it).

    The driver reports q_joint = sign * (raw - zero) and dq_joint = sign * raw_dq, at the driver
    edge: ``sign`` is the encoder's direction relative to positive torque.
    """

    zero_hip_rad: float = field(0.0, unit="rad", min=-3.2, max=3.2)
    zero_knee_rad: float = field(0.0, unit="rad", min=-3.2, max=3.2)
    sign_hip: int = field(1, min=-1, max=1)
    sign_knee: int = field(1, min=-1, max=1)

    def __post_init__(self) -> None:
        for name in ("sign_hip", "sign_knee"):
            if getattr(self, name) not in (-1, 1):
                raise ValueError(f"{name} must be 1 or -1, got {getattr(self, name)}")


@dataclass(frozen=True)
class RobotConfig:
    """The physical description of a rig (everything but the controller)."""

    name: str
    geometry: Geometry
    base: Body
    upper_leg: Link
    lower_leg: Link
    actuator: Actuator
    contact: Contact
    joint_limits: JointLimits
    effects: EffectSet = field(default_factory=EffectSet)
    calibration: Calibration = field(default_factory=Calibration)
    description: str = ""
    gravity_m_s2: float = field(9.81, unit="m/s^2", gt=0.0, max=20.0)

    def __post_init__(self) -> None:
        for seg, length in (("upper_leg", self.geometry.upper_length_m),
                            ("lower_leg", self.geometry.lower_length_m)):
            com = getattr(self, seg).com_from_joint_m
            if abs(com) > length:
                raise ValueError(f"{seg}.com_from_joint_m: {com} m puts the centre of mass "
                                 f"beyond the segment's length {length} m")

    @property
    def total_mass_kg(self) -> float:
        """Mass of everything on the rail (base and both segments) [kg], without payload."""
        return self.base.mass_kg + self.upper_leg.mass_kg + self.lower_leg.mass_kg

    @property
    def leg_length_m(self) -> float:
        """Fully stretched leg length [m]."""
        return self.geometry.upper_length_m + self.geometry.lower_length_m

    def with_effects(self, effects: EffectSet | dict[str, dict[str, Any]]) -> RobotConfig:
        """A copy with another effect set (a table is validated)."""
        return dataclasses.replace(self, effects=EffectSet.parse_table(effects))

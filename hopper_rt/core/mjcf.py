"""The robot file as a MuJoCo model (MJCF): another engine to run our controller on.

:func:`to_mjcf` writes the same tree as :class:`~hopper_rt.core.model.HopperModel`, in the same
coordinates (x forward, **y up**, gravity -y; the hinges turn about z): a slide joint ``rail``
along y carrying the hip base (its position is the hip-axis height ``q_rail``), hinge joints
``hip`` and ``knee`` (zero = the segment hangs straight down, positive swings the foot forward),
the segment inertias about their centres of mass from the robot file, a sphere foot, a ground
plane and one motor per actuated joint. With ``clamped=True`` the base is welded to the world at
``clamp_height_m`` (the thesis's hanging experiments): no rail joint, ``qpos = (q_hip, q_knee)``.

The foot is a sphere of ``foot_radius_m`` centred at the foot point; the ground plane lies one
radius below y = 0, so the foot point is at y = 0 when the sphere touches, as in our model
(the sphere rolls: its centre moves by ``radius x rotation`` while the leg turns in stance).

Effects of the robot file that MuJoCo expresses natively go into the model with MuJoCo's own
semantics (the others are the driver's, see :mod:`hopper_rt.drivers.mujoco`):

============================ ===================================================================
``joint_viscous``            hinge ``damping`` [N m s/rad]
``joint_coulomb``            hinge ``frictionloss`` [N m]: MuJoCo's constraint-type dry
                             friction (it holds the joint at rest up to that torque, with a
                             soft-constraint creep, see :data:`FRICTION_SOLIMP`; no tanh
                             smoothing, no Stribeck peak: a ``stiction`` variant is refused;
                             ``smooth`` and ``constraint`` both become frictionloss)
``rail_viscous``             slide ``damping`` [N s/m]
``rail_coulomb``             slide ``frictionloss`` [N]
``armature``                 hinge ``armature`` [kg m^2] (reflected rotor inertia)
``payload``                  mass added to the base body [kg]
``joint_spring``             hinge ``stiffness`` [N m/rad] and ``springref`` (rest angle) [rad]
============================ ===================================================================

Contact is MuJoCo's soft constraint: ``solref = (time constant, damping ratio)`` and
``solimp``, friction from :class:`MujocoContact` (default: the robot file's coefficient),
elliptic friction cone, one explicit foot-floor pair (condim 3). Joint limits of the robot file
are MuJoCo joint limits (its end stops); the actuators' ``ctrlrange`` is the clutch's slip
torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from xml.sax.saxutils import escape

from hopper_rt.core.config import field
from hopper_rt.core.effects import make_effects
from hopper_rt.core.errors import ModelFileError
from hopper_rt.core.robot import RobotConfig

__all__ = ["MujocoContact", "to_mjcf", "NATIVE_EFFECTS", "DRIVER_EFFECTS"]

NATIVE_EFFECTS = ("joint_viscous", "joint_coulomb", "rail_viscous", "rail_coulomb", "armature",
                  "payload", "joint_spring")
"""Effects the MJCF expresses with MuJoCo's own semantics."""

DRIVER_EFFECTS = ("torque_scale", "delay", "torque_saturation", "encoder_offset", "backlash")
"""Effects MuJoCo cannot express: the MuJoCo driver applies them on the torque path (scale,
delay, saturation) or on the measurements (encoder offset, backlash)."""

FRICTION_SOLIMP = "0.99 0.99 0.001 0.5 2"
"""solimp of the frictionloss constraints: MuJoCo's default (d = 0.9) lets a joint creep at
~0.03 rad/s per N m below the friction level on the Ghent leg; d = 0.99 makes that ten times
less (a torque below the friction level holds the joint, as dry friction does)."""

_TINY_INERTIA = 1e-4  # kg m^2 about the out-of-plane axes, as in HopperModel


@dataclass(frozen=True)
class MujocoContact:
    """MuJoCo's foot-ground contact settings.

    Attributes:
        time_constant_s: solref[0], the contact's time constant [s] (stiff 2 ms ... soft 10 ms;
            MuJoCo needs at least two time steps).
        damping_ratio: solref[1] (1 = critically damped).
        solimp: MuJoCo's impedance (d0, d_width, width [m], midpoint, power).
        foot_radius_m: radius of the sphere foot [m].
        friction: sliding friction coefficient; None takes the robot file's.

    """

    time_constant_s: float = field(0.005, unit="s", gt=0.0, max=1.0)
    damping_ratio: float = field(1.0, unit="-", gt=0.0, max=100.0)
    solimp: tuple[float, float, float, float, float] = (0.9, 0.95, 0.001, 0.5, 2.0)
    foot_radius_m: float = field(0.01, unit="m", gt=0.0, max=0.2)
    friction: float | None = None

    def __post_init__(self) -> None:
        for name, lo, hi in (("time_constant_s", 0.0, 1.0), ("damping_ratio", 0.0, 100.0),
                             ("foot_radius_m", 0.0, 0.2)):
            x = getattr(self, name)
            if not (math.isfinite(x) and lo < x <= hi):
                raise ValueError(f"MujocoContact.{name} must be in ({lo}, {hi}], got {x}")
        if len(self.solimp) != 5:
            raise ValueError(f"solimp needs 5 numbers (d0, dwidth, width, midpoint, power), "
                             f"got {self.solimp}")
        d0, dw = self.solimp[0], self.solimp[1]
        if not (0.0 < d0 < 1.0 and 0.0 < dw < 1.0):
            raise ValueError(f"solimp d0 and dwidth must be in (0, 1), got {self.solimp}")
        if self.friction is not None and not 0.0 < self.friction <= 5.0:
            raise ValueError(f"friction must be in (0, 5], got {self.friction}")


def _inertial(mass: float, com_y: float, izz: float) -> str:
    return (f'<inertial pos="0 {com_y:.9g} 0" mass="{mass:.9g}" '
            f'diaginertia="{izz + _TINY_INERTIA:.9g} {izz + _TINY_INERTIA:.9g} '
            f'{max(izz, 1e-9):.9g}"/>')


def to_mjcf(robot: RobotConfig, *, clamped: bool = False, contact: MujocoContact | None = None,
            timestep_s: float = 0.0002, clamp_height_m: float = 1.5,
            integrator: str = "implicitfast") -> str:
    """Return the MJCF text of ``robot``.

    Args:
        robot: the robot description (geometry, inertias, limits, native effects).
        clamped: weld the base to the world at ``clamp_height_m`` (no rail joint).
        contact: foot-ground contact settings (default :class:`MujocoContact()`).
        timestep_s: MuJoCo's integration step [s].
        clamp_height_m: hip-axis height of the clamped base [m].
        integrator: MuJoCo integrator (``implicitfast``, ``RK4``, ``implicit``, ``Euler``).

    Raises:
        ModelFileError: an effect that MuJoCo cannot express the way the robot file means it
            (a Stribeck ``stiction`` Coulomb friction).

    """
    contact = contact or MujocoContact()
    if integrator not in ("implicitfast", "RK4", "implicit", "Euler"):
        raise ValueError(f"integrator must be implicitfast|RK4|implicit|Euler, got {integrator!r}")
    if timestep_s <= 0.0 or contact.time_constant_s < 2.0 * timestep_s:
        raise ValueError(f"contact time constant {contact.time_constant_s} s needs a time step "
                         f"of at most half of it, got timestep_s={timestep_s}")
    effects = {e.name: e for e in make_effects(robot.effects)}
    joint = {j: {"damping": 0.0, "frictionloss": 0.0, "armature": 0.0, "stiffness": 0.0,
                 "springref": 0.0} for j in ("rail", "hip", "knee")}
    if "joint_viscous" in effects:
        for j in ("hip", "knee"):
            joint[j]["damping"] = effects["joint_viscous"].values[j]
    if "joint_coulomb" in effects:
        e = effects["joint_coulomb"]
        if e.opts["variant"] == "stiction":
            raise ModelFileError(f"<robot {robot.name}>", "effects.joint_coulomb.variant",
                                 "MuJoCo's frictionloss has no Stribeck peak: 'stiction' cannot "
                                 "be expressed")
        for j in ("hip", "knee"):
            joint[j]["frictionloss"] = e.values[j]
    if "rail_viscous" in effects:
        joint["rail"]["damping"] = effects["rail_viscous"].values["b"]
    if "rail_coulomb" in effects:
        joint["rail"]["frictionloss"] = effects["rail_coulomb"].values["f"]
    if "armature" in effects:
        for j in ("hip", "knee"):
            joint[j]["armature"] = effects["armature"].values[j]
    if "joint_spring" in effects:
        v = effects["joint_spring"].values
        for j in ("hip", "knee"):
            joint[j]["stiffness"] = v[j]
            joint[j]["springref"] = v[f"rest_{j}"]
    payload = effects["payload"].values["mass"] if "payload" in effects else 0.0

    def attrs(j: str) -> str:
        out = " ".join(f'{k}="{v:.9g}"' for k, v in joint[j].items() if v != 0.0)
        if joint[j]["frictionloss"] > 0.0:
            out += f' solimpfriction="{FRICTION_SOLIMP}"'
        return out

    lim = robot.joint_limits
    lu, ll = robot.geometry.upper_length_m, robot.geometry.lower_length_m
    up, lo = robot.upper_leg, robot.lower_leg
    t_max = robot.actuator.clutch_slip_torque_nm
    mu = robot.contact.friction_coefficient if contact.friction is None else contact.friction
    r = contact.foot_radius_m
    solref = f"{contact.time_constant_s:.9g} {contact.damping_ratio:.9g}"
    solimp = " ".join(f"{x:.9g}" for x in contact.solimp)
    g = robot.gravity_m_s2
    if clamped:
        base_open = f'<body name="base" pos="0 {clamp_height_m:.9g} 0">'
        rail = "<!-- clamped: the base is welded to the world (hanging tests) -->"
    else:
        base_open = '<body name="base" pos="0 0 0">'
        rail = (f'<joint name="rail" type="slide" axis="0 1 0" limited="true" '
                f'range="{lim.rail_m[0]:.9g} {lim.rail_m[1]:.9g}" {attrs("rail")}/>')
    effects_note = ", ".join(sorted(n for n in effects if n in NATIVE_EFFECTS)) or "none"
    return f"""<mujoco model="{escape(robot.name)}">
  <!-- Generated by hopper_rt.core.mjcf from robot '{escape(robot.name)}'. y up, gravity -y.
       Native effects: {escape(effects_note)}. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep_s:.9g}" gravity="0 {-g:.9g} 0" integrator="{integrator}"
          cone="elliptic"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1" pos="0 {-r:.9g} 0" zaxis="0 1 0"
          contype="0" conaffinity="0"/>
    {base_open}
      {rail}
      {_inertial(robot.base.mass_kg + payload, 0.0, 0.0)}
      <body name="upper_leg">
        <joint name="hip" type="hinge" axis="0 0 1" limited="true"
               range="{lim.hip_rad[0]:.9g} {lim.hip_rad[1]:.9g}" {attrs("hip")}/>
        {_inertial(up.mass_kg, -up.com_from_joint_m, up.inertia_com_kg_m2)}
        <geom name="upper_leg" type="capsule" fromto="0 0 0 0 {-lu:.9g} 0" size="0.02"
              contype="0" conaffinity="0" mass="0"/>
        <body name="lower_leg" pos="0 {-lu:.9g} 0">
          <joint name="knee" type="hinge" axis="0 0 1" limited="true"
                 range="{lim.knee_rad[0]:.9g} {lim.knee_rad[1]:.9g}" {attrs("knee")}/>
          {_inertial(lo.mass_kg, -lo.com_from_joint_m, lo.inertia_com_kg_m2)}
          <geom name="lower_leg" type="capsule" fromto="0 0 0 0 {-(ll - r):.9g} 0" size="0.015"
                contype="0" conaffinity="0" mass="0"/>
          <geom name="foot" type="sphere" pos="0 {-ll:.9g} 0" size="{r:.9g}"
                contype="0" conaffinity="0" mass="0"/>
          <site name="foot" pos="0 {-ll:.9g} 0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <pair name="foot_floor" geom1="foot" geom2="floor" condim="3"
          friction="{mu:.9g} {mu:.9g} 0.005 0.0001 0.0001" solref="{solref}" solimp="{solimp}"/>
  </contact>
  <actuator>
    <motor name="hip" joint="hip" gear="1" ctrlrange="{-t_max:.9g} {t_max:.9g}"/>
    <motor name="knee" joint="knee" gear="1" ctrlrange="{-t_max:.9g} {t_max:.9g}"/>
  </actuator>
</mujoco>
"""


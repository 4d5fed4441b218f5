"""URDF export of a robot description, for PyBullet, MuJoCo and RViz users.

The URDF has the same tree as :class:`~hopper_rt.model.HopperModel` (world -> prismatic rail ->
base -> revolute hip -> upper leg -> revolute knee -> lower leg -> fixed foot). The robot file's
viscous frictions become ``<dynamics damping>``; URDF has no armature, so the reflected actuator
inertia is written as a comment (MuJoCo: ``armature``; PyBullet: not modelled). Gravity in the
exporting convention is -y: rotate the world if your viewer assumes -z.
"""

from __future__ import annotations

import math
from xml.sax.saxutils import escape

from hopper_rt.core.robot import RobotConfig

__all__ = ["to_urdf"]


def _inertial(mass: float, com_y: float, izz: float) -> str:
    tiny = 1e-4
    return (f'    <inertial>\n      <origin xyz="0 {com_y:.6g} 0" rpy="0 0 0"/>\n'
            f'      <mass value="{mass:.6g}"/>\n'
            f'      <inertia ixx="{izz + tiny:.6g}" ixy="0" ixz="0" iyy="{izz + tiny:.6g}" '
            f'iyz="0" izz="{izz:.6g}"/>\n    </inertial>\n')


def _visual(length: float, radius: float = 0.02) -> str:
    return (f'    <visual>\n'
            f'      <origin xyz="0 {-length / 2:.6g} 0" rpy="{math.pi / 2:.6f} 0 0"/>\n'
            f'      <geometry><cylinder length="{length:.6g}" radius="{radius}"/></geometry>\n'
            f'    </visual>\n')


def to_urdf(robot: RobotConfig) -> str:
    """The URDF text of ``robot`` (its inertial parameters, limits and viscous frictions)."""
    damping = dict(zip(("rail", "hip", "knee"), robot.effects.viscous_damping(), strict=True))
    armature = dict(zip(("rail", "hip", "knee"), robot.effects.reflected_inertia(), strict=True))
    payload = robot.effects.base_mass_kg()
    lu, ll = robot.geometry.upper_length_m, robot.geometry.lower_length_m
    act = robot.actuator
    speed = act.speed_limit_rpm * 2 * math.pi / 60
    rating = f'effort="{act.clutch_slip_torque_nm:.6g}" velocity="{speed:.6g}"'
    lim = robot.joint_limits
    up, lo = robot.upper_leg, robot.lower_leg
    return f"""<?xml version="1.0"?>
<!-- Exported by hopper_rt from robot '{escape(robot.name)}'. Gravity is -y in this model. -->
<!-- Armature (reflected actuator inertia), not expressible in URDF: hip {armature['hip']:g},
     knee {armature['knee']:g} kg m^2. -->
<robot name="{escape(robot.name)}">
  <link name="world"/>
  <link name="base">
{_inertial(robot.base.mass_kg + payload, 0.0, 1e-4)}  </link>
  <joint name="rail" type="prismatic">
    <parent link="world"/>
    <child link="base"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="{lim.rail_m[0]:.6g}" upper="{lim.rail_m[1]:.6g}" effort="0" velocity="20"/>
    <dynamics damping="{damping['rail']:.6g}" friction="0"/>
  </joint>
  <link name="upper_leg">
{_inertial(up.mass_kg, -up.com_from_joint_m, up.inertia_com_kg_m2)}{_visual(lu)}  </link>
  <joint name="hip" type="revolute">
    <parent link="base"/>
    <child link="upper_leg"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="{lim.hip_rad[0]:.6g}" upper="{lim.hip_rad[1]:.6g}" {rating}/>
    <dynamics damping="{damping['hip']:.6g}" friction="0"/>
  </joint>
  <link name="lower_leg">
{_inertial(lo.mass_kg, -lo.com_from_joint_m, lo.inertia_com_kg_m2)}{_visual(ll)}  </link>
  <joint name="knee" type="revolute">
    <parent link="upper_leg"/>
    <child link="lower_leg"/>
    <origin xyz="0 {-lu:.6g} 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="{lim.knee_rad[0]:.6g}" upper="{lim.knee_rad[1]:.6g}" {rating}/>
    <dynamics damping="{damping['knee']:.6g}" friction="0"/>
  </joint>
  <link name="foot">
    <!-- massless (the foot's mass is in the lower leg); explicit, or PyBullet gives 1 kg -->
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <collision>
      <geometry><sphere radius="0.01"/></geometry>
    </collision>
  </link>
  <joint name="foot" type="fixed">
    <parent link="lower_leg"/>
    <child link="foot"/>
    <origin xyz="0 {-ll:.6g} 0" rpy="0 0 0"/>
  </joint>
</robot>
"""

"""Plants of the early bring-up stages: dummy motors on levers (thesis 6.1.1, 6.1.2).

Two independent joints, each a rotor with a lever hanging from it (a pendulum), built as a
Pinocchio model with two revolute joints on the universe. Stage ``dummy``: both joints are dummy
motors; stage ``one-actuator``: the hip is the real actuator (rotor 0.43 kg m^2) driving half of
the upper leg, the knee a dummy motor. Same interface as :class:`hopper_rt.sim.Simulator`
(``reset``, ``step``, ``measurement``, ``external_torque``).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.types import Measurement

__all__ = ["LeverPlant"]

DUMMY_ROTOR_KG_M2 = 0.01  # assumed: a small servo behind a gearbox
DUMMY_LEVER = (0.3, 0.15, 0.003)  # mass [kg], centre of mass [m], inertia about it [kg m^2]
DUMMY_FRICTION_NM_S = 0.2


class LeverPlant:
    """Two pendulum joints (hip, knee) driven by motors.

    Args:
        robot: the robot (its actuator inertia and upper leg for the one-actuator stage).
        real_hip: the hip is the real actuator with half the upper leg.
        period_s: control period.

    """

    def __init__(self, robot: RobotConfig, real_hip: bool, period_s: float = 1e-3) -> None:
        m = pin.Model()
        m.gravity.linear = np.array([0.0, -robot.gravity_m_s2, 0.0])
        arm = np.zeros(2)
        fric = np.full(2, DUMMY_FRICTION_NM_S)
        for j, name in enumerate(("hip", "knee")):
            jid = m.addJoint(0, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([j * 0.5, 0, 0])),
                             name)
            if j == 0 and real_hip:
                up = robot.upper_leg
                mass, com, izz = 0.5 * up.mass_kg, up.com_from_joint_m, 0.5 * up.inertia_com_kg_m2
                arm[j] = robot.actuator.inertia_kg_m2
                fric[j] = robot.effects.viscous_damping()[1]
            else:
                mass, com, izz = DUMMY_LEVER
                arm[j] = DUMMY_ROTOR_KG_M2
            m.appendBodyToJoint(jid, pin.Inertia(mass, np.array([0.0, -com, 0.0]),
                                                 np.diag([izz + 1e-4, izz + 1e-4, izz])),
                                pin.SE3.Identity())
        m.armature = arm
        self.model = m
        self.data = m.createData()
        self.friction = fric
        self.h = period_s
        self.q = np.zeros(2)
        self.v = np.zeros(2)
        self.t = 0.0
        self.seq = 0
        self.external_torque = np.zeros(2)
        self.measurement = Measurement()
        self.in_contact = False

    def reset(self, q: np.ndarray, v: np.ndarray | None = None, t_s: float = 0.0) -> None:
        """Place the levers (hip, knee angles)."""
        self.q = np.array(q[-2:], dtype=float)
        self.v = np.zeros(2) if v is None else np.array(v[-2:], dtype=float)
        self.t = t_s
        self.seq = 0
        self._fill(np.zeros(2))

    def _acc(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        f = tau + self.external_torque - self.friction * v
        return pin.aba(self.model, self.data, q, v, f).copy()

    def step(self, tau_cmd_nm: np.ndarray) -> Measurement:
        """One control period with torques ``tau_cmd_nm`` (RK4)."""
        tau = np.asarray(tau_cmd_nm, dtype=float)
        q, v, h = self.q, self.v, self.h
        a1 = self._acc(q, v, tau)
        a2 = self._acc(q + 0.5 * h * v, v + 0.5 * h * a1, tau)
        a3 = self._acc(q + 0.5 * h * (v + 0.5 * h * a1), v + 0.5 * h * a2, tau)
        a4 = self._acc(q + h * (v + 0.5 * h * a2), v + h * a3, tau)
        self.q = q + h * v + h * h / 6.0 * (a1 + a2 + a3)
        self.v = v + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        self.t += h
        self.seq += 1
        self._fill(tau)
        return self.measurement

    def _fill(self, tau: np.ndarray) -> None:
        m = self.measurement
        m.t_s, m.seq = self.t, self.seq
        m.q[:] = self.q
        m.dq[:] = self.v
        m.tau_nm[:] = tau
        m.contact = False

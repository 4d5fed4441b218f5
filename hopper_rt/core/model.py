"""The Pinocchio model of the hopper: one wrapper owns the ``pin.Model`` and its ``pin.Data``.

Kinematic tree: a prismatic joint along world y (the rail, carrying the hip base), a revolute
joint about z at the hip, a revolute joint about z at the knee, and an operational frame at the
foot. Each segment points along its local -y axis, so a positive rotation swings the foot forward
(+x): foot relative to hip = (l_upp sin q_hip + l_low sin(q_hip + q_knee),
-(l_upp cos q_hip + l_low cos(q_hip + q_knee))). Gravity is -y.

Inertial effects of the robot file (``armature``, ``payload``) are built into the model: the
armature as Pinocchio's rotor inertia, the payload as extra base mass.

Two paths compute the same terms. The Python one calls Pinocchio through its bindings and is the
reference. The compiled one (``hopper_rt/core/_modelcore.cpp``, built by ``setup.py`` when a C++
compiler is there) runs the same Pinocchio algorithms in C++ on the same tree (rebuilt from this
``pin.Model``'s numbers, :meth:`HopperModel.tree_description`), one call per method, into an
output buffer allocated once; it is used when built, unless ``HOPPER_RT_PURE_PYTHON=1`` or
``HOPPER_RT_TERMS_PYTHON=1`` is set (:func:`hopper_rt.core.compiled.terms_core`).
:attr:`HopperModel.terms_core` says which path a model runs; tests/test_modelcore.py checks that
both agree to 1e-9 on every method.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from hopper_rt.core import compiled
from hopper_rt.core.robot import RobotConfig

__all__ = ["HopperModel", "RAIL", "HIP", "KNEE"]

RAIL, HIP, KNEE = 0, 1, 2
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_TINY_INERTIA = 1e-4  # kg m^2 about the out-of-plane axes (irrelevant in the plane)


def _symmetrize_upper(A: np.ndarray) -> np.ndarray:
    """Pinocchio fills the upper triangle only; mirror it (np.triu costs ~5 us here)."""
    A[1, 0] = A[0, 1]
    A[2, 0] = A[0, 2]
    A[2, 1] = A[1, 2]
    return A


def _segment_inertia(mass: float, com_along: float, izz: float) -> pin.Inertia:
    com = np.array([0.0, -com_along, 0.0])
    inertia = np.diag([_TINY_INERTIA + izz, _TINY_INERTIA + izz, izz])
    return pin.Inertia(mass, com, inertia)


class HopperModel:
    """Dynamics and kinematics of one robot, all computed by Pinocchio.

    Args:
        robot: the robot description.
        inertial_effects: build the ``armature`` and ``payload`` effects of the robot file into
            the model (True for simulation and for the controller).
        extra_payload_kg: mass added to the hip base on top of the file's payload effect.
        compiled_terms: compute the terms in C++ when the extension is built (False: the
            Python/Pinocchio reference path, whatever is built).

    """

    def __init__(self, robot: RobotConfig, *, inertial_effects: bool = True,
                 extra_payload_kg: float = 0.0, compiled_terms: bool = True) -> None:
        self.robot = robot
        payload = extra_payload_kg
        armature = np.zeros(3)
        if inertial_effects:
            payload += robot.effects.base_mass_kg()
            armature[:] = robot.effects.reflected_inertia()
        self.payload_kg = payload
        self.gravity = robot.gravity_m_s2
        self.upper_length_m = robot.geometry.upper_length_m
        self.lower_length_m = robot.geometry.lower_length_m

        m = pin.Model()
        m.name = robot.name
        base_mass = robot.base.mass_kg + payload
        rail = m.addJoint(0, pin.JointModelPY(), pin.SE3.Identity(), "rail")
        m.appendBodyToJoint(rail, pin.Inertia(base_mass, np.zeros(3),
                                              np.eye(3) * _TINY_INERTIA), pin.SE3.Identity())
        hip = m.addJoint(rail, pin.JointModelRZ(), pin.SE3.Identity(), "hip")
        up = robot.upper_leg
        m.appendBodyToJoint(hip, _segment_inertia(up.mass_kg, up.com_from_joint_m,
                                                  up.inertia_com_kg_m2), pin.SE3.Identity())
        knee_place = pin.SE3(np.eye(3), np.array([0.0, -self.upper_length_m, 0.0]))
        knee = m.addJoint(hip, pin.JointModelRZ(), knee_place, "knee")
        lo = robot.lower_leg
        m.appendBodyToJoint(knee, _segment_inertia(lo.mass_kg, lo.com_from_joint_m,
                                                   lo.inertia_com_kg_m2), pin.SE3.Identity())
        foot_place = pin.SE3(np.eye(3), np.array([0.0, -self.lower_length_m, 0.0]))
        self.foot_frame = m.addFrame(pin.Frame("foot", knee, foot_place, pin.FrameType.OP_FRAME))
        self.knee_frame = m.addFrame(pin.Frame("knee", knee, pin.SE3.Identity(),
                                               pin.FrameType.OP_FRAME))
        self.hip_frame = m.addFrame(pin.Frame("hip", hip, pin.SE3.Identity(),
                                              pin.FrameType.OP_FRAME))
        m.gravity.linear = np.array([0.0, -self.gravity, 0.0])
        m.armature = armature
        lim = robot.joint_limits
        m.lowerPositionLimit = np.array([lim.rail_m[0], lim.hip_rad[0], lim.knee_rad[0]])
        m.upperPositionLimit = np.array([lim.rail_m[1], lim.hip_rad[1], lim.knee_rad[1]])
        speed = robot.actuator.speed_limit_rpm * 2 * np.pi / 60
        m.velocityLimit = np.array([20.0, speed, speed])
        m.effortLimit = np.array([0.0, robot.actuator.clutch_slip_torque_nm,
                                  robot.actuator.clutch_slip_torque_nm])
        self.model = m
        self.data = m.createData()
        # The same tree without rotor inertia: a series clutched actuator slips during an
        # impact impulse, so the rotors do not take part in it.
        self.model_no_rotor = m.copy()
        self.model_no_rotor.armature = np.zeros(3)
        self.data_no_rotor = self.model_no_rotor.createData()
        self._rotor_variants: dict[tuple[float, float], tuple[pin.Model, pin.Data]] = {}
        self.total_mass_kg = float(sum(i.mass for i in m.inertias[1:]))
        self._zero3 = np.zeros(3)
        self._core: Any = None
        ext, why = compiled.terms_core() if compiled_terms else (None, "asked for")
        if ext is not None:
            self._core = ext.ModelCore(self.tree_description())
            out = self._core.out  # the core's output buffer: views of it, made once
            self._out2, self._out3, self._out6 = out[:2], out[:3], out[:6]
            self._out9 = out[:9].reshape(3, 3)
            self._out_j = out[2:8].reshape(2, 3)
            self._out_leg, self._out_pinned = out[:10], out[:20]
            self._out_dm, self._out_dq = out[3:12].reshape(3, 3), out[12:21].reshape(3, 3)
        self.terms_core = "compiled (C++)" if ext is not None else f"Python ({why})"
        """Which path computes this model's terms: ``compiled (C++)`` or ``Python (why)``."""

    def tree_description(self) -> dict[str, Any]:
        """Return the numbers of the Pinocchio tree, for the compiled cores to rebuild it.

        The format ``hopper_rt/core/_pinmodel.hpp`` reads: ``joints`` (kind ``PY``/``RZ``,
        name, 4x4 placement in the parent, mass [kg], centre-of-mass lever [m], 3x3 inertia
        about the centre of mass [kg m^2]; each the child of the one before), ``frames`` (name,
        parent joint, 4x4 placement; in frame-id order), ``gravity`` [m/s^2] and ``armature``
        [kg m^2].
        """
        m = self.model
        joints = [{"kind": m.joints[i].shortname().removeprefix("JointModel"), "name": m.names[i],
                   "placement": np.ascontiguousarray(m.jointPlacements[i].homogeneous),
                   "mass": float(m.inertias[i].mass),
                   "lever": np.ascontiguousarray(m.inertias[i].lever, dtype=float),
                   "inertia": np.ascontiguousarray(m.inertias[i].inertia, dtype=float)}
                  for i in range(1, m.njoints)]
        frames = [{"name": f.name, "parent": int(f.parentJoint),
                   "placement": np.ascontiguousarray(f.placement.homogeneous)}
                  for f in list(m.frames)[1:]]
        # keywords: the keys are the pin.Model's fields (its armature is not the effect's table)
        return dict(joints=joints, frames=frames,
                    gravity=np.ascontiguousarray(m.gravity.linear, dtype=float),
                    armature=np.ascontiguousarray(m.armature, dtype=float))

    # --- dynamics -----------------------------------------------------------------------------
    def with_rotors(self, hip_kg_m2: float, knee_kg_m2: float) -> tuple[pin.Model, pin.Data]:
        """Return the same tree with other rotor (armature) inertias at the hip and knee.

        A clutch that slips takes its rotor out of the joint's inertia; the thesis's torque limit
        ``T_slip - I_act qdd`` puts it in while it binds. Built once per pair and kept.

        Args:
            hip_kg_m2: rotor inertia at the hip [kg m^2].
            knee_kg_m2: rotor inertia at the knee [kg m^2].

        Returns:
            ``(model, data)`` to pass to Pinocchio's dynamics algorithms.

        """
        key = (float(hip_kg_m2), float(knee_kg_m2))
        found = self._rotor_variants.get(key)
        if found is None:
            m = self.model.copy()
            m.armature = np.array([0.0, key[0], key[1]])
            found = self._rotor_variants[key] = (m, m.createData())
        return found

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia matrix M(q) (3x3), armature included."""
        if self._core is not None:
            self._core.mass_matrix(q)
            return self._out9.copy()
        M = pin.crba(self.model, self.data, q).copy()
        return _symmetrize_upper(M)

    def mass_matrix_inverse(self, q: np.ndarray) -> np.ndarray:
        """M(q)^-1 (3x3) by Pinocchio's ABA-based algorithm."""
        if self._core is not None:
            self._core.mass_matrix_inverse(q)
            return self._out9.copy()
        Mi = pin.computeMinverse(self.model, self.data, q).copy()
        return _symmetrize_upper(Mi)

    def bias(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Coriolis, centrifugal and gravity terms h(q, v)."""
        if self._core is not None:
            self._core.bias(q, v)
            return self._out3.copy()
        return pin.nonLinearEffects(self.model, self.data, q, v).copy()

    def gravity_force(self, q: np.ndarray) -> np.ndarray:
        """Generalized gravity g(q)."""
        if self._core is not None:
            self._core.gravity_force(q)
            return self._out3.copy()
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """M(q) a + h(q, v), by RNEA."""
        if self._core is not None:
            self._core.inverse_dynamics(q, v, a)
            return self._out3.copy()
        return pin.rnea(self.model, self.data, q, v, a).copy()

    def inverse_dynamics_dq(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """d(M a + h)/dq (3x3), by Pinocchio's analytical RNEA derivatives."""
        if self._core is not None:
            self._core.inverse_dynamics_terms(q, v, a)
            return self._out_dq.copy()
        pin.computeRNEADerivatives(self.model, self.data, q, v, a)
        return self.data.dtau_dq.copy()

    def inverse_dynamics_terms(self, q: np.ndarray, v: np.ndarray, a: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(M a + h, M, d(M a + h)/dq)`` from one pass of Pinocchio's RNEA derivatives."""
        if self._core is not None:
            self._core.inverse_dynamics_terms(q, v, a)
            return self._out3.copy(), self._out_dm.copy(), self._out_dq.copy()
        pin.computeRNEADerivatives(self.model, self.data, q, v, a)
        d = self.data
        return d.tau.copy(), _symmetrize_upper(d.M.copy()), d.dtau_dq.copy()

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Free (flight) accelerations for generalized force ``tau`` (3,), by ABA."""
        if self._core is not None:
            self._core.forward_dynamics(q, v, tau)
            return self._out3.copy()
        return pin.aba(self.model, self.data, q, v, tau)

    def com_height_rate(self, q: np.ndarray, v: np.ndarray) -> tuple[float, float]:
        """Height of the centre of mass and its rate (world y) [m, m/s]."""
        if self._core is not None:
            self._core.center_of_mass(q, v)
            c = self._out6.tolist()
            return c[1], c[4]
        pin.centerOfMass(self.model, self.data, q, v)
        return float(self.data.com[0][1]), float(self.data.vcom[0][1])

    def energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """Total mechanical energy [J] (potential zero at y = 0), rotor energy included."""
        if self._core is not None:
            self._core.energy(q, v)
            kin, pot = self._out2.tolist()
            return kin + pot
        kin = pin.computeKineticEnergy(self.model, self.data, q, v)
        kin += 0.5 * float(np.dot(self.model.armature * v, v))
        pot = pin.computePotentialEnergy(self.model, self.data, q)
        return float(kin + pot)

    # --- kinematics ---------------------------------------------------------------------------
    def _placement(self, q: np.ndarray, frame: int) -> np.ndarray:
        if self._core is not None:
            self._core.placement(q, frame)
            return self._out2.copy()
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[frame].translation[:2].copy()

    def foot_position_world(self, q: np.ndarray) -> np.ndarray:
        """Foot (x, y) in the world [m]; y is the height above the ground."""
        return self._placement(q, self.foot_frame)

    def knee_position_world(self, q: np.ndarray) -> np.ndarray:
        """Knee (x, y) in the world [m]."""
        return self._placement(q, self.knee_frame)

    def foot_position_in_hip(self, q: np.ndarray) -> np.ndarray:
        """Foot (x, y) relative to the hip axis [m]."""
        p = self.foot_position_world(q)
        p[1] -= q[RAIL]
        return p

    def jacobian_foot_world(self, q: np.ndarray) -> np.ndarray:
        """Foot Jacobian (2x3): world (x, y) velocity of the foot from v."""
        if self._core is not None:
            self._core.placement_and_jacobian(q, self.foot_frame)
            return self._out_j.copy()
        J = pin.computeFrameJacobian(self.model, self.data, q, self.foot_frame, _LWA)
        return J[:2].copy()

    def foot_in_hip_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Foot (x, y) relative to the hip axis [m] and the foot Jacobian (2x3), one pass."""
        if self._core is not None:
            self._core.placement_and_jacobian(q, self.foot_frame)
            p = self._out2.copy()
            p[1] -= q[RAIL]
            return p, self._out_j.copy()
        J = pin.computeFrameJacobian(self.model, self.data, q, self.foot_frame, _LWA)
        p = self.data.oMf[self.foot_frame].translation[:2].copy()  # placed by the same pass
        p[1] -= q[RAIL]
        return p, J[:2].copy()

    def jacobian_hip_world(self, q: np.ndarray) -> np.ndarray:
        """Hip Jacobian (2x3): world (x, y) velocity of the hip axis from v (thesis J_hip)."""
        if self._core is not None:
            self._core.placement_and_jacobian(q, self.hip_frame)
            return self._out_j.copy()
        J = pin.computeFrameJacobian(self.model, self.data, q, self.hip_frame, _LWA)
        return J[:2].copy()

    def foot_drift_world(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Foot acceleration at zero joint acceleration, J_dot v (2,)."""
        if self._core is not None:
            self._core.drift(q, v, self.foot_frame)
            return self._out2.copy()
        pin.forwardKinematics(self.model, self.data, q, v, self._zero3)
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, self.foot_frame, _LWA)
        return acc.linear[:2].copy()

    # --- per tick, as plain floats (the controller's 1 kHz calls) ----------------------------
    def leg_terms(self, q: np.ndarray, v: np.ndarray) -> tuple[float, float, list[float],
                                                               list[float], float, float]:
        """Foot relative to the hip, foot Jacobian and centre-of-mass height.

        Three Pinocchio calls; returns ``(foot_x, foot_y, Jx, Jy, com_y, vcom_y)`` with ``Jx``,
        ``Jy`` the rows of :meth:`jacobian_foot_world` and the centre of mass relative to the
        rail coordinate ``q[0]``, as lists and floats (numpy element access costs more than
        these calls). On the compiled path, one call.
        """
        if self._core is not None:
            self._core.leg_terms(q, v, self.foot_frame)
            o = self._out_leg.tolist()
            return o[0], o[1], o[2:5], o[5:8], o[8], o[9]
        m, d = self.model, self.data
        J = pin.computeFrameJacobian(m, d, q, self.foot_frame, _LWA).tolist()
        x, y, _ = d.oMf[self.foot_frame].translation.tolist()  # placed by the Jacobian's pass
        com = pin.centerOfMass(m, d, q, v).tolist()
        rail = float(q[RAIL])
        return x, y - rail, J[0][:3], J[1][:3], com[1] - rail, d.vcom[0].tolist()[1]

    def pinned_foot_terms(self, q: np.ndarray, v: np.ndarray
                          ) -> tuple[list[list[float]], list[float], list[float], list[float],
                                     float, float]:
        """Return the pinned-foot dynamics terms as lists: ``(M^-1, h, Jx, Jy, gamma_x, gamma_y)``.

        The same as :meth:`mass_matrix_inverse`, :meth:`bias`, :meth:`jacobian_foot_world` and
        :meth:`foot_drift_world`. On the compiled path, one call.
        """
        if self._core is not None:
            self._core.pinned_foot_terms(q, v, self.foot_frame)
            o = self._out_pinned.tolist()
            return [o[0:3], o[3:6], o[6:9]], o[9:12], o[12:15], o[15:18], o[18], o[19]
        m, d = self.model, self.data
        Mi = pin.computeMinverse(m, d, q).tolist()
        Mi[1][0], Mi[2][0], Mi[2][1] = Mi[0][1], Mi[0][2], Mi[1][2]  # upper triangle only
        h = pin.nonLinearEffects(m, d, q, v).tolist()
        J = pin.computeFrameJacobian(m, d, q, self.foot_frame, _LWA).tolist()
        pin.forwardKinematics(m, d, q, v, self._zero3)
        gx, gy, _ = pin.getFrameClassicalAcceleration(m, d, self.foot_frame, _LWA).linear.tolist()
        return Mi, h, J[0][:3], J[1][:3], gx, gy

    def hip_height_from_foot(self, q: np.ndarray) -> float:
        """Hip height above the foot [m] from the joint angles (thesis eq. 3.2)."""
        return float(-self.foot_position_in_hip(q)[1])

    def neutral(self, hip_rad: float, height_m: float | None = None) -> np.ndarray:
        """Return a configuration with the foot under the hip (q_knee = -2 q_hip).

        With ``height_m`` None the foot touches the ground.
        """
        q = np.array([0.0, hip_rad, -2.0 * hip_rad])
        leg = self.hip_height_from_foot(q)
        q[RAIL] = leg if height_m is None else height_m
        return q

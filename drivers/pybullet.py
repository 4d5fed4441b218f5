"""The Ghent leg hanging in PyBullet, as a driver: a second engine that is not ours.

A test plant for the diagnosis (``hopper synth --engine pybullet --experiment hanging``), not a
rig for ``hopper run``: the base is clamped (the rail joint of :func:`hopper_rt.core.urdf.to_urdf`
becomes a fixed joint at ``clamp_height_m``), the hip and knee are torque-controlled and
stepped by Bullet's own Featherstone multibody integrator and constraint solver in sub-steps
within each control period. The measurements are those the real drivers give: angles quantized
like a 17-bit output encoder, velocities with white noise, the drives' reported torques (the
command) with noise (:data:`hopper_rt.drivers.mujoco.DEFAULT_NOISE`, the same sensors as the
MuJoCo rig).

Where each effect of the robot file goes:

- in Bullet, with Bullet's semantics: joint viscous friction (the URDF's ``damping``, applied by
  Bullet as joint damping) and joint Coulomb friction (a velocity motor with target 0 and the
  friction as its maximum force: dry friction solved as a constraint, whatever the library
  variant says);
- on the torque path, here: ``torque_scale``; on the measurements, here: ``encoder_offset`` and
  ``backlash`` (from the command torque), as our simulator and the MuJoCo rig apply them;
- refused: what a URDF cannot express or what this plant does not model (``armature``: a URDF has
  no reflected rotor inertia, so analyse PyBullet's data with a robot file without it;
  ``joint_spring``, ``delay``, ``torque_saturation``); the rail's and the payload's effects do
  not act on a clamped base and are ignored.
"""

from __future__ import annotations

import os
import re
import tempfile

import numpy as np

from hopper_rt.core.effects import JointCoulomb
from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.sensors import SensorNoise
from hopper_rt.core.types import Measurement
from hopper_rt.core.urdf import to_urdf
from hopper_rt.drivers.base import DriverError, EngineDriver

__all__ = ["PybulletDriver", "UNSUPPORTED_EFFECTS", "IGNORED_EFFECTS"]

UNSUPPORTED_EFFECTS = ("armature", "joint_spring", "delay", "torque_saturation")
"""Effects this plant refuses (a URDF cannot express them, or it does not model them)."""

IGNORED_EFFECTS = ("rail_viscous", "rail_coulomb", "payload")
"""Effects that do not act on the clamped base's joints."""


class PybulletDriver(EngineDriver):
    """Driver over a PyBullet simulation of the hanging leg (base clamped).

    Args:
        robot: the robot description (the URDF is generated from it).
        clamp_height_m: hip-axis height of the clamped base [m].
        start_q: initial (q_rail, q_hip, q_knee) (the rail entry is ignored: clamped).
        noise: sensor noise (default: the MuJoCo rig's 17-bit encoders, 0.01 rad/s, 0.3 N m).
        seed: seed of the noise.
        control_period_s: one write advances this much [s].
        timestep_s: Bullet's time step [s] (must divide the control period).
        solver_iterations: Bullet's constraint-solver iterations per step.

    Raises:
        DriverError: PyBullet is not installed, an effect it cannot express, or inconsistent
            settings.

    """

    name = "pybullet"

    def __init__(self, robot: RobotConfig, *, clamp_height_m: float = 1.2,
                 start_q: np.ndarray | None = None, noise: SensorNoise | None = None,
                 seed: int = 0, control_period_s: float = 1e-3, timestep_s: float = 2.5e-4,
                 solver_iterations: int = 50) -> None:
        super().__init__()
        try:
            import pybullet
        except ModuleNotFoundError as err:
            raise DriverError("driver 'pybullet' needs the pybullet package "
                              "(pip install 'hopper_rt[pybullet]')") from err
        from hopper_rt.drivers.mujoco import DEFAULT_NOISE

        bad = [n for n in robot.effects.names() if n in UNSUPPORTED_EFFECTS]
        if bad:
            raise DriverError(f"driver 'pybullet': cannot express the effects {bad} (a URDF has "
                              "no reflected rotor inertia, spring or actuation delay); use a "
                              "robot file without them")
        substeps = control_period_s / timestep_s
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise DriverError(f"timestep_s {timestep_s} does not divide the control period "
                              f"{control_period_s} s")
        self._pb = pybullet
        self.substeps = int(round(substeps))
        self.robot = robot
        self.clamp_height_m = clamp_height_m
        self.noise = DEFAULT_NOISE if noise is None else noise
        self.control_period_s = control_period_s
        self._rng = np.random.default_rng(seed)
        self._start_q = None if start_q is None else np.array(start_q, dtype=float)
        effects = robot.effects
        self._actuation = effects.of_kind("actuation")
        self._sensing = effects.of_kind("sensing")
        coulomb = effects.get(JointCoulomb)
        self.friction_nm = (np.array([coulomb.values["hip"], coulomb.values["knee"]])
                            if coulomb is not None else np.zeros(2))
        self.tau_limit_nm = robot.actuator.clutch_slip_torque_nm
        self.saturations = 0
        """Control periods in which a command exceeded the clutch's slip torque (clipped)."""
        self.seq = 0
        self.sample = Measurement()
        self._time_s = 0.0
        self._client = pybullet.connect(pybullet.DIRECT)
        try:
            self._load(timestep_s, solver_iterations)
        except Exception:
            pybullet.disconnect(self._client)
            raise
        self.reset()

    def _load(self, timestep_s: float, solver_iterations: int) -> None:
        pb, c = self._pb, self._client
        urdf = to_urdf(self.robot)
        # the clamped base: the rail joint becomes a fixed joint at the clamp height
        urdf, n = re.subn(r'<joint name="rail" type="prismatic">(.*?)</joint>',
                          lambda m: ('<joint name="rail" type="fixed">' + re.sub(
                              r'<origin xyz="0 0 0"',
                              f'<origin xyz="0 {self.clamp_height_m:.9g} 0"',
                              re.sub(r"\s*<(limit|axis|dynamics)[^>]*/>", "", m.group(1)))
                                     + "</joint>"), urdf, flags=re.S)
        if n != 1:
            raise DriverError("driver 'pybullet': the URDF has no prismatic rail joint to clamp")
        fd, path = tempfile.mkstemp(suffix=".urdf")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(urdf)
            self._body = pb.loadURDF(path, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                     physicsClientId=c)
        finally:
            os.unlink(path)
        pb.setGravity(0.0, -self.robot.gravity_m_s2, 0.0, physicsClientId=c)
        pb.setPhysicsEngineParameter(fixedTimeStep=timestep_s, numSubSteps=0,
                                     numSolverIterations=solver_iterations, physicsClientId=c)
        names = {pb.getJointInfo(self._body, j, physicsClientId=c)[1].decode(): j
                 for j in range(pb.getNumJoints(self._body, physicsClientId=c))}
        self._joints = [names["hip"], names["knee"]]
        damping = self.robot.effects.viscous_damping()
        for j, b in zip(self._joints, damping[1:], strict=True):
            # no air drag on the links; the joint's viscous friction from the robot file
            pb.changeDynamics(self._body, j, linearDamping=0.0, angularDamping=0.0,
                              jointDamping=float(b), physicsClientId=c)
        pb.changeDynamics(self._body, -1, linearDamping=0.0, angularDamping=0.0,
                          physicsClientId=c)

    # --- state ----------------------------------------------------------------------------------
    def reset(self, q: np.ndarray | None = None) -> None:
        """Place the leg at rest at ``q`` (rail, hip, knee; default: the start state)."""
        pb, c = self._pb, self._client
        if q is None:
            q = self._start_q if self._start_q is not None else np.array(
                [self.clamp_height_m, 0.5, -1.0])
        q = np.asarray(q, dtype=float)
        for j, x in zip(self._joints, q[1:], strict=True):
            pb.resetJointState(self._body, j, float(x), 0.0, physicsClientId=c)
        # the velocity motor is the joint's dry friction (target speed 0, force F)
        pb.setJointMotorControlArray(self._body, self._joints, pb.VELOCITY_CONTROL,
                                     targetVelocities=[0.0, 0.0],
                                     forces=[float(f) for f in self.friction_nm],
                                     physicsClientId=c)
        self.seq = 0
        self._time_s = 0.0
        self._fill(np.zeros(2))

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the true (q, v) of the plant: (rail, hip, knee) positions and velocities."""
        st = self._pb.getJointStates(self._body, self._joints, physicsClientId=self._client)
        return (np.array([self.clamp_height_m, st[0][0], st[1][0]]),
                np.array([0.0, st[0][1], st[1][1]]))

    def truth(self) -> tuple[float, float]:
        """Return the plant's true rail height and speed [m, m/s] (clamped: constant)."""
        return self.clamp_height_m, 0.0

    # --- transport ------------------------------------------------------------------------------
    def step(self, tau_cmd_nm: np.ndarray) -> Measurement:
        """Hold the hip/knee torque command [N m] for one control period."""
        pb, c = self._pb, self._client
        tau_cmd = np.asarray(tau_cmd_nm, dtype=float)
        tau = tau_cmd
        for e in self._actuation:
            tau = e.apply(tau)
        if np.any(np.abs(tau) > self.tau_limit_nm):
            self.saturations += 1
        tau = np.clip(tau, -self.tau_limit_nm, self.tau_limit_nm)
        for _ in range(self.substeps):
            # a torque holds for one Bullet step: set it again before each
            pb.setJointMotorControlArray(self._body, self._joints, pb.TORQUE_CONTROL,
                                         forces=[float(x) for x in tau], physicsClientId=c)
            pb.stepSimulation(physicsClientId=c)
        self._time_s += self.control_period_s
        q, v = self.state()
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise DriverError(f"driver 'pybullet': t={self._time_s:.4f} s: the simulation "
                              "diverged")
        self.seq += 1
        self._fill(tau_cmd)
        return self.sample

    def _fill(self, tau_cmd: np.ndarray) -> None:
        q, v = self.state()
        for e in self._sensing:
            q = e.measured(q, tau_cmd)
        qj, dq, tau = self.noise.apply(q[1:], v[1:], tau_cmd, self._rng)
        meas = self.sample
        meas.t_s = self._time_s
        meas.seq = self.seq
        meas.q[:] = qj
        meas.dq[:] = dq
        meas.tau_nm[:] = tau
        meas.contact = False
        meas.q_rail_m = self.clamp_height_m


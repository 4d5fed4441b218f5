"""The Ghent leg simulated by MuJoCo, as a driver: another engine behaves as the rig.

The plant is the MJCF of :func:`hopper_rt.core.mjcf.to_mjcf`, generated from the robot file and
stepped by MuJoCo's own integrator (``implicitfast`` by default, or ``RK4``) in sub-steps within
each control period: every :meth:`~hopper_rt.drivers.base.Driver.write` holds the torque for one
period. The measurements are those the real drivers give:

- hip and knee angles quantized like a 17-bit output encoder, velocities with white noise
  (0.01 rad/s std), the drives' reported torques (the command) with noise (0.3 N m std), all
  seeded (:class:`~hopper_rt.core.sensors.SensorNoise`);
- three contact switches from the foot's contact normal force, each with a threshold and
  optional bounce (:class:`~hopper_rt.core.sensors.ContactSwitches`);
- **no rail encoder**: ``q_rail_m`` is NaN unless ``rail_encoder=True`` (e.g. for the clamped,
  hanging rig, whose height is known).

Where each effect of the robot file goes:

- in the MJCF, with MuJoCo's semantics (:data:`hopper_rt.core.mjcf.NATIVE_EFFECTS`): joint and
  rail viscous friction (``damping``), joint and rail Coulomb friction (``frictionloss``),
  armature, payload (base mass), joint spring (``stiffness``/``springref``);
- on the torque path, here, in this order: ``delay`` (the command applied ``seconds`` late,
  zero before), ``torque_scale``, ``torque_saturation``; then the actuators' ``ctrlrange`` (the
  clutch's slip torque: commands beyond it are counted in :attr:`MujocoDriver.saturations`);
- on the measurements, here: ``encoder_offset`` and ``backlash`` (from the command torque), as
  our simulator applies them.

:meth:`MujocoDriver.state` gives the true ``(q, v)`` (q = rail, hip, knee) for tests and
evaluation; :meth:`MujocoDriver.foot` the foot's position, velocity and contact force. The driver
also keeps the events our simulator reports (:class:`~hopper_rt.core.sim.FootEvents`:
touchdown, take-off, bounce, foot vibration, knee contact; ``foot_slip`` when the sphere's
contact point slides more than :data:`~hopper_rt.core.sim.FOOT_SLIP_DISTANCE_M` between two
landings), so a run on MuJoCo is judged as one on our simulator
(:func:`hopper_rt.studies.scenario.run_jumping` with ``engine="mujoco"``).
"""

from __future__ import annotations

import argparse
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from hopper_rt.core.errors import UsageError
from hopper_rt.core.mjcf import MujocoContact, to_mjcf
from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.sensors import ContactSwitches, SensorNoise, SwitchSettings
from hopper_rt.core.sim import FOOT_SLIP_DISTANCE_M, FootEvents, SimEvent
from hopper_rt.core.types import Measurement
from hopper_rt.drivers.base import DriverError, EngineDriver

__all__ = ["MujocoDriver", "FootState", "DEFAULT_NOISE", "DEFAULT_SWITCHES", "contact_from_args",
           "kwargs_from_args"]

DEFAULT_NOISE = SensorNoise.encoder_bits(17, velocity_std_rad_s=0.01, torque_std_nm=0.3)
"""17-bit output encoders, 0.01 rad/s velocity and 0.3 N m torque noise."""

DEFAULT_SWITCHES = SwitchSettings(thresholds_n=(15.0, 20.0, 25.0), bounce_s=0.0)
"""Three switches closing at 15, 20 and 25 N, no bounce."""


@dataclass
class FootState:
    """The true foot of the MuJoCo plant (world frame, y up).

    Attributes:
        position_m: foot point (x, y) [m]; y = 0 where the sphere touches the floor.
        velocity_m_s: its velocity (x, y) [m/s].
        force_n: the ground's force on the foot (tangential x, normal y) [N].

    """

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    force_n: np.ndarray


class MujocoDriver(EngineDriver):
    """Driver over a MuJoCo simulation of the robot.

    Args:
        robot: the robot description (the MJCF is generated from it).
        clamped: the base welded to the world at ``clamp_height_m`` (hanging tests).
        clamp_height_m: hip-axis height of the clamped base [m].
        start_q: initial (q_rail, q_hip, q_knee); default: standing on the ground at
            ``start_angle_rad`` with the foot under the hip (clamped: hanging at that angle).
        start_v: initial velocities (3,) [m/s, rad/s, rad/s]; default zero.
        start_angle_rad: hip angle of the default start.
        contact: MuJoCo's contact settings (solref, solimp, foot radius, friction).
        noise: sensor noise (default :data:`DEFAULT_NOISE`).
        switches: contact switches (default :data:`DEFAULT_SWITCHES`).
        seed: seed of the noise and of the switch bounce.
        control_period_s: one write advances this much [s].
        timestep_s: MuJoCo's time step [s] (must divide the control period).
        integrator: ``implicitfast`` or ``RK4`` (or MuJoCo's ``implicit``, ``Euler``).
        rail_encoder: report the true rail height in ``q_rail_m`` (default: only when clamped).

    Raises:
        DriverError: MuJoCo is not installed, or inconsistent settings.

    """

    name = "mujoco"

    def __init__(self, robot: RobotConfig, *, clamped: bool = False,
                 clamp_height_m: float = 1.5, start_q: np.ndarray | None = None,
                 start_v: np.ndarray | None = None, start_angle_rad: float = 1.0,
                 contact: MujocoContact | None = None, noise: SensorNoise | None = None,
                 switches: SwitchSettings | None = None, seed: int = 0,
                 control_period_s: float = 1e-3, timestep_s: float = 2e-4,
                 integrator: str = "implicitfast", rail_encoder: bool | None = None) -> None:
        super().__init__()
        try:
            import mujoco
        except ModuleNotFoundError as err:
            raise DriverError("driver 'mujoco' needs the mujoco package "
                              "(pip install 'hopper_rt[mujoco]')") from err
        self._mj = mujoco
        substeps = control_period_s / timestep_s
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise DriverError(f"timestep_s {timestep_s} does not divide the control period "
                              f"{control_period_s} s")
        self.substeps = int(round(substeps))
        self.robot = robot
        self.clamped = clamped
        self.clamp_height_m = clamp_height_m
        self.contact_settings = contact or MujocoContact()
        self.noise = DEFAULT_NOISE if noise is None else noise
        self.switch_settings = DEFAULT_SWITCHES if switches is None else switches
        self.rail_encoder = clamped if rail_encoder is None else rail_encoder
        self.control_period_s = control_period_s
        try:
            self.mjcf = to_mjcf(robot, clamped=clamped, contact=self.contact_settings,
                                timestep_s=timestep_s, clamp_height_m=clamp_height_m,
                                integrator=integrator)
        except ValueError as err:
            raise DriverError(f"driver 'mujoco': {err}") from err
        self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qadr = {j: int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)])
                      for j in (("hip", "knee") if clamped else ("rail", "hip", "knee"))}
        self._dadr = {j: int(m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)])
                      for j in self._qadr}
        self._foot_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "foot")
        self._foot_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "foot")
        self._foot_body = int(m.site_bodyid[self._foot_site])
        effects = robot.effects
        # torque path in library order (torque scale, then the clutch); delay by its own buffer
        self._actuation = [e for e in effects.of_kind("actuation") if e.delay_s() == 0.0]
        self._sensing = effects.of_kind("sensing")
        self.delay_s = effects.delay_s()
        self._history: deque[tuple[float, np.ndarray]] = deque()
        self.tau_limit_nm = robot.actuator.clutch_slip_torque_nm
        self.saturations = 0
        """Control periods in which a command exceeded the clutch's slip torque (clipped)."""
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self.switches = ContactSwitches(self.switch_settings, self._rng)
        self._start_q = None if start_q is None else np.array(start_q, dtype=float)
        self._start_v = None if start_v is None else np.array(start_v, dtype=float)
        self._start_angle = start_angle_rad
        self.tau_applied = np.zeros(2)
        """The torque at the joints in the last period [N m] (after the torque-path effects)."""
        self.seq = 0
        self.sample = Measurement()
        """The plant's latest measurement (what :meth:`read` returns a calibrated copy of)."""
        self.events: list[SimEvent] = []
        self.foot_events = FootEvents(self.events, 0.05)
        self.grf = np.zeros(2)
        """The ground's force on the foot in the last period (tangential x, normal y) [N]."""
        self._loaded = False
        self._slid_m = 0.0
        self._knee_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "lower_leg")
        self._jac_p = np.zeros((3, m.nv))
        self._force6 = np.zeros(6)
        self.reset()

    # --- state ----------------------------------------------------------------------------------
    def reset(self, q: np.ndarray | None = None, v: np.ndarray | None = None) -> None:
        """Place the plant at (q, v) (default: the start state) and settle the switches."""
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        if q is None:
            q = self._start_q if self._start_q is not None else self._default_start()
        q = np.array(q, dtype=float)
        if v is None:
            v = self._start_v if self._start_v is not None else np.zeros(3)
        v = np.array(v, dtype=float)
        if q.shape != (3,) or v.shape != (3,):
            raise DriverError(f"driver 'mujoco': start state needs 3 positions and velocities "
                              f"(rail, hip, knee), got {q.shape} and {v.shape}")
        for i, j in enumerate(("rail", "hip", "knee")):
            if j in self._qadr:
                d.qpos[self._qadr[j]] = q[i]
                d.qvel[self._dadr[j]] = v[i]
        mj.mj_forward(m, d)
        self._history.clear()
        self.seq = 0
        self.tau_applied[:] = 0.0
        self.events.clear()
        self.foot_events = FootEvents(self.events, 0.05)
        foot = self.foot()
        self.grf[:] = foot.force_n
        self._loaded = bool(foot.force_n[1] > 0.0)
        self._slid_m = 0.0
        self.switches.reset(float(foot.force_n[1]))
        self._fill(np.zeros(2))

    # --- the plant's state (as our simulator names it) -------------------------------------
    @property
    def q(self) -> np.ndarray:
        """True (q_rail, q_hip, q_knee)."""
        return self.state()[0]

    @property
    def v(self) -> np.ndarray:
        """True velocities."""
        return self.state()[1]

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return float(self.data.time)

    @property
    def in_contact(self) -> bool:
        """The floor pushes on the foot."""
        return self._loaded

    def _default_start(self) -> np.ndarray:
        th = self._start_angle
        lu, ll = self.robot.geometry.upper_length_m, self.robot.geometry.lower_length_m
        leg = lu * math.cos(th) + ll * math.cos(-th)
        if self.clamped:
            return np.array([self.clamp_height_m, th, -2.0 * th])
        # standing: the foot sphere just resting on the floor (a hair of penetration)
        return np.array([leg - 1e-4, th, -2.0 * th])

    def truth(self) -> tuple[float, float]:
        """The plant's true rail height and speed [m, m/s] (the driver protocol's truth)."""
        q, v = self.state()
        return float(q[0]), float(v[0])

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the true (q, v) of the plant: (rail, hip, knee) positions and velocities."""
        d = self.data
        q = np.array([self.clamp_height_m if self.clamped else d.qpos[self._qadr["rail"]],
                      d.qpos[self._qadr["hip"]], d.qpos[self._qadr["knee"]]])
        v = np.array([0.0 if self.clamped else d.qvel[self._dadr["rail"]],
                      d.qvel[self._dadr["hip"]], d.qvel[self._dadr["knee"]]])
        return q, v

    def foot(self) -> FootState:
        """Return the true foot point and the ground's force on it (summed over its contacts)."""
        mj, m, d = self._mj, self.model, self.data
        p = d.site_xpos[self._foot_site]
        mj.mj_jacSite(m, d, self._jac_p, None, self._foot_site)
        vel = self._jac_p @ d.qvel
        force = np.zeros(2)
        for i in range(d.ncon):
            c = d.contact[i]
            if self._foot_geom not in (c.geom1, c.geom2) or c.efc_address < 0:
                continue
            mj.mj_contactForce(m, d, i, self._force6)
            frame = c.frame.reshape(3, 3)  # rows: normal, two tangents (world)
            f_world = frame.T @ self._force6[:3]
            if c.geom2 == self._foot_geom:  # force on geom2 is +f; on geom1 it is -f
                force += f_world[:2]
            else:
                force -= f_world[:2]
        # world y is the floor's normal: (tangential x, normal y)
        return FootState(np.array([p[0], p[1]]), vel[:2].copy(), force)

    # --- transport ------------------------------------------------------------------------------
    def step(self, tau_cmd_nm: np.ndarray) -> Measurement:
        """Hold the hip/knee torque command [N m] for one control period.

        Returns:
            :attr:`sample`, the new measurement.

        """
        mj, m, d = self._mj, self.model, self.data
        tau_cmd = np.asarray(tau_cmd_nm, dtype=float)
        tau = self._torque_path(tau_cmd)
        if np.any(np.abs(tau) > self.tau_limit_nm):
            self.saturations += 1
        d.ctrl[:] = tau  # MuJoCo's ctrlrange clips at the slip torque
        self.tau_applied[:] = np.clip(tau, -self.tau_limit_nm, self.tau_limit_nm)
        for _ in range(self.substeps):
            mj.mj_step(m, d)
        if not np.all(np.isfinite(d.qpos)) or not np.all(np.isfinite(d.qvel)):
            raise DriverError(f"driver 'mujoco': t={d.time:.4f} s: the simulation diverged")
        self.seq += 1
        self._observe()
        self._fill(tau_cmd)
        return self.sample

    def _observe(self) -> None:
        """Record the foot's events after a period (touchdown, take-off, slip, knee contact)."""
        foot = self.foot()
        self.grf[:] = foot.force_n
        t = float(self.data.time)
        loaded = bool(foot.force_n[1] > 0.0)
        if loaded and not self._loaded:
            if not self.foot_events.touchdown(t):  # a landing, not a graze: a new stance
                self._slid_m = 0.0
        elif self._loaded and not loaded:
            self.foot_events.takeoff(t)
        if loaded:
            # the sphere's contact point (one radius below its centre) slides at
            # v_x + omega r, omega the lower leg's angular velocity
            _, v = self.state()
            slide = foot.velocity_m_s[0] + (v[1] + v[2]) * self.contact_settings.foot_radius_m
            before = self._slid_m
            self._slid_m += abs(float(slide)) * self.control_period_s
            if before < FOOT_SLIP_DISTANCE_M <= self._slid_m:
                self.events.append(SimEvent(t, "foot_slip", f"the contact point slid "
                                            f"{1e3 * self._slid_m:.1f} mm"))
        else:
            self.foot_events.airborne(float(foot.position_m[1]))
        self._loaded = loaded
        self.foot_events.knee(t, float(self.data.xpos[self._knee_body][1]))

    def _torque_path(self, tau_cmd: np.ndarray) -> np.ndarray:
        """Apply delay -> torque_scale -> torque_saturation (the effects MuJoCo cannot express)."""
        tau = tau_cmd
        if self.delay_s > 0.0:
            t = float(self.data.time)
            self._history.append((t, tau_cmd.copy()))
            t_want = t - self.delay_s
            hist = self._history
            while len(hist) > 1 and hist[1][0] <= t_want + 1e-12:
                hist.popleft()
            tau = hist[0][1] if hist[0][0] <= t_want + 1e-12 else np.zeros(2)
        for e in self._actuation:
            tau = e.apply(tau)
        return np.asarray(tau, dtype=float)

    def _fill(self, tau_cmd: np.ndarray) -> None:
        q, v = self.state()
        for e in self._sensing:
            q = e.measured(q, tau_cmd)
        qj, dq, tau = self.noise.apply(q[1:], v[1:], tau_cmd, self._rng)
        meas = self.sample
        meas.t_s = float(self.data.time)
        meas.seq = self.seq
        meas.q[:] = qj
        meas.dq[:] = dq
        meas.tau_nm[:] = tau
        meas.contact = self.switches.update(meas.t_s, float(self.grf[1]))
        meas.q_rail_m = float(q[0]) if self.rail_encoder else math.nan


def contact_from_args(args: argparse.Namespace) -> MujocoContact:
    """Build the :class:`MujocoContact` of the ``--mj-*`` contact options."""
    try:
        return MujocoContact(time_constant_s=args.mj_time_constant,
                             damping_ratio=args.mj_damping_ratio,
                             foot_radius_m=args.mj_foot_radius, friction=args.mj_friction)
    except ValueError as err:
        raise UsageError(f"MuJoCo contact: {err}") from None


def kwargs_from_args(args: argparse.Namespace, robot: RobotConfig,
                     start_angle_rad: float) -> dict[str, Any]:
    """Build the :class:`MujocoDriver` keyword arguments from the ``--mj-*`` options.

    :func:`hopper_rt.app.rig.add_mujoco_args` defines them, without importing this module.
    """
    return {"robot": robot, "clamped": args.mj_clamped, "contact": contact_from_args(args),
            "noise": SensorNoise() if args.mj_no_noise else DEFAULT_NOISE,
            "switches": SwitchSettings.rig(args.mj_switch_threshold, args.mj_bounce),
            "seed": args.mj_seed, "timestep_s": args.mj_timestep,
            "integrator": args.mj_integrator, "start_angle_rad": start_angle_rad,
            "control_period_s": args.period}

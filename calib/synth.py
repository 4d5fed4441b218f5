"""Data sets with hidden effects, to rehearse compare -> diagnose -> fix.

``hopper synth --effect joint_coulomb:hip=3,knee=7 --experiment hanging --seconds 40 --seed 1
-o data.csv`` simulates the robot file's model *plus* the given effects (the "truth"), with
realistic sensor noise (14-bit motor encoders behind the gear, drive velocity and current noise),
and writes an interchange CSV. ``--engine mujoco`` runs the same experiment on another engine
(MuJoCo, through its driver: its own integrator, contact and friction loss; 17-bit encoders);
``--engine pybullet`` the hanging experiment on a third (Bullet).
Experiments:

- ``hanging``: base clamped at 1.2 m, both joints track a multi-sine (thesis 6.1.3 set-up);
- ``squat``: foot on the ground, the hip height follows a multi-sine through the leg impedance
  (the no-lift-off squat of thesis 6.1.4); no rail encoder, as on the rig;
- ``jumping``: continuous jumping with the robot file's controller; no rail encoder.

Every experiment runs through the tick pipeline with the safety supervisor (the limits the
caller gives, normally the robot file's ground stage), on a fake clock as fast as possible.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.control.controller import Controller, Phase
from hopper_rt.core.effects import EFFECTS, validate_effects
from hopper_rt.core.errors import OptionError, SafetyTrip, UsageError
from hopper_rt.core.model import HopperModel
from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.sensors import SensorNoise
from hopper_rt.core.sim import SimOptions
from hopper_rt.drivers import Driver, open_driver
from hopper_rt.logs.store import write_interchange_csv
from hopper_rt.safety.config import StageLimits
from hopper_rt.studies.scenario import run_jumping

__all__ = ["parse_effect_spec", "truth_robot", "synthesize", "EXPERIMENTS", "ENGINES"]

EXPERIMENTS = ("hanging", "squat", "jumping")


def parse_effect_spec(spec: str, option: str = "--effect") -> tuple[str, dict[str, float]]:
    """``joint_coulomb:hip=3,knee=7`` -> ("joint_coulomb", {"hip": 3.0, "knee": 7.0}).

    Args:
        spec: ``NAME:key=value,...``.
        option: the command-line option the spec came from, named in errors.

    Raises:
        UsageError: an unknown effect, a malformed pair or a value that is not a number.

    """
    name, _, rest = spec.partition(":")
    name = name.strip()
    if name not in EFFECTS:
        raise UsageError(f"{option} {spec!r}: unknown effect '{name}'; the library has "
                         f"{sorted(EFFECTS)}")
    params: dict[str, float] = {}
    for item in filter(None, (x.strip() for x in rest.split(","))):
        k, eq, v = item.partition("=")
        if not eq:
            raise UsageError(f"{option} {spec!r}: expected key=value, got {item!r}")
        try:
            params[k.strip()] = float(v)
        except ValueError:
            raise UsageError(f"{option} {spec!r}: {k}={v!r} is not a number") from None
    return name, params


def truth_robot(robot: RobotConfig, hidden: dict[str, dict[str, float]]) -> RobotConfig:
    """The robot with ``hidden`` effects added (summed into effects it already has)."""
    effects = robot.effects.to_table()
    for name, params in hidden.items():
        cur = effects.setdefault(name, {})
        for k, v in params.items():
            if name == "torque_scale" or k.startswith("rest_") or name == "torque_saturation":
                cur[k] = v
            else:
                cur[k] = cur.get(k, 0.0) + v
    validate_effects(effects, "<--effect>")
    return robot.with_effects(effects)


def _multisine(t: float, parts: list[tuple[float, float, float]]) -> float:
    return sum(a * math.sin(2 * math.pi * f * t + p) for a, f, p in parts)


ENGINES = ("sim", "mujoco", "pybullet")
"""``sim``: our simulator (RK4, hybrid contact, smooth friction); ``mujoco``: MuJoCo through
:class:`hopper_rt.drivers.mujoco.MujocoDriver` (its own integrator, soft contact, constraint-type
friction loss, 17-bit encoders, 0.01 rad/s and 0.3 N m noise, contact switches); ``pybullet``:
Bullet through :class:`hopper_rt.drivers.pybullet.PybulletDriver`, the hanging experiment only
(its multibody integrator, dry friction as a velocity motor, the same sensors as MuJoCo; a URDF
has no armature: the robot file must not have one)."""

HANGING_HEIGHT_M = 1.2
"""Hip-axis height of the clamped base in the hanging experiment [m]."""


def _open_plant(engine: str, truth: RobotConfig, hanging: bool, start_q: np.ndarray,
                noise: SensorNoise | None, seed: int) -> Driver:
    """Open the experiment's plant as a driver, at ``start_q``."""
    if engine == "sim":
        noise = noise if noise is not None else SensorNoise.realistic(truth.actuator.gear_ratio)
        opts = SimOptions(actuator_limits="torque", noise=noise, seed=seed, clamped=hanging)
        return open_driver("sim", robot=truth, options=opts, start_q=start_q).open()
    if engine == "mujoco":
        kwargs: dict[str, Any] = {"robot": truth, "clamped": hanging, "start_q": start_q,
                                  "seed": seed}
        if hanging:
            kwargs["clamp_height_m"] = float(start_q[0])
        if noise is not None:
            kwargs["noise"] = noise
        return open_driver("mujoco", **kwargs).open()
    if engine == "pybullet":
        if not hanging:
            raise OptionError("the pybullet engine runs the hanging experiment only (base "
                             "clamped); use --engine mujoco for the squat")
        from hopper_rt.drivers.pybullet import PybulletDriver

        return PybulletDriver(truth, clamp_height_m=float(start_q[0]), start_q=start_q,
                              noise=noise, seed=seed).open()
    raise OptionError(f"unknown engine '{engine}'; choose from {list(ENGINES)}")


class _SquatTarget:
    """The squat's set-point: the hip height follows a multi-sine through the leg impedance."""

    def __init__(self, ctl: Controller, parts: list[tuple[float, float, float]]) -> None:
        self.ctl, self.parts = ctl, parts

    def __call__(self, t: float) -> float:
        self.ctl.stand(0.55 + _multisine(t, self.parts), k=3000.0, d=150.0)
        return self.ctl.state.target_m


def synthesize(robot: RobotConfig, controller: Any, experiment: str, seconds: float, seed: int,
               hidden: dict[str, dict[str, float]], *, limits: StageLimits,
               noise: SensorNoise | None = None, with_rail: bool = False,
               progress: Any = None, engine: str = "sim") -> dict[str, np.ndarray]:
    """Run ``experiment`` on the truth model in ``engine``; return interchange-CSV columns.

    Through the tick pipeline (the supervisor with ``limits``) on a fake clock. The rows follow
    the interchange CSV's logging convention: row k holds the measurement read at ``t_k`` (its
    torque is the one held over the period that ended at ``t_k``) and the command written right
    after it, which acts over ``[t_k, t_k+1)``.

    Raises:
        SafetyTrip: the supervisor tripped (the data would show a collapsing leg).

    """
    from hopper_rt.control.joint_pd import JointPD
    from hopper_rt.logs.store import LOG_COLUMNS, MemoryLog
    from hopper_rt.runtime.pipeline import build_estimator, build_runtime

    truth = truth_robot(robot, hidden)
    rng = np.random.default_rng(seed + 1000)
    phase_shift = rng.uniform(0, 2 * math.pi, 6)
    if experiment == "jumping":
        if engine != "sim":
            raise OptionError("the jumping experiment runs on our simulator only; on MuJoCo use "
                             "hopper run --driver mujoco")
        noise = noise if noise is not None else SensorNoise.realistic(robot.actuator.gear_ratio)
        res = run_jumping(truth, controller, duration_s=seconds, limits=limits,
                          options=SimOptions(actuator_limits="torque", noise=noise, seed=seed),
                          progress=progress, stop_on_knee_contact=False)
        if res.failed.startswith("safety"):
            raise SafetyTrip(f"synth jumping: {res.failed}")
        cols = {"t": res.t, "q_hip": res.q_meas[:, 0], "q_knee": res.q_meas[:, 1],
                "dq_hip": res.dq_meas[:, 0], "dq_knee": res.dq_meas[:, 1],
                "tau_hip": res.tau_meas[:, 0], "tau_knee": res.tau_meas[:, 1],
                "tau_cmd_hip": res.tau_cmd[:, 0], "tau_cmd_knee": res.tau_cmd[:, 1],
                "contact": res.contact, "phase": res.phase}
        if with_rail:
            cols["q_rail"] = res.q[:, 0]
        return cols
    if experiment not in EXPERIMENTS:
        raise OptionError(f"unknown experiment '{experiment}'; choose from {list(EXPERIMENTS)}")
    hanging = experiment == "hanging"
    period = 1e-3
    n = int(round(seconds / period))
    model = HopperModel(robot)
    target = None
    if hanging:
        hip_parts = [(0.45, 0.23, phase_shift[0]), (0.15, 0.71, phase_shift[1]),
                     (0.05, 1.9, phase_shift[2])]
        knee_parts = [(0.7, 0.31, phase_shift[3]), (0.2, 0.97, phase_shift[4]),
                      (0.06, 2.3, phase_shift[5])]

        def setpoint(t: float) -> tuple[float, float]:
            return 0.55 + _multisine(t, hip_parts), -1.2 + _multisine(t, knee_parts)

        ctl: Any = JointPD(model, controller, kp=400.0, kd=25.0, setpoint=setpoint)
        q0 = np.array([HANGING_HEIGHT_M, *setpoint(0.0)])
        phase = None
    else:
        cfg = dataclasses.replace(controller, stance_force_mode="contact")
        ctl = Controller(model, cfg)
        parts = [(0.16, 0.21, phase_shift[0]), (0.05, 0.67, phase_shift[1]),
                 (0.02, 1.6, phase_shift[2])]
        target = _SquatTarget(ctl, parts)
        target(0.0)
        q0 = HopperModel(truth).neutral(ctl.state.stand_angle_rad)
        phase = Phase.STANDING
    log = MemoryLog(LOG_COLUMNS, n)
    with _open_plant(engine, truth, hanging, q0, noise, seed) as drv:
        rt = build_runtime(None, drv, limits=limits, period_s=period, controller=ctl,
                           model=model, sink=log, target=target,
                           estimator=build_estimator("ballistic", robot, model, period))
        rt.start(phase, height_m=float(q0[0]))
        rt.run(ticks=n, until=lambda: rt.supervisor.latched, progress=progress)
    fault = rt.supervisor.first_fault
    if rt.supervisor.latched:
        raise SafetyTrip(f"synth {experiment}: the supervisor tripped: "
                         f"{fault.describe() if fault is not None else 'latched'}")
    out = {"t": log.column("t_meas"), "q_rail": log.column("q_rail"),
           "q_hip": log.column("q_hip"), "q_knee": log.column("q_knee"),
           "dq_hip": log.column("dq_hip"), "dq_knee": log.column("dq_knee"),
           "tau_hip": log.column("tau_hip"), "tau_knee": log.column("tau_knee"),
           "tau_cmd_hip": log.column("tau_cmd_hip"), "tau_cmd_knee": log.column("tau_cmd_knee"),
           "contact": log.column("contact")}
    if hanging:
        out["q_rail"] = np.full(len(out["t"]), HANGING_HEIGHT_M)
    elif not with_rail:
        del out["q_rail"]
    return out


def write_synth(path: str | Path, cols: dict[str, np.ndarray]) -> Path:
    """Write the columns as an interchange CSV."""
    return write_interchange_csv(path, cols)

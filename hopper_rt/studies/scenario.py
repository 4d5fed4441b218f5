"""Whole simulated runs: the simulator, an estimator and the controller in closed loop.

The 1 kHz runtime itself on a fake clock, as fast as possible (the same pipeline, supervisor
included), used by ``hopper sim``, the experiments, the sweeps and the tests. Apex heights are
the true hip heights at each flight's top.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.control.controller import Controller, ControllerConfig, Phase
from hopper_rt.control.estimator import HeightEstimator
from hopper_rt.core.errors import OptionError
from hopper_rt.core.metrics import apexes, nrmse
from hopper_rt.core.model import HopperModel
from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.sim import SLIP_KINDS, SimEvent, SimOptions, Simulator, plant_robot
from hopper_rt.drivers.sim import PlantChannels, SimDriver
from hopper_rt.safety.config import StageLimits

__all__ = ["RunResult", "run_jumping", "nrmse", "Trajectory", "study_limits"]

Trajectory = Callable[[float], float]
"""Desired apex height [m] as a function of time [s]."""


class _Constant:
    """The trajectory that stays at ``height_m`` [m] (a function of the time alone)."""

    pure_of_time = True

    def __init__(self, height_m: float) -> None:
        self.height_m = height_m

    def __call__(self, _t: float) -> float:
        return self.height_m


@dataclass
class RunResult:
    """A recorded closed-loop run (arrays sampled at the control period)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau_cmd: np.ndarray
    tau_applied: np.ndarray
    tau_meas: np.ndarray
    q_meas: np.ndarray
    dq_meas: np.ndarray
    contact: np.ndarray
    phase: np.ndarray
    grf: np.ndarray
    y_est: np.ndarray
    dy_est: np.ndarray
    target: np.ndarray
    events: list[SimEvent]
    apex_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    apex_heights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    apex_targets: np.ndarray = field(default_factory=lambda: np.zeros(0))
    failed: str = ""
    tau_out: np.ndarray | None = None
    """The torques the safety supervisor let through (what the plant was commanded)."""
    clamps: dict[str, int] = field(default_factory=dict)
    """The supervisor's clamp counts."""
    sim_core: str = ""
    """Which path integrated the plant (:attr:`hopper_rt.core.sim.Simulator.core`)."""
    loop: str = ""
    """``sim``: the run went in blocks of ticks, each one C++ call; "": tick by tick
    (:attr:`hopper_rt.runtime.loop.RunStats.blocks`)."""

    @property
    def slips(self) -> list[SimEvent]:
        """Slip events (knee contact, foot vibration, foot slip)."""
        return [e for e in self.events if e.kind in SLIP_KINDS]

    @property
    def peak_grf(self) -> float:
        """Peak vertical ground reaction force [N]."""
        return float(np.max(self.grf[:, 1])) if len(self.grf) else 0.0

    def nrmse(self, skip: int = 2) -> float:
        """NRMSE of the apex heights after the first ``skip`` jumps."""
        return nrmse(self.apex_targets[skip:], self.apex_heights[skip:])

    def event_counts(self) -> dict[str, int]:
        """How many events of each kind."""
        out: dict[str, int] = {}
        for e in self.events:
            out[e.kind] = out.get(e.kind, 0) + 1
        return out

    def log_columns(self) -> dict[str, np.ndarray]:
        """Return the run as interchange-CSV columns plus our extras (truth, estimator, phase)."""
        return {
            "t": self.t,
            "q_rail": self.q[:, 0],
            "q_hip": self.q_meas[:, 0],
            "q_knee": self.q_meas[:, 1],
            "dq_rail": self.v[:, 0],
            "dq_hip": self.dq_meas[:, 0],
            "dq_knee": self.dq_meas[:, 1],
            "tau_hip": self.tau_meas[:, 0],
            "tau_knee": self.tau_meas[:, 1],
            "tau_cmd_hip": self.tau_cmd[:, 0],
            "tau_cmd_knee": self.tau_cmd[:, 1],
            "contact": self.contact,
            "phase": self.phase,
            "y_est": self.y_est,
            "dy_est": self.dy_est,
            "target": self.target,
            "tau_applied_hip": self.tau_applied[:, 0],
            "tau_applied_knee": self.tau_applied[:, 1],
            "grf_x": self.grf[:, 0],
            "grf_y": self.grf[:, 1],
            "true_q_hip": self.q[:, 1],
            "true_q_knee": self.q[:, 2],
        }

    def summary(self, skip: int = 2) -> dict[str, Any]:
        """Return the JSON summary (stable keys: apex_heights, nrmse, slips, peak_grf)."""
        counts = self.event_counts()
        return {
            "apex_heights": [round(float(h), 4) for h in self.apex_heights],
            "apex_targets": [round(float(h), 4) for h in self.apex_targets],
            "nrmse": None if not math.isfinite(self.nrmse(skip)) else round(self.nrmse(skip), 5),
            "nrmse_skip_jumps": skip,
            "slips": [{"t": round(e.t_s, 4), "kind": e.kind, "detail": e.detail}
                      for e in self.slips],
            "peak_grf": round(self.peak_grf, 1),
            "clutch_slips": counts.get("clutch_slip", 0),
            "bounces": counts.get("bounce", 0),
            "liftoff_slides": counts.get("liftoff_slide", 0),
            "jumps": int(len(self.apex_heights)),
            "duration_s": round(float(self.t[-1]) if len(self.t) else 0.0, 4),
            "failed": self.failed,
            "clamps": dict(self.clamps),
            "sim_core": self.sim_core,
            "loop": self.loop or "ticks",
        }

    def save(self, folder: str | Path, meta: dict[str, Any], title: str = "") -> Path:
        """Write the run as a log folder (log.csv, meta.json, summary.json, plot.png)."""
        from hopper_rt.core.plots import plot_run
        from hopper_rt.logs.store import write_interchange_csv

        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        (out / "meta.json").write_text(json.dumps(meta, indent=2, default=str))
        write_interchange_csv(out / "log.csv", self.log_columns())
        (out / "summary.json").write_text(json.dumps(self.summary(), indent=2))
        plot_run(out / "plot.png", self.t, height=self.q[:, 0], height_est=self.y_est,
                 target=self.target, q=self.q, tau_cmd=self.tau_cmd,
                 tau_out=self.tau_applied, phase=self.phase, grf=self.grf,
                 apex_t=self.apex_t, apex_h=self.apex_heights, title=title)
        return out


class _KneeOrTrip:
    """A study's stop condition: the knee touched the ground, or the supervisor tripped.

    Only a period on the simulator's Python path (where a knee contact is found) or a trip can
    make it true (``after_python_steps``): the runtime may run the study in blocks of ticks.
    """

    after_python_steps = True

    def __init__(self, plant: Any, enabled: bool) -> None:
        self.plant = plant
        self.enabled = enabled
        self.knee = False
        """The knee touched the ground."""
        self.supervisor: Any = None

    def __call__(self) -> bool:
        if self.enabled and any(ev.kind == "knee_contact" for ev in self.plant.events[-3:]):
            self.knee = True
        return self.knee or bool(self.supervisor is not None and self.supervisor.latched)


def study_limits(limits: StageLimits, options: SimOptions) -> StageLimits:
    """Return the supervisor's limits for a study on the simulated plant ``options``.

    The robot file's, except on the thesis's plant, which has no speed limit (thesis 5.1.2: its
    PyBullet runs enforced none): there the velocity trip is off (its braking envelope with it),
    every other check stays. That plant's leg is lighter by the rotors and extends faster
    (Ghent knee 24.5 rad/s at a 1.5 m jump, against the ground stage's 23 rad/s trip).

    Args:
        limits: the robot file's stage limits.
        options: the simulator settings.

    """
    if options.plant == "thesis":
        return dataclasses.replace(limits, velocity_limit_rad_s=math.inf)
    return limits


def run_jumping(robot: RobotConfig, controller: ControllerConfig, *, duration_s: float,
                limits: StageLimits, options: SimOptions | None = None,
                target: float | Trajectory | None = None, start_height_m: float | None = None,
                estimator: HeightEstimator | None = None,
                progress: Callable[[float], None] | None = None,
                stop_on_knee_contact: bool = True, engine: str = "ours",
                mujoco: dict[str, Any] | None = None) -> RunResult:
    """Run the closed loop from standing (or dropped from ``start_height_m``).

    Through the tick pipeline (supervisor included) on a fake clock, as fast as possible.

    With ``engine="mujoco"`` the plant is the MuJoCo rig
    (:class:`hopper_rt.drivers.mujoco.MujocoDriver` with the keyword arguments ``mujoco``; its
    own sensor noise and switches unless given there) and, as on the rig, the torque reaches
    it clipped at the clutch's slip torque; ``options`` then only sets the control period and
    the seed.

    Args:
        robot: the plant (its effects are simulated).
        controller: controller parameters.
        duration_s: simulated time [s].
        limits: the safety supervisor's limits (the robot file's ground stage; see
            :func:`study_limits`); a trip ends the run (``failed`` says which).
        options: simulator options (its control period is the pipeline's).
        target: a constant apex height [m] or a function of time; default the config's.
        start_height_m: drop from this hip height instead of starting on the ground.
        estimator: height estimator (default: the controller config's).
        progress: called with the fraction done.
        stop_on_knee_contact: end the run at the first knee-ground contact (the leg collapsed).
        engine: ``ours`` (:class:`~hopper_rt.core.sim.Simulator`) or ``mujoco``.
        mujoco: options of the MuJoCo rig.

    """
    from hopper_rt.logs.store import LOG_COLUMNS, MemoryLog
    from hopper_rt.runtime.pipeline import build_estimator, build_runtime

    options = options or SimOptions()
    limits = study_limits(limits, options)
    period = options.control_period_s
    # the controller's model: the plant's dynamics (on MuJoCo the robot file's)
    ctl_model = HopperModel(plant_robot(robot, options) if engine == "ours" else robot,
                            extra_payload_kg=options.extra_payload_kg)
    if engine == "mujoco":
        from hopper_rt.drivers.mujoco import MujocoDriver

        kw = {"seed": options.seed, "control_period_s": period, **(mujoco or {})}
        plant: Any = MujocoDriver(robot, **kw)
        ground = "rigid"
    elif engine == "ours":
        plant = sim = Simulator(robot, options)
        ground = sim.ground
    else:
        raise OptionError(f"engine must be 'ours' or 'mujoco', got {engine!r}")
    if target is None:
        target = controller.target_height_m
    target_fn: Trajectory = target if callable(target) else _Constant(float(target))
    ctl = Controller(ctl_model, dataclasses.replace(controller, target_height_m=target_fn(0.0)))
    est = estimator or build_estimator(controller.estimator, robot, ctl_model, period,
                                       sim.h_tramp if ground == "trampoline" else 0.0,
                                       contact=controller.contact)
    if start_height_m is None:
        q0 = ctl_model.neutral(controller.touchdown.start_angle_rad)
        if ground == "trampoline":
            q0[0] += sim.h_tramp - ctl_model.total_mass_kg * robot.gravity_m_s2 / sim.k_tramp
        elif engine == "mujoco":
            q0[0] -= 1e-4  # the sphere resting on the floor
        phase = Phase.LIFTOFF
    else:
        q0 = ctl_model.neutral(controller.flight.angle_rad, height_m=start_height_m)
        phase = Phase.FLIGHT
    if engine == "mujoco":
        plant.reset(q0)
        drv: Any = plant  # the MuJoCo rig is a driver itself
    else:
        drv = SimDriver(plant=plant, start_q=q0)
    n = int(round(duration_s / period))
    channels = PlantChannels(plant)
    log = MemoryLog(LOG_COLUMNS + channels.columns, n)
    stop = _KneeOrTrip(plant, stop_on_knee_contact)

    with drv:
        rt = build_runtime(None, drv, limits=limits, period_s=period, estimator=est,
                           controller=ctl, model=ctl_model, sink=log, target=target_fn,
                           truth=channels.truth, extras=channels)
        stop.supervisor = rt.supervisor
        rt.start(phase, height_m=float(plant.q[0]))
        stats = rt.run(ticks=n, progress=progress, until=stop)
        events, t_end = list(plant.events), plant.t  # before the close's zero-torque step
    failed = ""
    first = rt.supervisor.first_fault
    if first is not None:
        failed = f"safety supervisor tripped at t={first.t_s:.3f} s: {first.describe()}"
    elif stop.knee:
        failed = f"knee touched the ground at t={t_end:.3f} s"
    c = {name: log.column(name) for name in log.columns}

    def two(a: str, b: str) -> np.ndarray:
        return np.column_stack((c[a], c[b]))

    res = RunResult(
        t=c["t_meas"], q=np.column_stack((c["q_rail"], c["true_q_hip"], c["true_q_knee"])),
        v=np.column_stack((c["dq_rail"], c["true_dq_hip"], c["true_dq_knee"])),
        tau_cmd=two("tau_cmd_hip", "tau_cmd_knee"),
        tau_applied=two("tau_applied_hip", "tau_applied_knee"),
        tau_meas=two("tau_hip", "tau_knee"), q_meas=two("q_hip", "q_knee"),
        dq_meas=two("dq_hip", "dq_knee"), contact=c["contact"], phase=c["phase"],
        grf=two("grf_x", "grf_y"), y_est=c["y_est"], dy_est=c["dy_est"], target=c["target"],
        events=events, failed=failed, tau_out=two("tau_out_hip", "tau_out_knee"),
        clamps=dict(rt.supervisor.clamp_counts),
        sim_core=plant.core if engine == "ours" else "MuJoCo", loop=stats.blocks)
    res.apex_t, res.apex_heights, res.apex_targets = apexes(res.t, res.q[:, 0], res.contact,
                                                             res.target)
    if progress is not None:
        progress(1.0)
    return res

"""Whole simulated runs: the simulator, an estimator and the controller in closed loop.

This is the offline (as-fast-as-possible) twin of the 1 kHz runtime, used by ``hopper sim``,
the experiments and the tests. Apex heights are the true hip heights at each flight's top.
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
from hopper_rt.control.estimator import BallisticEstimator, HeightEstimator
from hopper_rt.core.metrics import apexes, nrmse
from hopper_rt.core.model import HopperModel
from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.sim import SLIP_KINDS, SimEvent, SimOptions, Simulator

__all__ = ["RunResult", "run_jumping", "nrmse", "Trajectory"]

Trajectory = Callable[[float], float]
"""Desired apex height [m] as a function of time [s]."""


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
        """The run as interchange-CSV columns plus our extras (true state, estimator, phase)."""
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
        """The JSON summary (stable keys: apex_heights, nrmse, slips, peak_grf)."""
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


def run_jumping(robot: RobotConfig, controller: ControllerConfig, *, duration_s: float,
                options: SimOptions | None = None, target: float | Trajectory | None = None,
                start_height_m: float | None = None, estimator: HeightEstimator | None = None,
                progress: Callable[[float], None] | None = None,
                stop_on_knee_contact: bool = True, engine: str = "ours",
                mujoco: dict[str, Any] | None = None) -> RunResult:
    """Run the closed loop from standing (or dropped from ``start_height_m``).

    With ``engine="mujoco"`` the plant is the MuJoCo rig
    (:class:`hopper_rt.drivers.mujoco.MujocoDriver` with the keyword arguments ``mujoco``; its
    own sensor noise and switches unless given there) and, as on the rig, the torque reaches
    it clipped at the clutch's slip torque; ``options`` then only sets the control period and
    the seed.

    Args:
        robot: the plant (its effects are simulated).
        controller: controller parameters.
        duration_s: simulated time [s].
        options: simulator options.
        target: a constant apex height [m] or a function of time; default the config's.
        start_height_m: drop from this hip height instead of starting on the ground.
        estimator: height estimator (default: the ballistic baseline).
        progress: called with the fraction done, every 0.5 s of simulated time.
        stop_on_knee_contact: end the run at the first knee-ground contact (the leg collapsed).
        engine: ``ours`` (:class:`~hopper_rt.core.sim.Simulator`) or ``mujoco``.
        mujoco: options of the MuJoCo rig.
    """
    options = options or SimOptions()
    ctl_model = HopperModel(robot, extra_payload_kg=options.extra_payload_kg)
    if engine == "mujoco":
        from hopper_rt.drivers.mujoco import MujocoDriver

        kw = {"seed": options.seed, "control_period_s": options.control_period_s,
              **(mujoco or {})}
        plant: Any = MujocoDriver(robot, **kw)
        ground = "rigid"
    elif engine == "ours":
        plant = sim = Simulator(robot, options)
        ground = sim.ground
    else:
        raise ValueError(f"engine must be 'ours' or 'mujoco', got {engine!r}")
    if target is None:
        target = controller.target_height_m
    target_fn: Trajectory = target if callable(target) else (lambda _t, h=float(target): h)
    ctl = Controller(ctl_model, dataclasses.replace(controller, target_height_m=target_fn(0.0)))
    est = estimator or BallisticEstimator(robot.gravity_m_s2,
                                          sim.h_tramp if ground == "trampoline" else 0.0,
                                          contact=controller.contact)
    th = controller.touchdown.start_angle_rad
    if start_height_m is None:
        q0 = ctl_model.neutral(th)
        if ground == "trampoline":
            q0[0] += sim.h_tramp - ctl_model.total_mass_kg * robot.gravity_m_s2 / sim.k_tramp
        elif engine == "mujoco":
            q0[0] -= 1e-4  # the sphere resting on the floor
        plant.reset(q0)
        ctl.reset(Phase.LIFTOFF)
    else:
        q0 = ctl_model.neutral(controller.flight.angle_rad, height_m=start_height_m)
        plant.reset(q0)
        ctl.reset(Phase.FLIGHT)
    est.reset(float(plant.q[0]), plant.in_contact)
    n = int(round(duration_s / options.control_period_s))
    rec = {k: np.zeros((n, 3)) for k in ("q", "v")}
    rec2 = {k: np.zeros((n, 2)) for k in ("tau_cmd", "tau_applied", "tau_meas", "q_meas",
                                          "dq_meas", "grf")}
    rec1 = {k: np.zeros(n) for k in ("t", "contact", "phase", "y_est", "dy_est", "target")}
    meas = plant.sample if engine == "mujoco" else plant.measurement
    failed = ""
    every = max(1, int(0.5 / options.control_period_s))
    i = 0
    for i in range(n):
        kin = ctl.kinematics(meas.q, meas.dq)
        e = est.update(meas.t_s, meas.contact, kin)
        ctl.state.target_m = target_fn(meas.t_s)
        tau = ctl.update(meas.t_s, meas.q, meas.dq, meas.contact, e, kin)
        rec1["t"][i] = meas.t_s
        rec1["contact"][i] = meas.contact
        rec1["phase"][i] = int(ctl.state.phase)
        rec1["y_est"][i] = e.y_m
        rec1["dy_est"][i] = e.dy_m_s
        rec1["target"][i] = ctl.state.target_m
        rec2["tau_cmd"][i] = tau
        rec2["tau_meas"][i] = meas.tau_nm
        rec2["q_meas"][i] = meas.q
        rec2["dq_meas"][i] = meas.dq
        rec["q"][i] = plant.q
        rec["v"][i] = plant.v
        plant.step(tau)
        rec2["tau_applied"][i] = plant.tau_applied
        rec2["grf"][i] = plant.grf
        if progress is not None and i % every == 0:
            progress(i / n)
        if stop_on_knee_contact and any(ev.kind == "knee_contact" for ev in plant.events[-3:]):
            failed = f"knee touched the ground at t={plant.t:.3f} s"
            i += 1
            break
    else:
        i = n
    cut = {k: v[:i] for k, v in {**rec, **rec2, **rec1}.items()}
    res = RunResult(events=list(plant.events), failed=failed, **cut)
    res.apex_t, res.apex_heights, res.apex_targets = apexes(res.t, res.q[:, 0], res.contact,
                                                             res.target)
    if progress is not None:
        progress(1.0)
    return res

"""``hopper stage STAGE``: the staged bring-up of thesis 6.1, as a guided procedure.

Stages: ``dummy`` (two dummy motors on levers), ``one-actuator`` (real hip actuator, dummy
knee), ``hanging`` (both actuators, leg hanging, base clamped), ``ground`` (leg on the ground).
Each runs the thesis's position pattern with the stage's limits: start position, first target,
second target held, return to the start and hold. The move to the next target waits until both
joints have reached the current one (synchronised). During the final hold the trip threshold is
tightened to the stage's test threshold (tightening is allowed at run time) and the operator
pulls a lever / the leg; on the simulated rig a scripted pull does it. The stage runs through
the runtime (:class:`StagePattern` is its controller): every supervisor check runs, with the
stage's limits. The verdict is read from the log: the pattern completed, the torque trip fired,
the torque reacted as the stage's trip action promises (``zero``: 0 N m from the trip's tick;
``damp``: falling from its pre-trip value to 0 N m), and the latch held to the end.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.logs.store import read_log

__all__ = ["STAGE_PATTERNS", "StagePattern", "run_stage", "judge", "sim_stage_driver"]

# (start, first target, second target) as (hip, knee) [rad]; thesis Fig. 6.1, 6.3, 6.4
STAGE_PATTERNS: dict[str, dict[str, Any]] = {
    "dummy": {"poses": [(0.3, -0.6), (0.8, -1.2), (0.5, -0.9)], "test_nm": 10.0,
              "pull_nm": (0.0, 25.0), "kp": 80.0, "kd": 2.0},
    "one-actuator": {"poses": [(0.2, -0.4), (0.7, -1.0), (0.45, -0.7)], "test_nm": 1.0,
                     "pull_nm": (40.0, 0.0), "kp": 300.0, "kd": 20.0},
    "hanging": {"poses": [(0.1, -0.2), (1.0, -2.0), (0.6, -1.2)], "test_nm": 1.0,
                "pull_nm": (0.0, 30.0), "kp": 400.0, "kd": 25.0},
    "ground": {"poses": [(1.1, -2.2), (0.5, -1.0), (0.8, -1.6)], "test_nm": 1.0,
               "pull_nm": (0.0, -60.0), "kp": 1500.0, "kd": 80.0},
}
REACHED_RAD = 0.03
HOLD_S = 2.0
FINAL_HOLD_S = 3.0
PULL_START_S = 1.0
PULL_STIFFNESS = 200.0  # N m/rad
SETPOINT_SPEED_RAD_S = 0.8
"""The set-point's speed along the slower joint."""


def _plant(rf: Any, stage: str) -> Any:
    from hopper_rt.bringup.levers import LeverPlant
    from hopper_rt.core.sim import SimOptions, Simulator

    if stage == "dummy":
        return LeverPlant(rf.robot, real_hip=False)
    if stage == "one-actuator":
        return LeverPlant(rf.robot, real_hip=True)
    if stage == "hanging":
        return Simulator(rf.robot, SimOptions(actuator_limits="all", clamped=True))
    return Simulator(rf.robot, SimOptions(actuator_limits="all"))


def sim_stage_driver(rf: Any, stage: str) -> Any:
    """Return a stage's simulated rig as a driver (levers, the clamped leg, the leg standing)."""
    from hopper_rt.drivers.sim import SimDriver

    plant = _plant(rf, stage)
    start = np.array(STAGE_PATTERNS[stage]["poses"][0])
    if stage == "hanging":
        q0 = np.array([1.2, start[0], start[1]])
    elif stage == "ground":
        q0 = plant.model.neutral(start[0])
    else:
        q0 = start
    return SimDriver(rf.robot, plant=plant, start_q=q0)


class StagePattern:
    """The stage's position pattern as the runtime's controller (and the log's extra channels).

    Start position -> first target -> second target (held) -> back to the start and hold; the
    set-point moves smoothly and both joints arrive together; the next target waits until both
    joints reached the current one. Once the final hold has settled, the supervisor's trip
    threshold is tightened to the stage's test value above the holding torque, and the pull
    starts: on a simulated plant a scripted hand, on the rig the operator (``say``). On the
    ground the pattern runs through the leg impedance (foot under the hip, horizontal ground
    force nulled) rather than a bare joint PD that would slip.
    """

    columns = ["step", "pull_hip", "pull_knee", "trip_threshold"]

    def __init__(self, rf: Any, stage: str, supervisor: Any, *, plant: Any = None,
                 pull: bool = True, say: Any = None) -> None:
        from hopper_rt.control.controller import Controller, Phase
        from hopper_rt.core.model import HopperModel

        self.pat = STAGE_PATTERNS[stage]
        self.stage = stage
        self.sup = supervisor
        self.plant = plant
        self.pull = pull
        self.say = say
        self.leg = Controller(HopperModel(rf.robot), rf.controller)
        if stage == "ground":
            self.leg.reset(Phase.STANDING)
            self.leg.state.stand_k, self.leg.state.stand_d = self.pat["kp"], self.pat["kd"]
        self.state = self.leg.state
        poses = [np.array(p) for p in self.pat["poses"]]
        self.sequence = [poses[1], poses[2], poses[0]]  # first target, second (held), start
        self.step_i = 0
        self.target = self.sequence[0]
        self.setpoint: np.ndarray | None = None
        self.held_since: float | None = None
        self.final_since: float | None = None
        self.threshold = supervisor.limits.trip_torque_nm
        self.prev_cmd = np.zeros(2)
        self.armed = False
        self.told = False
        self.t0: float | None = None
        self.t = 0.0
        self.safe = False
        self.tau = np.zeros(2)
        self._ext = np.zeros(2)

    def kinematics(self, q: np.ndarray, dq: np.ndarray) -> Any:
        """Return the leg kinematics of the joint angles (fed to the estimator)."""
        return self.leg.kinematics(q, dq)

    def reset(self, phase: Any, t_s: float = 0.0) -> None:
        """Start the pattern (the ground stage's leg impedance stays in STANDING)."""
        from hopper_rt.control.controller import Phase

        self.safe = phase == Phase.SAFE
        if self.stage == "ground" and not self.safe:
            self.leg.reset(Phase.STANDING, t_s)
        self.t0 = None

    def force_safe(self, t_s: float) -> None:
        """Zero torque from now on."""
        self.safe = True
        self.leg.force_safe(t_s)

    @property
    def done(self) -> bool:
        """The final hold (with the pull) is over."""
        return self.final_since is not None and self.t - self.final_since > FINAL_HOLD_S

    def values(self) -> tuple[float, float, float, float]:
        """Return the extra channels of this tick's row."""
        return (float(self.step_i), float(self._ext[0]), float(self._ext[1]), self.threshold)

    def update(self, t_s: float, q: np.ndarray, dq: np.ndarray, contact: bool, est: Any,
               kin: Any = None) -> np.ndarray:
        """One tick of the pattern."""
        if self.t0 is None:
            self.t0 = t_s
        t = self.t = t_s - self.t0
        pat = self.pat
        if self.setpoint is None:
            self.setpoint = np.array(q, dtype=float)
        # trajectory: move the set-point towards the target, both joints in proportion
        d = self.target - self.setpoint
        dist = float(np.max(np.abs(d)))
        if dist > 1e-9:
            self.setpoint = self.setpoint + d * min(1.0, SETPOINT_SPEED_RAD_S * 1e-3 / dist)
        reached = bool(np.all(np.abs(self.target - q) < REACHED_RAD))
        seq = self.sequence
        if reached and self.step_i < len(seq):
            if self.step_i == 1:  # second target: hold it for a while
                self.held_since = t if self.held_since is None else self.held_since
                if t - self.held_since >= HOLD_S:
                    self.step_i += 1
            else:
                self.step_i += 1
            if self.step_i < len(seq):
                self.target = seq[self.step_i]
            elif self.final_since is None:
                self.final_since = t  # back at the start: the final hold
        if self.step_i >= len(seq) and self.final_since is None:
            self.final_since = t
        since = None if self.final_since is None else t - self.final_since
        if since is not None and not self.armed and since >= 0.5 * PULL_START_S:
            # The safety test: once settled in the final hold, the trip threshold is tightened
            # to the thesis's test value above the holding torque (a real actuator holding the
            # leg needs more than the thesis's 1 N m; it measured at the motor side).
            hold = float(np.max(np.abs(self.prev_cmd)))
            self.threshold = min(hold + pat["test_nm"] + 2.0, self.sup.limits.trip_torque_nm)
            self.sup.limits = self.sup.limits.tightened(trip_torque_nm=self.threshold)
            self.armed = True
        pulling = self.pull and since is not None and since >= PULL_START_S
        if pulling and self.plant is None and not self.told:
            if self.say is not None:
                self.say("PULL the lever / the leg now (the torque trip must fire)")
            self.told = True
        if pulling and self.plant is not None and since is not None:
            # the operator's hand: a stiff pull towards a pose 0.4 rad away, growing over
            # 0.5 s and never stronger than the stage's pull torque
            ramp = min(1.0, (since - PULL_START_S) / 0.5)
            peak = np.array(pat["pull_nm"])
            goal = seq[-1] + 0.4 * np.sign(peak)
            hand = np.clip(PULL_STIFFNESS * (goal - q), -np.abs(peak), np.abs(peak))
            self.plant.external_torque[:] = np.where(peak != 0.0, hand, 0.0) * ramp
        if self.plant is not None:
            self._ext[:] = self.plant.external_torque
        tau = self.tau
        if self.safe:
            tau[:] = 0.0
        elif self.stage == "ground":
            self.leg.state.stand_angle_rad = float(self.setpoint[0])
            tau[:] = self.leg.update(t_s, q, dq, True, est, kin)
        else:
            tau[:] = pat["kp"] * (self.setpoint - q) - pat["kd"] * dq
        self.prev_cmd[:] = tau
        return tau


def run_stage(rf: Any, stage: str, folder: str | Path, *, pull: bool = True,
              trip_enabled: bool = True, max_s: float = 30.0, driver: Any = None,
              say: Any = None, handle_signals: bool = False,
              realtime: bool | None = None) -> dict[str, Any]:
    """Run the stage through the runtime on a driver; decide the report from the written log.

    The default driver is its simulated rig with a scripted pull, on a fake clock as fast as
    possible. With a hardware driver the loop runs in real time (``realtime``: override) and ``say``
    tells the operator when to pull. The driver is closed and the log written whatever
    happens.
    """
    from hopper_rt.runtime.loop import WARMUP_TICKS
    from hopper_rt.runtime.pipeline import build_runtime, open_log
    from hopper_rt.safety.supervisor import Supervisor

    limits = rf.safety.stage(stage)
    simulated = driver is None
    drv = sim_stage_driver(rf, stage) if simulated else driver
    realtime = not simulated if realtime is None else realtime
    warmup = WARMUP_TICKS if realtime else 0
    sup = Supervisor(limits)  # the pattern tightens its trip threshold during the final hold
    pattern = StagePattern(rf, stage, sup, plant=drv.sim if simulated else None, pull=pull,
                           say=say)
    writer = None
    drv.open()
    try:
        writer = open_log(folder, {"stage": stage, "robot_file_text": rf.text,
                                   "warmup_ticks": warmup}, extras=pattern)
        rt = build_runtime(rf, drv, supervisor=sup, controller=pattern, sink=writer,
                           extras=pattern, realtime=realtime, warmup_ticks=warmup,
                           handle_signals=handle_signals)
        if not trip_enabled:  # a "test build" whose latch is disabled: must fail the stage
            sup.trip = lambda *a, **k: None  # type: ignore[method-assign]
        rt.start()
        stats = rt.run(duration_s=max_s, until=lambda: pattern.done)
    finally:
        drv.close()
        if writer is not None:
            writer.close()
    res = judge(folder, stage, limits)
    res["interrupted"] = stats.interrupted
    return res


def judge(folder: str | Path, stage: str, limits: Any) -> dict[str, Any]:
    """Judge each check from the log alone.

    The reaction as the stage's trip action promises it (:mod:`hopper_rt.bringup.reaction`).
    """
    from hopper_rt.bringup.reaction import reaction_criterion, reaction_problem
    from hopper_rt.safety.supervisor import TripCode

    log = read_log(folder)
    c = log.columns
    checks = []
    reached = int(np.max(c["step"]))
    checks.append({"check": "position pattern completed (start, 1st, 2nd held, start)",
                   "passed": reached >= 3})
    latched = np.flatnonzero(c["safety_latched"] > 0)
    torque_trip = bool(latched.size and c["trip_code"][latched[0]] == TripCode.TORQUE)
    checks.append({"check": "torque trip fired during the final hold", "passed": torque_trip,
                   "tick": int(latched[0]) if latched.size else None})
    reaction = f"{limits.trip_action} reaction: {reaction_criterion(limits)}"
    if latched.size:
        k = int(latched[0])
        out = np.column_stack((c["tau_out_hip"], c["tau_out_knee"]))
        problem = reaction_problem(out, k, limits, float(np.median(np.diff(log.t))))
        checks.append({"check": reaction, "passed": not problem, "tick": k,
                       "problem": problem})
        checks.append({"check": "latched to the end", "passed": bool(np.all(c["safety_latched"][k:]
                                                                           > 0))})
    else:
        checks.append({"check": reaction, "passed": False})
    ok = all(ch["passed"] for ch in checks)
    _plot(folder, log, stage)
    return {"stage": stage, "passed": ok, "checks": checks, "log": str(Path(folder) / "log.csv"),
            "plot": str(Path(folder) / "plot.png")}


def _plot(folder: str | Path, log: Any, stage: str) -> None:
    from hopper_rt.core.plots import plt

    c = log.columns
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    axes[0].plot(log.t, c["q_hip"], label="hip")
    axes[0].plot(log.t, c["q_knee"], label="knee")
    axes[0].set_ylabel("joint position [rad]")
    axes[0].legend()
    axes[1].plot(log.t, c["tau_hip"], label="hip torque (measured)")
    axes[1].plot(log.t, c["tau_knee"], label="knee torque (measured)")
    thr = c["trip_threshold"]
    test = thr < thr[0]
    axes[1].plot(log.t[test], thr[test], "k:", lw=1, label="test trip threshold")
    axes[1].plot(log.t[test], -thr[test], "k:", lw=1)
    peak = max(float(np.max(np.abs(c["tau_hip"]))), float(np.max(np.abs(c["tau_knee"]))),
               float(thr[test].max()) if test.any() else 0.0, 1.0)
    axes[1].set_ylim(-1.3 * peak, 1.3 * peak)
    lat = np.flatnonzero(c["safety_latched"] > 0)
    for ax in axes:
        if lat.size:
            ax.axvline(log.t[lat[0]], color="tab:red", lw=1, label="trip")
    axes[1].set_ylabel("torque [N m]")
    axes[1].set_xlabel("time [s]")
    axes[1].legend(fontsize=7)
    fig.suptitle(f"stage {stage}: position pattern and the torque-trip test (thesis Fig. 6.1/6.3)")
    fig.tight_layout()
    fig.savefig(Path(folder) / "plot.png", dpi=100)
    plt.close(fig)

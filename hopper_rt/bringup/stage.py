"""``hopper stage STAGE``: the staged bring-up of thesis 6.1, as a guided procedure.

Stages: ``dummy`` (two dummy motors on levers), ``one-actuator`` (real hip actuator, dummy
knee), ``hanging`` (both actuators, leg hanging, base clamped), ``ground`` (leg on the ground).
Each runs the thesis's position pattern with the stage's limits: start position, first target,
second target held, return to the start and hold. The move to the next target waits until both
joints have reached the current one (synchronised). During the final hold the trip threshold is
tightened to the stage's test threshold (tightening is allowed at run time) and the operator
pulls a lever / the leg; on the simulated rig a scripted pull does it. The verdict is read from
the log: the torque trip fired and both joints got 0 N m within one tick.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.logs.store import LogWriter, read_log

__all__ = ["STAGE_PATTERNS", "run_stage", "STAGE_COLUMNS"]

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
STAGE_COLUMNS = ["t", "q_hip", "q_knee", "dq_hip", "dq_knee", "tau_hip", "tau_knee",
                 "tau_cmd_hip", "tau_cmd_knee", "tau_out_hip", "tau_out_knee", "step",
                 "safety_latched", "trip_code", "pull_hip", "pull_knee", "trip_threshold"]
REACHED_RAD = 0.03
HOLD_S = 2.0
FINAL_HOLD_S = 3.0
PULL_START_S = 1.0
PULL_STIFFNESS = 200.0  # N m/rad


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
    """The simulated rig of a stage as a driver (levers, the clamped leg, the leg standing)."""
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


def run_stage(rf: Any, stage: str, folder: str | Path, *, pull: bool = True,
              trip_enabled: bool = True, max_s: float = 30.0, driver: Any = None,
              say: Any = None) -> dict[str, Any]:
    """Run the stage through a driver (default: its simulated rig with a scripted pull); the
    report is decided from the written log. With a hardware driver the loop runs in real time
    and ``say`` tells the operator when to pull."""
    from hopper_rt.core.types import Command
    from hopper_rt.runtime.loop import MonotonicClock
    from hopper_rt.safety import Supervisor

    pat = STAGE_PATTERNS[stage]
    limits = dataclasses.replace(rf.safety.stage(stage), trip_action="zero")
    sup = Supervisor(limits)
    if not trip_enabled:
        sup.trip = lambda *a, **k: None  # type: ignore[method-assign]
    simulated = driver is None
    drv = sim_stage_driver(rf, stage) if simulated else driver
    drv.open()
    if hasattr(drv, "arm"):
        drv.arm()
    plant = drv.sim if simulated else None
    clock = None if simulated else MonotonicClock()
    next_deadline = clock.now_ns() if clock else 0
    command = Command()
    told = False
    poses = [np.array(p) for p in pat["poses"]]
    sequence = [poses[1], poses[2], poses[0]]  # first target, second (held), back to start
    ctl = est = None
    if stage == "ground":
        from hopper_rt.control.controller import Controller, Phase
        from hopper_rt.control.estimator import BallisticEstimator
        from hopper_rt.core.model import HopperModel

        ctl = Controller(HopperModel(rf.robot), rf.controller)
        ctl.reset(Phase.STANDING)
        ctl.state.stand_k, ctl.state.stand_d = pat["kp"], pat["kd"]
        est = BallisticEstimator(rf.robot.gravity_m_s2)
        est.reset(0.9 * math.cos(float(poses[0][0])), True)
    writer = LogWriter(folder, STAGE_COLUMNS, {"stage": stage, "robot_file_text": rf.text})
    kp, kd = pat["kp"], pat["kd"]
    n = int(max_s * 1000)
    step_i = 0
    target = sequence[0]
    held_since = None
    final_since = None
    threshold = limits.trip_torque_nm
    drv.reset_sequence()
    m = drv.read()
    prev_cmd = np.zeros(2)
    armed = False
    # a smooth set-point towards each target (synchronised: both joints arrive together)
    setpoint = np.array(m.q, dtype=float)
    speed = 0.8  # rad/s along the slower joint
    for k in range(n):
        t = k * 1e-3
        # trajectory: move the set-point towards the target, both joints in proportion
        d = target - setpoint
        dist = float(np.max(np.abs(d)))
        if dist > 1e-9:
            setpoint = setpoint + d * min(1.0, speed * 1e-3 / dist)
        reached = bool(np.all(np.abs(target - m.q) < REACHED_RAD))
        if reached and step_i < len(sequence):
            if step_i == 1:  # second target: hold it for a while
                held_since = t if held_since is None else held_since
                if t - held_since >= HOLD_S:
                    step_i += 1
            else:
                step_i += 1
            if step_i < len(sequence):
                target = sequence[step_i]
            elif final_since is None:
                final_since = t  # back at the start: the final hold
        if step_i >= len(sequence) and final_since is None:
            final_since = t
        if final_since is not None and not armed and t - final_since >= 0.5 * PULL_START_S:
            # The safety test: once settled in the final hold, the trip threshold is tightened
            # to the thesis's test value above the holding torque (a real actuator holding the
            # leg needs more than the thesis's 1 N m; it measured at the motor side).
            hold = float(np.max(np.abs(prev_cmd)))
            threshold = min(hold + pat["test_nm"] + 2.0, limits.trip_torque_nm)
            sup.limits = sup.limits.tightened(trip_torque_nm=threshold)
            armed = True
        pulling = pull and final_since is not None and t - final_since >= PULL_START_S
        if pulling and plant is None and not told:
            if say is not None:
                say("PULL the lever / the leg now (the torque trip must fire)")
            told = True
        if pulling and plant is not None:
            # the operator's hand: a stiff pull towards a pose 0.4 rad away, growing over
            # 0.5 s and never stronger than the stage's pull torque
            ramp = min(1.0, (t - final_since - PULL_START_S) / 0.5)
            peak = np.array(pat["pull_nm"])
            goal = sequence[-1] + 0.4 * np.sign(peak)
            hand = np.clip(PULL_STIFFNESS * (goal - m.q), -np.abs(peak), np.abs(peak))
            plant.external_torque[:] = np.where(peak != 0.0, hand, 0.0) * ramp
        ext = plant.external_torque if plant is not None else (0.0, 0.0)
        if ctl is not None:
            # on the ground the pattern runs through the leg impedance (foot under the hip,
            # horizontal ground force nulled) rather than a bare joint PD that would slip
            ctl.state.stand_angle_rad = float(setpoint[0])
            kin = ctl.kinematics(m.q, m.dq)
            cmd = ctl.update(m.t_s, m.q, m.dq, True, est.update(m.t_s, True, kin)).copy()
        else:
            cmd = kp * (setpoint - m.q) - kd * m.dq
        out = sup.check(m, cmd).copy()
        r = writer.row()
        r[:] = (m.t_s, m.q[0], m.q[1], m.dq[0], m.dq[1], m.tau_nm[0], m.tau_nm[1], cmd[0], cmd[1],
                out[0], out[1], step_i, 1.0 if sup.latched else 0.0,
                int(sup.first_fault.code) if sup.first_fault else 0, ext[0], ext[1], threshold)
        writer.commit()
        prev_cmd = cmd
        command.tau_nm[:] = out
        drv.write(command)
        if clock is not None:
            next_deadline += 1_000_000
            clock.sleep_until(next_deadline)
        m = drv.read()
        if final_since is not None and t - final_since > FINAL_HOLD_S:
            break
    drv.close()
    writer.close()
    return judge(folder, stage)


def judge(folder: str | Path, stage: str) -> dict[str, Any]:
    """Pass/fail of each check, from the log alone."""
    log = read_log(folder)
    c = log.columns
    checks = []
    reached = int(np.max(c["step"]))
    checks.append({"check": "position pattern completed (start, 1st, 2nd held, start)",
                   "passed": reached >= 3})
    latched = np.flatnonzero(c["safety_latched"] > 0)
    torque_trip = bool(latched.size and c["trip_code"][latched[0]] == 2)
    checks.append({"check": "torque trip fired during the final hold", "passed": torque_trip,
                   "tick": int(latched[0]) if latched.size else None})
    if latched.size:
        k = int(latched[0])
        out = np.column_stack((c["tau_out_hip"], c["tau_out_knee"]))
        zero_next = bool(np.all(out[k:] == 0.0))
        checks.append({"check": "both joints 0 N m within one tick of the trip",
                       "passed": zero_next, "tick": k})
        checks.append({"check": "latched to the end", "passed": bool(np.all(c["safety_latched"][k:]
                                                                           > 0))})
    else:
        checks.append({"check": "both joints 0 N m within one tick of the trip", "passed": False})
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

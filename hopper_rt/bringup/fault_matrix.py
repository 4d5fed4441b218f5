"""``hopper faults``: the fault-injection matrix against the simulated rig of every stage.

Each case runs the real tick pipeline (:func:`hopper_rt.runtime.pipeline.build_runtime`: the
stage's simulated rig, its limits and trip action, a fake clock, as fast as possible) while the
joints move: on the levers and the hanging leg a joint PD sways around the stage's start pose,
on the ground the leg squats slowly under its impedance. One fault is injected at tick 300 and
the case's criterion is checked on the commands that were sent: the trip with the expected
code within the case's latency, the reaction its trip action promises
(:mod:`hopper_rt.bringup.reaction`: ``zero`` at once; ``damp`` falling, and zero at once on the
joints whose signal the fault broke), latched to the end; or, for the tolerated cases, no trip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hopper_rt.bringup.reaction import reaction_criterion, reaction_problem
from hopper_rt.bringup.stage import STAGE_PATTERNS, sim_stage_driver
from hopper_rt.core.sim import SimOptions
from hopper_rt.safety.config import STAGES

__all__ = ["FaultCase", "CASES", "run_case", "run_matrix", "INJECT_TICK", "TICKS"]

INJECT_TICK = 300
TICKS = 900
"""Long enough for a ``damp`` reaction (0.5 s) to reach zero after the trip."""

BOTH = (True, True)
HIP = (True, False)
KNEE = (False, True)
NONE = (False, False)


@dataclass(frozen=True)
class FaultCase:
    """One row of the matrix."""

    name: str
    kind: str
    expect: str | None
    """Trip code expected (None: must *not* trip)."""
    latency: str
    """The trip's latency, in words (the reaction follows the stage's trip action)."""
    joint: int = 0
    value: float = 0.0
    ticks: int = 1
    within_ticks: int = 2
    untrusted: tuple[bool, bool] = NONE
    """The joints whose velocity the fault breaks: ``damp`` must give them 0 N m at once."""


CASES = [
    FaultCase("sensor stream stops", "stream_stop", "STALE_DATA", "within 2 ms",
              ticks=10000, within_ticks=3, untrusted=BOTH),
    FaultCase("frames dropped (3)", "drop", "STALE_DATA", "within 2 ms", value=3,
              untrusted=BOTH),
    FaultCase("one frame dropped", "drop", None, "tolerated: no trip (<= 2 missed)", value=1),
    FaultCase("one frame late (repeated once)", "delay", None,
              "tolerated: no trip (clocks are asynchronous)"),
    FaultCase("frames late (4 repeats)", "delay", "STALE_DATA", "within 2 ms",
              ticks=4, within_ticks=3, untrusted=BOTH),
    FaultCase("NaN hip angle", "nan", "NON_FINITE", "in the same tick", within_ticks=0,
              untrusted=HIP),
    FaultCase("inf knee torque", "inf", "NON_FINITE", "in the same tick", joint=1,
              within_ticks=0, untrusted=KNEE),
    FaultCase("encoder jump 0.5 rad", "encoder_jump", "ENCODER_JUMP", "in the same tick",
              value=0.5, within_ticks=0, untrusted=HIP),
    FaultCase("encoder frozen while moving", "frozen_encoder", "ENCODER_FROZEN",
              "once frozen 200 ticks while the drive reports speed",
              ticks=10000, within_ticks=260, untrusted=HIP),
    FaultCase("sequence replayed", "sequence_replay", "STALE_DATA", "within 2 ms",
              untrusted=BOTH),
    FaultCase("slow ticks (5 x 3 ms)", "slow_tick", "OVERRUN", "after 5 consecutive overruns",
              ticks=5, value=3e-3, within_ticks=8),
    FaultCase("one stall of 2 s", "slow_tick", "OVERRUN",
              "on the tick after the stall (stall limit)", ticks=1, value=2.0, within_ticks=1),
    FaultCase("driver exception", "exception", "DRIVER", "in the same tick", within_ticks=0,
              untrusted=BOTH),
    FaultCase("driver write fails", "write_exception", "DRIVER", "in the same tick",
              within_ticks=0, untrusted=BOTH),
    FaultCase("e-stop pressed", "estop", "ESTOP", "in the same tick", within_ticks=0),
]


SQUAT_HEIGHT = 0.611
"""The ground stage's squat: hip height as a fraction of the leg length (0.55 m on Ghent's)..."""
SQUAT_AMPLITUDE = 0.089
"""... +- this fraction of it, at :data:`SQUAT_HZ`, ..."""
SQUAT_HZ = 0.7
SQUAT_OMEGA_RAD_S = 15.08
"""... under a leg impedance of this natural frequency (3000 N/m on Ghent's 13.2 kg), damped
with ``SQUAT_DAMPING_1_S`` times the mass (150 N s/m)."""
SQUAT_DAMPING_1_S = 11.36


class _Squat:
    """The ground stage's motion: a slow squat under the leg impedance, scaled to the robot."""

    def __init__(self, controller: Any, leg_m: float, mass_kg: float) -> None:
        self.ctl = controller
        self.leg_m = leg_m
        self.k = SQUAT_OMEGA_RAD_S ** 2 * mass_kg
        self.d = SQUAT_DAMPING_1_S * mass_kg
        self(0.0)

    def __call__(self, t: float) -> float:
        y = self.leg_m * (SQUAT_HEIGHT + SQUAT_AMPLITUDE * math.sin(2 * math.pi * SQUAT_HZ * t))
        self.ctl.stand(y, k=self.k, d=self.d)
        return self.ctl.state.target_m


def run_case(robot_file: Any, case: FaultCase, trip_enabled: bool = True,
             stage: str = "ground") -> dict[str, Any]:
    """Run one case on ``stage``'s simulated rig, with its limits; returns verdict and evidence."""
    from hopper_rt.control.controller import Controller, Phase
    from hopper_rt.control.joint_pd import JointPD
    from hopper_rt.core.clock import FakeClock
    from hopper_rt.core.model import HopperModel
    from hopper_rt.drivers.faults import FaultInjector, FaultSpec
    from hopper_rt.drivers.sim import SimDriver
    from hopper_rt.logs.store import LOG_COLUMNS, MemoryLog
    from hopper_rt.runtime.pipeline import build_runtime

    rf = robot_file
    limits = rf.safety.stage(stage)
    model = HopperModel(rf.robot)
    clock = FakeClock(0)
    target = None
    if stage == "ground":
        ctl: Any = Controller(model, rf.controller)
        target = _Squat(ctl, rf.robot.leg_length_m, rf.robot.total_mass_kg)
        inner = SimDriver(rf.robot, SimOptions(actuator_limits="torque"),
                          start_angle_rad=ctl.state.stand_angle_rad)
        phase = Phase.STANDING
    else:
        pat = STAGE_PATTERNS[stage]
        h0, k0 = pat["poses"][0]

        def sway(t: float) -> tuple[float, float]:
            s = 0.15 * math.sin(2 * math.pi * 0.7 * t)
            return h0 + s, k0 - s

        ctl = JointPD(model, rf.controller, kp=pat["kp"], kd=pat["kd"], setpoint=sway)
        inner = sim_stage_driver(rf, stage)
        phase = None
    spec = FaultSpec(case.kind, INJECT_TICK, case.ticks, case.joint, case.value)
    drv = FaultInjector(inner, [spec], clock=clock)
    log = MemoryLog(LOG_COLUMNS, TICKS)
    drv.open()
    try:
        rt = build_runtime(rf, drv, limits=limits, controller=ctl, sink=log, clock=clock,
                           realtime=True, target=target)
        sup = rt.supervisor
        if not trip_enabled:  # a "test build" whose latch is disabled: must fail the matrix
            sup.trip = lambda *a, **k: None  # type: ignore[method-assign]
        rt.start(phase)
        rt.run(ticks=TICKS)
    finally:
        drv.close()
    outs = np.column_stack((log.column("tau_out_hip"), log.column("tau_out_knee")))
    first = sup.first_fault
    early = first is not None and first.tick < INJECT_TICK
    latency = problem = None
    if case.expect is None:
        passed = first is None and not sup.latched
    else:
        tripped = first is not None and not early and first.code.name == case.expect
        if tripped and first is not None:
            latency = first.tick - INJECT_TICK
            problem = reaction_problem(outs, first.tick, limits, rt.period_s, case.untrusted)
            passed = not problem and latency <= case.within_ticks and sup.latched
        else:
            passed = False
    criterion = (case.latency if case.expect is None else
                 f"{case.expect} {case.latency}; {reaction_criterion(limits)}; latched")
    return {"case": case.name, "stage": stage, "trip_action": limits.trip_action,
            "criterion": criterion, "expected": case.expect,
            "tripped": None if first is None else first.code.name,
            "trip_tick": None if first is None else first.tick,
            "latency_ticks": latency, "reaction_problem": problem or None,
            "latched": sup.latched, "passed": bool(passed and not early)}


def run_matrix(robot_file: Any, progress: Any = None, trip_enabled: bool = True,
               stages: tuple[str, ...] = STAGES) -> list[dict[str, Any]]:
    """Every case on every stage, with the stage's shipped limits and trip action."""
    out = []
    total = len(CASES) * len(stages)
    for si, stage in enumerate(stages):
        for i, c in enumerate(CASES):
            out.append(run_case(robot_file, c, trip_enabled, stage=stage))
            if progress:
                progress((si * len(CASES) + i + 1) / total)
    return out

"""``hopper faults``: the fault-injection matrix against the simulated rig.

Each case runs the real tick pipeline (simulated rig, fake clock, as fast as possible) while the
robot stands under control, injects one fault at tick 300 and checks its pass criterion, e.g.
"sensor stream stops -> 0 N m within 2 ms, latched".
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from hopper_rt.control.controller import Controller, Phase
from hopper_rt.control.estimator import BallisticEstimator
from hopper_rt.core.model import HopperModel
from hopper_rt.core.sim import SimOptions
from hopper_rt.runtime.loop import FakeClock, Runtime

__all__ = ["FaultCase", "CASES", "run_case", "run_matrix"]

INJECT_TICK = 300
TICKS = 600


@dataclass(frozen=True)
class FaultCase:
    """One row of the matrix."""

    name: str
    kind: str
    expect: str | None
    """Trip code expected (None: must *not* trip)."""
    criterion: str
    joint: int = 0
    value: float = 0.0
    ticks: int = 1
    within_ticks: int = 2


CASES = [
    FaultCase("sensor stream stops", "stream_stop", "STALE_DATA",
              "0 N m within 2 ms, latched", ticks=10000, within_ticks=2),
    FaultCase("frames dropped (3)", "drop", "STALE_DATA", "0 N m within 2 ms, latched", value=3),
    FaultCase("one frame dropped", "drop", None, "tolerated: no trip (<= 2 missed)", value=1),
    FaultCase("one frame late (repeated once)", "delay", None,
              "tolerated: no trip (clocks are asynchronous)"),
    FaultCase("frames late (4 repeats)", "delay", "STALE_DATA", "0 N m within 2 ms, latched",
              ticks=4, within_ticks=2),
    FaultCase("NaN hip angle", "nan", "NON_FINITE", "0 N m in the same tick, latched"),
    FaultCase("inf knee torque", "inf", "NON_FINITE", "0 N m in the same tick, latched", joint=1),
    FaultCase("encoder jump 0.5 rad", "encoder_jump", "ENCODER_JUMP",
              "0 N m within 1 tick, latched", value=0.5),
    FaultCase("encoder frozen while moving", "frozen_encoder", "ENCODER_FROZEN",
              "0 N m once frozen 200 ticks while the drive reports speed, latched",
              ticks=10000, within_ticks=260),
    FaultCase("sequence replayed", "sequence_replay", "STALE_DATA",
              "0 N m within 2 ms, latched"),
    FaultCase("slow ticks (5 x 3 ms)", "slow_tick", "OVERRUN",
              "0 N m after 5 consecutive overruns, latched", ticks=5, value=3e-3,
              within_ticks=8),
    FaultCase("driver exception", "exception", "DRIVER", "0 N m within 2 ms, latched"),
    FaultCase("e-stop pressed", "estop", "ESTOP", "0 N m in the same tick, latched"),
]


def run_case(robot_file: Any, case: FaultCase, trip_enabled: bool = True) -> dict[str, Any]:
    """Run one case; returns its verdict and evidence."""
    from hopper_rt.drivers.faults import FaultInjector, FaultSpec
    from hopper_rt.drivers.sim import SimDriver
    from hopper_rt.safety import Supervisor

    rf = robot_file
    limits = dataclasses.replace(rf.safety.stage("ground"), trip_action="zero")
    model = HopperModel(rf.robot)
    ctl = Controller(model, rf.controller)
    ctl.stand(0.55, k=3000.0, d=150.0)
    est = BallisticEstimator(rf.robot.gravity_m_s2)
    sup = Supervisor(limits)
    if not trip_enabled:  # a "test build" whose latch is disabled: must fail the matrix
        sup.trip = lambda *a, **k: None  # type: ignore[method-assign]
    clock = FakeClock(0)
    inner = SimDriver(rf.robot, SimOptions(actuator_limits="torque"),
                      start_angle_rad=ctl.state.stand_angle_rad)
    spec = FaultSpec(case.kind, INJECT_TICK, case.ticks, case.joint, case.value)
    drv = FaultInjector(inner, [spec], clock=clock)
    drv.open()
    est.reset(float(inner.sim.q[0]), True)
    ctl.reset(Phase.STANDING)
    drv.reset_sequence()
    outs = np.zeros((TICKS, 2))

    class _Recorder:
        def __init__(self) -> None:
            self.k = 0

    rec = _Recorder()
    orig_write = drv.write

    def write(cmd: Any) -> None:
        if rec.k < TICKS:
            outs[rec.k] = cmd.tau_nm
        rec.k += 1
        orig_write(cmd)

    drv.write = write  # type: ignore[method-assign]
    # a slow squat, so that the leg moves when the faults arrive
    rt = Runtime(drv, ctl, est, sup, None, clock=clock, realtime=True)
    import math as _m

    def sway(t: float) -> float:
        ctl.stand(0.55 + 0.08 * _m.sin(2 * _m.pi * 0.7 * t), k=3000.0, d=150.0)
        return ctl.state.target_m

    rt.target = sway
    rt.run(ticks=TICKS)
    first = sup.first_fault
    tripped = first is not None and first.tick >= INJECT_TICK
    ok_code = (case.expect is None and first is None) or (
        tripped and first is not None and first.code.name == case.expect)
    if case.expect is not None and tripped and first is not None:
        after = outs[first.tick:]
        zero_after = bool(np.all(after == 0.0))
        latency = first.tick - INJECT_TICK
        passed = ok_code and zero_after and latency <= case.within_ticks and sup.latched
    else:
        zero_after = None
        latency = None
        passed = ok_code and not sup.latched
    early = first is not None and first.tick < INJECT_TICK
    return {"case": case.name, "criterion": case.criterion, "expected": case.expect,
            "tripped": None if first is None else first.code.name,
            "trip_tick": None if first is None else first.tick,
            "latency_ticks": latency, "zero_after_trip": zero_after, "latched": sup.latched,
            "passed": bool(passed and not early)}


def run_matrix(robot_file: Any, progress: Any = None, trip_enabled: bool = True
               ) -> list[dict[str, Any]]:
    """All cases."""
    out = []
    for i, c in enumerate(CASES):
        out.append(run_case(robot_file, c, trip_enabled))
        if progress:
            progress((i + 1) / len(CASES))
    return out

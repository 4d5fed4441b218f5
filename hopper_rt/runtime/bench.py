"""The loops ``hopper bench`` times: the runtime on the simulated rig and the machine's floor."""

from __future__ import annotations

import gc
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.control.controller import Controller, Phase
from hopper_rt.control.estimator import BallisticEstimator
from hopper_rt.core.model import HopperModel
from hopper_rt.logs.store import LogWriter
from hopper_rt.runtime.loop import LOG_COLUMNS, MonotonicClock, RunStats, Runtime, next_slot

__all__ = ["BENCH_ROUNDS", "BENCH_TARGETS", "BENCH_WARMUP_TICKS", "bench_loop", "bench_floor",
           "merged_stats"]


BENCH_WARMUP_TICKS = 20
"""Untimed ticks before each timed loop of ``hopper bench`` (Python's specialising interpreter
and the first Pinocchio calls make a process's first ticks slow)."""
BENCH_ROUNDS = 5
"""``hopper bench`` interleaves its loop configurations in this many rounds: the machine's
noise comes in bursts, and one long run per configuration would compare different moments."""

BENCH_TARGETS = {"tick_compute_p99_us": ("<=", 150.0), "missed_per_10k": ("<=", 1.0),
                 "replay_speedup": (">=", 50.0)}
"""The runtime's targets (issue: 1 kHz runtime); the deadline target is for an idle machine."""


def bench_loop(rf: Any, ticks: int, wait: str, folder: Path, realtime: bool = True,
                progress: Any = None) -> RunStats:
    """The loop on the simulated rig (ballistic estimator, ground limits), logged to folder."""
    from hopper_rt.core.sim import SimOptions
    from hopper_rt.drivers import open_driver
    from hopper_rt.safety import Supervisor

    model = HopperModel(rf.robot)
    ctl = Controller(model, rf.controller)
    est = BallisticEstimator(rf.robot.gravity_m_s2)
    sup = Supervisor(rf.safety.stage("ground"))
    drv = open_driver("sim", robot=rf.robot, options=SimOptions(actuator_limits="torque"),
                      start_angle_rad=rf.controller.touchdown.start_angle_rad)
    writer = LogWriter(folder, LOG_COLUMNS, {"bench": True, "wait": wait}, background=True,
                       csv=not realtime)  # timed loops: no CSV formatting on the other CPU
    with drv:
        m = drv.read()
        est.reset(float(drv.sim.q[0]), m.contact)
        ctl.reset(Phase.LIFTOFF)
        drv.reset_sequence()
        run = Runtime(drv, ctl, est, sup, writer, clock=MonotonicClock(wait), realtime=realtime,
                      truth=lambda: (float(drv.sim.q[0]), float(drv.sim.v[0])))
        if realtime:  # warm-up, not timed: the first ticks of a process run cold (~1.3 ms)
            run.realtime = False
            run.run(ticks=BENCH_WARMUP_TICKS)
            run.realtime = True
        stats = run.run(ticks=ticks, progress=progress)
    writer.close(csv=not realtime)
    return stats


def bench_floor(rf: Any, ticks: int) -> RunStats:
    """What this machine allows any 1 kHz loop: the same clock, CPU and deadline accounting as
    the runtime, each tick a fixed ~25 us of Pinocchio work (20 ABA calls), no driver, no log."""
    model = HopperModel(rf.robot)
    q, v, f = model.neutral(1.0), np.zeros(3), np.zeros(3)
    clock = MonotonicClock("spin")
    period = 1_000_000
    stats = RunStats(ticks=ticks, lateness_us=np.zeros(ticks), compute_us=np.zeros(ticks),
                     driver_us=np.zeros(ticks))
    gc.collect()
    gc.disable()
    try:
        deadline = clock.now_ns()
        for k in range(ticks):
            clock.sleep_until(deadline)
            t0 = clock.now_ns()
            for _ in range(20):
                model.forward_dynamics(q, v, f)
            stats.compute_us[k] = (clock.now_ns() - t0) * 1e-3
            stats.lateness_us[k] = (t0 - deadline) * 1e-3
            deadline, missed = next_slot(deadline, clock.now_ns(), period)
            stats.overruns += missed
    finally:
        gc.enable()
    return stats


def merged_stats(runs: list[RunStats]) -> RunStats:
    """One RunStats of several runs (their ticks in sequence)."""
    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(r, name)[: r.ticks] for r in runs])

    return RunStats(ticks=sum(r.ticks for r in runs), overruns=sum(r.overruns for r in runs),
                    lateness_us=cat("lateness_us"), compute_us=cat("compute_us"),
                    driver_us=cat("driver_us"))

"""The loops ``hopper bench`` times, and the preflight of real-time runs.

The runtime on the simulated rig and the machine's floor; the preflight of ``hopper run
--driver ads|can`` and ``hopper bench --check``.
"""

from __future__ import annotations

import gc
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.core.clock import MonotonicClock
from hopper_rt.core.model import HopperModel
from hopper_rt.runtime.loop import WARMUP_TICKS, RunStats, next_slot
from hopper_rt.runtime.pipeline import build_runtime, open_log

__all__ = ["BENCH_ROUNDS", "BENCH_TARGETS", "BENCH_WARMUP_TICKS", "bench_loop", "bench_floor",
           "machine_floor", "merged_stats", "over_floor", "FLOOR_MAX_MISSED_PER_10K"]


BENCH_WARMUP_TICKS = WARMUP_TICKS
"""Untimed ticks before each timed loop of ``hopper bench`` (the runtime's own warm-up)."""
BENCH_ROUNDS = 5
"""``hopper bench`` interleaves its loop configurations in this many rounds: the machine's
noise comes in bursts, and one long run per configuration would compare different moments."""

BENCH_TARGETS = {"tick_compute_p99_us": ("<=", 100.0), "missed_per_10k": ("<=", 1.0),
                 "replay_speedup": (">=", 100.0), "missed_over_floor_per_10k": ("<=", 1.0)}
"""The runtime's targets (issue 17, the compiled core). ``missed_per_10k`` is for an idle
machine; ``missed_over_floor_per_10k`` judges the runtime against the machine: what its loop
misses beyond what the floor's trivial loop missed in the same interleaved rounds."""

FLOOR_MAX_MISSED_PER_10K = 10.0
"""The preflight says this machine cannot hold 1 kHz when a trivial 1 kHz loop misses more
deadlines than this (or stalls longer than the stage's stall limit)."""


def bench_loop(rf: Any, ticks: int, wait: str, folder: Path, realtime: bool = True,
               progress: Any = None) -> RunStats:
    """Run the loop on the simulated rig (ballistic, ground limits), logged to ``folder``."""
    from hopper_rt.core.sim import SimOptions
    from hopper_rt.drivers.sim import SimDriver

    drv = SimDriver(rf.robot, SimOptions(actuator_limits="torque"),
                    start_angle_rad=rf.controller.touchdown.start_angle_rad)
    writer = open_log(folder, {"bench": True, "wait": wait},
                      csv=not realtime)  # timed loops: no CSV formatting on the other CPU
    with drv:
        run = build_runtime(rf, drv, estimator="ballistic", sink=writer, realtime=realtime,
                            clock=MonotonicClock(wait), warmup_ticks=0)
        run.start()
        if realtime:  # warm-up, not timed: the first ticks of a process run cold (~1.3 ms)
            run.realtime = False
            run.run(ticks=BENCH_WARMUP_TICKS)
            run.realtime = True
        stats = run.run(ticks=ticks, progress=progress)
    writer.close(csv=not realtime)
    return stats


def bench_floor(rf: Any, ticks: int) -> RunStats:
    """Measure what this machine allows any 1 kHz loop.

    The same clock, CPU and deadline accounting as the runtime, each tick a fixed ~25 us of
    Pinocchio work (20 ABA calls), no driver, no log.
    """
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


def machine_floor(rf: Any, seconds: float = 1.0) -> dict[str, Any]:
    """Run the preflight: :func:`bench_floor` for ``seconds``, and whether 1 kHz holds now.

    It does with missed deadlines at most :data:`FLOOR_MAX_MISSED_PER_10K` per 10 000 and no
    start later than the ground stage's stall limit.
    """
    ticks = max(int(seconds * 1000), 100)
    bench_floor(rf, 20)  # warm
    st = bench_floor(rf, ticks)
    t = st.timing()
    worst_ms = float(np.max(st.lateness_us)) * 1e-3
    stall_ms = rf.safety.stage("ground").stall_limit_s * 1e3
    holds = t["missed_per_10k"] <= FLOOR_MAX_MISSED_PER_10K and worst_ms < stall_ms
    slots = ticks + t["missed_deadlines"]  # a missed slot is skipped, not run late
    text = (f"a 1 kHz loop doing 25 us of work missed {t['missed_deadlines']} of {slots} "
            f"deadlines, its latest start {worst_ms:.2f} ms late (work p99 "
            f"{t['tick_compute_p99_us']} us)")
    text += (": this machine can hold 1 kHz now" if holds else
             ": THIS MACHINE CANNOT HOLD 1 kHz NOW (other load, a virtual CPU, power saving); "
             "expect overrun trips, or run on an isolated core")
    return {"ticks": ticks, "missed_deadlines": t["missed_deadlines"],
            "missed_per_10k": t["missed_per_10k"], "worst_lateness_ms": round(worst_ms, 3),
            "work_p99_us": t["tick_compute_p99_us"], "holds_1khz": bool(holds), "text": text}


def merged_stats(runs: list[RunStats]) -> RunStats:
    """One RunStats of several runs (their ticks in sequence)."""
    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(r, name)[: r.ticks] for r in runs])

    return RunStats(ticks=sum(r.ticks for r in runs), overruns=sum(r.overruns for r in runs),
                    lateness_us=cat("lateness_us"), compute_us=cat("compute_us"),
                    driver_us=cat("driver_us"),
                    tick=", ".join(sorted({r.tick for r in runs if r.tick})))


def over_floor(loop_runs: list[RunStats], floor_runs: list[RunStats]) -> dict[str, Any]:
    """Judge the runtime's missed deadlines against the machine's floor of the same rounds.

    Args:
        loop_runs: the runtime's timed loops, one per interleaved round.
        floor_runs: the floor's loops of the same rounds (same order).

    Returns:
        ``missed_over_floor_per_10k``: the loop's misses per 10 000 slots minus the floor's
        (all rounds together; negative when the floor missed more), and ``by_round``: each
        round's pair of figures (one stall of the machine lands in one loop of one round).

    """
    def per_10k(st: RunStats) -> float:  # per slot, as RunStats.timing counts them
        return 1e4 * st.overruns / max(st.ticks + st.overruns, 1)

    per = [(round(per_10k(a), 2), round(per_10k(b), 2))
           for a, b in zip(loop_runs, floor_runs, strict=True)]
    diff = per_10k(merged_stats(loop_runs)) - per_10k(merged_stats(floor_runs))
    return {"missed_over_floor_per_10k": round(diff, 3),
            "by_round": [{"loop_per_10k": a, "floor_per_10k": b} for a, b in per]}


def csv_format_cost(rows: np.ndarray, rounds: int = 5) -> dict[str, Any]:
    """The log writer's CSV formatting per row: the compiled formatter and the Python path.

    The same rows through both, interleaved over ``rounds``; medians. The two texts must be the
    same (``AssertionError`` otherwise). ``log_csv_us_per_row`` is None without the build.
    """
    import time

    from hopper_rt.logs.store import csv_rows

    py, cc = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        text = csv_rows(rows, compiled=False)
        py.append((time.perf_counter() - t0) / len(rows))
        try:
            t0 = time.perf_counter()
            fast = csv_rows(rows, compiled=True)
            cc.append((time.perf_counter() - t0) / len(rows))
        except RuntimeError:
            continue
        assert fast == text, "the compiled CSV formatter wrote another text than Python's"
    return {"log_csv_us_per_row": round(float(np.median(cc)) * 1e6, 2) if cc else None,
            "log_csv_python_us_per_row": round(float(np.median(py)) * 1e6, 2),
            "log_csv_columns": int(rows.shape[1])}


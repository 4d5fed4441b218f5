"""The compiled tick's estimator against its Python reference: CPU time per tick, same inputs.

Records a log of the simulated rig (``hopper bench``'s loop), turns each row into the Kalman
estimator's inputs (the sample's time, the contact switch, the controller's leg kinematics
from the measured joints), then times, on the same stream, per tick:

- ``python``: ``KalmanHeightEstimator.update`` (the reference, filterpy + numpy);
- ``cpp_binding``: ``KalmanCore.update`` called from Python once a tick (what a Python loop
  calling the C++ part would pay: the binding reads the ``LegKinematics`` and returns a tuple);
- ``cpp``: ``KalmanCore.update_many`` on the whole stream (the C++ per-tick cost alone: what
  the fused tick pays);
- ``python_ballistic``: ``BallisticEstimator.update`` (the robot files' default estimator, a
  peer on the path that runs: Cython-compiled where built).

Each figure is the median over ``--rounds`` of the CPU time of the thread (other processes on
a shared machine do not count, but they still slow the caches: compare the ratios, which are
measured in the same run).

    python tools/tick_estimator_bench.py [--seconds 10] [--rounds 5] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hopper_rt.control.controller import Controller
from hopper_rt.control.estimator import BallisticEstimator
from hopper_rt.control.kalman import KalmanHeightEstimator
from hopper_rt.core.compiled import describe, terms_core
from hopper_rt.core.model import HopperModel
from hopper_rt.logs.store import read_log
from hopper_rt.robots import load_robot
from hopper_rt.runtime.bench import bench_loop


def stream_of(log, rf) -> tuple[np.ndarray, np.ndarray, list]:
    """The estimator's inputs for each row of the log: time, contact, leg kinematics."""
    ctl = Controller(HopperModel(rf.robot), rf.controller)
    kins = [dataclasses.replace(ctl.kinematics(log.q[i, 1:], log.dq[i, 1:]))
            for i in range(len(log.t))]
    return (np.ascontiguousarray(log.columns["t_meas"], dtype=float),
            np.ascontiguousarray(log.contact > 0.5), kins)


def rounds_of(rf, t_s, contact, kins, rounds: int) -> dict[str, list[float]]:
    """Each path's CPU time per tick [us], one figure per round."""
    core_mod, _ = terms_core()
    model = HopperModel(rf.robot)
    kin_rows = np.array([[getattr(k, f.name) for f in dataclasses.fields(k)] for k in kins])
    n = len(t_s)
    out: dict[str, list[float]] = {"python": [], "cpp_binding": [], "cpp": [],
                                   "python_ballistic": []}
    ticks = list(zip(t_s.tolist(), contact.tolist(), kins, strict=True))
    for _ in range(rounds):
        est = KalmanHeightEstimator(model, contact=rf.controller.contact)
        est.reset(kins[0].height_m, bool(contact[0]), kins[0].com_offset_m)
        core = core_mod.KalmanCore(est)
        c0 = time.thread_time_ns()
        for t, c, k in ticks:
            est.update(t, c, k)
        out["python"].append((time.thread_time_ns() - c0) / n * 1e-3)
        c0 = time.thread_time_ns()
        for t, c, k in ticks:
            core.update(t, c, k)
        out["cpp_binding"].append((time.thread_time_ns() - c0) / n * 1e-3)
        core = core_mod.KalmanCore(est)
        core.reset(kins[0].height_m, bool(contact[0]), kins[0].com_offset_m)
        c0 = time.thread_time_ns()
        core.update_many(t_s, contact, kin_rows)
        out["cpp"].append((time.thread_time_ns() - c0) / n * 1e-3)
        ball = BallisticEstimator(rf.robot.gravity_m_s2, contact=rf.controller.contact)
        ball.reset(kins[0].height_m, bool(contact[0]))
        c0 = time.thread_time_ns()
        for t, c, k in ticks:
            ball.update(t, c, k)
        out["python_ballistic"].append((time.thread_time_ns() - c0) / n * 1e-3)
    return out


def main() -> int:
    """Record a log, time the three paths, print the medians and the ratios."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of the recorded log")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    core_mod, why = terms_core()
    if core_mod is None or not hasattr(core_mod, "KalmanCore"):
        print(f"the C++ estimator is not built: {why or 'no KalmanCore'}", file=sys.stderr)
        return 1
    rf = load_robot("ghent")
    with tempfile.TemporaryDirectory() as tmp:
        print("recording the simulated rig...", file=sys.stderr)
        bench_loop(rf, int(args.seconds * 1000), "spin", Path(tmp) / "in", realtime=False)
        log = read_log(Path(tmp) / "in")
    t_s, contact, kins = stream_of(log, rf)
    print(f"timing {len(t_s)} ticks x {args.rounds} rounds...", file=sys.stderr)
    res = rounds_of(rf, t_s, contact, kins, args.rounds)
    med = {k: statistics.median(v) for k, v in res.items()}
    out = {"core": describe(), "ticks": len(t_s), "rounds": args.rounds, "switch_changes":
           int(np.count_nonzero(contact[1:] != contact[:-1])),
           "us_per_tick": {k: round(v, 3) for k, v in med.items()},
           "python_over_cpp_binding": round(med["python"] / med["cpp_binding"], 1),
           "python_over_cpp": round(med["python"] / med["cpp"], 1),
           "shared_machine": True}
    print(json.dumps(out, indent=1) if args.json else
          "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())

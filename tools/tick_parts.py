"""Where a replayed tick's time goes, part by part, on the path that runs (compiled or Python).

Replays a log of the simulated rig through :func:`~hopper_rt.runtime.pipeline.build_runtime`'s
parts, calling them in :meth:`Runtime.run`'s order with a CPU clock read between the calls
(thread time: other processes on a shared machine do not count): driver read, kinematics (of
which the Pinocchio call ``leg_terms``), estimator, controller (``pinned_foot_terms``),
supervisor, driver write, log row. The Pinocchio calls' own cost (``leg_terms``,
``pinned_foot_terms``) is timed on the same states afterwards, in isolation: the floor of the
tick as long as they stay Python calls. Then ``Runtime.run`` itself on the same log, for the
glue's share. Run it twice, once with ``HOPPER_RT_PURE_PYTHON=1``, to compare the paths (the
medians of ``--rounds``; the machine may be shared: compare within one run of both).

    python tools/tick_parts.py [--seconds 10] [--rounds 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from hopper_rt.core.compiled import describe, status
from hopper_rt.drivers.replay import ReplayDriver
from hopper_rt.logs.store import LOG_COLUMNS, MemoryLog, read_log
from hopper_rt.robots import load_robot
from hopper_rt.runtime.bench import bench_loop
from hopper_rt.runtime.pipeline import build_runtime

PARTS = ("read", "kinematics", "estimator", "controller", "supervisor", "write", "log_row")


def parts_once(log, rf) -> dict[str, float]:
    """One replay, part by part: mean us per tick of each part."""
    ns = time.thread_time_ns
    drv = ReplayDriver(log=log)
    n = len(log)
    sink = MemoryLog(LOG_COLUMNS, n)
    with drv:
        rt = build_runtime(rf, drv, sink=sink)
        rt.start()
        ctl, est, sup, cmd = rt.controller, rt.estimator, rt.supervisor, rt.command
        acc = dict.fromkeys(PARTS, 0)
        drv.reset_sequence()
        for _ in range(n):
            t0 = ns()
            m = drv.read()
            t1 = ns()
            kin = ctl.kinematics(m.q, m.dq)
            t2 = ns()
            e = est.update(m.t_s, m.contact, kin)
            t3 = ns()
            tau = ctl.update(m.t_s, m.q, m.dq, m.contact, e, kin)
            t4 = ns()
            out = sup.check(m, tau, missed_frames=drv.last_gap, stale_ticks=drv.repeats,
                            out_of_order=drv.went_back)
            cmd.tau_nm[0] = out[0]
            cmd.tau_nm[1] = out[1]
            t5 = ns()
            drv.write(cmd)
            t6 = ns()
            row = sink.row()
            row[:4] = (m.t_s, m.t_s, m.q[0], m.q[1])
            sink.commit()
            t7 = ns()
            for p, a, b in zip(PARTS, (t0, t1, t2, t3, t4, t5, t6), (t1, t2, t3, t4, t5, t6, t7),
                               strict=True):
                acc[p] += b - a
    return {p: acc[p] / n * 1e-3 for p in PARTS}


def pinocchio_once(log, rf) -> dict[str, float]:
    """The Pinocchio calls alone, on the log's states: us per call."""
    import numpy as np

    from hopper_rt.core.model import HopperModel

    model = HopperModel(rf.robot)
    q = np.column_stack([np.zeros(len(log)), log.q[:, 1], log.q[:, 2]])
    v = np.column_stack([np.zeros(len(log)), log.dq[:, 1], log.dq[:, 2]])
    out = {}
    for name in ("leg_terms", "pinned_foot_terms"):
        f = getattr(model, name)
        q3, v3 = np.zeros(3), np.zeros(3)
        t0 = time.thread_time_ns()
        for i in range(len(log)):
            q3[:] = q[i]
            v3[:] = v[i]
            q3[0] = 0.85
            f(q3, v3)
        out[name] = (time.thread_time_ns() - t0) / len(log) * 1e-3
    return out


def runtime_once(log, rf) -> float:
    """``Runtime.run`` on the same log (the glue included): us of CPU per tick."""
    drv = ReplayDriver(log=log)
    sink = MemoryLog(LOG_COLUMNS, len(log))
    with drv:
        rt = build_runtime(rf, drv, sink=sink)
        rt.start()
        c0 = time.thread_time()
        s = rt.run(ticks=len(log))
        return (time.thread_time() - c0) / s.ticks * 1e6


def main() -> int:
    """Record a log, time the parts, print the medians."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of the replayed log")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--log", help="a log to replay (default: record one on the simulated rig)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rf = load_robot("ghent")
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(args.log) if args.log else Path(tmp) / "in"
        if not args.log:
            bench_loop(rf, int(args.seconds * 1000), "spin", src, realtime=False)
        log = read_log(src)
    rounds = [(parts_once(log, rf), pinocchio_once(log, rf), runtime_once(log, rf))
              for _ in range(args.rounds)]
    med = {p: round(statistics.median(r[0][p] for r in rounds), 2) for p in PARTS}
    pin = {p: round(statistics.median(r[1][p] for r in rounds), 2) for p in rounds[0][1]}
    run_us = round(statistics.median(r[2] for r in rounds), 2)
    out = {"path": status()["path"], "core": describe(), "ticks": len(log),
           "rounds": args.rounds, "parts_us": med, "parts_sum_us": round(sum(med.values()), 2),
           "pinocchio_us": pin, "runtime_run_cpu_us": run_us, "shared_machine": True}
    print(json.dumps(out, indent=1) if args.json else
          "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())

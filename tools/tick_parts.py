"""Where a replayed tick's time goes, part by part, on the path that runs (compiled or Python).

Replays a log of the simulated rig through :meth:`Runtime.run`, with each part of the tick
standing in for itself behind a timing wrapper (CPU time of the thread: other processes on a
shared machine do not count): driver read, kinematics (of which the Pinocchio call
``leg_terms``), estimator, controller (of which ``pinned_foot_terms`` in stance), supervisor,
driver write, log commit; ``wrapper`` is the wrapper's own cost, included in each part. The
Pinocchio calls' own cost (``leg_terms``, ``pinned_foot_terms``) is timed on the log's states
afterwards, in isolation: the floor of the tick as long as they stay Python calls. Then
``Runtime.run`` itself on the same log without the wrappers (beyond the parts' sum: its own
per-tick glue, within the wrappers' error). Run it twice, once with
``HOPPER_RT_PURE_PYTHON=1``, to compare the paths (the medians of ``--rounds``; the machine may
be shared: compare within one run of both).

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

PARTS = {"read": ("driver", "read"), "write": ("driver", "write"),
         "kinematics": ("controller", "kinematics"), "estimator": ("estimator", "update"),
         "controller": ("controller", "update"), "supervisor": ("supervisor", "check"),
         "log_commit": ("writer", "commit")}
"""Part -> (the runtime's attribute, the method timed)."""


class Timed:
    """Stands in for one of the runtime's parts: times the named methods, forwards the rest."""

    def __init__(self, inner: object, methods: dict[str, str], acc: dict[str, int]) -> None:
        self._inner, self._methods, self._acc = inner, methods, acc

    def __getattr__(self, name: str):
        attr = getattr(self._inner, name)
        part = self._methods.get(name)
        if part is None:
            return attr
        acc, ns = self._acc, time.thread_time_ns

        def timed(*args, **kwargs):
            t0 = ns()
            out = attr(*args, **kwargs)
            acc[part] += ns() - t0
            return out

        return timed


def parts_once(log, rf) -> dict[str, float]:
    """One replay through Runtime.run with its parts timed: mean us of CPU per tick of each.

    Each figure includes one timing wrapper; ``wrapper`` is that wrapper's own cost, timed
    around a method that does nothing.
    """
    drv = ReplayDriver(log=log)
    n = len(log)
    sink = MemoryLog(LOG_COLUMNS, n)
    acc = dict.fromkeys([*PARTS, "wrapper"], 0)
    with drv:
        rt = build_runtime(rf, drv, sink=sink)
        rt.start()
        for owner in ("driver", "controller", "estimator", "supervisor", "writer"):
            methods = {m: p for p, (o, m) in PARTS.items() if o == owner}
            setattr(rt, owner, Timed(getattr(rt, owner), methods, acc))
        rt.run(ticks=n)
    empty = Timed(sink, {"failure": "wrapper"}, acc)
    for _ in range(n):
        empty.failure()
    return {p: acc[p] / n * 1e-3 for p in acc}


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
    med = {p: round(statistics.median(r[0][p] for r in rounds), 2) for p in rounds[0][0]}
    pin = {p: round(statistics.median(r[1][p] for r in rounds), 2) for p in rounds[0][1]}
    run_us = round(statistics.median(r[2] for r in rounds), 2)
    parts_sum = sum(v - med["wrapper"] for p, v in med.items() if p != "wrapper")
    out = {"path": status()["path"], "core": describe(), "ticks": len(log),
           "rounds": args.rounds, "parts_us": med, "parts_sum_us": round(parts_sum, 2),
           "pinocchio_us": pin, "runtime_run_cpu_us": run_us, "shared_machine": True}
    print(json.dumps(out, indent=1) if args.json else
          "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The phase controller's tick: the Python Controller against its C++ twin, on the same inputs.

Records a log of the simulated rig (Ghent, jumping), then replays it through ``Runtime.run``
(the runtime's tick, the replay driver, as ``hopper replay``). There the package's
``Controller`` (whichever path runs: Cython-compiled when built, else the Python source; see
``python_controller``) is timed, ``kinematics`` + ``update`` per tick, and its inputs and torques
are recorded. The same inputs then go, from the same start state, into ``ControllerCore.run``:
the whole stream in one C++ call, as the controller runs inside the fused tick.

Each figure is the median over ``--rounds`` of the mean CPU time of the thread per tick [us]
(the Python figure includes one timing wrapper, ``wrapper_us``); ``ratio`` is the Python
path's over the C++ path's, measured in the same run (the machine may be shared with other
work: compare the ratios, not the absolute figures). ``max_abs_diff_nm`` compares the torques:
0 against the Python source; within a few ulp against the Cython-compiled Controller, whose
``x ** 2`` is the C compiler's ``x * x``.

    python tools/controller_core_bench.py [--seconds 5] [--rounds 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.control.controller import Controller
from hopper_rt.core import compiled
from hopper_rt.drivers.replay import ReplayDriver
from hopper_rt.logs.store import LOG_COLUMNS, MemoryLog, read_log
from hopper_rt.robots import load_robot
from hopper_rt.runtime.bench import bench_loop
from hopper_rt.runtime.pipeline import build_runtime


class Recorder:
    """Stands in for the runtime's controller: times kinematics + update.

    Their inputs and torques are recorded outside the timed part; the rest is forwarded.
    """

    def __init__(self, inner: Controller) -> None:
        self._inner = inner
        self.rows: list[tuple] = []
        self.taus: list[tuple] = []
        self.ns = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def kinematics(self, q: np.ndarray, dq: np.ndarray) -> Any:
        """Controller.kinematics, timed."""
        t0 = time.thread_time_ns()
        kin = self._inner.kinematics(q, dq)
        self.ns += time.thread_time_ns() - t0
        return kin

    def update(self, t_s: float, q: np.ndarray, dq: np.ndarray, contact: bool, est: Any,
               kin: Any = None) -> np.ndarray:
        """Controller.update, timed, its inputs and torque recorded."""
        self.rows.append((t_s, *q.tolist(), *dq.tolist(), float(contact), est.y_m, est.dy_m_s,
                          est.last_apex_m, float(est.flight)))
        t0 = time.thread_time_ns()
        tau = self._inner.update(t_s, q, dq, contact, est, kin)
        self.ns += time.thread_time_ns() - t0
        self.taus.append(tuple(tau.tolist()))
        return tau


def wrapper_ns(n: int) -> float:
    """What the timing windows add to a tick [ns]: two windows around nothing."""
    ns, acc = time.thread_time_ns, 0
    for _ in range(2 * n):
        t0 = ns()
        acc += ns() - t0
    return acc / n


def round_once(ext: Any, log: Any, rf: Any) -> tuple[float, float, float, float]:
    """One replay, then the C++ stream on its inputs.

    Returns the Python and the C++ us per tick, the wrapper's us per tick and the largest
    torque difference [N m].
    """
    n = len(log)
    with ReplayDriver(log=log) as drv:
        rt = build_runtime(rf, drv, sink=MemoryLog(LOG_COLUMNS, n))
        rt.start()
        ctl = rt.controller
        core = ext.ControllerCore(ctl, ctl.model._core)  # the same start state
        rec = Recorder(ctl)
        rt.controller = rec  # type: ignore[assignment]
        rt.run(ticks=n)
        if rt.supervisor.latched:
            raise SystemExit(f"the replay tripped: {rt.supervisor.first_fault}")
    rows = np.array(rec.rows)
    t, q, dq = rows[:, 0].copy(), rows[:, 1:3].copy(), rows[:, 3:5].copy()
    contact, est = rows[:, 5].copy(), rows[:, 6:10].copy()
    t0 = time.thread_time_ns()
    tau = core.run(t, q, dq, contact, est)
    cpp_ns = time.thread_time_ns() - t0
    m = len(rows)
    diff = float(np.max(np.abs(tau - np.array(rec.taus))))
    return rec.ns / m * 1e-3, cpp_ns / m * 1e-3, wrapper_ns(m) * 1e-3, diff


def main() -> int:
    """Record a log, replay it through both paths, print the medians and the ratio."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the replayed log [s]")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    ext, why = compiled.terms_core()
    if ext is None or not hasattr(ext, "ControllerCore"):
        print(f"the C++ controller is not built: {why or 'no ControllerCore'}", file=sys.stderr)
        return 1
    rf = load_robot("ghent")
    with tempfile.TemporaryDirectory() as tmp:
        bench_loop(rf, int(args.seconds * 1000), "spin", Path(tmp) / "in", realtime=False)
        log = read_log(Path(tmp) / "in")
    rounds = [round_once(ext, log, rf) for _ in range(args.rounds)]
    py_us, cpp_us, wrap_us = (statistics.median(r[i] for r in rounds) for i in range(3))
    med = {"python": round(py_us, 3), "cpp_stream": round(cpp_us, 3),
           "wrapper_us": round(wrap_us, 3)}
    diff = max(r[3] for r in rounds)
    ctl_compiled = "hopper_rt.control.controller" in compiled.status(False)["compiled"]
    out_json = {
        "python_controller": "Cython-compiled" if ctl_compiled else "Python source",
        "core": compiled.describe(), "ticks": len(log), "rounds": args.rounds, "us_per_tick": med,
        "ratio": round((py_us - wrap_us) / cpp_us, 2), "max_abs_diff_nm": diff,
        "shared_machine": True}
    print(json.dumps(out_json, indent=1) if args.json else
          "\n".join(f"{k}: {v}" for k, v in out_json.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The phase controller's tick: the Python Controller against its C++ twin, on the same stream.

Records the controller's inputs of a jumping run on the simulated rig (Ghent; the runtime's
tick, a fake clock), then replays them, open loop, into three paths from the same start state:

- ``python``: the package's ``Controller.kinematics`` + ``Controller.update`` (whichever path
  runs: Cython-compiled when built, else the Python source; ``core`` says which);
- ``cpp_binding``: ``ControllerCore.kinematics`` + ``ControllerCore.update`` called from Python
  per tick (the per-call cost of the binding included);
- ``cpp_stream``: ``ControllerCore.run``, the whole stream in one C++ call (what the controller
  costs inside the fused tick).

Each figure is the median over ``--rounds`` of the mean CPU time of the thread per tick [us];
``ratio_*`` are the Python path's over the C++ path's, measured in the same run (the machine may
be shared with other work: compare the ratios, not the absolute figures). The torques of the
three paths are compared too (``max_abs_diff_nm``: 0 against the Python source; within a few
ulp against the Cython-compiled Controller, whose ``x ** 2`` is the C compiler's ``x * x``).

    python tools/controller_core_bench.py [--seconds 5] [--rounds 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from typing import Any

import numpy as np

from hopper_rt.control.controller import Controller
from hopper_rt.control.estimator import HeightEstimate
from hopper_rt.core import compiled
from hopper_rt.core.model import HopperModel
from hopper_rt.core.sim import SimOptions
from hopper_rt.drivers.sim import SimDriver
from hopper_rt.robots import load_robot
from hopper_rt.runtime.pipeline import build_runtime


class Recorder:
    """Stands in for the runtime's controller: records what its update gets, forwards all."""

    def __init__(self, inner: Controller) -> None:
        self._inner = inner
        self.rows: list[tuple] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def update(self, t_s: float, q: np.ndarray, dq: np.ndarray, contact: bool, est: Any,
               kin: Any = None) -> np.ndarray:
        """Controller.update, its inputs recorded."""
        self.rows.append((t_s, *q.tolist(), *dq.tolist(), float(contact), est.y_m, est.dy_m_s,
                          est.last_apex_m, float(est.flight)))
        return self._inner.update(t_s, q, dq, contact, est, kin)


def record(rf: Any, seconds: float) -> tuple[np.ndarray, Any, float]:
    """The controller's inputs of a jumping run: rows of (t, q, dq, contact, est), the start."""
    drv = SimDriver(rf.robot, SimOptions(actuator_limits="torque"),
                    start_angle_rad=rf.controller.touchdown.start_angle_rad)
    with drv:
        rt = build_runtime(rf, drv, estimator="ballistic")
        rt.start()
        rec = Recorder(rt.controller)
        rt.controller = rec  # type: ignore[assignment]
        rt.run(ticks=int(round(seconds * 1e3)))
    rows = np.array(rec.rows)
    return rows, rt.start_phase, float(rows[0, 0])


def fresh(rf: Any, model: Any, phase: Any, t0: float) -> Controller:
    """A new controller in the recorded run's start state."""
    ctl = Controller(model, rf.controller)
    ctl.reset(phase, t0)
    return ctl


def main() -> int:
    """Record a stream, time the three paths, print the medians and the ratios."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the jumping run [s]")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    ext, why = compiled.terms_core()
    if ext is None or not hasattr(ext, "ControllerCore"):
        print(f"the C++ controller is not built: {why or 'no ControllerCore'}", file=sys.stderr)
        return 1
    rf = load_robot("ghent")
    rows, phase, t0 = record(rf, args.seconds)
    model = HopperModel(rf.robot)
    n = len(rows)
    t, q, dq = rows[:, 0].copy(), rows[:, 1:3].copy(), rows[:, 3:5].copy()
    contact, est_rows = rows[:, 5].copy(), rows[:, 6:10].copy()
    qs, dqs = list(q), list(dq)
    ests = [HeightEstimate(y_m=r[0], dy_m_s=r[1], last_apex_m=r[2], flight=bool(r[3]))
            for r in est_rows.tolist()]
    closed = [bool(c) for c in contact]
    ts = t.tolist()
    clock = time.thread_time_ns
    times: dict[str, list[float]] = {"python": [], "cpp_binding": [], "cpp_stream": []}
    taus: dict[str, np.ndarray] = {}
    for _ in range(args.rounds):
        ctl = fresh(rf, model, phase, t0)
        out = np.zeros((n, 2))
        c0 = clock()
        for i in range(n):
            kin = ctl.kinematics(qs[i], dqs[i])
            out[i] = ctl.update(ts[i], qs[i], dqs[i], closed[i], ests[i], kin)
        times["python"].append((clock() - c0) / n * 1e-3)
        taus["python"] = out

        core = ext.ControllerCore(fresh(rf, model, phase, t0), model._core)
        out = np.zeros((n, 2))
        c0 = clock()
        for i in range(n):
            core.kinematics(qs[i], dqs[i])
            out[i] = core.update(ts[i], qs[i], dqs[i], closed[i], ests[i], own_kin=True)
        times["cpp_binding"].append((clock() - c0) / n * 1e-3)
        taus["cpp_binding"] = out

        core = ext.ControllerCore(fresh(rf, model, phase, t0), model._core)
        c0 = clock()
        taus["cpp_stream"] = core.run(t, q, dq, contact, est_rows)
        times["cpp_stream"].append((clock() - c0) / n * 1e-3)
    med = {k: round(statistics.median(v), 3) for k, v in times.items()}
    diff = {k: float(np.max(np.abs(taus[k] - taus["python"]))) for k in ("cpp_binding",
                                                                          "cpp_stream")}
    ctl_compiled = "hopper_rt.control.controller" in compiled.status(False)["compiled"]
    out_json = {
        "python_controller": "Cython-compiled" if ctl_compiled else "Python source",
        "core": compiled.describe(), "ticks": n, "rounds": args.rounds, "us_per_tick": med,
        "ratio_python_over_cpp_binding": round(med["python"] / med["cpp_binding"], 2),
        "ratio_python_over_cpp_stream": round(med["python"] / med["cpp_stream"], 2),
        "max_abs_diff_nm": diff, "shared_machine": True}
    print(json.dumps(out_json, indent=1) if args.json else
          "\n".join(f"{k}: {v}" for k, v in out_json.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
